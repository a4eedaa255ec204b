"""The labeller worker: every pair on the bus becomes one label message.

Run one or more per rig, on one host or several::

    luvd label --config rig.toml --name gpu-box-1

Each worker subscribes to every pair, fuses each camera's UV exposures as
the rig's ``labels.hdr`` says, thresholds the result with the rig's colour
rules (:class:`luvd.labelling.Labeller`) and publishes a
:class:`~luvd.protocol.LabelMessage` at ``luv/<rig>/label/<robot>/<seq>``.

**Sharing the work.** Every worker holds a liveliness token at
``luv/<rig>/@worker/labeller/<name>`` and watches the others'. Pair ``seq``
belongs to the live worker with the highest rendezvous weight
``H(seq, name)`` (:func:`owner`): every worker computes the same owner from
the same set without talking to the others, and a worker that joins or
leaves moves only its own share of pairs. In steady state each pair is
labelled exactly once, and adding a worker spreads the pairs over one more.

**Surviving a dead worker.** Every worker also keeps a bounded window of
the recent pairs it does not own (:class:`Window`) and listens to the label
messages, which tell it which of those are done. When a worker's token goes
(it stopped, crashed, or its link failed, within the Zenoh lease), the
survivors recompute the owners of the unlabelled pairs in their windows
over the workers still alive, and the new owner labels them. Each survivor
computes the same new owner, so a dead worker's pairs are labelled once
more, not twice.

**Catching up after a broken link.** Pair ``seq`` numbers are daemon-wide
and consecutive, so a jump the worker's own inbox did not cause (it counts
its overflow) means pairs went by while its link was down: a router
restart, a cable pulled for a moment. The worker fetches the missing ones,
at most ``window`` of them, from the daemon's retention window and treats
them as if they had just arrived.

**Bounded memory, no silent loss.** Pair messages wait in a bounded inbox
and owned pairs in a bounded queue; the window is bounded in pairs, bytes
and age. When the queue is full the oldest waiting pair is dropped, and
every such loss is counted by reason in the worker's
:class:`~luvd.protocol.LabellerStatus`, published every status period at
``luv/<rig>/worker/labeller/<name>/status``.

The CPU work (decoding, fusion, thresholds, PNG) runs in a thread, one pair
at a time, with OpenCV on one thread: several workers share a machine with
the daemon, and more throughput comes from more workers.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hashlib
import json
import logging
import time
from collections import OrderedDict, deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import zenoh

from luvd import __version__, protocol
from luvd.bus import Bus, Inbox, Message, RetainingPublisher
from luvd.commands import Subcommands
from luvd.config import RigConfig, ZenohConfig, load_rig
from luvd.errors import LuvdError
from luvd.labelling import ClassLabel, Labeller
from luvd.labelling import hdr as hdr_fusion
from luvd.labelling.offline import label_folder
from luvd.runtime.tasks import cancel_all, run_until_signalled

from .worker import Worker, add_common_arguments, default_name, status_period

log = logging.getLogger(__name__)

KIND = protocol.LABELLER_KIND

#: Pairs key by (robot, seq): the key they and their labels travel on.
PairRef = tuple[str, int]


class LabellerError(LuvdError):
    """The labeller worker cannot run as asked (bad name, bad settings)."""


# --------------------------------------------------------------------------
# Who labels what.


def weight(seq: int, worker: str) -> int:
    """The rendezvous weight of ``worker`` for pair ``seq``.

    A stable hash (not Python's ``hash``, which differs per process), so
    workers on different hosts agree without exchanging a word.
    """
    digest = hashlib.blake2b(f"{seq}/{worker}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big")


def owner(seq: int, workers: Iterable[str]) -> str | None:
    """The worker that labels pair ``seq`` when ``workers`` are alive (``None`` if none is).

    Highest random weight: when a worker leaves, only the pairs it owned
    move, each to the worker with the next-highest weight.
    """
    best: tuple[int, str] | None = None
    for name in workers:
        candidate = (weight(seq, name), name)
        if best is None or candidate > best:
            best = candidate
    return None if best is None else best[1]


@dataclass(slots=True)
class _Held:
    """A pair held for another worker, until its label is seen."""

    payload: bytes
    t: float  # monotonic arrival time
    owner: str | None  # the owner as this worker computed it last


class Window:
    """Recent pairs owned by other workers, kept to label them if their owner dies.

    Bounded three ways: at most ``limit`` pairs, ``max_bytes`` of payload
    and ``max_age_s`` seconds. A pair leaves when its label is seen, when
    it is taken over, or when a bound pushes it out; the last is counted in
    ``expired`` (a label this worker never saw, which may be a lost label).
    """

    def __init__(self, limit: int, max_bytes: int, max_age_s: float) -> None:
        self.limit = limit
        self.max_bytes = max_bytes
        self.max_age_s = max_age_s
        self._held: OrderedDict[PairRef, _Held] = OrderedDict()
        self._bytes = 0
        self.expired = 0

    def __len__(self) -> int:
        return len(self._held)

    def __contains__(self, ref: PairRef) -> bool:
        return ref in self._held

    def hold(self, ref: PairRef, payload: bytes, owner: str | None, now: float) -> None:
        old = self._held.pop(ref, None)
        if old is not None:
            self._bytes -= len(old.payload)
        self._held[ref] = _Held(payload, now, owner)
        self._bytes += len(payload)
        self.expire(now)

    def release(self, ref: PairRef) -> bytes | None:
        """Forget a pair (its label was seen, or it is taken over); its payload."""
        held = self._held.pop(ref, None)
        if held is None:
            return None
        self._bytes -= len(held.payload)
        return held.payload

    def expire(self, now: float) -> None:
        while self._held:
            ref, oldest = next(iter(self._held.items()))
            if len(self._held) <= self.limit and self._bytes <= self.max_bytes and now - oldest.t <= self.max_age_s:
                return
            self.release(ref)
            self.expired += 1

    def orphans(self, alive: set[str], me: str) -> list[tuple[PairRef, bytes]]:
        """Pairs whose owner is gone and which now belong to ``me``, taken out of the window.

        Owners that left are replaced by the owner over ``alive``; a pair
        whose new owner is another survivor stays, and is recomputed again if
        that one leaves too.
        """
        mine: list[tuple[PairRef, bytes]] = []
        for ref, held in list(self._held.items()):
            if held.owner in alive:
                continue
            held.owner = owner(ref[1], alive)
            if held.owner == me:
                payload = self.release(ref)
                assert payload is not None
                mine.append((ref, payload))
        return mine


class Done:
    """Which recent pairs have a label, by key: ``(robot, seq) -> pair_id``.

    The pair id tells a new pair from an old one on the same key (a daemon
    that restarted and counts ``seq`` from 0 again). Bounded: the oldest
    entries go first, long after anyone could still ask about them.
    """

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._ids: OrderedDict[PairRef, str] = OrderedDict()

    def add(self, ref: PairRef, pair_id: str) -> None:
        self._ids.pop(ref, None)
        self._ids[ref] = pair_id
        while len(self._ids) > self.limit:
            self._ids.popitem(last=False)

    def __contains__(self, ref: PairRef) -> bool:
        return ref in self._ids

    def has(self, ref: PairRef, pair_id: str) -> bool:
        return self._ids.get(ref) == pair_id


@dataclass(slots=True)
class _Job:
    ref: PairRef
    payload: bytes


class Backlog:
    """Owned pairs waiting to be labelled: bounded, dropping the oldest when full.

    Dropping the oldest keeps the worker on fresh pairs when it cannot keep
    up; the caller counts every drop, so falling behind is visible.
    """

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._jobs: deque[_Job] = deque()
        self._ready = asyncio.Event()

    def __len__(self) -> int:
        return len(self._jobs)

    def put(self, job: _Job) -> _Job | None:
        """Queue ``job``; the job pushed out to make room, if any."""
        dropped = self._jobs.popleft() if len(self._jobs) >= self.limit else None
        self._jobs.append(job)
        self._ready.set()
        return dropped

    async def get(self) -> _Job:
        while not self._jobs:
            self._ready.clear()
            await self._ready.wait()
        return self._jobs.popleft()

    def clear(self) -> list[_Job]:
        jobs = list(self._jobs)
        self._jobs.clear()
        return jobs


# --------------------------------------------------------------------------
# The worker.


DEFAULT_INBOX = 8
DEFAULT_WINDOW = 32
DEFAULT_WINDOW_S = 30.0
#: Seconds a fetch of one missed pair from the daemon's retention may take.
RECOVER_TIMEOUT_S = 5.0
#: A backstop on the bytes of retained label messages (``publish.retention_labels``
#: bounds their number); labels are a few KiB each, so it only matters for huge rigs.
LABEL_RETENTION_MAX_BYTES = 256 << 20


@dataclass(frozen=True, slots=True)
class WorkerSettings:
    """How one worker runs.

    Memory is bounded by about ``2 * (inbox + window)`` pair messages: up to
    ``inbox + window`` just received and not yet looked at (a burst of pairs
    lands there all at once, before the worker can sort it), ``inbox``
    queued and ``window`` held.
    """

    name: str
    #: Owned pairs waiting to be labelled; when full, the oldest is dropped.
    inbox: int = DEFAULT_INBOX
    #: Pairs of other workers kept for takeover: at most this many ...
    window: int = DEFAULT_WINDOW
    #: ... this many seconds old ...
    window_s: float = DEFAULT_WINDOW_S
    #: ... and this many bytes of pair messages.
    window_bytes: int = 128 << 20
    #: Seconds between status messages.
    status_period_s: float = 1.0
    #: On stop, how long queued pairs may still take.
    drain_s: float = 5.0

    def __post_init__(self) -> None:
        try:
            protocol.validate_name("worker", self.name)
        except LuvdError as exc:
            raise LabellerError(f"worker name: {exc}") from None
        for key in ("inbox", "window", "window_bytes"):
            if getattr(self, key) < 1:
                raise LabellerError(f"{key} must be at least 1, got {getattr(self, key)}")
        for key in ("window_s", "status_period_s"):
            if not getattr(self, key) > 0:
                raise LabellerError(f"{key} must be positive, got {getattr(self, key)}")


@dataclass(slots=True)
class Counters:
    """What the worker did since it started; see :class:`~luvd.protocol.LabellerStatus`."""

    received: int = 0
    owned: int = 0
    taken_over: int = 0
    labelled: int = 0
    skipped: int = 0
    failed: int = 0
    behind: int = 0
    recovered: int = 0
    dropped: dict[str, int] = field(default_factory=dict)

    def drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n


class LabellerWorker(Worker[WorkerSettings]):
    """One labeller worker on one rig; :meth:`run` serves until ``stop`` is set.

    Subscriptions come before the token, so that by the time the others
    count this worker in, it already receives the pairs they expect it to
    label. On stop it finishes its queue within ``drain_s``; whatever is
    left the others take over once its token is gone.
    """

    kind = KIND
    error = LabellerError
    state: protocol.LabellerState

    def __init__(self, cfg: RigConfig, settings: WorkerSettings, zenoh_cfg: ZenohConfig | None = None) -> None:
        super().__init__(cfg, settings, zenoh_cfg)
        self.counters = Counters()
        self.peers: set[str] = set()
        # One Labeller per camera, each with its camera's leak model.
        self._labellers: dict[str, Labeller] = {}
        self.threshold_hash = cfg.labels.threshold_hash()
        # One Fuser per worker: it reuses its buffers from pair to pair (one
        # pair at a time, so no two threads share it).
        self._fuser = hdr_fusion.Fuser(cfg.labels.hdr)
        self.hdr = cfg.labels.hdr
        self._window = Window(settings.window, settings.window_bytes, settings.window_s)
        self._done = Done(4 * settings.window + 4 * settings.inbox)
        self._backlog = Backlog(settings.inbox)
        self._pairs: Inbox[Message] | None = None
        self._busy = False
        self._idle = asyncio.Event()  # set while nothing is queued or being labelled
        self._idle.set()
        self._last_label_ms: float | None = None
        self._behind_reported = 0  # counters.behind as of the last status published
        self._intake: list[asyncio.Task[None]] = []
        self._work_task: asyncio.Task[None] | None = None
        # The newest pair seq seen, and the inbox's overflow count then: a
        # jump beyond it that the inbox did not cause is a gap to fetch.
        self._last_seq: int | None = None
        self._overflow_seen = 0
        self._recovering: set[asyncio.Task[None]] = set()

    # -- lifecycle -----------------------------------------------------------

    async def run(self, stop: asyncio.Event) -> None:
        cv2.setNumThreads(1)  # one core per worker: scale out with workers, not threads
        await super().run(stop)

    async def start(
        self, bus: Bus, stack: contextlib.AsyncExitStack, stop: asyncio.Event
    ) -> list[asyncio.Task[Any]] | None:
        # Labels keep a retention window too, so a storage writer that
        # restarts gets the labels it missed (docs/protocol.md, retention).
        labels_out = bus.retaining_publisher(
            limit=self.cfg.publish.retention_labels, max_bytes=LABEL_RETENTION_MAX_BYTES
        )
        tokens = bus.liveliness_subscriber(protocol.worker_tokens_selector(self.rig, KIND))
        labels = bus.subscribe(protocol.labels_selector(self.rig), capacity=1024, policy="ring")
        # A ring, never "block": a slow labeller must not hold up the daemon's publisher.
        self._pairs = bus.subscribe(
            protocol.pairs_selector(self.rig), capacity=self.settings.inbox + self.settings.window, policy="ring"
        )
        self.declare_token(bus)
        log.info("labeller %r on rig %r: hdr %s, thresholds %s", self.name, self.rig, self.hdr, self.threshold_hash)
        self._intake = [
            asyncio.create_task(self._take_pairs(bus, self._pairs), name="pairs"),
            asyncio.create_task(self._take_labels(labels), name="labels"),
            asyncio.create_task(self._take_tokens(tokens), name="tokens"),
        ]
        self._work_task = asyncio.create_task(self._work(labels_out), name="work")
        stack.push_async_callback(lambda: cancel_all(list(self._recovering)))
        return [*self._intake, self._work_task]

    async def finish(self, tasks: list[asyncio.Task[Any]]) -> None:
        await cancel_all(self._intake)
        assert self._work_task is not None  # start() made it
        await self._drain(self._work_task)

    async def _drain(self, work: asyncio.Task[None]) -> None:
        """Give the queued pairs ``drain_s`` to be labelled; count the rest as dropped.

        Whatever is left the others take over once this worker's token is gone.
        """
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._idle.wait(), self.settings.drain_s)
        in_flight = int(self._busy)  # a pair being labelled now will not be published
        await cancel_all([work])
        left = len(self._backlog.clear()) + in_flight
        if left:
            self.counters.drop("stopping", left)
            log.warning("stopping with %d pairs unlabelled; the other workers take them over", left)

    # -- intake --------------------------------------------------------------

    async def _take_pairs(self, bus: Bus, inbox: Inbox[Message]) -> None:
        async for message in inbox:
            gap = self.gap_before(message.key_expr, inbox.dropped)
            if gap:
                task = asyncio.create_task(self._recover(bus, gap), name="recover")
                self._recovering.add(task)
                task.add_done_callback(self._recovering.discard)
            self.on_pair(message.key_expr, message.payload.to_bytes())

    def gap_before(self, key: str, overflow: int) -> range:
        """The seqs missing before the pair on ``key`` that a broken link, not our inbox, lost.

        Gaps wider than the window (a daemon that restarted and counts
        from a new start, or a worker that just joined) are not fetched.
        """
        try:
            seq = protocol.parse_pair_key(key)[2]
        except protocol.ProtocolError:
            return range(0)
        last, self._last_seq = self._last_seq, seq if self._last_seq is None else max(self._last_seq, seq)
        ours, self._overflow_seen = overflow != self._overflow_seen, overflow
        if last is None or ours or seq - last <= 1:
            return range(0)
        if seq - last > self.settings.window + 1:
            log.info(
                "pair seq jumped from %d to %d: a new daemon run, or a gap wider than the window (not fetched)",
                last,
                seq,
            )
            return range(0)
        return range(last + 1, seq)

    async def _recover(self, bus: Bus, seqs: range) -> None:
        """Fetch what went by for ``seqs``: their labels first, then the pairs still ours to label.

        Labels first, because while this worker was cut off another may have
        taken its pairs over and labelled them; only the pairs this worker
        owns are fetched (every worker recovers its own share).
        """
        try:
            log.warning(
                "pairs %d..%d went by unseen (a broken link?); fetching them from the retention windows",
                seqs.start,
                seqs.stop - 1,
            )
            for seq in seqs:
                for message in await bus.fetch_retained(f"luv/{self.rig}/label/*/{seq}", timeout=RECOVER_TIMEOUT_S):
                    self.on_label(message.key_expr, message.payload.to_bytes())
            for seq in seqs:
                if self.state != "running":
                    return
                if owner(seq, self.peers) not in (None, self.name):
                    continue  # another live worker's to fetch (with no peers known yet, it may be ours)
                for message in await bus.fetch_retained(f"luv/{self.rig}/pair/*/{seq}", timeout=RECOVER_TIMEOUT_S):
                    _, robot, _ = protocol.parse_pair_key(message.key_expr)
                    if (robot, seq) in self._done:
                        continue  # labelled by whoever took it over
                    self.counters.recovered += 1
                    self.on_pair(message.key_expr, message.payload.to_bytes())
        except (zenoh.ZError, protocol.ProtocolError) as exc:
            log.warning("could not fetch the pairs that went by: %s", exc)

    def on_pair(self, key: str, payload: bytes) -> None:
        """Decide, from the key alone, whether this pair is ours, held or done."""
        self.counters.received += 1
        try:
            _, robot, seq = protocol.parse_pair_key(key)
        except protocol.ProtocolError as exc:
            # Nobody can own it, so everybody reports it: owned and failed.
            self.counters.owned += 1
            self.counters.failed += 1
            log.warning("pair on a malformed key: %s", exc)
            return
        ref = (robot, seq)
        who = owner(seq, self.peers)
        if who == self.name:
            # Even when a label for this key was seen: the pair id decides, when the job runs.
            self.counters.owned += 1
            self._queue(_Job(ref, payload))
        elif ref not in self._done:
            self._window.hold(ref, payload, who, time.monotonic())

    def _queue(self, job: _Job) -> None:
        self._idle.clear()
        pushed = self._backlog.put(job)
        if pushed is not None:
            self.counters.behind += 1
            self.counters.drop("behind")
            log.warning("behind: pair %s/%d dropped unlabelled (queue of %d full)", *pushed.ref, self._backlog.limit)

    async def _take_labels(self, inbox: Inbox[Message]) -> None:
        async for message in inbox:
            self.on_label(message.key_expr, message.payload.to_bytes())

    def on_label(self, key: str, payload: bytes) -> None:
        """A label was published (by anyone): its pair needs nobody else."""
        try:
            label = protocol.LabelMessage.decode(payload)
        except protocol.ProtocolError as exc:
            log.warning("ignoring a malformed label on %s: %s", key, exc)
            return
        ref = (label.robot, label.seq)
        self._done.add(ref, label.pair_id)
        self._window.release(ref)

    async def _take_tokens(self, inbox: Inbox[Message]) -> None:
        async for message in inbox:
            self.on_token(message.key_expr, message.kind)

    def on_token(self, key: str, kind: zenoh.SampleKind) -> None:
        """A labeller came or went; when one went, its unlabelled pairs find new owners.

        This worker counts itself in only when it sees its own token, which
        is about when the others see it too: before that it would claim
        pairs the others still give to someone else.
        """
        try:
            _, _, name = protocol.parse_worker_token_key(key)
        except protocol.ProtocolError:
            return
        if kind == zenoh.SampleKind.PUT:
            if name not in self.peers:
                log.info("labeller %r joined", name)
            self.peers.add(name)
        else:
            if name in self.peers:
                log.info("labeller %r left", name)
            self.peers.discard(name)
            self.take_over()

    def take_over(self) -> None:
        """Queue the held pairs whose owner is gone and which fall to this worker now."""
        if self.name not in self.peers:
            return
        taken = 0
        for ref, payload in self._window.orphans(self.peers, self.name):
            if ref in self._done:
                continue
            self.counters.owned += 1
            self.counters.taken_over += 1
            taken += 1
            self._queue(_Job(ref, payload))
        if taken:
            log.info("took over %d unlabelled pairs of labellers that left", taken)

    # -- work ----------------------------------------------------------------

    async def _work(self, out: RetainingPublisher) -> None:
        while True:
            job = await self._backlog.get()
            self._busy = True
            try:
                await self._do(out, job)
            finally:
                self._busy = False
                if not len(self._backlog):
                    self._idle.set()

    async def _do(self, out: RetainingPublisher, job: _Job) -> None:
        try:
            pair = await asyncio.to_thread(protocol.PairMessage.decode, job.payload)
            if (pair.rig, pair.robot, pair.seq) != (self.rig, *job.ref):
                raise protocol.ProtocolError(f"pair {pair.rig}/{pair.robot}/{pair.seq} arrived on the key of {job.ref}")
            if self._done.has(job.ref, pair.pair_id):
                self.counters.skipped += 1
                return
            label = await asyncio.to_thread(self.label, pair)
            data = await asyncio.to_thread(label.encode)
        except (protocol.ProtocolError, ValueError, cv2.error) as exc:
            self.counters.failed += 1
            log.warning("pair %s/%d could not be labelled: %s", *job.ref, exc)
            return
        await asyncio.to_thread(out.put, label.key, data, label.seq)
        self._done.add(job.ref, pair.pair_id)
        self.counters.labelled += 1
        self._last_label_ms = label.label_ms

    def label(self, pair: protocol.PairMessage) -> protocol.LabelMessage:
        """The label message of one pair: every camera fused, thresholded and encoded.

        CPU-bound; runs in a worker thread.
        """
        t0 = time.perf_counter()
        cameras = {name: self._label_camera(name, shot) for name, shot in pair.cameras.items()}
        return protocol.LabelMessage(
            pair_id=pair.pair_id,
            seq=pair.seq,
            rig=pair.rig,
            robot=pair.robot,
            worker=self.name,
            labeller_version=__version__,
            threshold_hash=self.threshold_hash,
            hdr=self.hdr,
            t_labelled=time.time(),
            label_ms=(time.perf_counter() - t0) * 1e3,
            cameras=cameras,
        )

    def _label_camera(self, camera: str, shot: protocol.CameraShot) -> protocol.CameraLabels:
        t0 = time.perf_counter()
        uv = self._fuser.fuse([protocol.pixels(image) for image in shot.uv], shot.uv_exposures)
        fuse_ms = (time.perf_counter() - t0) * 1e3
        labeller = self._labellers.get(camera)
        if labeller is None:
            labeller = self._labellers[camera] = Labeller(self.cfg.labels, self.cfg.labels.leak_for(camera))
        result = labeller.label(uv, protocol.pixels(shot.std), over=self._fuser.over)
        return protocol.CameraLabels(
            shape=(int(uv.shape[0]), int(uv.shape[1])),
            classes={name: class_labels(label) for name, label in result.classes.items()},
            fuse_ms=fuse_ms,
            label_ms=result.ms,
        )

    # -- status --------------------------------------------------------------

    def tick(self) -> None:
        self._window.expire(time.monotonic())
        self.take_over()  # catches a departure whose event found this worker not yet counted in

    def published(self, status: protocol.LabellerStatus) -> None:
        self._behind_reported = status.behind

    def status(self) -> protocol.LabellerStatus:
        """The worker's report now; ``behind`` as its state while its queue is full,
        or if it dropped a pair for a full queue since the last status it published."""
        state = self.state
        full = len(self._backlog) >= self._backlog.limit
        if state == "running" and (full or self.counters.behind > self._behind_reported):
            state = "behind"
        c = self.counters
        overflow = self._pairs.dropped if self._pairs is not None else 0
        dropped = dict(c.dropped)
        if overflow:
            dropped["overflow"] = overflow
        return protocol.LabellerStatus(
            **self.status_head(state),
            peers=sorted(self.peers),
            received=c.received,
            owned=c.owned,
            taken_over=c.taken_over,
            labelled=c.labelled,
            skipped=c.skipped,
            recovered=c.recovered,
            failed=c.failed,
            behind=c.behind,
            expired=self._window.expired,
            dropped=dropped,
            queued=len(self._backlog) + int(self._busy),
            queue_limit=self._backlog.limit,
            window=len(self._window),
            last_label_ms=self._last_label_ms,
        )


def class_labels(label: ClassLabel) -> protocol.ClassLabels:
    """One class's result in wire form (the mask PNG-encoded)."""
    return protocol.ClassLabels.from_mask(
        label.mask,
        kind=label.kind,
        area=int(label.area),
        bbox=None if label.bbox is None else tuple(int(n) for n in label.bbox),
        keypoints=tuple((float(x), float(y)) for x, y in label.keypoints),
        contrast=float(label.contrast),
        saturated=float(label.saturated),
        count_ok=label.count_ok,
    )


# --------------------------------------------------------------------------
# Command line.


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p, name_default="host-pid")
    p.add_argument(
        "--inbox",
        type=int,
        default=DEFAULT_INBOX,
        help=f"owned pairs that may wait to be labelled; more drops the oldest (default {DEFAULT_INBOX})",
    )
    p.add_argument(
        "--window",
        type=int,
        default=DEFAULT_WINDOW,
        help=f"other workers' pairs kept for takeover (default {DEFAULT_WINDOW})",
    )
    p.add_argument(
        "--window-s", type=float, default=DEFAULT_WINDOW_S, help=f"seconds they are kept (default {DEFAULT_WINDOW_S:g})"
    )


