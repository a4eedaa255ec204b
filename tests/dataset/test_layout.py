"""Every name in a dataset, and the paths an index line may name."""

from __future__ import annotations

import pytest

from luvd.dataset import layout
from luvd.dataset.digest import ALGORITHMS, BLAKE3, BY_FORMAT_VERSION, HEX_LENGTH, SHA256, hex_digest


def test_a_pairs_files_sit_in_one_directory_that_sorts_in_capture_order() -> None:
    dirs = [layout.pair_dir("arm-1", seq, "f" * 32) for seq in (9, 10, 100)]
    assert dirs == sorted(dirs) and dirs[0] == f"pairs/arm-1/00000009-{'f' * 32}"
    names = {layout.std_name("cam0"), layout.uv_name("cam0", 0), layout.mask_name("cam0", "cable"), layout.PAIR_JSON}
    assert len(names) == 4 and not any(layout.is_temp(n) for n in names)
    assert layout.join(dirs[0], "pair.json") == f"{dirs[0]}/pair.json"
    assert layout.is_temp(layout.TEMP_PREFIX + "x")


@pytest.mark.parametrize(
    ("path", "safe"),
    [
        ("pairs/arm-1/00000001-ab", True),
        ("", False),
        ("/pairs/arm-1", False),
        ("pairs/../etc", False),
        ("other/arm-1", False),
    ],
)
def test_an_index_path_must_stay_inside_pairs(path: str, safe: bool) -> None:
    assert layout.is_safe_relative(path) is safe


def test_digests_are_the_published_values_of_each_algorithm() -> None:
    assert hex_digest(SHA256, b"") == "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    assert hex_digest(BLAKE3, b"") == "af1349b9f5f9a1a6a0404dea36dcc9499bcb25c9adc112b7cc9a93cae41f3262"
    assert all(len(hex_digest(a, b"luv")) == HEX_LENGTH for a in ALGORITHMS)
    assert BY_FORMAT_VERSION[layout.FORMAT_VERSION] == BLAKE3 and set(BY_FORMAT_VERSION) == set(layout.READ_VERSIONS)
