"""The periodic reports of workers (labellers, storage writers -> anyone), at their worker status keys."""

from __future__ import annotations

from typing import Annotated, Final, Literal, Self, get_args

import msgspec

from .codec import ADDED, Codec, Count, Message, NonEmpty, Positive, ProtocolError, RigName, WorkerName, got, worded

#: The worker kind of labellers, in their token and status keys.
LABELLER_KIND: Final = "labeller"
LabellerState = Literal["running", "behind", "stopping"]
LABELLER_STATES: Final = get_args(LabellerState)
#: Why a labeller let a pair go unlabelled; counted in ``dropped``.
DROP_REASONS: Final = ("behind", "overflow", "stopping")
#: The worker kind of storage writers, in their token and status keys.
STORE_KIND: Final = "store"
StoreState = Literal["starting", "running", "error", "stopping"]
STORE_STATES: Final = get_args(StoreState)
#: What the dataset's storage can do now: ``full`` (no space or quota),
#: ``unwritable`` (permissions, read-only), ``error`` (anything else).
DiskState = Literal["ok", "full", "unwritable", "error"]
DISK_STATES: Final = get_args(DiskState)
#: At most this many gap ranges travel in a status (the most recent).
MAX_GAP_RANGES: Final = 16
_GapRange = Annotated[tuple[Count, Count], worded("{field} must be [first, last] with 0 <= first <= last, {got}")]


class WorkerStatus(Message, frozen=True, kw_only=True):
    """What every worker's report starts with; ``state`` is one of its kind's states."""

    rig: RigName
    worker: WorkerName
    version: str
    state: str
    t: float
    uptime_s: float


class LabellerStatus(WorkerStatus, frozen=True, kw_only=True):
    """A labeller worker's periodic report, at :func:`~luvd.protocol.worker_status_key`.

    Counters run since the worker started. ``received`` pairs were looked
    at; ``owned`` became this worker's to label (``taken_over`` of them from
    a worker that went away); each owned pair ends ``labelled``, ``skipped``
    (somebody else's label was already there), ``failed`` (it could not be
    decoded or labelled), dropped (``dropped.behind``, ``dropped.stopping``)
    or is still ``queued``. ``behind`` counts owned pairs that arrived with
    the queue full (each pushed the oldest waiting pair out);
    ``dropped.overflow`` counts pair messages lost in the subscriber's inbox
    before they could be looked at. ``recovered`` counts pairs fetched from
    the daemon's retention because they went by while the worker's link was
    down (0 from workers that predate it). ``expired`` counts pairs held for
    another worker that left the window without a label being seen.
    ``peers`` are the labellers this one shares the work with, itself
    included once its own token is visible.
    """

    state: LabellerState
    peers: list[WorkerName]
    received: Count = 0
    owned: Count = 0
    taken_over: Count = 0
    labelled: Count = 0
    skipped: Count = 0
    failed: Count = 0
    behind: Count = 0
    expired: Count = 0
    dropped: dict[str, Count] = {}
    queued: Count = 0
    queue_limit: Positive = 1
    window: Count = 0
    last_label_ms: float | None = None
    recovered: Annotated[Count, ADDED] = 0

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    @classmethod
    def decode(cls, data: bytes) -> Self:
        return _LABELLER.decode(data)  # type: ignore[return-value]


class StoreStatus(WorkerStatus, frozen=True, kw_only=True):
    """A storage writer's periodic report, at :func:`~luvd.protocol.worker_status_key` with kind ``store``.

    Counters run since the writer started. ``received_*`` messages were
    looked at (live, from the publishers' caches, or fetched for a gap);
    each is then ``written_*``, a ``duplicates`` (already in the dataset),
    ``failed`` (undecodable) or still ``queued``. ``deferred`` counts
    messages let go on arrival because the queue was full or the disk
    failing, to be fetched again from the retention window (``recovered``
    counts those fetched). ``gaps`` counts pair seqs of this daemon run that
    the dataset lacks and the daemon no longer retains: lost. ``disk`` and
    ``last_error`` say why writing stalls.
    """

    state: StoreState
    out: NonEmpty
    disk: DiskState = "ok"
    last_error: str | None = None
    received_pairs: Count = 0
    received_labels: Count = 0
    written_pairs: Count = 0
    written_labels: Count = 0
    duplicates: Count = 0
    failed: Count = 0
    queued: Count = 0
    deferred: Count = 0
    recovered: Count = 0
    gaps: Count = 0
    pairs_stored: Count = 0
    queue_limit: Positive = 1
    gap_ranges: Annotated[list[_GapRange], msgspec.Meta(max_length=MAX_GAP_RANGES)] = []

    def _check(self) -> None:
        for i, span in enumerate(self.gap_ranges):
            if span[0] > span[1]:
                raise ProtocolError(
                    f"field 'gap_ranges'[{i}] must be [first, last] with 0 <= first <= last, {got(span)}"
                )

    @classmethod
    def decode(cls, data: bytes) -> Self:
        return _STORE.decode(data)  # type: ignore[return-value]


_LABELLER: Final = Codec(LabellerStatus, "labeller status", "labeller_status")
_STORE: Final = Codec(StoreStatus, "store status", "store_status")
