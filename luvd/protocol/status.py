"""The daemon's status (daemon -> anyone): what a dashboard, a robot or an operator needs to see the rig's state."""

from __future__ import annotations

from typing import Annotated, Final, Literal, Self, get_args

from .codec import ADDED, CameraName, Codec, LightName, Message, Part, RigName, RobotName

StatusState = Literal["starting", "idle", "capturing", "degraded", "stopping"]
STATUS_STATES: Final = get_args(StatusState)
LightRole = Literal["uv", "white"]


class QueueStatus(Part, frozen=True, kw_only=True):
    """Requests waiting, in total and per robot."""

    length: int
    per_robot: dict[RobotName, int] = {}


class LightStatus(Part, frozen=True, kw_only=True):
    """One plug. ``on`` and ``deadman`` are ``None`` when unknown (unreachable
    plug, or a plug without a countdown rule for ``deadman``)."""

    role: LightRole
    on: bool | None
    reachable: bool
    deadman: bool | None = None


class CameraStatus(Part, frozen=True, kw_only=True):
    """One camera; ``warnings`` are what its driver could not set."""

    ok: bool
    warnings: list[str] = []


class RetentionStatus(Part, frozen=True, kw_only=True):
    """The daemon's retention window: the newest pairs it keeps for late subscribers.

    ``pairs`` and ``bytes`` are held now, within ``limit_pairs`` and
    ``limit_bytes``; ``first_seq`` is the oldest pair held and ``last_seq``
    the newest published (``None`` before the first). Every pair of this
    daemon run has ``seq >= seq_start``, so a storage writer can tell which
    of its pairs belong to this run and which missing ones it can still
    fetch. ``evicted`` pairs have left the window since start.
    """

    pairs: int
    bytes: int
    limit_pairs: int
    limit_bytes: int
    seq_start: int
    first_seq: int | None = None
    last_seq: int | None = None
    evicted: Annotated[int, ADDED] = 0


class Status(Message, frozen=True, kw_only=True):
    """The daemon's periodic report, published at :func:`~luvd.protocol.status_key`.

    ``errors`` counts error replies by code since start; ``last_cycle_ms`` is
    ``None`` until the first cycle; ``retention`` is ``None`` from daemons
    that predate it.
    """

    rig: RigName
    version: str
    state: StatusState
    t: float
    uptime_s: float
    queue: QueueStatus
    lights: dict[LightName, LightStatus]
    cameras: dict[CameraName, CameraStatus]
    uv_on: bool
    pairs_published: int
    errors: dict[str, int] = {}
    last_cycle_ms: float | None = None
    light_changes: Annotated[int, ADDED] = 0
    retention: RetentionStatus | None = None
    pairs_per_robot: Annotated[dict[RobotName, int], ADDED] = {}
    verification_failures: Annotated[dict[str, int], ADDED] = {}

    @classmethod
    def decode(cls, data: bytes) -> Self:
        return _STATUS.decode(data)  # type: ignore[return-value]


_STATUS: Final = Codec(Status, "status", "status")
