"""The storage writer: every pair and label on the bus lands in a dataset, once.

Run one per rig and dataset::

    luvd store --config rig.toml --out /data/luv/run1

It subscribes to the rig's pairs and labels with Zenoh advanced subscribers
that first ask the publishers' caches for their history, decodes each
message and commits it with :class:`luvd.dataset.DatasetWriter` from a
worker thread. The writer is idempotent by pair id, so history that is
already on disk costs a lookup, not a second copy.

**No loss across a restart.** The daemon keeps its newest pairs (and each
labeller its newest labels) in a retention window (``publish.retention_*``,
see docs/protocol.md, "Retention and recovery"). A writer that was killed
and restarted receives the whole window as history on start. It then checks
the daemon's sequence numbers: every pair of one daemon run has a ``seq``
from the run's ``seq_start`` (in the daemon's status) up, one after the
other, so a ``seq`` the dataset lacks is either still on its way, still
retained (fetched with a targeted ``get`` into that pair's cache), or lost
beyond the window: counted in ``gaps`` and logged, never silent.

**Bounded memory.** At most ``--queue`` messages are in the writer's hands
(queued or being written) at once. A message that arrives with no room
waits on the Zenoh thread for ``--wait`` seconds, which slows the daemon's
publisher down (back-pressure), then is let go: it is still in the daemon's
retention, and the gap check fetches it when there is room. The wait is
short because Zenoh closes a link whose BLOCK sample waits 5 s.

**Disk full, or a directory that cannot be written.** The message that
failed stays first in line and is retried every ``--retry`` seconds; the
status says ``disk: "full"`` (or ``"unwritable"``) with the error, which
names the path and the fix, and so does the log. Meanwhile arrivals are let
go at once instead of waiting, so the daemon goes on capturing into its
retention window; when space returns the writer catches up from it by
itself. The dataset writer commits each file by temp file, fsync and
rename, so a full disk never leaves a truncated file in the dataset.

The writer reports a :class:`~luvd.protocol.StoreStatus` every status
period at ``luv/<rig>/worker/store/<name>/status`` and holds a liveliness
token at ``luv/<rig>/@worker/store/<name>``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import time
from collections import Counter, OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

import zenoh

from luvd import protocol
from luvd.bus import Bus, Inbox, Message
from luvd.commands import Subcommands
from luvd.config import RigConfig, ZenohConfig, load_rig
from luvd.dataset import (
    DatasetError,
    DatasetWriteError,
    DatasetWriter,
    DiskFullError,
    UnwritableError,
)
from luvd.dataset.records import Draft
from luvd.errors import LuvdError
from luvd.runtime.tasks import cancel_all, run_until_signalled

from ..worker import Worker, add_common_arguments, status_period
from .admission import FETCH_TRIES, GapTracker, Gate

log = logging.getLogger(__name__)

KIND = protocol.STORE_KIND

DEFAULT_QUEUE = 16
DEFAULT_WAIT_S = 1.0
DEFAULT_RETRY_S = 1.0
#: Messages prepared ahead of the commit, and so the most committed at once.
COMMIT_BATCH = 4
#: Labels let go on arrival, remembered to fetch later (the oldest are forgotten first).
MAX_DEFERRED_LABELS = 100_000


class StoreError(LuvdError):
    """The storage writer cannot run as asked (bad name, dataset held by another writer)."""


# --------------------------------------------------------------------------
# Writing.

Outcome = Literal["written", "duplicate"]
A = TypeVar("A")
R = TypeVar("R")


@dataclass(frozen=True, slots=True)
class Prepared:
    """A message made ready to commit: its kind and seq, and its record (``None``: already stored)."""

    kind: str
    seq: int
    draft: Draft | None


class Sink:
    """The dataset, in two steps that run side by side on worker threads.

    :meth:`prepare` decodes a message and builds its record: megabytes of
    images off the event loop, PNG images kept compressed and written as
    they came, raw ones compressed by the dataset writer's encoder threads,
    every file's digest. :meth:`commit` writes it. While one message is
    being committed (disk time) the next is being prepared (CPU time). A
    message whose content does not match its key is refused: the key is
    what the gap check counts.
    """

    def __init__(self, rig: str, dataset: DatasetWriter) -> None:
        self.rig = rig
        self.dataset = dataset

    def prepare(self, message: Message) -> Prepared:
        """Raises ``ProtocolError`` for a bad message."""
        key = message.key_expr
        if _kind_of(key) == "pair":
            _, robot, seq = protocol.parse_pair_key(key)
            # PNG images go to disk as they came: decompressing them only to
            # compress them again would cost more than everything else here.
            pair = protocol.PairMessage.decode(message.payload.to_bytes(), pixels=False)
            _check_key("pair", pair, self.rig, robot, seq)
            if self.dataset.has_pair(pair.pair_id):
                return Prepared("pair", seq, None)
            return Prepared("pair", seq, self.dataset.prepare_pair(pair))
        _, robot, seq = protocol.parse_label_key(key)
        labels = protocol.LabelMessage.decode(message.payload.to_bytes())
        _check_key("label", labels, self.rig, robot, seq)
        if self.dataset.has_labels(labels.pair_id):
            return Prepared("label", seq, None)
        return Prepared("label", seq, self.dataset.prepare_labels(labels))

    def commit(self, batch: list[Prepared]) -> list[Outcome]:
        """Commit prepared messages together; raises ``DatasetWriteError`` when the storage
        refuses (none is committed then, and the caller retries)."""
        drafts = [p.draft for p in batch if p.draft is not None]
        fresh = iter(self.dataset.commit_batch(drafts))
        return ["written" if p.draft is not None and next(fresh) else "duplicate" for p in batch]


def _kind_of(key: str) -> str:
    """``"pair"`` or ``"label"``: the chunk after the rig in ``luv/<rig>/<kind>/<robot>/<seq>``."""
    parts = key.split("/")
    return "pair" if len(parts) > 2 and parts[2] == "pair" else "label"


def _check_key(what: str, msg: protocol.PairMessage | protocol.LabelMessage, rig: str, robot: str, seq: int) -> None:
    if (msg.rig, msg.robot, msg.seq) != (rig, robot, seq):
        raise protocol.ProtocolError(
            f"{what} {msg.rig}/{msg.robot}/{msg.seq} arrived on the key of {rig}/{robot}/{seq}"
        )


def disk_state(exc: DatasetError) -> protocol.DiskState:
    """The status's ``disk`` for a write error."""
    if isinstance(exc, DiskFullError):
        return "full"
    if isinstance(exc, UnwritableError):
        return "unwritable"
    return "error"


