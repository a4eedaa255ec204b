"""DatasetWriter: commits pairs and labels to a dataset directory, crash-safely.

API (stable; ``clients/store.py`` builds on it)::

    with DatasetWriter(Path("data/run1")) as ds:    # creates or resumes
        if not ds.has_pair(pair.pair_id):
            ds.add_pair(pair)                        # True: committed now
        ds.add_labels(labels)                        # False: already there
        ds.seqs()                                    # {"arm-1": {0, 1, 2}}

Synchronous on purpose: the store client calls it from a worker thread, and
every step is a blocking file operation. docs/dataset.md describes the
layout and the guarantees.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import TracebackType
from typing import Self, TypeVar

from luvd import protocol
from luvd.dataset import digest, layout
from luvd.dataset.errors import DatasetError, DatasetLockedError, NotADatasetError, write_error
from luvd.dataset.files import append_durably, commit_many, fsync_dir, make_dirs, remove_files, write_atomic
from luvd.dataset.index import FileEntry, IndexScan, Record, read_index
from luvd.dataset.records import Draft, labels_draft, pair_draft
from luvd.dataset.verify import Problem, check_sizes

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")


class DatasetWriter:
    """The one writer of one dataset directory.

    ``open()`` (or ``with``) takes an exclusive ``flock`` on ``DIR/.lock``
    (a second writer gets :class:`DatasetLockedError`), creates the layout,
    removes debris of an interrupted write and replays the index, so a
    writer that crashed resumes where it stopped. ``add_pair`` and
    ``add_labels`` are idempotent by pair id; a record is committed (files
    fsynced and renamed in place, then one index line appended and fsynced)
    or leaves no trace. On a full disk or an unwritable directory they raise
    :class:`DiskFullError` / :class:`UnwritableError` and the writer stays
    usable, so the caller retries the same message later.

    A record the index names but whose files are missing or short is *bad*:
    it is logged, kept out of ``has_pair``/``has_labels``, and adding the
    pair again writes a new record that supersedes it. The methods are
    thread-safe: commits take turns, and queries do not wait for them.
    """

    def __init__(self, root: Path, *, threads: int = 4, writers: int = 16) -> None:
        """``threads``: how many compress a pair's raw images side by side (CPU work);
        ``writers``: how many files are written and fsynced side by side (mostly
        waiting for the disk, so more of them than cores). 1: in the caller's thread."""
        if threads < 1 or writers < 1:
            raise ValueError(f"threads and writers must be at least 1, got {threads} and {writers}")
        self.root = Path(root)
        self.threads = threads
        self.writers = writers
        # Two pools: a compression queued behind fsyncs (milliseconds of disk
        # latency each) would wait for the disk while the cores idle.
        self._encoders: ThreadPoolExecutor | None = None
        self._writers: ThreadPoolExecutor | None = None
        #: The file digest this dataset's format version writes (set on open).
        self.algorithm = digest.BY_FORMAT_VERSION[layout.FORMAT_VERSION]
        self._mutex = threading.Lock()  # the tables
        self._committing = threading.Lock()  # one commit at a time
        self._lock_fd: int | None = None
        self._pairs: dict[str, Record] = {}
        self._labels: dict[str, Record] = {}
        self._seqs: dict[str, set[int]] = {}
        #: Files of bad records found on open (missing or short), for the caller's logs.
        self.bad: list[Problem] = []

    # ------------------------------------------------------------ lifecycle

    def open(self) -> Self:
        """Lock, create or resume the dataset; returns ``self``."""
        with self._mutex:
            if self._lock_fd is not None:
                return self
            self._create_root()
            self._lock()
            self._pairs, self._labels, self._seqs, self.bad = {}, {}, {}, []
            try:
                self._check_marker()
                scan = self._read_and_repair_index()
                self._replay(scan)
                self._clean(scan)
            except BaseException:
                self._unlock()
                raise
            if self.threads > 1:
                self._encoders = ThreadPoolExecutor(self.threads, thread_name_prefix="dataset-encode")
            if self.writers > 1:
                self._writers = ThreadPoolExecutor(self.writers, thread_name_prefix="dataset-write")
        return self

    def close(self) -> None:
        """Release the lock, after a commit in progress. Committed records are already durable."""
        with self._committing, self._mutex:
            for pool in (self._encoders, self._writers):
                if pool is not None:
                    pool.shutdown()
            self._encoders = self._writers = None
            self._unlock()

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # ------------------------------------------------------------ queries

    def has_pair(self, pair_id: str) -> bool:
        """Whether the pair's images and metadata are committed."""
        with self._mutex:
            return pair_id in self._pairs

    def has_labels(self, pair_id: str) -> bool:
        """Whether labels for the pair are committed (the pair itself may not be yet)."""
        with self._mutex:
            return pair_id in self._labels

    def seqs(self) -> dict[str, set[int]]:
        """Robot -> sequence numbers of the pairs present, for gap checks (a copy)."""
        with self._mutex:
            return {robot: set(seqs) for robot, seqs in self._seqs.items()}

    def __len__(self) -> int:
        """Pairs committed."""
        with self._mutex:
            return len(self._pairs)

    # ------------------------------------------------------------ writing

    def add_pair(self, pair: protocol.PairMessage) -> bool:
        """Commit one pair; ``False`` if it was already present (nothing written)."""
        if self.has_pair(pair.pair_id):
            return False
        return self.commit(self.prepare_pair(pair))

    def add_labels(self, labels: protocol.LabelMessage) -> bool:
        """Commit one pair's labels; ``False`` if labels for it were already present.

        Labels may arrive before their pair: they are committed all the same,
        into the pair's directory, and the reader joins them with the pair
        by pair id once it is committed. The first labels committed for a
        pair are kept; later ones (another worker's) are ignored.
        """
        if self.has_labels(labels.pair_id):
            return False
        return self.commit(self.prepare_labels(labels))

    def prepare_pair(self, pair: protocol.PairMessage) -> Draft:
        """Everything of a pair's commit but the disk: its files (raw images compressed) and their digests.

        Touches nothing on disk and takes no lock, so one thread can prepare
        the next record while another commits this one; :meth:`commit` then
        writes it.
        """
        self._check_open()
        return pair_draft(pair, mapper=self._map).hashed(self.algorithm)

    def prepare_labels(self, labels: protocol.LabelMessage) -> Draft:
        """As :meth:`prepare_pair`, for a pair's labels."""
        self._check_open()
        return labels_draft(labels).hashed(self.algorithm)

    def commit(self, draft: Draft) -> bool:
        """Commit a prepared record; ``False`` if its pair (or labels) is already present."""
        return self.commit_batch([draft])[0]

    def commit_batch(self, drafts: Sequence[Draft]) -> list[bool]:
        """Commit prepared records together: one index append, one fsync per directory.

        A pair and its labels share a directory, and a writer that is behind
        has several records ready: committing them as one saves the fsyncs
        that dominate a small record. All of them are committed, or (on an
        error) none. ``False`` for a record already present, or repeated in
        the batch.
        """
        # Commits take turns; the tables' lock is not held over the disk's
        # time, so that has_pair() and has_labels() answer at once meanwhile.
        with self._committing:
            with self._mutex:
                self._check_open()
                fresh: list[Draft] = []
                taken: set[tuple[str, str]] = set()
                for draft in drafts:
                    table = self._pairs if draft.kind == layout.KIND_PAIR else self._labels
                    if draft.pair_id not in table and (draft.kind, draft.pair_id) not in taken:
                        taken.add((draft.kind, draft.pair_id))
                        fresh.append(draft)
            records = self._commit(fresh)
            with self._mutex:
                for record in records:
                    table = self._pairs if record.kind == layout.KIND_PAIR else self._labels
                    table[record.pair_id] = record
                    if record.kind == layout.KIND_PAIR:
                        self._seqs.setdefault(record.robot, set()).add(record.seq)
            return [any(d is draft for d in fresh) for draft in drafts]

    def _map(self, fn: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        """``map`` over the writer's encoder threads (the builtin one without them)."""
        pool = self._encoders
        return map(fn, items) if pool is None else pool.map(fn, items)

    def _commit(self, drafts: Sequence[Draft]) -> list[Record]:
        """Files first, index lines last: the lines are the commit point."""
        if not drafts:
            return []
        new_dirs_in = [parent for draft in drafts for parent in make_dirs(self.root, draft.dir)]
        commit_many(
            [(self.root / d.dir, d.files) for d in drafts],
            executor=self._writers,
            new_dirs_in=list(dict.fromkeys(new_dirs_in)),
        )
        records = [
            Record(
                kind=d.kind,
                pair_id=d.pair_id,
                seq=d.seq,
                robot=d.robot,
                rig=d.rig,
                t=d.t,
                dir=d.dir,
                files=tuple(
                    FileEntry(layout.join(d.dir, name), len(data), self._digest(d, name, data), self.algorithm)
                    for name, data in d.files.items()
                ),
            )
            for d in drafts
        ]
        try:
            append_durably(self.root / layout.INDEX, b"".join(record.to_line() for record in records))
        except BaseException:
            remove_files([self.root / d.dir / name for d in drafts for name in d.files])
            raise
        return records

    def _digest(self, draft: Draft, name: str, data: bytes) -> str:
        if draft.algorithm == self.algorithm and name in draft.digests:
            return draft.digests[name]
        return digest.hex_digest(self.algorithm, data)

    # ------------------------------------------------------------ opening

    def _check_open(self) -> None:
        if self._lock_fd is None:
            raise DatasetError(
                f"{self.root}: the dataset writer is not open; call open() or use it as a context manager"
            )

    def _create_root(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise write_error(self.root, exc) from None
        if not self.root.is_dir():
            raise NotADatasetError(f"{self.root}: not a directory; give luvd a directory for the dataset")

    def _lock(self) -> None:
        """An exclusive, non-blocking flock: a second writer fails at once with a clear error.

        The lock file is opened read-only (flock does not need write access),
        so an open writer does not stop the filesystem from being remounted
        read-only; it is released by the kernel if this process dies.
        """
        path = self.root / layout.LOCK
        try:
            if not path.exists():
                os.close(os.open(path, os.O_WRONLY | os.O_CREAT, 0o644))
            fd = os.open(path, os.O_RDONLY)
        except OSError as exc:
            raise write_error(path, exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise DatasetLockedError(
                f"{path}: another writer has this dataset open (one writer per directory);"
                " stop it, or give this one another --out directory"
            ) from None
        self._lock_fd = fd

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing drops the flock
            self._lock_fd = None

    def _check_marker(self) -> None:
        path = self.root / layout.MARKER
        if not path.exists():
            marker = {"format": layout.FORMAT, "version": layout.FORMAT_VERSION, "created": time.time()}
            write_atomic(path, (json.dumps(marker) + "\n").encode())
            self.algorithm = digest.BY_FORMAT_VERSION[layout.FORMAT_VERSION]
            return
        try:
            marker = json.loads(path.read_bytes())
            fmt, version = marker["format"], marker["version"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise NotADatasetError(f"{path}: unreadable dataset marker ({exc}); is this a luvd dataset?") from None
        if fmt != layout.FORMAT or type(version) is not int or version not in layout.READ_VERSIONS:
            raise NotADatasetError(
                f"{path}: format {fmt!r} version {version!r}; this luvd writes {layout.FORMAT!r}"
                f" versions {', '.join(map(str, layout.READ_VERSIONS))}; write into another directory"
            )
        # Resuming an older dataset: keep its digests, so the luvd that made it still reads it all.
        self.algorithm = digest.BY_FORMAT_VERSION[version]

    def _read_and_repair_index(self) -> IndexScan:
        """Read the index, cutting off a torn last line so the next append starts clean."""
        path = self.root / layout.INDEX
        scan = read_index(self.root)
        if not scan.exists:
            if any((self.root / layout.PAIRS).glob("*/*")):
                raise DatasetError(
                    f"{path} is missing but {self.root / layout.PAIRS} holds pair directories;"
                    " restore the index from a backup, or move pairs/ away to start a new dataset"
                )
            try:
                os.close(os.open(path, os.O_WRONLY | os.O_CREAT, 0o644))
                fsync_dir(self.root)
            except OSError as exc:
                raise write_error(path, exc) from None
        elif scan.torn_bytes:
            log.warning(
                "%s: dropping a torn last line of %d bytes (a write cut short by a crash)", path, scan.torn_bytes
            )
            try:
                os.truncate(path, scan.good_size)
                _fsync_file(path)
            except OSError as exc:
                raise write_error(path, exc) from None
        for line, problem in scan.bad_lines:
            log.error("%s:%d: %s; run 'luvd dataset info %s'", path, line, problem, self.root)
        return scan

    def _replay(self, scan: IndexScan) -> None:
        """Rebuild what is present; the last record of a pair id and kind wins."""
        for kind, target in ((layout.KIND_PAIR, self._pairs), (layout.KIND_LABELS, self._labels)):
            for pair_id, record in scan.latest(kind).items():
                problems = check_sizes(self.root, record)
                if problems:
                    self.bad.extend(problems)
                    for p in problems:
                        log.error(
                            "%s: index line %d names %s, which is %s; the record is ignored until it is added again",
                            self.root,
                            p.line,
                            p.path,
                            p.problem,
                        )
                    continue
                target[pair_id] = record
        for record in self._pairs.values():
            self._seqs.setdefault(record.robot, set()).add(record.seq)

    def _clean(self, scan: IndexScan) -> None:
        """Remove temporary files, and files of records that never committed.

        Files no index line names are the remains of a commit cut short
        (renamed, but the index line never written); the reader would never
        see them, and removing them makes "no trace" literal. They are kept,
        with a warning, when the index has damaged lines: those lines might
        name them.
        """
        referenced = {entry.path for record in scan.records for entry in record.files}
        orphans_ok = not scan.bad_lines
        for path in _temps(self.root):
            _remove(path)
        for robot_dir in _subdirs(self.root / layout.PAIRS):
            for pair_dir in _subdirs(robot_dir):
                self._clean_pair_dir(pair_dir, referenced, orphans_ok)

    def _clean_pair_dir(self, pair_dir: Path, referenced: set[str], orphans_ok: bool) -> None:
        for path in _files(pair_dir):
            relative = path.relative_to(self.root).as_posix()
            if layout.is_temp(path.name):
                _remove(path)
            elif relative not in referenced:
                if orphans_ok:
                    log.info("%s: removing %s, which no index line names (a commit cut short)", self.root, relative)
                    _remove(path)
                else:
                    log.warning("%s: %s is named by no readable index line; kept", self.root, relative)
        with contextlib.suppress(OSError):
            pair_dir.rmdir()  # only succeeds when empty


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _subdirs(path: Path) -> list[Path]:
    try:
        with os.scandir(path) as entries:
            return [Path(e.path) for e in entries if e.is_dir(follow_symlinks=False)]
    except FileNotFoundError:
        return []


def _files(path: Path) -> list[Path]:
    with os.scandir(path) as entries:
        return [Path(e.path) for e in entries if e.is_file(follow_symlinks=False)]


def _temps(directory: Path) -> list[Path]:
    return [p for p in _files(directory) if layout.is_temp(p.name)]


def _remove(path: Path) -> None:
    try:
        path.unlink()
    except FileNotFoundError:
        pass
    except OSError as exc:
        raise write_error(path, exc) from None
