"""The robot's side of a rig: ask for a pair, get a result or a typed error.

Example::

    async with RigClient("sim", zenoh_cfg) as rig:
        result = await rig.capture("ur5-left", meta={"episode": 3})
        print(result.key, result.timings["cycle_ms"])

A robot must not move its scene until ``capture`` returns: the daemon
checks that the scene was still from the first frame to the last, and a
robot that moves early gets ``SceneMoved`` (or, worse, somebody else does).
"""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Self

import zenoh

from luvd import protocol
from luvd.bus import Bus, finite_connect, zenoh_config
from luvd.config import ZenohConfig
from luvd.errors import RigUnreachable
from luvd.runtime.resource import AsyncResource

#: Extra time the query waits beyond the request's deadline, so that the
#: daemon's own DEADLINE_EXCEEDED answer arrives instead of a bare timeout.
REPLY_GRACE_S = 2.0


@dataclass(frozen=True)
class CaptureResult:
    """A verified pair exists at ``key``; ``round_trip_ms`` is as the robot saw it."""

    reply: protocol.CaptureReply
    round_trip_ms: float

    @property
    def key(self) -> str:
        return self.reply.key

    @property
    def seq(self) -> int:
        return self.reply.seq

    @property
    def pair_id(self) -> str:
        return self.reply.pair_id

    @property
    def timings(self) -> dict[str, float]:
        return self.reply.timings


def build_request(
    robot: str,
    *,
    meta: dict[str, Any] | None,
    cameras: Sequence[str] | None,
    timeout: float,
    request_id: str | None,
) -> tuple[protocol.CaptureRequest, float]:
    """The request and how long to wait for its answer."""
    request = protocol.CaptureRequest(
        robot=protocol.validate_name("robot", robot),
        request_id=request_id or uuid.uuid4().hex,
        cameras=list(cameras) if cameras is not None else None,
        meta=dict(meta or {}),
        deadline_ms=max(1, round(timeout * 1000)),
    )
    return request, timeout + REPLY_GRACE_S


def read_replies(rig: str, replies: list[zenoh.Reply], request: protocol.CaptureRequest, t0: float) -> CaptureResult:
    """Turn the daemon's answer into a result, or raise its error."""
    for reply in replies:
        if reply.ok is not None:
            answer = protocol.decode_reply(reply.ok.payload.to_bytes())
        else:
            try:
                answer = protocol.decode_reply(reply.err.payload.to_bytes())  # type: ignore[union-attr]
            except protocol.ProtocolError:
                # Not from a daemon: Zenoh itself answers b"Timeout" when the
                # query expires with nobody having replied.
                continue
        if answer.request_id not in (request.request_id, None):
            continue
        if isinstance(answer, protocol.ErrorReply):
            raise answer.to_exception()
        return CaptureResult(answer, 1e3 * (time.monotonic() - t0))
    raise RigUnreachable(
        f"no luvd daemon answered on {protocol.capture_key(rig, request.robot)}; is it running and reachable,"
        " and may this robot's certificate ask there?"
    )


def _is_daemon_answer(reply: zenoh.Reply) -> bool:
    """A reply from a daemon (not Zenoh's own timeout notice): stop waiting."""
    return reply.ok is not None or (reply.err is not None and reply.err.payload.to_bytes() != b"Timeout")


class RigClient(AsyncResource):
    """Async client. Opens its own Zenoh session unless handed a :class:`Bus`."""

    def __init__(self, rig: str, zenoh_cfg: ZenohConfig | None = None, *, bus: Bus | None = None) -> None:
        self.rig = protocol.validate_name("rig", rig)
        self._own = bus is None
        self._bus = bus if bus is not None else Bus(finite_connect(zenoh_cfg or ZenohConfig()))

    async def open(self) -> None:
        if self._own:
            await self._bus.open()

    async def close(self) -> None:
        if self._own:
            await self._bus.close()

    @property
    def bus(self) -> Bus:
        return self._bus

    async def wait_for_daemon(self, timeout: float = 10.0) -> None:
        """Wait until the daemon's liveliness token is visible."""
        session = self._bus.session
        key = protocol.daemon_token_key(self.rig)
        deadline = time.monotonic() + timeout

        def present() -> bool:
            return any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5))

        while not await asyncio.to_thread(present):
            if time.monotonic() > deadline:
                raise RigUnreachable(f"no luvd daemon for rig {self.rig!r} appeared within {timeout:.0f} s")

    async def capture(
        self,
        robot: str,
        *,
        meta: dict[str, Any] | None = None,
        cameras: Sequence[str] | None = None,
        timeout: float = 10.0,
        request_id: str | None = None,
    ) -> CaptureResult:
        """Ask for one verified pair; raises the typed error for any error code."""
        request, wait = build_request(robot, meta=meta, cameras=cameras, timeout=timeout, request_id=request_id)
        t0 = time.monotonic()
        replies = await self._bus.get(
            protocol.capture_key(self.rig, request.robot), request.encode(), timeout=wait, first=_is_daemon_answer
        )
        return read_replies(self.rig, replies, request, t0)


class SyncRigClient:
    """Blocking client for robot code without an event loop.

    zenoh-python is synchronous underneath, so this talks to it directly:
    no hidden event loop thread.
    """

    def __init__(self, rig: str, zenoh_cfg: ZenohConfig | None = None) -> None:
        self.rig = protocol.validate_name("rig", rig)
        self._cfg = finite_connect(zenoh_cfg or ZenohConfig())
        self._session: zenoh.Session | None = None
        self._lock = threading.Lock()

    def __enter__(self) -> Self:
        try:
            self._session = zenoh.open(zenoh_config(self._cfg))
        except zenoh.ZError as exc:
            if self._cfg.mode != "client":
                raise
            raise RigUnreachable(
                f"nothing answers at {', '.join(self._cfg.connect)}: is the luvd daemon running and reachable? ({exc})"
            ) from None
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        session, self._session = self._session, None
        if session is not None:
            session.close()

    def capture(
        self,
        robot: str,
        *,
        meta: dict[str, Any] | None = None,
        cameras: Sequence[str] | None = None,
        timeout: float = 10.0,
        request_id: str | None = None,
    ) -> CaptureResult:
        if self._session is None:
            raise RuntimeError("use SyncRigClient as a context manager")
        request, wait = build_request(robot, meta=meta, cameras=cameras, timeout=timeout, request_id=request_id)
        t0 = time.monotonic()
        replies = list(
            self._session.get(
                protocol.capture_key(self.rig, request.robot),
                payload=request.encode(),
                timeout=wait,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
        )
        return read_replies(self.rig, replies, request, t0)
