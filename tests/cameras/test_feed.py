"""CameraFeed over the simulated camera: fresh frames, exposure timing, recovery.

Waiting is always on frames or on the feed's own events (listeners), never
on the clock; times are checked against the frames' own ``t_start``.
"""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import pytest

from luvd.capture.feed import CameraFeed
from luvd.capture.photometry import Look, ratio
from luvd.config.cameras import CameraConfig
from luvd.errors import CameraUnavailable
from luvd.sim.camera import SimCamera
from luvd.sim.world import LampWriter, camera_fault_file, lamp_file

FPS = 50.0
PERIOD = 1.0 / FPS


def make_feed(world: Path, name: str, *, delay: int = 2, **feed: object) -> CameraFeed:
    white = LampWriter(lamp_file(world, "127.0.0.1", 9911), ramp_s=0.01)
    white.record(time.monotonic() - 1.0, True)  # white-lit throughout: brightness shows exposure
    cfg = CameraConfig(driver="sim", width=320, height=180, fps=FPS, exposure_delay_frames=delay)
    cam = SimCamera(name, cfg, world_dir=world, uv_lamps=[], white_lamps=[white.path])
    return CameraFeed(cam, delay_frames=delay, **feed)


@pytest.fixture
def world(tmp_path: Path) -> Path:
    return tmp_path / "world"


def close_to(a: float, b: float, tol: float = 1e-3) -> bool:
    return abs(a - b) < tol


async def test_next_returns_the_earliest_frame_at_or_after(world: Path) -> None:
    async with make_feed(world, "next") as feed:
        first = await feed.next(after=time.monotonic(), timeout=1.0)
        for offset in (0.0, 0.3, 0.7, 1.0):
            t = feed.latest.t_start + offset * PERIOD + 1e-6
            item = await feed.next(after=t, timeout=1.0)
            assert t <= item.t_start < t + PERIOD
        # Remembered frames come back at once (timeout 0 would fail any wait),
        # and they are the earliest that qualify.
        assert await feed.next(after=first.t_start, timeout=0) is first
        assert await feed.next(after=first.t_start - 1e-4, timeout=0) is first
        second = await feed.next(after=first.t_start + 1e-4, timeout=0)
        assert close_to(second.t_start, first.t_start + PERIOD)
        with pytest.raises(CameraUnavailable):
            await feed.next(after=time.monotonic() + 1.0, timeout=0.05)

        assert feed.before(second.t_start) is first
        assert feed.before(first.t_start + 1e-4) is first
        assert feed.before(first.t_start - 10.0) is None
        assert feed.before(time.monotonic() + 1.0) is feed.latest


@pytest.mark.parametrize("delay", [2, 3])
async def test_exposure_change_predicts_the_first_frame_that_shows_it(world: Path, delay: int) -> None:
    async with make_feed(world, f"effect{delay}", delay=delay) as feed:
        ref = await feed.next(after=time.monotonic(), timeout=1.0)
        change = await feed.set_exposure(50.0, 20.0)
        assert (change.exposure, change.gain) == (50.0, 20.0)
        assert feed.settings == (50.0, 20.0)
        assert change.t_sent < change.t_effect <= change.t_sent + delay * PERIOD
        await feed.next(after=change.t_effect + PERIOD, timeout=1.0)

        first_new = await feed.next(after=change.t_effect - PERIOD / 2, timeout=0)
        last_old = feed.before(first_new.t_start)
        assert close_to(first_new.t_start, change.t_effect)
        assert last_old is not None and close_to(last_old.t_start, change.t_effect - PERIOD)
        assert ratio(ref, last_old) == pytest.approx(1.0, abs=0.03)
        assert ratio(ref, first_new) == pytest.approx(0.5, abs=0.03)
        assert feed.effective_since <= first_new.t_start
        assert feed.effective_since > last_old.t_start


