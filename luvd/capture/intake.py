"""Capture requests in: each decoded, checked against the rig and queued, or refused at once.

Requests come from robots luvd does not control, so a bad one costs an
error reply that names the defect and nothing else. Every query is answered
exactly once: a queued one by its ticket when the ticket finishes
(:meth:`Intake.answer`), a refused one here.
"""

from __future__ import annotations

import functools
import logging
import time
from collections import Counter
from typing import Any

import msgpack
import zenoh

from luvd import protocol
from luvd.capture.scheduler import Scheduler, Ticket
from luvd.config import RigConfig
from luvd.errors import CaptureError, InvalidRequest, QueueFull
from luvd.runtime.logs import BurstLog

log = logging.getLogger(__name__)


class Intake:
    """The daemon's capture queryable: requests to tickets, and tickets' outcomes to replies."""

    def __init__(self, cfg: RigConfig, scheduler: Scheduler) -> None:
        self.cfg = cfg
        self.rig = cfg.rig
        self.scheduler = scheduler
        #: Error replies sent, by wire code.
        self.errors: Counter[str] = Counter()
        self._rejected = BurstLog(log, "requests rejected")
        self._failed = BurstLog(log, "captures failed", level=logging.INFO)

    async def serve(self, queries: Any) -> None:
        async for query in queries:
            t_arrival = time.monotonic()
            payload = query.payload.to_bytes() if query.payload is not None else b""
            key = str(query.key_expr)
            robot: str | None = None
            try:
                robot = self._robot_of(key)
                request = protocol.decode_capture_request(
                    payload,
                    max_meta_bytes=self.cfg.publish.max_meta_bytes,
                    max_deadline_ms=self.cfg.capture.max_deadline_ms,
                )
                if robot is not None and request.robot != robot:
                    raise InvalidRequest(
                        f"field 'robot' is {request.robot!r}, but the request came on robot {robot!r}'s key {key};"
                        f" a robot sends on its own key, {protocol.capture_key(self.rig, request.robot)}"
                    )
                unknown = [c for c in (request.cameras or []) if c not in self.cfg.cameras]
                if unknown:
                    raise InvalidRequest(
                        f"unknown camera(s) {', '.join(map(repr, unknown))}; this rig has {', '.join(self.cfg.cameras)}"
                    )
                # The ticket answers the query itself when it finishes.
                self.scheduler.submit(request, t_arrival=t_arrival, on_done=functools.partial(self.answer, query, key))
            except CaptureError as exc:
                self.reply_error(query, exc, request_id_of(payload), robot or claimed_robot(payload))
                continue

    def _robot_of(self, key: str) -> str | None:
        """The robot whose own key ``key`` is, ``None`` for the shared key; any other key is refused."""
        try:
            rig, robot = protocol.parse_capture_key(key)
        except protocol.ProtocolError:
            rig = None
        if rig != self.rig:
            raise InvalidRequest(
                f"a capture request goes to a robot's own key, {protocol.capture_key(self.rig)}/<robot>, not to {key}"
            )
        return robot

    def answer(self, query: zenoh.Query, key: str, ticket: Ticket) -> None:
        """Send the robot its answer the moment its ticket is finished."""
        exc = ticket.future.exception()
        if exc is not None:
            assert isinstance(exc, CaptureError)
            self.reply_error(query, exc, ticket.request.request_id, ticket.robot)
            return
        try:
            query.reply(key, ticket.future.result().encode())
        except zenoh.ZError as err:
            log.warning("could not answer request %s: %s", ticket.request.request_id, err)
        finally:
            query.drop()

    def reply_error(self, query: zenoh.Query, exc: CaptureError, request_id: str | None, sender: str | None) -> None:
        self.errors[exc.code] += 1
        who = sender or "an unnamed sender"
        if isinstance(exc, (InvalidRequest, QueueFull)):
            self._rejected.event(who, exc.code, "rejected request %s from %s: %s: %s", request_id, who, exc.code, exc)
        else:
            self._failed.event(who, exc.code, "request %s from %s: %s: %s", request_id, who, exc.code, exc)
        try:
            query.reply_err(protocol.ErrorReply.from_exception(exc, request_id).encode())
        except (zenoh.ZError, ValueError) as err:
            log.warning("could not answer request %s: %s", request_id, err)
        finally:
            query.drop()

    def flush_logs(self) -> None:
        """Log the counts of bursts of rejections and failures whose period is over."""
        self._rejected.flush()
        self._failed.flush()


class _Entries(list[tuple[Any, Any]]):
    """A msgpack map's entries in order, duplicates kept (a plain list would be a msgpack array)."""


def _entries(payload: bytes) -> _Entries | None:
    """The top-level entries of a payload that is one msgpack map of at most the request limit, else ``None``."""
    if len(payload) > protocol.MAX_REQUEST_BYTES:
        return None
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False, object_pairs_hook=_Entries)
    except Exception:  # noqa: BLE001 - anything undecodable simply has no entries
        return None
    return obj if isinstance(obj, _Entries) else None


def _only(payload: bytes, field: str) -> object:
    entries: list[tuple[Any, Any]] = _entries(payload) or []
    values = [value for key, value in entries if key == field]
    return values[0] if len(values) == 1 else None


def request_id_of(payload: bytes) -> str | None:
    """The request id an error reply echoes: the one ``request_id`` of a readable map, if it is a valid id.

    The protocol page states the rule: a payload over the size limit, not
    one msgpack map, with no or two ``request_id`` entries, or with an
    invalid one, is answered with nil.
    """
    rid = _only(payload, "request_id")
    return rid if type(rid) is str and protocol.REQUEST_ID_RE.search(rid) is not None else None


def claimed_robot(payload: bytes) -> str | None:
    """The robot a refused request on the shared key says it is from, if it names one validly: for the log only."""
    robot = _only(payload, "robot")
    try:
        return protocol.validate_name("robot", robot)
    except InvalidRequest:
        return None