# --------------------------------------------------------------------------
# The worker.


@dataclass(frozen=True, slots=True)
class StoreSettings:
    """How one storage writer runs.

    Memory is bounded by about ``queue`` messages (each up to one encoded
    pair) plus one being fetched.
    """

    out: Path
    name: str = "store"
    #: Messages received and not yet written; more wait ``wait_s``, then are let go (and fetched later).
    queue: int = DEFAULT_QUEUE
    #: Seconds an arriving message may hold up the Zenoh thread for room (back-pressure).
    wait_s: float = DEFAULT_WAIT_S
    #: Seconds between retries of a write the storage refused.
    retry_s: float = DEFAULT_RETRY_S
    #: Seconds between status messages.
    status_period_s: float = 1.0
    #: Seconds a fetch into the daemon's retention may take.
    fetch_timeout_s: float = 5.0
    #: On stop, how long queued messages may still take (the rest stays retained upstream).
    drain_s: float = 5.0

    def __post_init__(self) -> None:
        try:
            protocol.validate_name("worker", self.name)
        except LuvdError as exc:
            raise StoreError(f"store name: {exc}") from None
        if self.queue < 1:
            raise StoreError(f"queue must be at least 1, got {self.queue}")
        if self.wait_s < 0 or self.wait_s >= 4.0:
            raise StoreError(
                f"wait_s must be from 0 to under 4 s (Zenoh closes a link blocked for 5 s), got {self.wait_s}"
            )
        for key in ("retry_s", "status_period_s", "fetch_timeout_s"):
            if not getattr(self, key) > 0:
                raise StoreError(f"{key} must be positive, got {getattr(self, key)}")