def add_command(sub: Subcommands) -> None:
    """Register ``luvd label``: the bus worker, or with ``--dir`` the offline labeller of a pair folder."""
    p = sub.add_parser(
        "label",
        help="label pairs as they are published, sharing the work with other labellers; or a pair folder (--dir)",
        description="Without --dir, a labeller worker on the rig's bus. With --dir DIR --out OUT, label every pair of "
        "a pair folder (NAME_std.png with NAME_uv.png or NAME_uv_<exposure>.png) with the rig's [labels] and write "
        "OUT/NAME_<class>.png and OUT/NAME_labels.json.",
    )
    add_arguments(p)
    p.add_argument("--dir", type=Path, default=None, help="a pair folder to label offline (then --out is needed)")
    p.add_argument("--out", type=Path, default=None, help="where --dir's labels go")
    p.add_argument(
        "--camera", default=None, help="camera whose leak model to use with --dir (default: the rig's first)"
    )
    p.add_argument("--workers", type=int, default=None, help="processes for --dir (default: one per core)")
    p.add_argument("--json", action="store_true", help="with --dir, print the summary as JSON")
    p.set_defaults(run=run)


def settings_from(args: argparse.Namespace, cfg: RigConfig) -> WorkerSettings:
    return WorkerSettings(
        name=args.name or default_name("labeller"),
        inbox=args.inbox,
        window=args.window,
        window_s=args.window_s,
        status_period_s=status_period(args, cfg),
    )


