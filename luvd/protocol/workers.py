"""The periodic reports of labellers and storage writers (-> anyone), at their worker status keys."""

from __future__ import annotations

from typing import Annotated, Final, Literal, get_args

import msgspec

from luvd.protocol import codec
from luvd.protocol.codec import ADDED, Count, Positive

#: The worker kinds of labellers and storage writers, in their token and status keys.
LABELLER_KIND: Final = "labeller"
STORE_KIND: Final = "store"
LabellerState = Literal["running", "behind", "stopping"]
LABELLER_STATES: Final = get_args(LabellerState)
#: Why a labeller let a pair go unlabelled; counted in ``dropped``.
DROP_REASONS: Final = ("behind", "overflow", "stopping")
StoreState = Literal["starting", "running", "error", "stopping"]
STORE_STATES: Final = get_args(StoreState)
#: What the dataset's storage can do: ``full`` (no space or quota), ``unwritable`` (permissions), ``error``.
DiskState = Literal["ok", "full", "unwritable", "error"]
DISK_STATES: Final = get_args(DiskState)
#: At most this many gap ranges travel in a status (the most recent).
MAX_GAP_RANGES: Final = 16
_Span = tuple[Count, Count]


class WorkerStatus(codec.Message, frozen=True, kw_only=True):
    """What every worker's report starts with; ``state`` is one of its kind's states."""

    rig: codec.RigName
    worker: codec.WorkerName
    version: str
    state: str
    t: float
    uptime_s: float


class LabellerStatus(WorkerStatus, frozen=True, kw_only=True):
    """A labeller's periodic report; the counters run since it started (see docs/protocol.md, Labeller status).

    Each ``owned`` pair ends ``labelled``, ``skipped``, ``failed``, dropped
    (``dropped`` by reason) or still ``queued``; ``peers`` are the labellers
    it shares the work with, itself included once its own token is visible.
    """

    state: LabellerState
    peers: list[codec.WorkerName]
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


class StoreStatus(WorkerStatus, frozen=True, kw_only=True):
    """A storage writer's periodic report; the counters run since it started (see docs/protocol.md, Store status).

    ``gaps`` counts pair seqs of this daemon run that the dataset lacks and
    the daemon no longer retains: lost. ``disk`` and ``last_error`` say why writing stalls.
    """

    state: StoreState
    out: codec.NonEmpty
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
    gap_ranges: Annotated[list[_Span], msgspec.Meta(max_length=MAX_GAP_RANGES)] = []

    def _check(self) -> None:
        for i, span in enumerate(self.gap_ranges):
            if span[0] > span[1]:
                raise codec.ProtocolError(
                    f"field 'gap_ranges'[{i}] must be [first, last] with 0 <= first <= last, {codec.got(span)}"
                )


_LABELLER: Final = codec.Codec(LabellerStatus, "labeller status", "labeller_status")
_STORE: Final = codec.Codec(StoreStatus, "store status", "store_status")
