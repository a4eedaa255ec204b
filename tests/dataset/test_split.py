"""Splits by pair: the same everywhere, stable as a dataset grows, and sized by the fractions."""

from __future__ import annotations

import pytest

from luvd.dataset.errors import DatasetError
from luvd.dataset.split import assign, split_point

IDS = [f"{i:032x}" for i in range(4000)]


def test_a_pairs_split_depends_on_its_id_and_the_seed_alone() -> None:
    first = [assign(pid, (0.8, 0.1, 0.1)) for pid in IDS]
    again = [assign(pid, (0.8, 0.1, 0.1)) for pid in reversed(IDS)][::-1]
    assert first == again
    assert [assign(pid, (0.8, 0.1, 0.1), seed=1) for pid in IDS] != first
    assert all(0.0 <= split_point(pid, 0) < 1.0 for pid in IDS[:100])


def test_the_sizes_follow_the_fractions_as_weights() -> None:
    counts = [0, 0, 0]
    for pid in IDS:
        counts[assign(pid, (8, 1, 1))] += 1
    assert counts == [sum(assign(pid, (0.8, 0.1, 0.1)) == i for pid in IDS) for i in range(3)]
    assert 0.77 < counts[0] / len(IDS) < 0.83 and all(0.08 < c / len(IDS) < 0.12 for c in counts[1:])


def test_a_zero_fraction_gets_no_pair() -> None:
    assert {assign(pid, (0.5, 0.0, 0.5)) for pid in IDS} == {0, 2}


@pytest.mark.parametrize("fractions", [(), (0.0, 0.0), (-0.1, 1.0), (float("nan"), 1.0)])
def test_bad_fractions_are_refused(fractions: tuple[float, ...]) -> None:
    with pytest.raises(DatasetError, match="non-negative numbers with a positive sum"):
        assign(IDS[0], fractions)
