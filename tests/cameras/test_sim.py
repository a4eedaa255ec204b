"""The simulated camera against the simulated world's lamp and scene files.

Lamps are driven by writing their files directly with :class:`LampWriter`,
the same files a simulated plug writes. Frame times are compared with the
camera's own frame clock (``t_start`` of a frame already read), never with
how long a read took, so the tests hold on a busy machine.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from luvd import scenes
from luvd.cameras.base import Frame
from luvd.config.cameras import CameraConfig, SimCameraConfig
from luvd.errors import CameraUnavailable
from luvd.sim.camera import SimCamera
from luvd.sim.world import LampWriter, camera_fault_file, lamp_file, move_scene

FPS = 50.0
PERIOD = 1.0 / FPS
WIDTH, HEIGHT = 320, 180
RAMP_S = 0.01
TAU = RAMP_S / math.log(20.0)  # the LEDs' first-order time constant
#: Long enough after a flip for the LEDs to have settled completely.
SETTLED = 15 * TAU


@dataclass
class Rig:
    world: Path
    white: LampWriter
    uv: LampWriter

    def camera(self, name: str, exposure_delay_frames: int = 2, **sim: object) -> SimCamera:
        cfg = CameraConfig(
            driver="sim",
            width=WIDTH,
            height=HEIGHT,
            fps=FPS,
            exposure_delay_frames=exposure_delay_frames,
            sim=SimCameraConfig(**sim),
        )
        return SimCamera(name, cfg, world_dir=self.world, uv_lamps=[self.uv.path], white_lamps=[self.white.path])


@pytest.fixture
def rig(tmp_path: Path) -> Rig:
    world = tmp_path / "world"
    return Rig(
        world,
        LampWriter(lamp_file(world, "127.0.0.1", 9901), ramp_s=RAMP_S),
        LampWriter(lamp_file(world, "127.0.0.1", 9902), ramp_s=RAMP_S),
    )


def level(frame: Frame) -> float:
    return float(frame.image.mean())


def gain_between(a: Frame, b: Frame) -> float:
    """Brightness of ``b`` relative to ``a``, over pixels clear of clipping in both."""
    fa, fb = a.image.astype(np.float64), b.image.astype(np.float64)
    ok = (fa > 20) & (fa < 245) & (fb < 245)
    return float(fb[ok].sum() / fa[ok].sum())


def paint_mask(cam: SimCamera) -> np.ndarray:
    sc = scenes.generate_scene(cam.sim.task, cam.sim.seed, WIDTH, HEIGHT)
    mask = np.zeros((HEIGHT, WIDTH), bool)
    for m in sc.masks.values():
        mask |= m
    assert mask.sum() > 100, "the test scene should have paint on it"
    return mask


def clean_render(seed: int) -> np.ndarray:
    """What a fully white-lit frame of scene ``seed`` looks like without noise."""
    sc = scenes.generate_scene("mixed", seed, WIDTH, HEIGHT)
    return scenes.render(
        sc, white=1.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=0.0, rng=np.random.default_rng(0)
    ).astype(np.float64)


def mad(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.float64) - b.astype(np.float64)).mean())


async def frames_until(cam: SimCamera, t: float) -> list[Frame]:
    """Read frames until one starts at or after ``t``; return all of them."""
    out = [await cam.next_frame(1.0)]
    while out[-1].t_start < t:
        out.append(await cam.next_frame(1.0))
    return out


# --------------------------------------------------------------------------- clock


async def test_frames_come_on_a_regular_clock(rig: Rig) -> None:
    async with rig.camera("clock") as cam:
        frames, received = [], []
        for _ in range(12):
            frames.append(await cam.next_frame(1.0))
            received.append(time.monotonic())
    for f, r in zip(frames, received):
        assert f.t_end == pytest.approx(f.t_start + PERIOD, abs=1e-6)
        assert r >= f.t_end  # no frame can be read before its exposure is over
    steps = list(itertools.pairwise(frames))
    assert all(b.index > a.index for a, b in steps)
    for a, b in steps:
        # A regular grid: the spacing is one period per index step.
        assert b.t_start - a.t_start == pytest.approx((b.index - a.index) * PERIOD, abs=1e-3)
    assert sum(b.index - a.index == 1 for a, b in steps) >= len(steps) - 2
    # Frames are handed out as they are done, not bunched up behind the clock.
    assert received[-1] - frames[-1].t_end < 0.25


# --------------------------------------------------------------------------- lamps


async def test_lighting_white_uv_and_dark(rig: Rig) -> None:
    async with rig.camera("lamps") as cam:
        paint = paint_mask(cam)
        rig.white.record(time.monotonic() - 1.0, True)
        white = await cam.grab(after=time.monotonic(), timeout=1.0)

        t = time.monotonic()
        rig.white.record(t, False)
        rig.uv.record(t, True)
        uv = await cam.grab(after=t + SETTLED, timeout=1.0)

        t = time.monotonic()
        rig.uv.record(t, False)
        dark = await cam.grab(after=t + SETTLED, timeout=1.0)

    assert 80 <= level(white) <= 160
    assert level(uv) < 0.45 * level(white)  # the towel is painted all over and glows ...
    assert uv.image[~paint].mean() < 0.2 * white.image[~paint].mean()  # ... but nothing else does
    glow = uv.image.max(axis=2)
    assert glow[paint].mean() > 80  # the paint glows (dimly on a dark towel) ...
    assert glow[~paint].mean() < 40  # ... and the rest stays dim
    assert level(dark) < 8
    assert level(dark) < 0.5 * level(uv)


async def test_a_flip_mid_frame_lights_that_frame_partly(rig: Rig) -> None:
    async with rig.camera("flip") as cam:
        for _attempt in range(3):
            dark_ref = await cam.next_frame(1.0)
            # Schedule the flip half-way through a frame a few frames from now.
            ahead = math.ceil((time.monotonic() + 5 * PERIOD - dark_ref.t_start) / PERIOD)
            t_flip = dark_ref.t_start + (ahead + 0.5) * PERIOD
            assert rig.white.record(t_flip, True) == t_flip
            assert time.monotonic() < t_flip  # still in the future once written
            frames = await frames_until(cam, t_flip + 4 * PERIOD)
            indices = [f.index for f in frames]
            if dark_ref.index + ahead in indices:
                break
            # A loaded machine made the driver drop that very frame (its queue
            # was full): switch off, let it go dark, and flip again.
            assert indices != list(range(indices[0], indices[0] + len(indices))), "no frame dropped, none straddles"
            t_off = rig.white.record(time.monotonic(), False)
            await frames_until(cam, t_off + 3 * PERIOD)
        else:
            pytest.fail("the frame straddling the flip was dropped three times")

    lit = level(frames[-1])
    dark = level(dark_ref)
    assert lit - dark > 60
    before = [f for f in frames if f.t_end <= t_flip]
    straddling = [f for f in frames if f.t_start < t_flip < f.t_end]
    after = [f for f in frames if f.t_start >= t_flip]
    assert len(before) >= 3 and len(straddling) == 1 and len(after) >= 3
    for f in before:
        assert level(f) == pytest.approx(dark, abs=1.5)
    (mid,) = straddling
    # The LEDs are on for the rest of that frame, less their rise time.
    lit_for = mid.t_end - t_flip
    expected = (lit_for - TAU * (1 - math.exp(-lit_for / TAU))) / PERIOD
    fraction = (level(mid) - dark) / (lit - dark)
    assert 0.1 < fraction < 0.9
    assert fraction == pytest.approx(expected, abs=0.1)
    for f in after:
        assert level(f) == pytest.approx(lit, rel=0.03)


# --------------------------------------------------------------------------- exposure


@pytest.mark.parametrize("delay", [1, 3])
async def test_exposure_applies_after_the_configured_delay(rig: Rig, delay: int) -> None:
    rig.white.record(time.monotonic() - 1.0, True)
    async with rig.camera(f"delay{delay}", exposure_delay_frames=delay) as cam:
        base = await cam.grab(after=time.monotonic(), timeout=1.0)
        s = await cam.set_exposure(50.0, 20.0)
        frames = [base, *await frames_until(cam, s + (delay + 3) * PERIOD)]

    in_progress = base.t_start + math.floor((s - base.t_start) / PERIOD) * PERIOD
    t_effect = in_progress + delay * PERIOD
    starts = [f.t_start for f in frames]
    # The frames either side of the change were both read.
    assert any(abs(t - t_effect) < 1e-3 for t in starts)
    assert any(abs(t - (t_effect - PERIOD)) < 1e-3 for t in starts)
    for f in frames:
        g = gain_between(base, f)
        if f.t_start < t_effect - PERIOD / 2:
            assert g == pytest.approx(1.0, abs=0.03), f"frame at {f.t_start - t_effect:+.3f} s changed early"
        else:
            assert g == pytest.approx(0.5, abs=0.03), f"frame at {f.t_start - t_effect:+.3f} s did not change"


async def test_exposure_and_gain_are_linear(rig: Rig) -> None:
    rig.white.record(time.monotonic() - 1.0, True)
    async with rig.camera("linear") as cam:
        delay = cam.config.exposure_delay_frames
        base = await cam.grab(after=time.monotonic(), timeout=1.0)
        for exposure, gain, expected in [(50.0, 20.0, 0.5), (25.0, 20.0, 0.25), (100.0, 10.0, 0.5), (50.0, 10.0, 0.25)]:
            s = await cam.set_exposure(exposure, gain)
            frame = await cam.grab(after=s + delay * PERIOD, timeout=1.0)
            assert gain_between(base, frame) == pytest.approx(expected, rel=0.05), (exposure, gain)


# --------------------------------------------------------------------------- buffering


async def test_a_paused_reader_gets_old_frames_first(rig: Rig) -> None:
    async with rig.camera("buffers", buffer_frames=4) as cam:
        last = await cam.grab(after=time.monotonic(), timeout=1.0)
        dropped = cam.dropped
        # Not reading for a while is the point of this test, not a way to wait.
        await asyncio.sleep(0.5)
        t_read = time.monotonic()
        stale = [await cam.next_frame(1.0) for _ in range(4)]
        fresh = await cam.next_frame(1.0)
        lost = cam.dropped - dropped

        # The queued frames are the ones that followed the last frame read,
        # exposed when the pause began ...
        indices = [last.index] + [f.index for f in stale]
        assert indices == sorted(set(indices))
        assert stale[0].t_start < last.t_start + 5 * PERIOD
        for f in stale:
            assert f.t_start < t_read - 0.35
        # ... then comes one exposed about when a buffer freed up (a late
        # sensor thread may deliver the one in progress just before).
        assert fresh.t_start > t_read - 3 * PERIOD
        assert lost >= 0.5 * FPS - 8
        # Every frame was either queued or counted as dropped (a few may have
        # been dropped before ``dropped`` was read, if this reader was late).
        missing = fresh.index - last.index - 1 - len(stale)
        assert 0 <= missing - lost <= cam.sim.buffer_frames

        # grab() skips whatever is stale.
        await asyncio.sleep(0.3)
        t = time.monotonic()
        frame = await cam.grab(after=t, timeout=1.0)
        assert t <= frame.t_start < t + 0.2


async def test_a_stalled_sensor_thread_still_delivers_the_frames_it_missed(rig: Rig) -> None:
    async with rig.camera("stall", buffer_frames=4) as cam:
        last = await cam.grab(after=time.monotonic(), timeout=1.0)
        dropped = cam.dropped
        # Hold the driver's lock as a stalled process would: the sensor's
        # clock runs on, its thread cannot hand frames over.
        with cam._cond:
            time.sleep(0.3)  # noqa: ASYNC251 - holding the camera's lock is the point
        t_read = time.monotonic()
        frames = [await cam.next_frame(1.0) for _ in range(5)]
        lost = cam.dropped - dropped
    indices = [last.index] + [f.index for f in frames]
    assert indices == sorted(set(indices))
    for f in frames[:4]:
        assert f.t_end < t_read - 0.15  # taken early in the stall, delivered late
    assert frames[4].t_start > t_read - 3 * PERIOD
    assert lost >= 0.3 * FPS - 8
    missing = frames[4].index - last.index - 1 - 4
    assert 0 <= missing - lost <= cam.sim.buffer_frames  # all frames queued or counted


# --------------------------------------------------------------------------- scene


async def test_frames_show_the_scene_on_the_table_when_they_were_taken(rig: Rig) -> None:
    rig.white.record(time.monotonic() - 1.0, True)
    seed0 = clean_render(0)
    async with rig.camera("scene", seed=0) as cam:
        a = await cam.grab(after=time.monotonic(), timeout=1.0)
        b = await cam.next_frame(1.0)
        t = time.monotonic()
        move_scene(rig.world, 7, t=t)
        moved = await cam.grab(after=t, timeout=1.0)
        # And a move announced for a moment a few frames ahead.
        t_later = moved.t_start + 3.5 * PERIOD
        move_scene(rig.world, 9, t=t_later)
        frames = await frames_until(cam, t_later + 2 * PERIOD)

    assert mad(a.image, b.image) < 4  # sensor noise only
    assert mad(a.image, seed0) < 3
    assert mad(moved.image, b.image) > 15
    assert mad(moved.image, clean_render(7)) < 3
    seed7, seed9 = clean_render(7), clean_render(9)
    for f in frames:
        why = f"frame at {f.t_start - t_later:+.3f} s: {mad(f.image, seed7):.1f} off 7, {mad(f.image, seed9):.1f} off 9"
        if f.t_end <= t_later:
            assert mad(f.image, seed7) < 3, why
        elif f.t_start >= t_later:
            assert mad(f.image, seed9) < 3, why
    assert frames[-1].t_start >= t_later


# --------------------------------------------------------------------------- faults and lifecycle


async def test_an_unplugged_camera_fails_fast_and_comes_back(rig: Rig) -> None:
    cam = rig.camera("faulty")
    fault = camera_fault_file(rig.world, "faulty")
    await cam.open()
    try:
        await cam.next_frame(1.0)
        fault.touch()
        t = time.monotonic()
        delivered = 0
        with pytest.raises(CameraUnavailable):
            for _ in range(20):
                await cam.next_frame(1.0)
                delivered += 1
        assert time.monotonic() - t < 0.5  # well before the read timeout
        assert delivered <= cam.sim.buffer_frames + 1
        # Neither reopening the dead device nor opening it afresh works while unplugged.
        with pytest.raises(CameraUnavailable):
            await cam.open()
        await cam.close()
        with pytest.raises(CameraUnavailable):
            await cam.open()

        fault.unlink()
        await cam.open()
        t = time.monotonic()
        frame = await cam.grab(after=t, timeout=1.0)
        assert frame.t_start >= t
    finally:
        await cam.close()


async def test_an_unplugged_camera_forgets_its_settings(rig: Rig) -> None:
    rig.white.record(time.monotonic() - 1.0, True)
    cam = rig.camera("replug")
    fault = camera_fault_file(rig.world, "replug")
    async with cam:
        nominal = await cam.grab(after=time.monotonic(), timeout=1.0)
        s = await cam.set_exposure(50.0, 20.0)
        half = await cam.grab(after=s + cam.config.exposure_delay_frames * PERIOD, timeout=1.0)
        assert gain_between(nominal, half) == pytest.approx(0.5, abs=0.03)
        # Closing and opening keeps the controls, as V4L2 does ...
        await cam.close()
        await cam.open()
        assert gain_between(nominal, await cam.next_frame(1.0)) == pytest.approx(0.5, abs=0.03)
        # ... but a device that lost power comes back at its defaults.
        fault.touch()
        with pytest.raises(CameraUnavailable):
            for _ in range(20):
                await cam.next_frame(1.0)
        fault.unlink()
        await cam.open()
        assert gain_between(nominal, await cam.next_frame(1.0)) == pytest.approx(1.0, abs=0.03)


async def test_close_is_idempotent_and_joins_the_thread(rig: Rig) -> None:
    cam = rig.camera("closer")
    await cam.open()
    await cam.open()  # already open: nothing happens
    assert sum(t.name == "simcam-closer" for t in threading.enumerate()) == 1
    await cam.next_frame(1.0)
    await cam.close()
    await cam.close()
    assert not any(t.name == "simcam-closer" for t in threading.enumerate())
    t = time.monotonic()
    with pytest.raises(CameraUnavailable):
        await cam.next_frame(5.0)
    assert time.monotonic() - t < 1.0
