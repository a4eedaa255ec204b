"""The sequencer on real parts: IOT plug drivers talking to simulated plugs over TCP, the simulated camera.

Every assertion reads the world the plugs wrote (when each lamp was on) or
the frames' own timestamps, never the sequencer's idea of what it did.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from luvd.capture.feed import CameraFeed
from luvd.capture.lighting import LightController
from luvd.capture.sequencer import Sequencer
from luvd.config import CaptureConfig, LightConfig
from luvd.config.cameras import CameraConfig, SimCameraConfig
from luvd.errors import SceneMoved
from luvd.lights.iot import IotLight
from luvd.sim.camera import SimCamera
from luvd.sim.plug import SimPlug
from tests.support import on_intervals

FAST = (0.005, 0.015)
EXPOSURES = [100.0, 50.0, 25.0]


@dataclass
class Rig:
    seq: Sequencer
    uv: SimPlug
    white: SimPlug


@contextlib.asynccontextmanager
async def make_rig(world: Path, *, motion: float = 0.0) -> AsyncIterator[Rig]:
    async with (
        SimPlug(port=0, alias="uv", world_dir=world, relay_latency_s=FAST) as uv_plug,
        SimPlug(port=0, alias="white", world_dir=world, relay_latency_s=FAST) as white_plug,
    ):
        uv_cfg = LightConfig(role="uv", host="127.0.0.1", port=uv_plug.port, timeout_s=0.5)
        white_cfg = LightConfig(role="white", host="127.0.0.1", port=white_plug.port, timeout_s=0.5)
        cam_cfg = CameraConfig(
            driver="sim",
            width=320,
            height=180,
            fps=50.0,
            uv_exposures=EXPOSURES,
            sim=SimCameraConfig(motion_during_capture=motion),
        )
        camera = SimCamera(
            "cam0", cam_cfg, world_dir=world, uv_lamps=[uv_plug.lamp_path], white_lamps=[white_plug.lamp_path]
        )
        async with (
            IotLight("uv1", uv_cfg) as uv,
            IotLight("white1", white_cfg) as white,
            CameraFeed(camera, delay_frames=cam_cfg.exposure_delay_frames) as feed,
        ):
            lights = LightController([uv], [white], max_uv_s=5.0)
            seq = Sequencer(lights, {"cam0": feed}, {"cam0": cam_cfg}, CaptureConfig())
            try:
                yield Rig(seq, uv_plug, white_plug)
            finally:
                await lights.safe()


def inside(t0: float, t1: float, spans: list[tuple[float, float]]) -> bool:
    return any(a <= t0 and t1 <= b for a, b in spans)


async def test_calibration_measures_levels_exposure_ratios_and_the_delay_then_goes_idle(tmp_path: Path) -> None:
    async with make_rig(tmp_path) as rig:
        await rig.seq.calibrate()
        cal = rig.seq.calibration["cam0"]
        assert cal.white > cal.uv > cal.dark
        # A linear sensor: UV levels scale with the exposure.
        assert cal.uv_gain[0] == 1.0
        assert cal.uv_gain[1] == pytest.approx(0.5, rel=0.1) and cal.uv_gain[2] == pytest.approx(0.25, rel=0.15)
        assert cal.delay_frames == 2
        assert rig.seq.latency_bound > 0
        # Idle: white on, UV off, and a fresh frame counts as a live one.
        assert rig.white.relay_on and not rig.uv.relay_on
        assert rig.seq.lights.state == "white"


async def test_a_cycle_takes_std_under_white_alone_and_every_uv_frame_under_uv_alone(tmp_path: Path) -> None:
    async with make_rig(tmp_path) as rig:
        await rig.seq.calibrate()
        t = time.monotonic()
        cycle = await rig.seq.capture(["cam0"], t_request=t, deadline=t + 5.0)
        shot = cycle.shots["cam0"]
        assert cycle.order == "white_first" and cycle.t_request <= cycle.t_std <= cycle.t_uv <= cycle.t_end
        assert [e for e, _ in shot.exposures] == EXPOSURES and len(shot.uv) == len(EXPOSURES)
        white_on, uv_on = on_intervals(rig.white), on_intervals(rig.uv)
        std = shot.std.frame
        assert inside(std.t_start, std.t_end, white_on) and not inside(std.t_start, std.t_end, uv_on)
        for look in shot.uv:
            f = look.frame
            assert inside(f.t_start, f.t_end, uv_on), "a UV frame outside UV light"
            assert not any(a < f.t_end and f.t_start < b for a, b in white_on), "white light in a UV frame"
        # The exposures show in the frames, as calibrated.
        assert shot.uv[1].level / shot.uv[0].level == pytest.approx(0.5, rel=0.15)
        # Closed back on white: UV off, and the scene held still.
        assert not rig.uv.relay_on and rig.white.relay_on and shot.motion <= CaptureConfig().verify.motion_fraction


async def test_a_scene_that_moves_under_uv_is_refused_and_uv_goes_off(tmp_path: Path) -> None:
    async with make_rig(tmp_path, motion=1.0) as rig:
        await rig.seq.calibrate()
        t = time.monotonic()
        with pytest.raises(SceneMoved, match="cam0"):
            for _ in range(3):  # the nudge lands within 0.2 s of UV on: within the cycle, or the next
                t = time.monotonic()
                await rig.seq.capture(["cam0"], t_request=t, deadline=t + 5.0)
        assert not rig.uv.relay_on


async def test_a_deadline_that_runs_out_mid_cycle_leaves_uv_off(tmp_path: Path) -> None:
    async with make_rig(tmp_path) as rig:
        await rig.seq.calibrate()
        t = time.monotonic()
        with pytest.raises(TimeoutError):
            await rig.seq.capture(["cam0"], t_request=t, deadline=t + 0.12)
        assert not rig.uv.relay_on