async def run(args: argparse.Namespace) -> int:
    """``luvd label``: serve until SIGTERM or SIGINT; with ``--dir``, label a pair folder and exit."""
    cfg = load_rig(args.config)
    if args.dir is not None or args.out is not None:
        return await _label_folder(args, cfg)
    await run_until_signalled(LabellerWorker(cfg, settings_from(args, cfg)).run)
    return 0


async def _label_folder(args: argparse.Namespace, cfg: RigConfig) -> int:
    if args.dir is None or args.out is None:
        raise LuvdError("luvd label: --dir and --out go together (the pair folder, and where its labels go)")
    if args.workers is not None and args.workers < 1:
        raise LuvdError(f"luvd label: --workers must be at least 1, got {args.workers}")
    camera = args.camera or next(iter(cfg.cameras), None)
    summary = await asyncio.to_thread(
        label_folder, args.dir, cfg.labels, args.out, camera=camera, workers=args.workers, progress=True
    )
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        leak = f"camera {camera}'s leak model" if summary["leak"] else "the UV images alone (no leak model)"
        print(
            f"labelled {summary['pairs']} pairs of {summary['dir']} into {summary['out']} with {leak}, "
            f"{summary['workers']} workers, {summary['elapsed_s']} s (label {summary['label_ms_p50']} ms p50)"
        )
    return 0
