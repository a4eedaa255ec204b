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

import zenoh

from luvd import protocol
from luvd.capture.scheduler import Scheduler, Ticket
from luvd.config import RigConfig
from luvd.errors import CaptureError, InvalidRequest

log = logging.getLogger(__name__)


class Intake:
    """The daemon's capture queryable: requests to tickets, and tickets' outcomes to replies."""

    def __init__(self, cfg: RigConfig, scheduler: Scheduler) -> None:
        self.cfg = cfg
        self.rig = cfg.rig
        self.scheduler = scheduler
        #: Error replies sent, by wire code.
        self.errors: Counter[str] = Counter()

    async def serve(self, queries: Any) -> None:
        async for query in queries:
            t_arrival = time.monotonic()
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                request = protocol.decode_capture_request(
                    payload,
                    max_meta_bytes=self.cfg.publish.max_meta_bytes,
                    max_deadline_ms=self.cfg.capture.max_deadline_ms,
                )
                unknown = [c for c in (request.cameras or []) if c not in self.cfg.cameras]
                if unknown:
                    raise InvalidRequest(
                        f"unknown camera(s) {', '.join(map(repr, unknown))}; this rig has {', '.join(self.cfg.cameras)}"
                    )
                # The ticket answers the query itself when it finishes.
                self.scheduler.submit(request, t_arrival=t_arrival, on_done=functools.partial(self.answer, query))
            except CaptureError as exc:
                self.reply_error(query, exc, request_id_of(payload))
                continue

    def answer(self, query: zenoh.Query, ticket: Ticket) -> None:
        """Send the robot its answer the moment its ticket is finished."""
        exc = ticket.future.exception()
        if exc is not None:
            assert isinstance(exc, CaptureError)
            self.reply_error(query, exc, ticket.request.request_id)
            return
        try:
            query.reply(protocol.capture_key(self.rig), ticket.future.result().encode())
        except zenoh.ZError as err:
            log.warning("could not answer request %s: %s", ticket.request.request_id, err)
        finally:
            query.drop()

    def reply_error(self, query: zenoh.Query, exc: CaptureError, request_id: str | None) -> None:
        self.errors[exc.code] += 1
        if not isinstance(exc, InvalidRequest):
            log.info("request %s: %s: %s", request_id, exc.code, exc)
        else:
            log.warning("rejected request %s: %s", request_id, exc)
        try:
            query.reply_err(protocol.ErrorReply.from_exception(exc, request_id).encode())
        except (zenoh.ZError, ValueError) as err:
            log.warning("could not answer request %s: %s", request_id, err)
        finally:
            query.drop()


def request_id_of(payload: bytes) -> str | None:
    """Best-effort request id from a request that failed to decode, for the error reply."""
    try:
        import msgpack

        obj = msgpack.unpackb(payload[:65536], raw=False)
    except Exception:  # noqa: BLE001 - anything undecodable simply has no id
        return None
    rid = obj.get("request_id") if isinstance(obj, dict) else None
    return rid if isinstance(rid, str) and 0 < len(rid) <= 128 else None
