"""``luvd uv-off``: every UV plug of a rig switched off and read back, by a process of its own.

The daemon switches UV off on every way out it lives through, and each
UV-on arms the plug's own countdown for a crash. systemd runs this as the
daemon unit's ``ExecStopPost``, after the daemon's process has gone however
it went (stopped, crashed, killed by the watchdog, or failed to start), so
UV goes dark at once: before the countdown fires when ``max_uv_s`` is long,
and at all for a plug that refuses countdown rules. Run by hand while a
daemon captures, it costs that cycle (its UV frames fail verification),
never a bad pair.

A countdown rule the dead daemon armed stays on the plug: it can only
switch the lamp off, and the next daemon clears it at start-up.
"""

from __future__ import annotations

import asyncio
import logging

from luvd.capture.drivers import make_lights
from luvd.config import RigConfig
from luvd.errors import LightsUnavailable
from luvd.lights.base import Light

log = logging.getLogger(__name__)

#: The whole command's bound, under the daemon unit's ``TimeoutStopSec``
#: (30 s), so that systemd hears which plug failed instead of killing us.
DEADLINE_S = 20.0


async def uv_off(rig: RigConfig, *, deadline_s: float = DEADLINE_S) -> list[str]:
    """Switch every UV plug off and read each back, all within ``deadline_s``.

    Returns the plugs' names; raises :class:`LightsUnavailable` naming every
    plug that failed, after the others have been switched off.
    """
    uv = [light for light in make_lights(rig) if light.role == "uv"]

    async def one(light: Light) -> None:
        try:
            await light.set(False)  # connects on first use
            if await light.state():
                raise LightsUnavailable(f"plug at {light.where} still reports its relay on")
        finally:
            await light.close()

    tasks = [asyncio.create_task(one(light), name=f"uv-off-{light.name}") for light in uv]
    _, late = await asyncio.wait(tasks, timeout=deadline_s) if tasks else (set(), set())
    for task in late:
        task.cancel()
    await asyncio.gather(*late, return_exceptions=True)
    failed, done = [], []
    for light, task in zip(uv, tasks, strict=True):
        if task in late:
            failed.append(f"{light.name}: no answer within {deadline_s:g} s")
        elif (exc := task.exception()) is not None:
            if not isinstance(exc, LightsUnavailable):
                log.error("UV plug %r: unexpected failure", light.name, exc_info=exc)
            failed.append(f"{light.name}: {exc}")
        else:
            done.append(light.name)
    if failed:
        raise LightsUnavailable(
            "could not switch UV off: "
            + "; ".join(failed)
            + (f" (off: {', '.join(done)})" if done else "")
            + ". A countdown rule the daemon armed, on a plug that takes them, still ends UV within max_uv_s"
        )
    return done
