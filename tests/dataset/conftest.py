"""Fixtures of the dataset tests: real directories, and a tiny tmpfs when mounting is allowed."""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest


def _mount(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["mount", *args], capture_output=True, text=True, timeout=10, check=False)


@pytest.fixture
def tiny_fs(tmp_path: Path) -> Iterator[Path]:
    """A 2 MiB tmpfs, unmounted afterwards; skipped (with the reason) where mounting is not permitted."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    try:
        done = _mount(["-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)])
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot run mount ({exc}); the disk-full tests need a tiny tmpfs (root)")
    if done.returncode != 0:
        reason = f"mount -t tmpfs not permitted here ({done.stderr.strip() or done.returncode}); needs root"
        print(reason)
        pytest.skip(reason)
    try:
        yield mnt
    finally:
        _mount(["-o", "remount,rw", str(mnt)])
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=10, check=False)


def remount(mnt: Path, mode: str) -> None:
    done = _mount(["-o", f"remount,{mode}", str(mnt)])
    assert done.returncode == 0, done.stderr
