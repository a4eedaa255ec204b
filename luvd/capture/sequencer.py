"""One light cycle: a standard frame under white light and one UV frame per
exposure, verified, from every camera involved.

Nothing here sleeps to let things settle. Each step sends its command and
then reads frames until their statistics and timestamps show the command
took effect, bounded by ``settle_timeout_s`` (:mod:`.settling`); an exposure
has taken effect when the frame's brightness relative to the settled UV
frame matches the ratio measured at start-up (:mod:`.calibration`).

Speed comes from pipelining exposures: once UV has settled, the next
exposure is sent while the current one is still being exposed, so each UV
image costs one frame instead of the two or three a set-then-wait loop needs.
If a frame does not match what the pipeline predicted, the cycle falls back
to setting and confirming one exposure at a time.

Stillness is checked by bracketing: a white-first cycle ends with the lights
back on white and one *closing* frame that must show the scene of the std
frame. That covers every instant between the two, including the moment
when both lamps are dark during the switch-over, which no frame sees and so
no comparison of frames inside the cycle could cover. A cycle that keeps UV
on for a queued follow-up (``ordering = "alternate"``) cannot close that
way, which leaves the dark moments of its switch-overs unchecked.

Every UV series takes its first exposure at both ends, and the two frames
must agree. That proves the UV light was at full strength when the series
began (and, in passing, that the scene held still under UV).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from contextlib import aclosing
from dataclasses import dataclass, field
from typing import TypeVar

from luvd.capture import calibration
from luvd.capture.calibration import Calibration
from luvd.capture.feed import CameraFeed, ExposureChange
from luvd.capture.lighting import LightController
from luvd.capture.photometry import Look, glowing, motion, ratio
from luvd.capture.settling import Settling, frames
from luvd.config import CameraConfig, CaptureConfig
from luvd.errors import CameraUnavailable, LightingNotVerified, SceneMoved

log = logging.getLogger(__name__)

T = TypeVar("T")

#: Slack on top of the longest relay latency seen, for plug jitter.
LATENCY_MARGIN_S = 0.010


@dataclass
class CameraShot:
    """One camera's part of a pair."""

    camera: str
    std: Look
    uv: list[Look]
    exposures: list[tuple[float, float]]  # (exposure, gain) of each uv frame
    std_settings: tuple[float, float]
    white_ratio: float
    uv_ratio: float
    motion: float


@dataclass
class Cycle:
    """The outcome of one light cycle."""

    shots: dict[str, CameraShot]
    order: str
    t_request: float
    t_start: float
    t_std: float  # when every std frame was in hand
    t_uv: float  # when every UV frame was in hand
    t_end: float
    toggles: int
    pipelined: bool = True
    notes: list[str] = field(default_factory=list)


