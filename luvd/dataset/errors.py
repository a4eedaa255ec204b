"""The errors of the dataset on disk: one small hierarchy under :class:`LuvdError`.

Each message names the file and says what to do, because the person who
reads it is running a capture session and wants it to go on. The writer's
errors are split by what the caller can do about them: :class:`DiskFullError`
and :class:`UnwritableError` are conditions of the storage that can pass
(free space, remount), so a caller keeps the message and retries the same
pair later; the writer stays usable after either.
"""

from __future__ import annotations

import errno
from pathlib import Path

from luvd.errors import LuvdError


class DatasetError(LuvdError):
    """Base of every dataset error."""

    code = "DATASET"


class NotADatasetError(DatasetError):
    """A directory given to the reader or to ``luvd dataset info`` holds no dataset."""


class DatasetLockedError(DatasetError):
    """Another writer holds the directory: one writer per dataset at a time."""


class CorruptFileError(DatasetError):
    """A file named by the index is missing, short, or does not decode."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}; run 'luvd dataset info' on the dataset to list every bad file")


class DatasetWriteError(DatasetError):
    """Writing a record failed; nothing of it is left in the dataset.

    ``path`` is the file or directory the operating system refused,
    ``errno`` its error number. The writer removed its temporary files and
    stays usable: the same pair or labels can be added again later.
    """

    def __init__(self, path: Path | str, err: OSError, fix: str) -> None:
        self.path = Path(path)
        self.errno = err.errno
        reason = err.strerror or str(err)
        super().__init__(f"{path}: {reason}; {fix}")


class DiskFullError(DatasetWriteError):
    """No space left (``ENOSPC``) or quota exceeded (``EDQUOT``)."""


class UnwritableError(DatasetWriteError):
    """The directory cannot be written (``EACCES``, ``EPERM``, ``EROFS``)."""


_DISK_FULL = frozenset({errno.ENOSPC, errno.EDQUOT})
_UNWRITABLE = frozenset({errno.EACCES, errno.EPERM, errno.EROFS})


def write_error(path: Path | str, err: OSError) -> DatasetWriteError:
    """The dataset error for an ``OSError`` raised while writing ``path``."""
    if err.errno in _DISK_FULL:
        return DiskFullError(
            path, err, "free space on that filesystem (or raise the quota); the record can be added again"
        )
    if err.errno in _UNWRITABLE:
        return UnwritableError(
            path,
            err,
            "make the directory writable by this user (check permissions and that it is not mounted read-only)",
        )
    return DatasetWriteError(path, err, "check the storage device; the record can be added again")
