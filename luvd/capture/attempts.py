"""One batch of capture requests served: cycles tried until one verifies, then the replies.

A cycle that fails verification (lighting not as asked, a scene that moved,
a plug or camera that did not answer) is tried again within the batch's
deadline, up to ``capture.max_attempts``; a bug costs one pair, never the
daemon. A verified cycle gets every robot of the batch its own ``seq``, key
and reply at once, and goes to the outlets to be published.
"""

from __future__ import annotations

import asyncio
import logging
import time
import uuid
from collections import Counter
from collections.abc import Callable

from luvd import protocol
from luvd.capture.feed import CameraFeed
from luvd.capture.outlets import Outlets
from luvd.capture.scheduler import Ticket
from luvd.capture.sequencer import Cycle, Sequencer
from luvd.config import RigConfig
from luvd.errors import (
    CameraUnavailable,
    CaptureError,
    DeadlineExceeded,
    LightingNotVerified,
    LightsUnavailable,
    SceneMoved,
)

log = logging.getLogger(__name__)

#: Verification failures worth another attempt within the deadline.
RETRYABLE = (LightingNotVerified, SceneMoved, LightsUnavailable, CameraUnavailable)


class Attempts:
    """Serves batches on one sequencer; numbers the pairs from ``seq``."""

    def __init__(
        self,
        cfg: RigConfig,
        sequencer: Sequencer,
        feeds: dict[str, CameraFeed],
        outlets: Outlets,
        *,
        seq: int,
        keep_uv: Callable[[], bool],
    ) -> None:
        self.cfg = cfg
        self.rig = cfg.rig
        self.sequencer = sequencer
        self.feeds = feeds
        self.outlets = outlets
        #: The last ``seq`` given out.
        self.seq = seq
        self.keep_uv = keep_uv
        #: Every failed attempt, retried or not (the error replies count only the last).
        self.verification_failures: Counter[str] = Counter()
        self.last_cycle: Cycle | None = None

    async def serve(self, batch: list[Ticket], *, degraded: bool = False) -> None:
        """Cycles for ``batch`` until one verifies, the attempts run out, or its latest deadline passes."""
        cameras = sorted({c for t in batch for c in (t.request.cameras or self.cfg.cameras)})
        t_request = max(t.t_arrival for t in batch)
        last_exc: CaptureError | None = None
        for attempt in range(1, self.cfg.capture.max_attempts + 1):
            live = [t for t in batch if not t.done]
            if not live:
                return
            if degraded or not self.sequencer.calibration:
                last_exc = self.unavailable()
                break
            deadline = max(t.deadline for t in live)
            try:
                cycle = await self.sequencer.capture(
                    cameras, t_request=t_request, deadline=deadline, keep_uv=self.keep_uv
                )
            except TimeoutError:
                last_exc = None
                break
            except (asyncio.CancelledError, KeyboardInterrupt):
                raise
            except Exception as exc:
                if not isinstance(exc, RETRYABLE):
                    # A bug must cost one pair, not the daemon: nothing was
                    # published, so "not verified" is the honest answer.
                    log.exception("capture cycle failed unexpectedly")
                    last_exc = LightingNotVerified(
                        f"internal error during the cycle ({type(exc).__name__}); nothing was published"
                    )
                    break
                assert isinstance(exc, CaptureError)
                last_exc = exc
                if isinstance(exc, (LightingNotVerified, SceneMoved)):
                    self.verification_failures[exc.code] += 1
                for ticket in live:
                    ticket.last_error = exc
                log.info("attempt %d for %s: %s: %s", attempt, [t.robot for t in live], exc.code, exc)
                if isinstance(exc, (LightsUnavailable, CameraUnavailable)) and attempt > 1:
                    break
                continue
            self.last_cycle = cycle
            await self._deliver(live, cycle, attempt)
            return
        for ticket in batch:
            if last_exc is None:
                ticket.fail(DeadlineExceeded("the capture did not finish before the deadline"))
            else:
                ticket.fail(last_exc)

    def unavailable(self) -> CaptureError:
        """Why nothing can be captured now: a dead camera, or plugs that do not answer."""
        if any(not f.ok for f in self.feeds.values()):
            bad = [n for n, f in self.feeds.items() if not f.ok]
            return CameraUnavailable(f"camera(s) {', '.join(bad)} unavailable")
        return LightsUnavailable("the rig's plugs are not answering; see the daemon's status")

    async def _deliver(self, tickets: list[Ticket], cycle: Cycle, attempts: int) -> None:
        now = time.monotonic()
        seqs = []
        for ticket in tickets:
            self.seq += 1
            seq = self.seq
            seqs.append(seq)
            reply = protocol.CaptureReply(
                request_id=ticket.request.request_id,
                robot=ticket.robot,
                pair_id=uuid.uuid4().hex,
                seq=seq,
                key=protocol.pair_key(self.rig, ticket.robot, seq),
                cameras=sorted(cycle.shots),
                timings={
                    "queued_ms": 1e3 * (cycle.t_start - ticket.t_arrival),
                    "std_ms": 1e3 * (cycle.t_std - cycle.t_start),
                    "uv_ms": 1e3 * (cycle.t_uv - cycle.t_start),
                    "cycle_ms": 1e3 * (cycle.t_end - cycle.t_start),
                    "total_ms": 1e3 * (now - ticket.t_arrival),
                },
                attempts=attempts,
                coalesced=len(tickets),
            )
            ticket.outcome = reply
            ticket.resolve(reply)
        await self.outlets.put(tickets, cycle)
