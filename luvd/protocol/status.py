"""The daemon's periodic status (daemon -> anyone): what a dashboard, a robot or an operator sees of the rig."""

from __future__ import annotations

from typing import Annotated, Final, Literal, get_args

from luvd.protocol import codec

StatusState = Literal["starting", "idle", "capturing", "degraded", "stopping"]
STATUS_STATES: Final = get_args(StatusState)


class QueueStatus(codec.Part, frozen=True, kw_only=True):
    """Requests waiting, in total and per robot."""

    length: int
    per_robot: dict[codec.RobotName, int] = {}


class LightStatus(codec.Part, frozen=True, kw_only=True):
    """One plug; ``on`` and ``deadman`` are ``None`` when unknown (unreachable, or no countdown rule)."""

    role: Literal["uv", "white"]
    on: bool | None
    reachable: bool
    deadman: bool | None = None


class CameraStatus(codec.Part, frozen=True, kw_only=True):
    """One camera; ``warnings`` are what its driver could not set."""

    ok: bool
    warnings: list[str] = []


class RetentionStatus(codec.Part, frozen=True, kw_only=True):
    """The newest pairs the daemon keeps for late subscribers (see docs/protocol.md, Retention and recovery).

    Every pair of this daemon run has ``seq >= seq_start``, so a storage
    writer tells its pairs of this run apart, and which missing ones it can
    still fetch.
    """

    pairs: int
    bytes: int
    limit_pairs: int
    limit_bytes: int
    seq_start: int
    first_seq: int | None = None
    last_seq: int | None = None
    evicted: Annotated[int, codec.ADDED] = 0


class Status(codec.Message, frozen=True, kw_only=True):
    """The daemon's periodic report, at :func:`~luvd.protocol.status_key`; ``retention`` is ``None`` from older daemons.

    ``warnings`` are what an operator should act on before it breaks the
    rig, such as a certificate about to expire.
    """

    rig: codec.RigName
    version: str
    state: StatusState
    t: float
    uptime_s: float
    queue: QueueStatus
    lights: dict[codec.LightName, LightStatus]
    cameras: dict[codec.CameraName, CameraStatus]
    uv_on: bool
    pairs_published: int
    errors: dict[str, int] = {}
    last_cycle_ms: float | None = None
    light_changes: Annotated[int, codec.ADDED] = 0
    retention: RetentionStatus | None = None
    pairs_per_robot: Annotated[dict[codec.RobotName, int], codec.ADDED] = {}
    verification_failures: Annotated[dict[str, int], codec.ADDED] = {}
    warnings: Annotated[list[str], codec.SPARSE] = []


_STATUS: Final = codec.Codec(Status, "status", "status")
