"""Names and key expressions: every key is built here, from names that passed :func:`validate_name`.

A name holding ``/``, ``*`` or ``$*`` would address other keys or become a
wildcard; see docs/protocol.md for the key space.
"""

from __future__ import annotations

import re
from typing import Final

from luvd.errors import InvalidRequest
from luvd.protocol.codec import UINT64_MAX, ProtocolError, check_name, got, show


def validate_name(kind: str, value: object) -> str:
    """``value`` if it is a valid rig, robot or camera name: 1 to 64 of ``[A-Za-z0-9_-]``, never a level or wildcard.

    Anything else raises :class:`~luvd.errors.InvalidRequest` naming ``kind`` and showing the bad value.
    """
    return check_name(kind, value, InvalidRequest)


def _seq(value: object) -> int:
    if type(value) is not int:
        raise InvalidRequest(f"seq must be an int, {got(value)}")
    if not 0 <= value <= UINT64_MAX:
        raise InvalidRequest(f"seq must be between 0 and 2**64-1, got {value}")
    return value


def _rig(rig: str) -> str:
    return f"luv/{validate_name('rig', rig)}"


def _who(robot: str | None) -> str:
    return "*" if robot is None else validate_name("robot", robot)


def capture_key(rig: str, robot: str | None = None) -> str:
    """Where ``robot`` sends its capture requests (a Zenoh ``get``); without a robot, the shared v1 key.

    A robot's own key is what access control can grant its certificate
    alone; the daemon refuses a request whose ``robot`` is not the key's.
    """
    return f"{_rig(rig)}/capture" if robot is None else f"{_rig(rig)}/capture/{validate_name('robot', robot)}"


def capture_selector(rig: str) -> str:
    """Every capture key of a rig: the daemon's queryable (``**`` matches the shared key too)."""
    return f"{_rig(rig)}/capture/**"


def pair_key(rig: str, robot: str, seq: int) -> str:
    """Where the pair with daemon sequence number ``seq`` is published."""
    return f"{_rig(rig)}/pair/{validate_name('robot', robot)}/{_seq(seq)}"


def pairs_selector(rig: str, robot: str | None = None) -> str:
    """Every pair of one robot, or of all robots when ``None``."""
    return f"{_rig(rig)}/pair/{_who(robot)}/*"


def live_key(rig: str, camera: str) -> str:
    """One camera's live stream (white-lit frames only)."""
    return f"{_rig(rig)}/live/{validate_name('camera', camera)}"


def live_selector(rig: str) -> str:
    return f"{_rig(rig)}/live/*"


def status_key(rig: str) -> str:
    """The daemon's periodic :class:`~luvd.protocol.Status`."""
    return f"{_rig(rig)}/status"


def daemon_token_key(rig: str) -> str:
    """The liveliness token the daemon holds while it serves the rig."""
    return f"{_rig(rig)}/@daemon"


def label_key(rig: str, robot: str, seq: int) -> str:
    """Where the labeller publishes the labels of pair ``seq``."""
    return f"{_rig(rig)}/label/{validate_name('robot', robot)}/{_seq(seq)}"


def labels_selector(rig: str, robot: str | None = None) -> str:
    """The labels of one robot's pairs, or of every robot's when ``None``."""
    return f"{_rig(rig)}/label/{_who(robot)}/*"


def pred_key(rig: str, camera: str) -> str:
    """Where live inference publishes predictions for one camera."""
    return f"{_rig(rig)}/pred/{validate_name('camera', camera)}"


def pred_selector(rig: str) -> str:
    """Every camera's predictions (not the quality metrics, which are deeper)."""
    return f"{_rig(rig)}/pred/*"


def pred_quality_key(rig: str, robot: str, seq: int) -> str:
    """The model's IoU against the labels of pair ``seq``: matched to its pair by key alone, as labels are."""
    return f"{_rig(rig)}/pred/quality/{validate_name('robot', robot)}/{_seq(seq)}"


def pred_quality_selector(rig: str, robot: str | None = None) -> str:
    """The quality metrics of one robot's pairs, or of every robot's when ``None``."""
    return f"{_rig(rig)}/pred/quality/{_who(robot)}/*"


def worker_token_key(rig: str, kind: str, name: str) -> str:
    """The liveliness token of one worker (``kind`` e.g. ``labeller``)."""
    return f"{_rig(rig)}/@worker/{validate_name('worker kind', kind)}/{validate_name('worker', name)}"


def worker_tokens_selector(rig: str, kind: str) -> str:
    """Every liveliness token of one kind of worker: who is alive to share the work."""
    return f"{_rig(rig)}/@worker/{validate_name('worker kind', kind)}/*"


def worker_status_key(rig: str, kind: str, name: str) -> str:
    """Where one worker publishes its periodic status."""
    return f"{_rig(rig)}/worker/{validate_name('worker kind', kind)}/{validate_name('worker', name)}/status"


def worker_status_selector(rig: str, kind: str) -> str:
    return f"{_rig(rig)}/worker/{validate_name('worker kind', kind)}/*/status"


_CHUNK: Final = "([A-Za-z0-9_-]{1,64})"
_SEQ: Final = "(0|[1-9][0-9]{0,19})"
_KEYS: Final = {what: re.compile(f"luv/{_CHUNK}/{what}/{_CHUNK}/{_SEQ}") for what in ("pair", "label")}
_WORKER_TOKEN: Final = re.compile(f"luv/{_CHUNK}/@worker/{_CHUNK}/{_CHUNK}")
_CAPTURE: Final = re.compile(f"luv/{_CHUNK}/capture(?:/{_CHUNK})?")


def _parse(what: str, key: object) -> tuple[str, str, int]:
    match = _KEYS[what].fullmatch(key) if type(key) is str else None
    if match is None or int(match.group(3)) > UINT64_MAX:
        raise ProtocolError(f"{show(key)} is not a {what} key (luv/<rig>/{what}/<robot>/<seq>)")
    return match.group(1), match.group(2), int(match.group(3))


def parse_pair_key(key: str) -> tuple[str, str, int]:
    """``(rig, robot, seq)`` of a pair key: subscribers learn which pair a sample is without unpacking it.

    ``seq`` must be written as :func:`pair_key` writes it (no sign, no
    leading zeros); anything else is a :class:`ProtocolError`.
    """
    return _parse("pair", key)


def parse_label_key(key: str) -> tuple[str, str, int]:
    """``(rig, robot, seq)`` of a label key, as :func:`label_key` builds it."""
    return _parse("label", key)


def parse_capture_key(key: str) -> tuple[str, str | None]:
    """``(rig, robot)`` of a key a capture request came on; ``robot`` is ``None`` for the shared key."""
    match = _CAPTURE.fullmatch(key) if type(key) is str else None
    if match is None:
        raise ProtocolError(f"{show(key)} is not a capture key (luv/<rig>/capture/<robot>)")
    return match.group(1), match.group(2)


def parse_worker_token_key(key: str) -> tuple[str, str, str]:
    """``(rig, kind, name)`` of a worker's liveliness token key."""
    match = _WORKER_TOKEN.fullmatch(key) if type(key) is str else None
    if match is None:
        raise ProtocolError(f"{show(key)} is not a worker token key (luv/<rig>/@worker/<kind>/<name>)")
    return match.group(1), match.group(2), match.group(3)
