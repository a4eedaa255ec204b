"""The exceptions luvd raises, one small hierarchy.

Every error that can reach a robot over the wire carries a stable ``code``
(see docs/protocol.md), so the daemon can turn any failure into a reply and
the robot client can turn any reply back into the same exception class.
"""

from __future__ import annotations


class LuvdError(Exception):
    """Base of every luvd error."""

    code: str = "INTERNAL"


class ConfigError(LuvdError):
    """A rig or client configuration is unusable.

    The message names the file, the key and what would be valid for every
    problem found, because the person reading it is usually editing that file
    over SSH on a lab PC and wants to fix everything in one pass.
    """

    code = "CONFIG"

    def __init__(self, path: str, issues: list[tuple[str, str]]) -> None:
        if not issues:
            raise ValueError("ConfigError needs at least one issue")
        self.path = path
        self.issues = issues
        super().__init__("\n".join(f"{path}: {key}: {problem}" for key, problem in issues))

    @property
    def key(self) -> str:
        """The first offending key, for callers that report only one."""
        return self.issues[0][0]


class CaptureError(LuvdError):
    """A capture request failed; the subclass decides the wire code."""

    code = "INTERNAL"


class InvalidRequest(CaptureError):
    code = "INVALID_REQUEST"


class QueueFull(CaptureError):
    code = "QUEUE_FULL"


class DeadlineExceeded(CaptureError):
    code = "DEADLINE_EXCEEDED"


class LightsUnavailable(CaptureError):
    code = "LIGHTS_UNAVAILABLE"


class CameraUnavailable(CaptureError):
    code = "CAMERA_UNAVAILABLE"


class LightingNotVerified(CaptureError):
    code = "LIGHTING_NOT_VERIFIED"


class SceneMoved(CaptureError):
    code = "SCENE_MOVED"


class ShuttingDown(CaptureError):
    code = "SHUTTING_DOWN"


class RigUnreachable(CaptureError):
    """No daemon answered: raised by clients only, never sent on the wire."""

    code = "RIG_UNREACHABLE"


#: Wire code -> exception class, for clients decoding error replies.
ERROR_CLASSES: dict[str, type[CaptureError]] = {
    cls.code: cls
    for cls in (
        InvalidRequest,
        QueueFull,
        DeadlineExceeded,
        LightsUnavailable,
        CameraUnavailable,
        LightingNotVerified,
        SceneMoved,
        ShuttingDown,
    )
}

#: The codes a daemon may put in an error reply.
WIRE_CODES: frozenset[str] = frozenset(ERROR_CLASSES)