@dataclass(slots=True)
class Counters:
    """What the writer did since it started; see :class:`~luvd.protocol.StoreStatus`."""

    received: Counter[str] = field(default_factory=Counter)
    written: Counter[str] = field(default_factory=Counter)
    duplicates: int = 0
    failed: int = 0
    deferred: int = 0
    recovered: int = 0


class StoreWorker(Worker[StoreSettings]):
    """One storage writer of one rig; :meth:`run` serves until ``stop`` is set.

    It reports while it waits for a dataset the storage refuses; on stop it
    writes what is queued (within ``drain_s``) and leaves the rest in the
    publishers' retention.
    """

    kind = KIND
    error = StoreError
    initial_state = "starting"
    state: protocol.StoreState
    disk: protocol.DiskState

    def __init__(
        self,
        cfg: RigConfig,
        settings: StoreSettings,
        zenoh_cfg: ZenohConfig | None = None,
    ) -> None:
        super().__init__(cfg, settings, zenoh_cfg)
        self.out = settings.out.resolve()
        self.counters = Counters()
        self.disk = "ok"
        self.last_error: str | None = None
        self._queue: asyncio.Queue[Message] = asyncio.Queue()
        self._gate: Gate | None = None
        self._gaps = GapTracker(set(), grace_s=max(1.0, 2 * settings.status_period_s))
        self._labels_deferred: OrderedDict[tuple[str, int], int] = OrderedDict()  # (robot, seq) -> fetch tries
        self._retention: protocol.RetentionStatus | None = None
        self._idle = asyncio.Event()  # set while nothing is queued, being prepared or being written
        self._idle.set()
        self._in_hand = 0
        self._freed = asyncio.Event()  # set when a slot was freed
        self._work_task: asyncio.Task[None] | None = None
        self._watch_task: asyncio.Task[None] | None = None

    # -- lifecycle -----------------------------------------------------------

    async def start(
        self, bus: Bus, stack: contextlib.AsyncExitStack, stop: asyncio.Event
    ) -> list[asyncio.Task[Any]] | None:
        dataset = await self._open(stop)
        if dataset is None:
            return None  # stopped before the dataset could be opened
        stack.push_async_callback(asyncio.to_thread, dataset.close)
        sink = Sink(self.rig, dataset)
        self._gaps.present = await asyncio.to_thread(_all_seqs, dataset)
        gate = Gate(asyncio.get_running_loop(), self.settings.queue, self.settings.wait_s, self._accept, self._defer)
        self._gate = gate
        stack.callback(gate.close)
        daemon = bus.subscribe(protocol.status_key(self.rig), capacity=1, policy="ring")
        # Labels first: a pair's labels should not wait for the pair's history.
        bus.advanced_subscriber(protocol.labels_selector(self.rig), gate.offer, history=True)
        bus.advanced_subscriber(protocol.pairs_selector(self.rig), gate.offer, history=True)
        self.declare_token(bus)
        self.state, self.disk = "running", "ok"
        log.info(
            "store %r on rig %r writing %s (%d pairs there already)",
            self.name,
            self.rig,
            self.out,
            len(self._gaps.present),
        )
        self._work_task = asyncio.create_task(self._write(sink), name="write")
        self._watch_task = asyncio.create_task(self._watch(bus, daemon), name="gaps")
        return [self._work_task, self._watch_task]

    async def finish(self, tasks: list[asyncio.Task[Any]]) -> None:
        assert self._gate is not None and self._work_task is not None and self._watch_task is not None
        self._gate.close()
        await cancel_all([self._watch_task])
        await self._drain(self._work_task)

    async def _open(self, stop: asyncio.Event) -> DatasetWriter | None:
        """Open (or resume) the dataset, retrying while the storage refuses."""
        while not stop.is_set():
            try:
                return await asyncio.to_thread(DatasetWriter(self.out).open)
            except DatasetWriteError as exc:
                self._trouble(exc)
            except DatasetError as exc:
                raise StoreError(f"cannot open the dataset {self.out}: {exc}") from None
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), self.settings.retry_s)  # retry pacing, or stop
        return None

    async def _drain(self, work: asyncio.Task[None]) -> None:
        """Give the queue ``drain_s`` to be written; the rest stays in the publishers' retention."""
        if self.disk == "ok":
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._idle.wait(), self.settings.drain_s)
        await cancel_all([work])
        left = self.status().queued
        if left:
            log.warning("stopping with %d messages unwritten; they stay in the publishers' retention", left)

    # -- intake --------------------------------------------------------------

    def _accept(self, message: Message) -> None:
        """Loop side: an admitted message joins the queue (and counts as on its way for the gap check)."""
        self._idle.clear()
        self._in_hand += 1
        self.counters.received[_kind_of(message.key_expr)] += 1
        seq = _pair_seq(message.key_expr)
        if seq is not None:
            self._gaps.pending[seq] += 1
        self._queue.put_nowait(message)

    def _defer(self, key: str) -> None:
        """Loop side: a message was let go for want of room; it is fetched again later."""
        self.counters.deferred += 1
        try:
            _, robot, seq = protocol.parse_label_key(key)
        except protocol.ProtocolError:
            return  # a pair: the gap check finds it missing
        self._labels_deferred[(robot, seq)] = 0
        while len(self._labels_deferred) > MAX_DEFERRED_LABELS:
            ref, _ = self._labels_deferred.popitem(last=False)
            log.warning("forgetting deferred labels of %s/%d: too many deferred", *ref)

    # -- writing -------------------------------------------------------------

    async def _write(self, sink: Sink) -> None:
        """Prepare messages while the ones before them are committed, several together.

        A commit costs a few fsyncs whatever its size, and preparing a
        message takes less time than that: so while more messages are in
        hand (the writer is behind), the commit waits for up to
        :data:`COMMIT_BATCH` of them, typically a pair and its labels,
        which share a directory. A lone message is committed at once.
        """
        ready: asyncio.Queue[tuple[Message, Prepared | None]] = asyncio.Queue(maxsize=COMMIT_BATCH)
        preparing = asyncio.create_task(self._prepare(sink, ready), name="prepare")
        try:
            while True:
                batch = [await ready.get()]
                while len(batch) < COMMIT_BATCH and (not ready.empty() or self._in_hand > len(batch) + ready.qsize()):
                    batch.append(await ready.get())
                try:
                    await self._commit(sink, [prepared for _, prepared in batch if prepared is not None])
                finally:
                    for message, _ in batch:
                        self._done_with(message)
        finally:
            await cancel_all([preparing])

    async def _prepare(self, sink: Sink, ready: asyncio.Queue[tuple[Message, Prepared | None]]) -> None:
        while True:
            message = await self._queue.get()
            try:
                prepared: Prepared | None = await _to_thread_to_the_end(sink.prepare, message)
            except (protocol.ProtocolError, DatasetError, ValueError) as exc:
                self.counters.failed += 1
                seq = _pair_seq(message.key_expr)
                if seq is not None:
                    self._gaps.failed.add(seq)
                log.warning("cannot store %s: %s", message.key_expr, exc)
                prepared = None
            await ready.put((message, prepared))

    def _done_with(self, message: Message) -> None:
        """A message left the writer's hands (written, refused, or a duplicate): its slot is free."""
        assert self._gate is not None
        seq = _pair_seq(message.key_expr)
        if seq is not None:
            self._gaps.pending[seq] -= 1
            if self._gaps.pending[seq] <= 0:
                del self._gaps.pending[seq]
        self._gate.release()
        self._freed.set()
        self._in_hand -= 1
        if self._in_hand == 0:
            self._idle.set()

    async def _commit(self, sink: Sink, batch: list[Prepared]) -> None:
        """Commit prepared messages, retrying for as long as the storage refuses them."""
        if not batch:
            return
        while True:
            try:
                outcomes = await _to_thread_to_the_end(sink.commit, batch)
                break
            except DatasetWriteError as exc:
                self._trouble(exc)
                await asyncio.sleep(self.settings.retry_s)  # retry pacing while the disk is full
        self._recovered()
        for prepared, outcome in zip(batch, outcomes):
            if outcome == "written":
                self.counters.written[prepared.kind] += 1
            else:
                self.counters.duplicates += 1
            if prepared.kind == "pair":
                self._gaps.present.add(prepared.seq)

    def _trouble(self, exc: DatasetError) -> None:
        """The storage refused a write: say so (once per state), and stop holding up the daemon."""
        state = disk_state(exc)
        window = ""
        if self._retention is not None:
            window = f" (up to {self._retention.limit_pairs} pairs or {self._retention.limit_bytes >> 20} MiB)"
        text = f"{exc}; pairs wait in the daemon's retention window{window} and are written when this is fixed"
        if state != self.disk:
            log.error("dataset %s: %s", self.out, text)
        self.disk, self.last_error = state, text
        self.state = "error"
        if self._gate is not None:
            self._gate.wait_s = 0.0  # nothing drains: let arrivals go to retention at once

    def _recovered(self) -> None:
        if self.disk != "ok":
            log.info("dataset %s writable again: catching up from the retention window", self.out)
            self.disk = "ok"
            self.state = "running"
            if self._gate is not None:
                self._gate.wait_s = self.settings.wait_s

    # -- gaps and recovery ---------------------------------------------------

    async def _watch(self, bus: Bus, daemon: Inbox[Message]) -> None:
        """On every daemon status: check the run's seqs, fetch what is missing and retained."""
        async for sample in daemon:
            try:
                status = protocol.Status.decode(sample.payload.to_bytes())
            except protocol.ProtocolError as exc:
                log.warning("ignoring a malformed daemon status: %s", exc)
                continue
            if status.retention is None:
                continue
            self._retention = status.retention
            if self.disk != "ok":
                continue  # nothing could be written; the gate is full anyway
            fetch, lost = self._gaps.check(status.retention, time.monotonic())
            if lost:
                log.warning(
                    "pairs lost beyond the retention window (seq %s): not in the dataset, no longer retained",
                    _spans(lost),
                )
            for seq in fetch:
                if not await self._fetch_pair(bus, seq):
                    break
            await self._fetch_labels(bus)

    async def _fetch_pair(self, bus: Bus, seq: int) -> bool:
        """Fetch one retained pair into the queue; ``False`` if the disk failed (or the writer stops) meanwhile."""
        messages = await self._fetch(bus, f"luv/{self.rig}/pair/*/{seq}")
        if messages is None:
            return False
        self._gaps.fetched(seq, bool(messages), time.monotonic())
        return True

    async def _fetch_labels(self, bus: Bus) -> None:
        for ref, tries in list(self._labels_deferred.items()):
            messages = await self._fetch(bus, protocol.label_key(self.rig, *ref))
            if messages is None:
                return
            if messages or tries + 1 >= FETCH_TRIES:
                del self._labels_deferred[ref]
                if not messages:
                    log.warning("labels of %s/%d lost: no longer retained by any labeller", *ref)
            else:
                self._labels_deferred[ref] = tries + 1

    async def _fetch(self, bus: Bus, key: str) -> list[Message] | None:
        """What the caches on ``key`` hold, queued once there is room; ``None`` if the disk fails meanwhile.

        Live arrivals win the free slots (they wait on Zenoh threads);
        recovery takes what they leave, at the writer's pace.
        """
        gate = self._gate
        assert gate is not None
        while not gate.admit():
            if gate.closed or self.disk != "ok":
                return None
            self._freed.clear()
            await self._freed.wait()
        try:
            found = await bus.fetch_retained(key, timeout=self.settings.fetch_timeout_s)
        except zenoh.ZError as exc:
            log.warning("fetching %s from retention failed: %s", key, exc)
            found = []
        except BaseException:
            gate.release()
            raise
        if not found:
            gate.release()
            return []
        gate.put(found[0])
        self.counters.recovered += 1
        return found

    # -- status --------------------------------------------------------------

    def status(self) -> protocol.StoreStatus:
        c = self.counters
        return protocol.StoreStatus(
            **self.status_head(),
            out=str(self.out),
            disk=self.disk,
            last_error=self.last_error,
            received_pairs=c.received["pair"],
            received_labels=c.received["label"],
            written_pairs=c.written["pair"],
            written_labels=c.written["label"],
            duplicates=c.duplicates,
            failed=c.failed,
            queued=sum(c.received.values()) - sum(c.written.values()) - c.duplicates - c.failed,
            queue_limit=self.settings.queue,
            deferred=c.deferred,
            recovered=c.recovered,
            gaps=self._gaps.count,
            gap_ranges=list(self._gaps.ranges),
            pairs_stored=len(self._gaps.present),
        )


