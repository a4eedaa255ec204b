"""The simulated camera: a sensor clock looking at the simulated world.

It behaves the way the real parts that make stale frames behave:

- frames start on a fixed clock at ``fps``; each integrates the lamps' output
  over its own exposure window, so a frame that straddles a relay flip or an
  LED ramp is partially lit;
- a new exposure applies only from ``exposure_delay_frames`` frames after the
  frame in progress when it was set;
- finished frames queue in ``buffer_frames`` buffers and, as in V4L2, new
  frames are dropped while the queue is full, so a reader that pauses gets
  old frames first.

Pixels are rendered only when a frame is read: what the sensor saw is fixed
at capture time (lamp integrals, settings, scene), so deferring the
arithmetic changes nothing but the CPU bill.
"""

from __future__ import annotations

import asyncio
import bisect
import logging
import math
import random
import threading
import time
from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from luvd import scenes
from luvd.cameras.base import Camera, Frame
from luvd.config import CameraConfig, RigConfig
from luvd.errors import CameraUnavailable
from luvd.sim.world import LampReader, SceneReader, camera_fault_file, light_lamp, rig_world_dir

log = logging.getLogger(__name__)

#: Exposure values are percent of the frame period (as on a ZED camera) and
#: gain 20 is the sensor's nominal gain; both map to linear factors here.
EXPOSURE_FULL = 100.0
GAIN_NOMINAL = 20.0


@dataclass(frozen=True, slots=True)
class _Shot:
    """What the sensor saw for one frame, before any pixel is computed."""

    index: int
    t_start: float
    t_end: float
    exposure: float  # linear factor
    gain: float  # linear factor
    white: float
    uv: float
    scene: tuple[str, int, bool, int, int]  # task, seed, painted, dx, dy


