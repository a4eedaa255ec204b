"""What the daemon says about itself, every status period, and the plug health it keeps between captures."""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter
from collections.abc import Callable, Sequence

from luvd import __version__, protocol
from luvd.capture.attempts import Attempts
from luvd.capture.feed import CameraFeed
from luvd.capture.lighting import LightController
from luvd.capture.outlets import STATUS_ROBOTS, Outlets
from luvd.capture.scheduler import Scheduler
from luvd.errors import LightsUnavailable
from luvd.lights.base import Light

log = logging.getLogger(__name__)

#: How often plugs are read back between captures.
WATCH_PERIOD_S = 1.0


def daemon_status(
    *,
    rig: str,
    state: protocol.StatusState,
    uptime_s: float,
    scheduler: Scheduler,
    lights: Sequence[Light],
    feeds: dict[str, CameraFeed],
    controller: LightController | None,
    errors: Counter[str],
    attempts: Attempts | None,
    outlets: Outlets | None,
    warnings: Sequence[str] = (),
) -> protocol.Status:
    """The daemon's :class:`~luvd.protocol.Status` from its parts; parts not yet made report as empty."""
    last = attempts.last_cycle if attempts is not None else None
    return protocol.Status(
        rig=rig,
        version=__version__,
        state=state,
        t=time.time(),
        uptime_s=uptime_s,
        queue=protocol.QueueStatus(length=len(scheduler), per_robot=scheduler.per_robot()),
        lights={
            light.name: protocol.LightStatus(
                role=light.role, on=light.wanted, reachable=light.reachable, deadman=light.supports_deadman
            )
            for light in lights
        },
        cameras={
            name: protocol.CameraStatus(ok=feed.ok, warnings=list(feed.camera.info.warnings))
            for name, feed in feeds.items()
        },
        uv_on=bool(controller and controller.uv_on_since is not None),
        pairs_published=outlets.published if outlets is not None else 0,
        errors=dict(errors),
        last_cycle_ms=None if last is None else 1e3 * (last.t_end - last.t_start),
        light_changes=controller.toggles if controller else 0,
        retention=outlets.outlet.status() if outlets is not None else None,
        pairs_per_robot=dict(outlets.pairs_per_robot.most_common(STATUS_ROBOTS)) if outlets is not None else {},
        verification_failures=dict(attempts.verification_failures) if attempts is not None else {},
        warnings=list(warnings),
    )


async def watch_lights(lights: Sequence[Light], capturing: Callable[[], bool]) -> None:
    """Between captures, read every plug back and restore a state a plug lost (a restart)."""
    while True:
        await asyncio.sleep(WATCH_PERIOD_S)  # polling period for plug health
        if capturing():
            continue
        for light in lights:
            if capturing():
                break
            try:
                await light.ensure()
            except LightsUnavailable as exc:
                log.debug("%s", exc)
