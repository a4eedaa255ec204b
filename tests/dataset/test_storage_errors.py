"""A full disk and an unwritable directory: a clear error, no truncated file, and a writer that can retry.

The disk is a real 2 MiB tmpfs (root only: skipped with the reason elsewhere).
"""

from __future__ import annotations

import contextlib
import errno
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from luvd.dataset import DatasetError, DatasetWriter, DiskFullError, UnwritableError
from luvd.dataset.files import append_durably
from luvd.dataset.index import read_index
from luvd.dataset.info import summarize
from tests.dataset.conftest import remount
from tests.dataset.helpers import make_labels, make_pair


def fill(mnt: Path, leave: int) -> Path:
    """Take all free space but ``leave`` bytes (everything when 0)."""
    filler = mnt / "filler"
    st = os.statvfs(mnt)
    want = max(0, st.f_bavail * st.f_frsize - leave)
    with filler.open("ab") as f:
        try:
            while want > 0:
                chunk = min(want, 1 << 16)
                f.write(b"\0" * chunk)
                f.flush()
                want -= chunk
        except OSError as exc:
            assert exc.errno == errno.ENOSPC
    return filler


def assert_sound(root: Path) -> None:
    """No temporary file, no file the index does not name, and every named file complete."""
    assert not list(root.rglob(".tmp-*"))
    on_disk = {p.relative_to(root).as_posix() for p in (root / "pairs").rglob("*") if p.is_file()}
    assert on_disk == {e.path for r in read_index(root).records for e in r.files}
    summary = summarize(root)
    assert summary["ok"] and summary["warnings"] == [], summary


def test_disk_full_raises_cleanly_and_the_same_pair_goes_in_once_space_returns(tiny_fs: Path) -> None:
    root = tiny_fs / "ds"
    failures: list[DiskFullError] = []
    with DatasetWriter(root) as writer:
        writer.add_pair(make_pair("arm-1", 0))
        for seq, leave in enumerate(range(0, 96 * 1024, 6 * 1024), start=1):
            pair = make_pair("arm-1", seq)
            filler = fill(tiny_fs, leave)
            try:
                writer.add_pair(pair)
                writer.add_labels(make_labels(pair))
            except DiskFullError as exc:
                failures.append(exc)
                assert isinstance(exc, DatasetError) and exc.errno == errno.ENOSPC
                assert str(root) in str(exc) and "free space" in str(exc)
                assert_sound(root)
            filler.unlink()
            writer.add_pair(pair)  # the retry of whatever failed; a no-op for what is in
            writer.add_labels(make_labels(pair))
            assert writer.has_pair(pair.pair_id) and writer.has_labels(pair.pair_id)
    assert failures, "the disk never filled up: the test did not test anything"
    print("disk full while writing:", sorted({Path(str(e.path)).name.split(".tmp")[0] or "dir" for e in failures}))
    assert_sound(root)
    assert summarize(root)["pairs"] == seq + 1


def test_an_index_append_on_a_full_disk_leaves_the_index_as_it_was(tiny_fs: Path) -> None:
    index = tiny_fs / "index.jsonl"
    index.write_bytes(b"x" * 4095 + b"\n")  # exactly one page: the next line needs another
    filler = fill(tiny_fs, 0)
    with pytest.raises(DiskFullError, match="index.jsonl"):
        append_durably(index, b"y" * 300 + b"\n")
    assert index.read_bytes() == b"x" * 4095 + b"\n"
    filler.unlink()
    append_durably(index, b"y\n")
    assert index.read_bytes().endswith(b"\ny\n")


def test_a_read_only_filesystem_raises_unwritable_and_the_writer_recovers(tiny_fs: Path) -> None:
    root = tiny_fs / "ds"
    with DatasetWriter(root) as writer:
        writer.add_pair(make_pair("arm-1", 0))
        remount(tiny_fs, "ro")
        try:
            pair = make_pair("arm-1", 1)
            with pytest.raises(UnwritableError, match="Read-only file system") as info:
                writer.add_pair(pair)
            assert info.value.errno == errno.EROFS and str(root) in str(info.value)
            with pytest.raises(UnwritableError, match="not mounted read-only"):
                DatasetWriter(tiny_fs / "another").open()
            assert not writer.has_pair(pair.pair_id)
        finally:
            remount(tiny_fs, "rw")
        assert writer.add_pair(pair) and writer.add_labels(make_labels(pair))
    assert_sound(root)


@contextlib.contextmanager
def writes_denied(directory: Path) -> Iterator[None]:
    """Make ``directory`` refuse new entries: chmod for a user, ``chattr +i`` for root (who ignores modes)."""
    if os.geteuid() != 0:
        directory.chmod(0o555)
        try:
            yield
        finally:
            directory.chmod(0o755)
        return
    done = subprocess.run(["chattr", "+i", str(directory)], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        reason = f"root ignores directory modes and chattr +i failed ({done.stderr.strip()})"
        print(reason)
        pytest.skip(reason)
    try:
        yield
    finally:
        subprocess.run(["chattr", "-i", str(directory)], check=True)


def test_a_directory_without_write_permission_raises_unwritable(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    with DatasetWriter(root) as writer:
        writer.add_pair(make_pair("arm-1", 0))
        with writes_denied(root / "pairs" / "arm-1"):
            with pytest.raises(UnwritableError, match="Permission denied|Operation not permitted") as info:
                writer.add_pair(make_pair("arm-1", 1))
            assert "make the directory writable" in str(info.value)
            assert not writer.has_pair(make_pair("arm-1", 1).pair_id)
        assert writer.add_pair(make_pair("arm-1", 1))
    assert_sound(root)
