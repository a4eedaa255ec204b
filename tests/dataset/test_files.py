"""Committing files: every file or none, and new directories made durable with them."""

from __future__ import annotations

import contextlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from luvd.dataset import DatasetWriteError
from luvd.dataset.files import commit_many, make_dirs
from luvd.dataset.layout import TEMP_PREFIX


def test_make_dirs_names_each_parent_that_gained_a_directory(tmp_path: Path) -> None:
    assert make_dirs(tmp_path, "pairs/arm/1") == [tmp_path, tmp_path / "pairs", tmp_path / "pairs/arm"]
    assert make_dirs(tmp_path, "pairs/arm/2") == [tmp_path / "pairs/arm"]
    assert make_dirs(tmp_path, "pairs/arm/2") == []
    assert (tmp_path / "pairs/arm/1").is_dir() and (tmp_path / "pairs/arm/2").is_dir()


@pytest.mark.parametrize("threads", [None, 4])
def test_commit_many_places_every_file_of_every_directory(tmp_path: Path, threads: int | None) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    files = {a: {"x.png": b"x" * 10_000, "y.json": b"{}"}, b: {"z.png": b"z"}}
    with ThreadPoolExecutor(threads) if threads else contextlib.nullcontext() as pool:
        commit_many(list(files.items()), executor=pool, new_dirs_in=[tmp_path])
    for directory, named in files.items():
        assert {p.name: p.read_bytes() for p in directory.iterdir()} == named


@pytest.mark.parametrize("threads", [None, 4])
def test_a_parent_that_cannot_be_synced_fails_the_commit_and_leaves_no_file(
    tmp_path: Path, threads: int | None
) -> None:
    directory = tmp_path / "a"
    directory.mkdir()
    gone = tmp_path / "vanished"
    with (
        ThreadPoolExecutor(threads) if threads else contextlib.nullcontext() as pool,
        pytest.raises(DatasetWriteError, match="vanished"),
    ):
        commit_many([(directory, {"x.png": b"x", "y.json": b"{}"})], executor=pool, new_dirs_in=[gone])
    assert list(directory.iterdir()) == []
    assert not any(p.name.startswith(TEMP_PREFIX) for p in tmp_path.rglob("*"))
