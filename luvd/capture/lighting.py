"""The rig's lighting as one thing: white, UV or off, with UV kept safe.

UV at 365 nm is an eye and skin hazard, so the rules are enforced here and
nowhere else: UV is switched off on every error path; it never stays on
longer than ``max_uv_s`` (a timer of ours, and where the plug allows, a
countdown rule on the plug itself that works even if this process dies);
and white and UV are never asked to be on together.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Sequence
from typing import Literal

from luvd.errors import LightingNotVerified
from luvd.lights.base import Light

log = logging.getLogger(__name__)

Lighting = Literal["white", "uv", "off", "unknown"]


class LightController:
    """Switches every plug of a rig together and remembers what it did."""

    def __init__(self, uv: Sequence[Light], white: Sequence[Light], *, max_uv_s: float) -> None:
        self.uv_lights = list(uv)
        self.white_lights = list(white)
        self.max_uv_s = max_uv_s
        #: The bound that really applies: plugs count whole seconds (at least
        #: one), so their countdown can end before a fractional ``max_uv_s``.
        self.uv_limit_s = min(max_uv_s, max(1.0, math.floor(max_uv_s)))
        self.state: Lighting = "unknown"
        #: When the current lighting was commanded (monotonic).
        self.since = 0.0
        self.uv_on_since: float | None = None
        #: When UV was last told to go off. Under white light a lamp that is
        #: still glowing hardly changes the picture, so frames are trusted to
        #: be UV-free only from this time plus the longest relay latency seen.
        self.uv_off_at: float | None = None
        self.toggles = 0
        self._guard: asyncio.TimerHandle | None = None
        self._guard_task: asyncio.Task[None] | None = None
        self._lock = asyncio.Lock()

    @property
    def all(self) -> list[Light]:
        return [*self.uv_lights, *self.white_lights]

    def uv_budget_left(self, now: float | None = None) -> float:
        """Seconds of UV left before the bound; the full bound while UV is off."""
        if self.uv_on_since is None:
            return self.uv_limit_s
        return self.uv_limit_s - ((time.monotonic() if now is None else now) - self.uv_on_since)

    async def to_white(self) -> float:
        """UV off, then white on. Returns the monotonic time the last command went out."""
        return await self._switch("white")

    async def to_uv(self) -> float:
        """White off, UV on with the dead-man armed."""
        return await self._switch("uv")

    async def to_off(self) -> float:
        """Everything off: for measuring the dark level."""
        return await self._switch("off")

    async def _switch(self, target: Lighting) -> float:
        async with self._lock:
            if target == self.state:
                return self.since
            uv_on = target == "uv"
            white_on = target == "white"
            # Off first, on only once every "off" is confirmed: sent together,
            # the new lamp can switch on before the old one is off, and a
            # white plug that cannot be reached must not get UV switched on.
            going_on = self.uv_lights if uv_on else self.white_lights if white_on else []
            going_off = [light for light in self.all if light not in going_on]
            try:
                t_cmd = time.monotonic()
                await asyncio.gather(*(light.set(False) for light in going_off))
                if going_on:
                    t_cmd = time.monotonic()
                    if uv_on:
                        self._start_guard(t_cmd)
                    await asyncio.gather(
                        *(light.set(True, deadman_s=self.max_uv_s if uv_on else None) for light in going_on)
                    )
            except BaseException:
                self.state = "unknown"
                await self._uv_off_best_effort()
                raise
            self.toggles += 1
            if not uv_on:
                self._stop_guard()
                if self.state in ("uv", "unknown"):
                    self.uv_off_at = t_cmd
            self.state, self.since = target, t_cmd
            return t_cmd

    async def white_is_on(self) -> bool:
        """Whether any white relay reads back closed (its lamp may still lag it)."""
        return any(await asyncio.gather(*(light.state() for light in self.white_lights)))

    async def verify(self) -> None:
        """Read every relay back; raise if one is not where it was told to be.

        A plug that answers "ok" but leaves its relay alone is caught here,
        before its frames are even looked at.
        """
        want_uv = self.state == "uv"
        want_white = self.state == "white"
        states = await asyncio.gather(*(light.state() for light in self.all))
        for light, on in zip(self.all, states):
            want = want_uv if light.role == "uv" else want_white
            if on != want:
                raise LightingNotVerified(
                    f"plug {light.name!r} reports its relay {'on' if on else 'off'} "
                    f"but was told {'on' if want else 'off'}"
                )

    async def safe(self) -> None:
        """UV off, whatever else is going on. Never raises."""
        async with self._lock:
            await self._uv_off_best_effort()
            if self.state == "uv":
                self.state = "unknown"

    async def _uv_off_best_effort(self) -> None:
        self.uv_off_at = time.monotonic()
        results = await asyncio.gather(*(light.set(False) for light in self.uv_lights), return_exceptions=True)
        failed = [light.name for light, r in zip(self.uv_lights, results) if isinstance(r, BaseException)]
        if failed:
            log.error("could not switch UV plug(s) %s off; relying on their countdown rules", ", ".join(failed))
        else:
            self.uv_on_since = None
            self._stop_guard()

    def _start_guard(self, t_on: float) -> None:
        if self.uv_on_since is not None:
            return
        self.uv_on_since = t_on
        loop = asyncio.get_running_loop()
        self._guard = loop.call_at(loop.time() + self.max_uv_s, self._guard_fired)

    def _stop_guard(self) -> None:
        self.uv_on_since = None
        if self._guard is not None:
            self._guard.cancel()
            self._guard = None

    def _guard_fired(self) -> None:
        log.error("UV has been on for max_uv_s = %.1f s: forcing it off", self.max_uv_s)
        self._guard = None
        self._guard_task = asyncio.get_running_loop().create_task(self._force_off())

    async def _force_off(self) -> None:
        await self._uv_off_best_effort()
        if self.state == "uv":
            self.state = "unknown"
