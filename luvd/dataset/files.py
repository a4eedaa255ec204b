"""Crash-safe file operations: what "committed" means on disk.

A file is committed by writing it under a temporary name in its final
directory, fsyncing it, renaming it over its final name (atomic on POSIX)
and fsyncing the directory, so that after a power cut either the whole new
file is there under its name or nothing is. Every failure removes what this
call created before raising, and is turned into a
:class:`~luvd.dataset.errors.DatasetWriteError` naming the path, so a full
disk never leaves a truncated file behind and the caller can simply retry.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor, Future, wait
from pathlib import Path
from typing import Any

from luvd.dataset.errors import write_error
from luvd.dataset.layout import TEMP_PREFIX

_FILE_MODE = 0o644


def fsync_dir(path: Path) -> None:
    """Make the directory's entries (new names, renames) durable."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def make_dirs(root: Path, relative: str) -> list[Path]:
    """Create ``root/relative`` and the directories above it; the parents that gained one.

    Each of those must be fsynced before anything in the new directories
    counts as committed: a new pair directory that vanished in a power cut
    would take committed files with it. :func:`commit_many` fsyncs them
    alongside the files.
    """
    current = root
    parents: list[Path] = []
    for part in Path(relative).parts:
        current = current / part
        if current.is_dir():
            continue
        try:
            current.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            raise write_error(current, exc) from None
        parents.append(current.parent)
    return parents


def _write_all(fd: int, data: bytes) -> None:
    """``os.write`` until done: a write may be short, for instance near a full disk."""
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        view = view[written:]


def _place_temp(directory: Path, name: str, data: bytes) -> Path:
    """Write and fsync ``data`` under a fresh temporary name in ``directory``.

    On any failure the temporary file is gone before the error propagates.
    """
    temp = directory / f"{TEMP_PREFIX}{name}.{secrets.token_hex(4)}"
    fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, _FILE_MODE)
    try:
        _write_all(fd, data)
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        _remove(temp)
        raise
    # The file is on disk; nothing here reads it again soon (training reads a
    # dataset later, if ever in this boot), and cached pages of it would push
    # out other files and make every later write reclaim memory first. On the
    # 2-core lab machine this more than doubles a long write's rate.
    with contextlib.suppress(OSError):
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
    os.close(fd)
    return temp


def _try_place(directory: Path, name: str, data: bytes) -> Path | OSError:
    try:
        return _place_temp(directory, name, data)
    except OSError as exc:
        return exc


def _try_sync_dir(path: Path) -> OSError | None:
    try:
        fsync_dir(path)
    except OSError as exc:
        return exc
    return None


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


def commit_files(directory: Path, files: Mapping[str, bytes], *, executor: Executor | None = None) -> None:
    """Commit every ``name -> bytes`` of ``files`` into ``directory`` (which exists); see :func:`commit_many`."""
    commit_many([(directory, files)], executor=executor)


def commit_many(
    batch: Sequence[tuple[Path, Mapping[str, bytes]]],
    *,
    executor: Executor | None = None,
    new_dirs_in: Sequence[Path] = (),
) -> None:
    """Commit the files of several directories (which exist) at once.

    Every file is written and fsynced under a temporary name, then all are
    renamed in order, then each directory is fsynced once. With an
    ``executor`` the files are written and fsynced side by side: the
    kernel's share of writing megabytes is CPU work that two cores halve,
    and fsyncs waiting together share the journal's commits. The
    directories ``new_dirs_in`` (parents of directories just made, see
    :func:`make_dirs`) are fsynced alongside the files. On any failure, the
    temporary files and the files this call already renamed are removed
    (they belong to records that are not committed yet), and a
    ``DatasetWriteError`` naming the first path that failed is raised.
    """
    jobs = [(directory, name, data) for directory, files in batch for name, data in files.items()]
    if executor is None:
        results = [_try_place(*job) for job in jobs]
        synced = [_try_sync_dir(directory) for directory in new_dirs_in]
    else:
        futures = [executor.submit(_try_place, *job) for job in jobs]
        syncs = [executor.submit(_try_sync_dir, directory) for directory in new_dirs_in]
        pending: list[Future[Any]] = [*futures, *syncs]
        wait(pending)
        results = [future.result() for future in futures]
        synced = [future.result() for future in syncs]
    temps = [(directory / name, got) for (directory, name, _), got in zip(jobs, results) if isinstance(got, Path)]
    failed = [(directory / name, got) for (directory, name, _), got in zip(jobs, results) if isinstance(got, OSError)]
    failed += [(directory, got) for directory, got in zip(new_dirs_in, synced) if got is not None]
    placed: list[Path] = []
    current = failed[0][0] if failed else batch[0][0]
    try:
        if failed:
            raise failed[0][1]
        for final, temp in temps:
            current = final
            os.rename(temp, final)
            placed.append(final)
        for directory in dict.fromkeys(directory for directory, _ in batch):
            current = directory
            fsync_dir(directory)
    except OSError as exc:
        for path in (*(temp for _, temp in temps), *placed):
            _remove(path)
        raise write_error(current, exc) from None
    except BaseException:
        for path in (*(temp for _, temp in temps), *placed):
            _remove(path)
        raise


def remove_files(paths: list[Path]) -> None:
    """Best-effort removal, for undoing files of a record that did not commit."""
    for path in paths:
        _remove(path)


def write_atomic(path: Path, data: bytes) -> None:
    """Commit one file (the dataset marker, for instance)."""
    commit_files(path.parent, {path.name: data})


def append_durably(path: Path, line: bytes) -> None:
    """Append one line to ``path`` and fsync it; on failure leave the file as it was.

    The file is opened for each append and closed again: a writer that holds
    no file open for writing between records lets an administrator remount
    the filesystem read-only, and is not confused if the file is replaced.
    A short write (a full disk) is truncated away, so the index never holds
    half a line that a later append would glue to.
    """
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, _FILE_MODE)
    except OSError as exc:
        raise write_error(path, exc) from None
    try:
        size = os.fstat(fd).st_size
        try:
            _write_all(fd, line)
            os.fsync(fd)
        except OSError as exc:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, size)
                os.fsync(fd)
            raise write_error(path, exc) from None
    finally:
        os.close(fd)