async def _to_thread_to_the_end(fn: Callable[[A], R], arg: A) -> R:
    """``fn(arg)`` in a thread that, if the caller is cancelled, still ends before we go.

    A cancelled ``to_thread`` leaves its thread running; the dataset must
    not be closed under a write in progress.
    """
    job = asyncio.ensure_future(asyncio.to_thread(fn, arg))
    try:
        return await asyncio.shield(job)
    except asyncio.CancelledError:
        with contextlib.suppress(Exception):
            await job
        raise


def _all_seqs(dataset: DatasetWriter) -> set[int]:
    """Every pair seq in the dataset, whatever the robot: the daemon numbers pairs across robots."""
    return {seq for seqs in dataset.seqs().values() for seq in seqs}


def _pair_seq(key: str) -> int | None:
    try:
        return protocol.parse_pair_key(key)[2]
    except protocol.ProtocolError:
        return None


def _spans(seqs: list[int]) -> str:
    """``1-3, 7`` for [1, 2, 3, 7]."""
    out: list[str] = []
    for seq in sorted(seqs):
        if out and out[-1].split("-")[-1] == str(seq - 1):
            out[-1] = f"{out[-1].split('-')[0]}-{seq}"
        else:
            out.append(str(seq))
    return ", ".join(out)


# --------------------------------------------------------------------------
# Command line.


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p, name_default="store")
    p.add_argument("--out", type=Path, required=True, help="the dataset directory (created, or resumed)")
    p.add_argument(
        "--queue",
        type=int,
        default=DEFAULT_QUEUE,
        help=f"messages held for writing at most; bounds memory (default {DEFAULT_QUEUE})",
    )
    p.add_argument(
        "--wait",
        type=float,
        default=DEFAULT_WAIT_S,
        help=f"seconds an arrival may hold up the bus for room (default {DEFAULT_WAIT_S:g})",
    )
    p.add_argument(
        "--retry",
        type=float,
        default=DEFAULT_RETRY_S,
        help=f"seconds between retries while the disk refuses writes (default {DEFAULT_RETRY_S:g})",
    )


def add_command(sub: Subcommands) -> None:
    """Register ``luvd store``."""
    p = sub.add_parser("store", help="write every pair and label of the rig into a dataset, crash-safely")
    add_arguments(p)
    p.set_defaults(run=run)


def settings_from(args: argparse.Namespace, cfg: RigConfig) -> StoreSettings:
    return StoreSettings(
        out=args.out,
        name=args.name or "store",
        queue=args.queue,
        wait_s=args.wait,
        retry_s=args.retry,
        status_period_s=status_period(args, cfg),
    )


async def run(args: argparse.Namespace) -> int:
    """``luvd store``: serve until SIGTERM or SIGINT."""
    cfg = load_rig(args.config)
    await run_until_signalled(StoreWorker(cfg, settings_from(args, cfg)).run)
    return 0