class SimCamera(Camera):
    """A simulated camera driven by the lamp files in a world directory."""

    @classmethod
    def for_rig(cls, name: str, rig: RigConfig) -> SimCamera:
        """Camera ``name`` of ``rig``, lit by the rig's simulated plugs: the ``sim`` entry of the driver table."""
        world = rig_world_dir(rig)
        lamps = {
            role: [light_lamp(world, light) for light in rig.lights_with_role(role).values()]
            for role in ("uv", "white")
        }
        return cls(name, rig.cameras[name], world_dir=world, uv_lamps=lamps["uv"], white_lamps=lamps["white"])

    def __init__(
        self,
        name: str,
        config: CameraConfig,
        *,
        world_dir: Path,
        uv_lamps: list[Path],
        white_lamps: list[Path],
    ) -> None:
        super().__init__(name, config.fps)
        self.config = config
        self.sim = config.sim
        self.world_dir = world_dir
        self._uv = [LampReader(p) for p in uv_lamps]
        self._white = [LampReader(p) for p in white_lamps]
        self._scene_reader = SceneReader(world_dir)
        self._fault = camera_fault_file(world_dir, name)
        self._cond = threading.Condition()
        self._queue: deque[_Shot] = deque()
        #: When the reader took frames lately: a late sensor thread needs it
        #: to tell which buffers were still full when a frame ended.
        self._pops: deque[float] = deque(maxlen=64)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._dead: str | None = None
        self._t0 = 0.0
        # (first frame index it applies to, exposure factor, gain factor)
        self._settings: list[tuple[int, float, float]] = [(0, 1.0, 1.0)]
        self._rng = np.random.default_rng(self.sim.seed)
        self._motion_rng = random.Random(self.sim.seed ^ 0x5EED)
        self._shift = (0, 0)
        self._pending_shift: float | None = None
        self._uv_on_seen: set[float] = set()
        #: The scene on the table as of the last frame: a move announced for
        #: later leaves it there until then.
        self._scene_now: tuple[str, int, bool] = (config.sim.task, config.sim.seed, config.sim.painted)
        self.dropped = 0
        # Generating a scene costs tens of ms; a robot revisits few of them.
        self._scene = lru_cache(maxsize=8)(self._generate)

    # -- lifecycle -----------------------------------------------------------
    async def open(self) -> None:
        if self._thread is not None:
            if self._dead is None:
                return
            await self.close()  # a dead device must be released before it can be opened again
        if self._fault.exists():
            raise CameraUnavailable(f"camera {self.name!r}: simulated device is unplugged ({self._fault})")
        # Closing and reopening keeps the controls (as V4L2 does); a device
        # that was unplugged powers up with its defaults.
        if self._dead is not None:
            self._settings = [(0, 1.0, 1.0)]
        self._stop.clear()
        self._dead = None
        self._queue.clear()
        self._pops.clear()
        self._t0 = time.monotonic()
        self._settings = [(0, self._settings[-1][1], self._settings[-1][2])]
        self._thread = threading.Thread(target=self._run, name=f"simcam-{self.name}", daemon=True)
        self._thread.start()

    async def close(self) -> None:
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stop.set()
        with self._cond:
            self._queue.clear()  # the driver's buffers go with the device
            self._cond.notify_all()
        await asyncio.to_thread(thread.join, 2.0)

    # -- settings ------------------------------------------------------------
    def _frame_at(self, t: float) -> int:
        return math.floor((t - self._t0) * self.fps)

    async def set_exposure(self, exposure: float, gain: float) -> float:
        now = time.monotonic()
        first = self._frame_at(now) + self.config.exposure_delay_frames
        factor = min(max(exposure, 0.0), EXPOSURE_FULL) / EXPOSURE_FULL
        with self._cond:
            self._settings = [s for s in self._settings if s[0] < first][-4:]
            self._settings.append((first, factor, gain / GAIN_NOMINAL))
        return now

    async def set_white_balance(self, kelvin: int | None) -> None:
        # The simulated sensor has a fixed white balance: nothing to hold.
        return None

    def _settings_for(self, index: int) -> tuple[float, float]:
        chosen = self._settings[0]
        for s in self._settings:
            if s[0] <= index:
                chosen = s
        return chosen[1], chosen[2]

    # -- frames --------------------------------------------------------------
    async def next_frame(self, timeout: float) -> Frame:
        return await asyncio.to_thread(self._next_blocking, timeout)

    def _next_blocking(self, timeout: float) -> Frame:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if self._thread is None:
                    raise CameraUnavailable(f"camera {self.name!r} is not open")
                if self._queue:
                    break
                if self._dead is not None:
                    raise CameraUnavailable(f"camera {self.name!r}: {self._dead}")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise CameraUnavailable(f"camera {self.name!r}: no frame within {timeout:.2f} s")
                self._cond.wait(remaining)
            shot = self._queue.popleft()
            self._pops.append(time.monotonic())
        return Frame(self._render(shot), shot.t_start, shot.t_end, shot.index)

    def _render(self, shot: _Shot) -> np.ndarray:
        task, seed, painted, dx, dy = shot.scene
        scene = self._scene(task, seed, painted)
        if dx or dy:
            scene = scene.shifted(dx, dy)
        return scenes.render(
            scene,
            white=shot.white,
            uv=shot.uv,
            ambient=self.sim.ambient,
            exposure=shot.exposure,
            gain=shot.gain,
            noise=self.sim.noise,
            rng=self._rng,
        )

    def _generate(self, task: str, seed: int, painted: bool) -> scenes.Scene:
        return scenes.generate_scene(task, seed, self.config.width, self.config.height, painted=painted)

    def _run(self) -> None:
        period = self.frame_period
        index = max(self._frame_at(time.monotonic()), 0)
        while not self._stop.is_set():
            delay = self._t0 + (index + 1) * period - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return
            if self._fault.exists():
                with self._cond:
                    self._dead = f"simulated device unplugged ({self._fault.name})"
                    self._cond.notify_all()
                return
            # Usually one frame has just ended; more if this thread was held up.
            index = self._deliver(index, max(self._frame_at(time.monotonic()), index + 1))

    def _deliver(self, first: int, stop: int) -> int:
        """Queue frames ``first`` to ``stop - 1``, all of which have ended; return ``stop``.

        The sensor keeps its clock even when this thread (or the whole
        process) is held up, so each frame is judged as V4L2 would have at
        the moment it ended: it gets a buffer if one was free then (frames
        the reader has taken since were still queued at that moment), and is
        lost otherwise. A late thread thus delivers the frames it missed,
        oldest first, never more than the buffers could hold.
        """
        period = self.frame_period
        with self._cond:
            queued = len(self._queue)
            pops = list(self._pops)
        keep: list[int] = []
        for i in range(first, stop):
            t_end = self._t0 + (i + 1) * period
            taken_later = len(pops) - bisect.bisect_right(pops, t_end)
            if queued + len(keep) + taken_later < self.sim.buffer_frames:
                keep.append(i)
            elif taken_later == 0:
                break  # no buffer frees up after this: the rest are lost too
        shots = [self._expose(i, self._t0 + i * period, self._t0 + (i + 1) * period) for i in keep]
        with self._cond:
            self._queue.extend(shots)
            self.dropped += (stop - first) - len(shots)  # V4L2: no free buffer, the frame is lost
            if shots:
                self._cond.notify_all()
        return stop

    def _expose(self, index: int, t_start: float, t_end: float) -> _Shot:
        exposure, gain = self._settings_for(index)
        t_close = t_start + exposure * (t_end - t_start)
        white = _mean(self._white, t_start, t_close)
        uv = _mean(self._uv, t_start, t_close)
        self._maybe_move(t_start, t_end)
        state = self._scene_reader.state()
        if state is not None and state.t <= t_start + (t_close - t_start) / 2:
            task = state.task or self.sim.task
            painted = self.sim.painted if state.painted is None else state.painted
            self._scene_now = (task, state.seed, painted)
        task, seed, painted = self._scene_now
        scene_key = (task, seed, painted, *self._shift)
        return _Shot(index, t_start, t_end, exposure, gain, white, uv, scene_key)

    def _maybe_move(self, t_start: float, t_end: float) -> None:
        """Now and then, nudge the scene while UV is on: motion mid-capture."""
        if self.sim.motion_during_capture <= 0:
            return
        for lamp in self._uv:
            for tr in lamp.state().transitions:
                if tr.on and tr.t not in self._uv_on_seen and tr.t <= t_end:
                    self._uv_on_seen.add(tr.t)
                    if self._motion_rng.random() < self.sim.motion_during_capture:
                        self._pending_shift = tr.t + self._motion_rng.uniform(0.0, 0.2)
        if self._pending_shift is not None and self._pending_shift <= t_start:
            self._pending_shift = None
            dx, dy = self._shift
            self._shift = (dx + self._motion_rng.choice((-6, 6)), dy + self._motion_rng.choice((-4, 4)))


def _mean(lamps: list[LampReader], start: float, end: float) -> float:
    if not lamps:
        return 0.0
    return sum(lamp.state().mean_output(start, end) for lamp in lamps) / len(lamps)