class Sequencer:
    """Runs light cycles on a rig's lights and camera feeds."""

    def __init__(
        self,
        lights: LightController,
        feeds: dict[str, CameraFeed],
        cameras: dict[str, CameraConfig],
        capture: CaptureConfig,
    ) -> None:
        self.lights = lights
        self.feeds = feeds
        self.cameras = cameras
        self.cfg = capture
        self.verify = capture.verify
        self.settling = Settling(feeds, cameras, capture.verify)
        self.calibration: dict[str, Calibration] = {}
        #: Longest time seen from a light command to the first frame fully
        #: under the new light (relay latency, LED ramp and up to one frame).
        #: Learned from transitions the camera can see (UV coming on, white
        #: going off) and used for the one it cannot: UV going off while white
        #: comes on.
        self.latency_bound = 0.0

    # ------------------------------------------------------------------ idle
    async def to_idle(self) -> None:
        """White on, UV off, std exposure: the state the live stream shows."""
        await self.lights.to_white()
        await asyncio.gather(*(self._set_std(name) for name in self.feeds if self.feeds[name].ok))

    async def _set_std(self, name: str) -> None:
        cam = self.cameras[name]
        feed = self.feeds[name]
        if feed.settings != (cam.std_exposure, cam.std_gain):
            await feed.set_exposure(cam.std_exposure, cam.std_gain)

    def is_white_frame(self, name: str, item: Look) -> bool:
        """Whether a frame may go out on the live stream: white-lit, std settings, settled."""
        cal = self.calibration.get(name)
        if cal is None or self.lights.state != "white":
            return False
        if item.t_start < max(self.lights.since, self.uv_free_from(), self.feeds[name].effective_since):
            return False
        return item.level >= self.verify.white_min_ratio * cal.white

    # ----------------------------------------------------------- calibration
    async def calibrate(self) -> None:
        """Measure every camera's levels and exposure ratios (:mod:`.calibration`), then go idle."""
        names = [n for n, f in self.feeds.items() if f.ok]
        if not names:
            raise CameraUnavailable("no camera is available to calibrate")
        try:
            measured, latency = await calibration.measure(self.lights, self.settling, names, self.cfg.settle_timeout_s)
        finally:
            await self.lights.safe()
        self.latency_bound = max(self.latency_bound, latency)
        await self.to_idle()
        for n, cal in measured.items():
            self.calibration[n] = cal
            self.feeds[n].delay_frames = cal.delay_frames
            calibration.report(n, cal, self.verify)

    def _learn_latency(self, t_cmd: float, looks: Sequence[Look]) -> None:
        for item in looks:
            self.latency_bound = max(self.latency_bound, item.t_start - t_cmd)

    def uv_free_from(self) -> float:
        """Frames starting from this time cannot hold light from UV we switched off."""
        off = self.lights.uv_off_at
        return 0.0 if off is None else off + self.latency_bound + LATENCY_MARGIN_S

    # --------------------------------------------------------------- capture
    async def capture(
        self,
        cameras: Sequence[str],
        *,
        t_request: float,
        deadline: float,
        keep_uv: Callable[[], bool] = lambda: False,
    ) -> Cycle:
        """Run one verified cycle.

        A white-first cycle closes back on white (see the module docstring)
        unless ``keep_uv()``, asked once the std frames are in, says a
        follow-up should find UV still on; the next cycle then runs UV-first.
        A caller that gets UV back must return to idle or run that cycle: UV
        is never left on without a cycle in progress.
        """
        missing = [c for c in cameras if not self.feeds[c].ok or c not in self.calibration]
        if missing:
            raise CameraUnavailable(f"camera(s) {', '.join(map(repr, missing))} unavailable")
        toggles0 = self.lights.toggles
        t_start = time.monotonic()
        uv_first = self.lights.state == "uv" and all(
            self.feeds[c].settings == self.settling.uv_setting(c, 0) for c in cameras
        )
        try:
            async with asyncio.timeout_at(_loop_time(deadline)):
                if uv_first:
                    shots, t_std, t_uv = await self._uv_then_white(cameras, t_request)
                else:
                    shots, t_std, t_uv = await self._white_then_uv(cameras, t_request, keep_uv)
        except BaseException:
            await self.lights.safe()
            raise
        return Cycle(
            shots=shots,
            order="uv_first" if uv_first else "white_first",
            t_request=t_request,
            t_start=t_start,
            t_std=t_std,
            t_uv=t_uv,
            t_end=time.monotonic(),
            toggles=self.lights.toggles - toggles0,
        )

    async def _white_then_uv(
        self, cameras: Sequence[str], t_request: float, keep_uv: Callable[[], bool]
    ) -> tuple[dict[str, CameraShot], float, float]:
        timeout = self.cfg.settle_timeout_s
        t_white = await self.lights.to_white()
        await asyncio.gather(*(self._set_std(c) for c in cameras))
        # Read the relays back while the std frames come in: a UV plug that
        # acknowledged "off" but kept its relay closed would add only a few
        # per cent to a white-lit picture, too little for the frames to show.
        stds = await self._read_back_during(
            asyncio.gather(*(self._settled_std(c, max(t_request, t_white), timeout) for c in cameras))
        )
        t_std = time.monotonic()
        close = not keep_uv()
        # Toggle and move to the first UV exposure together: the relay's
        # latency hides the exposure's.
        t_uv_cmd, changes = await asyncio.gather(
            self.lights.to_uv(),
            asyncio.gather(*(self.feeds[c].set_exposure(*self.settling.uv_setting(c, 0)) for c in cameras)),
        )
        series = await self._read_back_during(
            asyncio.gather(
                *(self._uv_series(c, t_uv_cmd, changes[i].t_effect, std=stds[i]) for i, c in enumerate(cameras))
            )
        )
        t_uv = time.monotonic()
        if close:
            t_white, _ = await asyncio.gather(
                self.lights.to_white(), asyncio.gather(*(self._set_std(c) for c in cameras))
            )
            closing = await self._read_back_during(
                asyncio.gather(*(self._closing(c, stds[i], series[i][0][0], t_white) for i, c in enumerate(cameras)))
            )
            series = [(uv, max(score, closing[i]), pipelined) for i, (uv, score, pipelined) in enumerate(series)]
        shots = {c: self._shot(c, stds[i], *series[i]) for i, c in enumerate(cameras)}
        return shots, t_std, t_uv

    async def _uv_then_white(
        self, cameras: Sequence[str], t_request: float
    ) -> tuple[dict[str, CameraShot], float, float]:
        timeout = self.cfg.settle_timeout_s
        # UV is on and every camera sits at the first UV exposure, settled.
        series = await asyncio.gather(
            *(self._uv_series(c, t_request, self.feeds[c].effective_since, std=None) for c in cameras)
        )
        t_uv = time.monotonic()
        t_white, _ = await asyncio.gather(
            self.lights.to_white(),
            asyncio.gather(*(self.feeds[c].set_exposure(*self.settling.std(c)) for c in cameras)),
        )
        stds = await self._read_back_during(asyncio.gather(*(self._settled_std(c, t_white, timeout) for c in cameras)))
        t_std = time.monotonic()
        shots = {c: self._shot(c, stds[i], *series[i]) for i, c in enumerate(cameras)}
        return shots, t_std, t_uv

    async def _read_back_during(self, frames: Awaitable[T]) -> T:
        """Wait for ``frames`` while every relay is read back; both must succeed.

        A plug that says "ok" but leaves its relay alone is caught here. Under
        white light that matters most: a UV lamp left glowing adds only a few
        per cent to the picture, too little for the frames to show. If both
        fail, the plug's word is the better reason.
        """
        readback = asyncio.create_task(self.lights.verify())
        try:
            result = await frames
        except BaseException as exc:
            if isinstance(exc, Exception):
                _raise_readback_failure(readback, exc)
            readback.cancel()
            raise
        await readback
        return result

    async def _settled_std(self, name: str, after: float, timeout: float) -> Look:
        """A white-lit std frame that started after ``after``, confirmed stable.

        When the camera has been idling under white, the frame before
        ``after`` confirms the first one after it, so this costs one frame.
        """
        feed = self.feeds[name]
        cal = self.calibration[name]
        tol = self.verify.settle_tolerance
        floor = self.verify.white_min_ratio * cal.white
        usable_from = max(self.lights.since, feed.effective_since, self.uv_free_from())
        after = max(after, usable_from)
        prev = feed.before(after)
        if prev is not None and (prev.t_start < usable_from or feed.settings != self.settling.std(name)):
            prev = None

        def failure(cur: Look) -> str:
            return (
                f"camera {name!r}: no stable white-lit frame within {timeout:.2f} s "
                f"(last level {cur.level:.1f}, calibrated white {cal.white:.1f})"
            )

        async with aclosing(frames(feed, after, timeout, failure)) as looks:
            async for cur in looks:
                if prev is not None and prev.level >= floor and abs(ratio(prev, cur) - 1.0) <= tol:
                    # The later of two agreeing frames: the earlier may still
                    # have caught the end of a lamp's ramp.
                    return cur
                prev = cur
        raise AssertionError("unreachable: frames() ends by raising")

    async def _uv_series(
        self, name: str, t_cmd: float, t_effect: float, *, std: Look | None
    ) -> tuple[list[Look], float, bool]:
        """Every UV exposure for one camera, pipelined, then the first again.

        The first exposure comes twice, once at each end of the series, and
        both frames must agree: that is the evidence the UV light was at full
        strength from the first of them on. A frame's brightness alone cannot
        tell: the frame before it may have caught fading white light rather
        than rising UV, and a relay that closes late then leaves the next
        frame only partly UV-lit.

        Returns the UV frames in configured order, the motion score, and
        whether the pipeline held (False: it fell back to one at a time).
        """
        feed = self.feeds[name]
        cal = self.calibration[name]
        settings = self.settling.uv_settings(name)
        timeout = self.cfg.settle_timeout_s
        tol = self.verify.settle_tolerance
        half = feed.period / 2

        # 1. The first frame that is UV-lit at the first exposure. After a std
        # frame, every frame in between is kept as a "bridge": those still fully
        # white-lit show whether the scene held still up to the switch.
        usable = max(t_cmd, t_effect - half)

        def failure(item: Look) -> str:
            return (
                f"camera {name!r}: no UV-lit frame within {timeout:.2f} s of switching UV on "
                f"(level {item.level:.1f}; calibrated UV {cal.uv:.1f}, dark {cal.dark:.1f})"
            )

        bridge: list[Look] = []
        async with aclosing(frames(feed, usable if std is None else std.t_start + half, timeout, failure)) as looks:
            async for first in looks:
                if first.t_start >= usable and self._uv_lit(name, first, 0, std):
                    break
                if std is not None:
                    bridge.append(first)

        # 2. Pipeline: each later exposure is sent one frame after the last,
        # and the first exposure again at the end. Sends are paced by the frame in progress, never by
        # frames read from memory: two sends within one frame would overwrite
        # each other.
        plan = [*range(1, len(settings)), 0]
        changes: list[ExposureChange] = []
        uv0_looks: list[Look] = [first]
        in_progress = feed.frame_start_at(time.monotonic())
        for idx in plan:
            if changes and feed.frame_start_at(time.monotonic()) < in_progress + half:
                await feed.next(after=in_progress - half, timeout=timeout)
            change = await feed.set_exposure(*settings[idx])
            changes.append(change)
            in_progress = feed.frame_start_at(change.t_sent)
        uv0_looks.append(await feed.next(after=first.t_start + half, timeout=timeout))
        # The frame after the first UV-lit one is the reference the other
        # exposures are checked against, on probation: the first exposure
        # again at the end must agree with it. It is not the frame published:
        # a frame reads as UV-lit with the UV on for a few per cent of it, so
        # the next one can start inside the LEDs' ramp. Every later frame
        # starts a whole frame after the relay closed.
        settled_uv0 = uv0_looks[1]
        results: dict[int, Look] = {0: settled_uv0}
        pipelined = True
        last_uv0: Look | None = None
        for ch, idx in zip(changes, plan):
            got = await feed.next(after=ch.t_effect - half, timeout=timeout)
            if abs(ratio(settled_uv0, got) / cal.uv_gain[idx] - 1.0) <= self.verify.exposure_tolerance:
                if idx == 0:
                    last_uv0 = got
                else:
                    results[idx] = got
            else:
                log.info(
                    "camera %r: frame at %.3f for exposure %s has ratio %.3f, expected %.3f (effect %.3f)",
                    name,
                    got.t_start,
                    settings[idx][0],
                    ratio(settled_uv0, got),
                    cal.uv_gain[idx],
                    ch.t_effect,
                )
                pipelined = False
                break
        if pipelined and last_uv0 is not None and abs(ratio(settled_uv0, last_uv0) - 1.0) <= tol:
            if std is not None:
                # The relay flipped before the settled frame began.
                self._learn_latency(t_cmd, [settled_uv0])
        else:
            # Either a frame came late, or the frame taken as settled was not:
            # the one before it was lit by fading white, not by UV, and UV came
            # on late. Start again from a reference that two frames agree on.
            pipelined = False
            settled_uv0, results, last_uv0 = await self._serial(name)
            if abs(ratio(settled_uv0, last_uv0) - 1.0) > tol:
                self._raise_if_moved(name, settled_uv0, last_uv0)
                raise LightingNotVerified(
                    f"camera {name!r}: UV light kept changing during the series (first exposure "
                    f"{settled_uv0.level:.1f}, then {last_uv0.level:.1f})"
                )
        results[0] = last_uv0
        # 3. Verify lighting and stillness.
        for idx, lk in results.items():
            if not self._uv_lit(name, lk, idx, std):
                raise LightingNotVerified(f"camera {name!r}: UV frame {idx} is not UV-lit (level {lk.level:.1f})")
        # Stillness, as far as this phase can tell (a closing frame, if one
        # follows, covers the rest): the first exposure again at the end
        # covers the UV phase, and the white-lit frames between the std frame
        # and the switch cover its start. Those may already hold some UV, so
        # the pixels that glow under UV are left out of that comparison. (The
        # first UV-lit frame is not compared: it may still hold fading white
        # light, which no exposure scaling models.)
        score = self._uv_motion(settled_uv0, last_uv0)
        if std is not None and bridge:
            glow = glowing(settled_uv0, std)
            for b in bridge:
                gain = ratio(std, b)
                if abs(gain - 1.0) <= tol or abs(gain - cal.white_gain[0]) <= self.verify.exposure_tolerance:
                    moved = motion(std, b, gain=gain, threshold=self.verify.motion_threshold, ignore=glow)
                    score = max(score, moved)
        if score > self.verify.motion_fraction:
            raise SceneMoved(f"camera {name!r}: {score:.1%} of the image changed during the capture")
        return [results[i] for i in range(len(settings))], score, pipelined

    def _raise_if_moved(self, name: str, a: Look, b: Look) -> None:
        """Before blaming the light for two UV frames that disagree: did the scene move?

        Paint that glows over a large area (a towel painted all over) makes a
        moving scene change the frame's overall brightness as much as a
        flickering lamp would; a lamp changes every pixel alike, a move changes
        some of them. Compared at their overall ratio, the pattern tells which.
        """
        score = self._uv_motion(a, b)
        if score > self.verify.motion_fraction:
            raise SceneMoved(f"camera {name!r}: {score:.1%} of the image changed during the UV series")

    def _uv_motion(self, a: Look, b: Look) -> float:
        """The share of pixels that changed between two UV frames, compared at their overall brightness ratio."""
        return motion(a, b, gain=ratio(a, b), threshold=self.verify.motion_threshold)

    async def _serial(self, name: str) -> tuple[Look, dict[int, Look], Look]:
        """Slow path: the whole series again, one exposure at a time.

        The first exposure is settled by two agreeing frames, every other one
        is set and confirmed against it, and then the first comes once more.
        Returns that reference, the frames by exposure index, and the last one.
        """
        feed = self.feeds[name]
        cal = self.calibration[name]
        settings = self.settling.uv_settings(name)
        half = feed.period / 2
        timeout = self.cfg.settle_timeout_s
        log.info("camera %r: exposure pipeline slipped; taking the series one exposure at a time", name)
        uv0 = await self.settling.settle_at(name, settings[0], time.monotonic(), timeout)
        results: dict[int, Look] = {0: uv0}
        for idx in [*range(1, len(settings)), 0]:
            ch = await feed.set_exposure(*settings[idx])
            deadline = time.monotonic() + timeout
            item = await feed.next(after=ch.t_effect - half, timeout=timeout)
            while abs(ratio(uv0, item) / cal.uv_gain[idx] - 1.0) > self.verify.exposure_tolerance:
                if time.monotonic() > deadline:
                    self._raise_if_moved(name, uv0, item)
                    raise LightingNotVerified(
                        f"camera {name!r}: UV exposure {settings[idx][0]} never matched its calibrated brightness"
                    )
                item = await feed.next(after=item.t_start + half, timeout=timeout)
            if idx == 0:
                return uv0, results, item
            results[idx] = item
        raise AssertionError("unreachable: the plan ends with the first exposure")

    async def _closing(self, name: str, std: Look, uv0: Look, t_white: float) -> float:
        """The motion score of the closing frame: the first white-lit one after ``t_white``.

        The frame may still hold fading UV (UV goes off just before white comes
        on), so the pixels that glow under UV are left out, of the brightness
        ratio as well as of the comparison. A frame counts as white-lit when it
        matches the std frame's brightness, or, if the scene changed so much
        that it cannot, when it is bright enough and agrees with the frame
        before it; and its glowing pixels match the rest, or the UV lamp is
        still on (its visible leak, uneven over the table, would pass for
        motion).
        """
        feed = self.feeds[name]
        cal = self.calibration[name]
        tol = self.verify.settle_tolerance
        half = feed.period / 2
        timeout = self.cfg.settle_timeout_s
        glow = glowing(uv0, std)
        lit_gain = self.verify.white_min_ratio * cal.white / max(std.level, 1e-6)

        def failure(item: Look) -> str:
            return (
                f"camera {name!r}: no white-lit closing frame within {timeout:.2f} s of switching white back on "
                f"(level {item.level:.1f}, std frame {std.level:.1f})"
            )

        prev: Look | None = None
        async with aclosing(frames(feed, max(t_white, feed.effective_since - half), timeout, failure)) as looks:
            async for item in looks:
                gain = ratio(std, item, ignore=glow)
                steady = prev is not None and gain >= lit_gain and abs(ratio(prev, item, ignore=glow) - 1.0) <= tol
                # UV still on (a slow UV relay) makes the paint brighter than the rest: wait until it is gone.
                # A scene that moved never matches again: after half the timeout, steady frames are judged.
                uv_gone = not glow.any() or abs(ratio(std, item, ignore=~glow) / max(gain, 1e-6) - 1.0) <= tol
                uv_steady = prev is not None and abs(ratio(prev, item, ignore=~glow) - 1.0) <= tol / 2
                late = item.t_start > t_white + timeout / 2
                if (abs(gain - 1.0) <= tol or steady) and (uv_gone or (uv_steady and late)):
                    score = motion(std, item, gain=gain, threshold=self.verify.motion_threshold, ignore=glow)
                    if score > self.verify.motion_fraction:
                        raise SceneMoved(
                            f"camera {name!r}: {score:.1%} of the image changed between the std frame "
                            "and the closing white frame"
                        )
                    return score
                prev = item
        raise AssertionError("unreachable: frames() ends by raising")

    def _uv_lit(self, name: str, item: Look, idx: int, std: Look | None) -> bool:
        cal = self.calibration[name]
        white_ref = (std.level if std is not None else cal.white) * cal.white_gain[idx]
        dark_ref = cal.dark * cal.white_gain[idx]
        return (
            item.level <= self.verify.uv_max_white_ratio * white_ref
            and item.level >= self.verify.uv_min_dark_ratio * dark_ref
        )

    def _shot(self, name: str, std: Look, uv: list[Look], score: float, pipelined: bool) -> CameraShot:
        cal = self.calibration[name]
        for idx, lk in enumerate(uv):
            if not self._uv_lit(name, lk, idx, std):
                raise LightingNotVerified(
                    f"camera {name!r}: UV frame {idx} is too bright next to the std frame (white light on?)"
                )
        return CameraShot(
            camera=name,
            std=std,
            uv=uv,
            exposures=self.settling.uv_settings(name),
            std_settings=self.settling.std(name),
            white_ratio=std.level / cal.white,
            uv_ratio=uv[0].level / (std.level * cal.white_gain[0]),
            motion=score,
        )


def _raise_readback_failure(readback: asyncio.Task[None], exc: Exception) -> None:
    """If the relay read-back has already failed, raise its error instead of ``exc``.

    A plug that says its relay is not where it was told is the better reason
    than the frames that followed from it, and an error left in a finished
    task would be logged as never retrieved.
    """
    if readback.done() and not readback.cancelled() and (failed := readback.exception()) is not None:
        raise failed from exc


def _loop_time(deadline: float) -> float:
    """Convert a ``time.monotonic()`` deadline to the event loop's clock."""
    loop = asyncio.get_running_loop()
    return loop.time() + (deadline - time.monotonic())