async def test_dead_camera_fails_fast_and_the_feed_reopens_it(world: Path) -> None:
    feed = make_feed(world, "phoenix", reopen_backoff=(0.02, 0.1))
    fault = camera_fault_file(world, "phoenix")
    seen: list[Look] = []
    back = asyncio.Event()
    t_back = [float("inf")]

    def on_frame(item: Look) -> None:
        seen.append(item)
        if item.t_start >= t_back[0]:
            back.set()

    feed.listen(on_frame)
    async with feed:
        ref = await feed.next(after=time.monotonic(), timeout=1.0)
        change = await feed.set_exposure(50.0, 20.0)
        half = await feed.next(after=change.t_effect, timeout=1.0)
        assert ratio(ref, half) == pytest.approx(0.5, abs=0.03)
        assert feed.ok and feed.reopened == 0

        fault.touch()
        t = time.monotonic()
        with pytest.raises(CameraUnavailable):
            await feed.next(after=t + 0.01, timeout=2.0)
        assert time.monotonic() - t < 0.5  # the feed knew, it did not time out
        assert not feed.ok
        with pytest.raises(CameraUnavailable):
            await feed.next(after=t + 0.01, timeout=2.0)  # and keeps saying so at once
        assert time.monotonic() - t < 0.5

        t_back[0] = time.monotonic()
        fault.unlink()
        await asyncio.wait_for(back.wait(), 3.0)
        assert feed.reopened == 1
        assert feed.ok
        item = await feed.next(after=time.monotonic(), timeout=1.0)
        assert item.t_start > t_back[0]
        # The replugged camera forgot its exposure; the feed set it again, and
        # the first frame it vouches for carries it.
        vouched = await feed.next(after=max(feed.effective_since, t_back[0]), timeout=1.0)
        assert ratio(ref, vouched) == pytest.approx(0.5, abs=0.03)
        # And a change made now is predicted from the new frame clock.
        change = await feed.set_exposure(100.0, 20.0)
        await feed.next(after=change.t_effect + PERIOD, timeout=1.0)
        first_new = await feed.next(after=change.t_effect - PERIOD / 2, timeout=0)
        assert close_to(first_new.t_start, change.t_effect)
        assert ratio(ref, first_new) == pytest.approx(1.0, abs=0.03)
        assert ratio(ref, feed.before(first_new.t_start)) == pytest.approx(0.5, abs=0.03)
    assert not any(t.name == "simcam-phoenix" for t in threading.enumerate())


async def test_a_camera_missing_at_start_is_picked_up_later(world: Path) -> None:
    fault = camera_fault_file(world, "late")
    world.mkdir(parents=True, exist_ok=True)
    fault.touch()
    feed = make_feed(world, "late", reopen_backoff=(0.02, 0.05))
    arrived = asyncio.Event()
    feed.listen(lambda item: arrived.set())
    async with feed:
        assert not feed.ok
        with pytest.raises(CameraUnavailable):
            await feed.next(after=time.monotonic(), timeout=1.0)
        fault.unlink()
        await asyncio.wait_for(arrived.wait(), 3.0)
        assert feed.ok and feed.reopened == 1


async def test_listeners_see_every_frame_and_cannot_break_the_feed(
    world: Path, caplog: pytest.LogCaptureFixture
) -> None:
    feed = make_feed(world, "listen")
    seen: list[Look] = []
    feed.listen(seen.append)

    def broken(item: Look) -> None:
        raise RuntimeError("a listener bug")

    feed.listen(broken)
    async with feed:
        first = await feed.next(after=time.monotonic(), timeout=1.0)
        read = [first]
        for _ in range(5):
            read.append(await feed.next(after=read[-1].t_start + PERIOD / 2, timeout=1.0))
        assert feed.ok
    # Every frame the feed handed out reached the listener, once and in order.
    ids = [id(item) for item in seen]
    assert len(ids) == len(set(ids))
    assert all(id(item) in ids for item in read)
    assert [ids.index(id(item)) for item in read] == sorted(ids.index(id(item)) for item in read)
    starts = [item.t_start for item in seen]
    assert starts == sorted(starts)
    assert "a frame listener failed" in caplog.text
