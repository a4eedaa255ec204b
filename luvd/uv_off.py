"""``luvd uv-off``: every UV plug of a rig switched off and read back, by a process of its own.

The daemon switches UV off on every way out it lives through, and each
UV-on arms the plug's own countdown for a crash. Between a crash and that
countdown, UV can stay on for up to ``max_uv_s``; systemd runs this as the
daemon unit's ``ExecStopPost``, after the daemon's process has gone however
it went, so the lamps go dark at once. Run by hand while a daemon captures,
it costs that cycle (its UV frames fail verification), never a bad pair.
"""

from __future__ import annotations

import asyncio
import logging

from .config import RigConfig
from .errors import LightsUnavailable
from .lights.kasa import KasaLight
from .rig import make_lights

log = logging.getLogger(__name__)


async def uv_off(rig: RigConfig) -> list[str]:
    """Switch every UV plug off and read each back. The plugs' names, or :class:`LightsUnavailable` naming each failure."""
    uv = [light for light in make_lights(rig) if light.role == "uv"]

    async def one(light: KasaLight) -> None:
        async with light:
            await light.set(False)
            if await light.state():
                raise LightsUnavailable(f"plug {light.name!r} at {light.where} still reports its relay on")

    results = await asyncio.gather(*(one(light) for light in uv), return_exceptions=True)
    failed = [f"{light.name}: {r}" for light, r in zip(uv, results, strict=True) if isinstance(r, BaseException)]
    for result in results:
        if isinstance(result, BaseException) and not isinstance(result, LightsUnavailable):
            raise result
    if failed:
        raise LightsUnavailable("could not switch UV off: " + "; ".join(failed) + " (their countdown rules still apply)")
    return [light.name for light in uv]
