"""A camera read continuously, with a short memory of what it saw.

One reader task per camera pulls every frame as soon as the driver has it.
That keeps driver queues empty (so "the next frame" is a fresh one), lets
the live stream and the sequencer share frames without racing for the
device, and turns a dead camera into a state (with reopening) rather than
an exception in whatever coroutine happened to be reading.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from luvd.cameras.base import Camera
from luvd.capture.photometry import Look, look
from luvd.errors import CameraUnavailable
from luvd.runtime.resource import AsyncResource

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ExposureChange:
    """When a setting was sent and the first frame start expected to carry it."""

    exposure: float
    gain: float
    t_sent: float
    t_effect: float


class CameraFeed(AsyncResource):
    """Owns one camera while the daemon runs."""

    def __init__(
        self,
        camera: Camera,
        *,
        history: int = 24,
        delay_frames: int = 2,
        reopen_backoff: tuple[float, float] = (0.2, 5.0),
    ) -> None:
        self.camera = camera
        self.name = camera.name
        self.delay_frames = delay_frames
        self._history: deque[Look] = deque(maxlen=history)
        self._cond = asyncio.Condition()
        self._task: asyncio.Task[None] | None = None
        self._backoff = reopen_backoff
        self.error: str | None = None
        self.settings: tuple[float, float] | None = None
        #: Frames starting at or after this carry ``settings`` (predicted).
        self.effective_since = 0.0
        self._white_balance: int | None = None
        self._listeners: list[Callable[[Look], None]] = []
        self.reopened = 0
        #: Frames that started before this came from before the last reopen,
        #: whose frame clock (and settings) the camera may have forgotten.
        self._clock_since = -math.inf

    @property
    def ok(self) -> bool:
        return self.error is None and self._task is not None and not self._task.done()

    @property
    def period(self) -> float:
        return self.camera.frame_period

    @property
    def latest(self) -> Look | None:
        return self._history[-1] if self._history else None

    def listen(self, fn: Callable[[Look], None]) -> None:
        """Call ``fn`` (on the event loop, cheaply) for every new frame."""
        self._listeners.append(fn)

    async def open(self) -> None:
        try:
            await self.camera.open()
        except CameraUnavailable as exc:
            self.error = str(exc)
            log.warning("%s; retrying in the background", exc)
        self._task = asyncio.create_task(self._read(), name=f"feed-{self.name}")

    async def close(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                pass
        await self.camera.close()

    async def _read(self) -> None:
        backoff = self._backoff[0]
        while True:
            if self.error is not None:
                await self._reopen()
                if self.error is not None:
                    await asyncio.sleep(backoff)  # retry pacing, not synchronisation
                    backoff = min(backoff * 2, self._backoff[1])
                    continue
                backoff = self._backoff[0]
            try:
                frame = await self.camera.next_frame(max(1.0, 10 * self.period))
            except CameraUnavailable as exc:
                self.error = str(exc)
                log.warning("%s", exc)
                async with self._cond:
                    self._cond.notify_all()
                continue
            item = look(frame)
            self._history.append(item)
            for fn in self._listeners:
                try:
                    fn(item)
                except Exception:
                    log.exception("camera %r: a frame listener failed", self.name)
            async with self._cond:
                self._cond.notify_all()

    async def _reopen(self) -> None:
        t_open = time.monotonic()
        try:
            await self.camera.close()
            await self.camera.open()
            # Re-apply what the camera may have forgotten; it can die again
            # meanwhile, which is one more failed attempt, not a dead reader.
            t_sent = None
            if self.settings is not None:
                t_sent = await self.camera.set_exposure(*self.settings)
            if self._white_balance is not None:
                await self.camera.set_white_balance(self._white_balance)
        except CameraUnavailable as exc:
            self.error = str(exc)
            return
        self._clock_since = t_open
        if t_sent is not None:
            # The frame clock restarted and no frame shows it yet: assume the
            # frame in progress started at t_sent, which errs late.
            self.effective_since = max(self.effective_since, t_sent + self.delay_frames * self.period)
        self.error = None
        self.reopened += 1
        log.info("camera %r reopened", self.name)

    async def set_exposure(self, exposure: float, gain: float) -> ExposureChange:
        t_sent = await self.camera.set_exposure(exposure, gain)
        self.settings = (exposure, gain)
        change = ExposureChange(exposure, gain, t_sent, self.frame_start_at(t_sent) + self.delay_frames * self.period)
        self.effective_since = change.t_effect - self.period / 2
        return change

    async def set_white_balance(self, kelvin: int | None) -> None:
        self._white_balance = kelvin
        await self.camera.set_white_balance(kelvin)

    def frame_start_at(self, t: float) -> float:
        """Start of the frame being exposed at ``t``, from the frame clock seen so far."""
        last = self.latest
        if last is None or last.t_start < self._clock_since:
            return t  # no clock to go by: err late, so nothing older is taken for newer
        n = math.floor((t - last.t_start) / self.period + 1e-6)
        return last.t_start + n * self.period

    def before(self, t: float) -> Look | None:
        """The last remembered frame that started before ``t``."""
        for item in reversed(self._history):
            if item.t_start < t:
                return item
        return None

    async def next(self, *, after: float, timeout: float) -> Look:
        """The earliest remembered or coming frame that started at or after ``after``."""
        deadline = time.monotonic() + timeout

        def found() -> Look | None:
            for item in self._history:
                if item.t_start >= after:
                    return item
            return None

        async with self._cond:
            while True:
                item = found()
                if item is not None:
                    return item
                if self.error is not None:
                    raise CameraUnavailable(f"camera {self.name!r}: {self.error}")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise CameraUnavailable(f"camera {self.name!r}: no fresh frame within {timeout:.2f} s")
                try:
                    await asyncio.wait_for(self._cond.wait(), remaining)
                except TimeoutError:
                    continue
