"""The daemon keeps serving through plug, camera and scene faults.

Everything is real: the daemon (as a task in this process), Zenoh on
loopback, python-kasa over TCP to simulated plugs whose faults the tests
switch, and the simulated camera reading the lamps' world files. Outcomes
are read from the robot's side (typed errors, replies, pairs on the bus)
and from ground truth (plug relays, lamp files), never from the daemon's
own idea of what it did.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest
from luvd_clients.robot import CaptureResult, RigClient

from luvd import protocol
from luvd.bus import Bus, Inbox, client_config
from luvd.errors import (
    CameraUnavailable,
    CaptureError,
    LightingNotVerified,
    LightsUnavailable,
    SceneMoved,
)
from luvd.sim.audit import LightingAudit
from luvd.sim.harness import SimRig
from luvd.sim.plug import SimPlug
from luvd.sim.world import LampReader, camera_fault_file, move_scene
from tests.support import Rig, sim_rig, wait_until

pytestmark = pytest.mark.slow

#: The robot's deadline while a plug is faulty. A frozen plug costs one
#: plug timeout (0.5 s on the sim rig) per command, and a failed switch sends
#: UV "off" up to three times; two attempts of that fit in this with room.
FAULT_DEADLINE_S = 5.0
#: Deadline for captures that should simply work.
CAPTURE_DEADLINE_S = 8.0


@contextlib.asynccontextmanager
async def rig_with_plugs(latency_s: dict[str, tuple[float, float]], **overrides: Any) -> AsyncIterator[Rig]:
    """A rig whose plugs switch after the given relay latencies, per role.

    SimRig gives every plug the same latency range, so the plugs named here
    are replaced by our own on the same ports (hence the same lamp files).
    """
    overrides["publish"] = {"status_period_s": 0.25, **overrides.get("publish", {})}
    async with SimRig(daemon="none", **overrides) as sim:
        for name, light in sim.cfg.lights.items():
            if light.role in latency_s:
                await sim.plugs[name].stop()
                plug = SimPlug(
                    light.host, light.port, alias=name, world_dir=sim.world_dir, relay_latency_s=latency_s[light.role]
                )
                await plug.start()
                sim.plugs[name] = plug  # the rig stops it on the way out
        sim.mode = "task"
        await sim.start_daemon()
        async with Bus(client_config(sim.cfg.zenoh)) as bus:
            yield Rig(sim, bus, RigClient(sim.cfg.rig, bus=bus))


def mixes_scenes(rig: Rig, pair: protocol.PairMessage, t_move: float) -> dict[str, bool]:
    """For each frame of a pair, whether it shows the scene moved at ``t_move``.

    The simulated camera shows a move in a frame whose exposure midpoint is
    at or after it; an empty dict means the pair is all one scene.
    """
    offset = time.time() - time.monotonic()
    period = 1.0 / rig.sim.cfg.cameras["cam0"].fps
    shot = pair.cameras["cam0"]
    frames = [("std", shot.t_std, shot.std_exposure)] + [
        (f"uv[{i}]", t, e) for i, (t, e) in enumerate(zip(shot.t_uv, shot.uv_exposures))
    ]
    after = {name: t - offset + period * exposure / 100.0 / 2 >= t_move for name, t, exposure in frames}
    return after if len(set(after.values())) > 1 else {}


async def pair_of(inbox: Inbox[Any], result: CaptureResult, timeout: float = 5.0) -> protocol.PairMessage:
    """The pair a successful reply points to; it must be the next one published."""
    sample = await asyncio.wait_for(inbox.get(), timeout)
    pair = protocol.PairMessage.decode(sample.payload.to_bytes())
    assert (pair.pair_id, pair.seq, pair.key) == (result.pair_id, result.seq, result.key), (
        f"expected pair {result.key}, got {pair.key}: something else was published first"
    )
    return pair


def uv_switched_on_since(rig: Rig, t: float) -> list[float]:
    """When the UV lamp came on after ``t``, from the lamp's world file."""
    lamp = LampReader(rig.sim.plug("uv").lamp_path)
    return [tr.t for tr in lamp.state().transitions if tr.on and tr.t > t]


def scene_moved_attempts(caplog: pytest.LogCaptureFixture) -> list[str]:
    """The daemon's log of attempts that failed SCENE_MOVED (retried ones included)."""
    return [
        r.getMessage() for r in caplog.records if r.name == "luvd.capture.attempts" and "SCENE_MOVED" in r.getMessage()
    ]


async def capture_after_recovery(rig: Rig, allowed_failures: int = 1) -> CaptureResult:
    """A capture once a fault is gone, allowing the daemon to notice first."""
    errors: list[CaptureError] = []
    for _ in range(allowed_failures + 1):
        try:
            return await rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S)
        except CaptureError as exc:
            errors.append(exc)
    pytest.fail(f"no capture succeeded after the fault was cleared: {errors!r}")


# ------------------------------------------------------------------- plugs


@pytest.mark.parametrize(
    ("role", "fault", "plugs"),
    [(role, fault, "iot") for role in ("uv", "white") for fault in ("refuse", "freeze", "garbage")]
    + [("uv", fault, "smart") for fault in ("refuse", "freeze", "garbage")],
)
async def test_a_faulty_plug_gets_lights_unavailable_in_time_and_the_daemon_recovers(
    role: str, fault: str, plugs: str
) -> None:
    async with sim_rig(protocol=plugs) as rig:
        uv = rig.sim.plug("uv")
        t_fault = time.monotonic()
        rig.sim.plug(role).set_fault(fault)

        t0 = time.monotonic()
        with pytest.raises(LightsUnavailable):
            await rig.robot.capture("r1", timeout=FAULT_DEADLINE_S)
        # The daemon's own answer, in time: neither its DEADLINE_EXCEEDED nor
        # the client's RigUnreachable after the reply grace.
        assert time.monotonic() - t0 < FAULT_DEADLINE_S
        # With either plug unusable, UV must not have come on at all (a white
        # plug that cannot be switched off must not get UV switched on).
        assert uv_switched_on_since(rig, t_fault) == []
        assert not uv.relay_on
        assert rig.sim.uv_lamp_output() < 0.01

        rig.sim.plug(role).set_fault(None)
        result = await capture_after_recovery(rig)
        assert result.reply.cameras == ["cam0"]
        await wait_until(lambda: not uv.relay_on, "UV off once the capture is done", 5.0)


@pytest.mark.parametrize("plugs", ["iot", "smart"])
async def test_a_plug_restart_is_noticed_and_the_wanted_state_restored(plugs: str) -> None:
    async with sim_rig(protocol=plugs) as rig:
        white = rig.sim.plug("white")
        assert white.relay_on, "idle lighting is white"
        await white.restart()
        assert not white.relay_on, "a power cycle leaves the relay off"
        # Nobody asks the daemon anything: its light watcher must notice.
        await wait_until(lambda: white.relay_on, "white relay switched back on by the daemon", 6.0)
        result = await rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S)
        assert result.reply.cameras == ["cam0"]
        uv = rig.sim.plug("uv")
        await wait_until(lambda: white.relay_on and not uv.relay_on, "idle lighting once the capture is done", 5.0)


async def test_a_uv_plug_restart_while_idle_leaves_uv_off_and_captures_work() -> None:
    async with sim_rig() as rig:
        uv = rig.sim.plug("uv")
        await uv.restart()
        pairs = rig.pairs()
        result = await rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S)
        await pair_of(pairs, result)
        await wait_until(lambda: not uv.relay_on, "UV off once the capture is done", 5.0)


async def test_a_uv_lamp_slow_to_light_is_calibrated_at_its_real_level(caplog: pytest.LogCaptureFixture) -> None:
    # 120 ms from command to light: the first frames after the switch are
    # still dark and agree with each other, which must not pass for UV.
    caplog.set_level(logging.WARNING)
    async with rig_with_plugs({"uv": (0.12, 0.12)}) as rig:
        warnings = [r.getMessage() for r in caplog.records if r.name == "luvd.capture.sequencer"]
        assert not any("darkness" in w for w in warnings), warnings
        pairs = rig.pairs()
        # Retries are allowed: the slow lamp also makes the odd attempt fail
        # verification (see the report); none may fail them all.
        result = await capture_after_recovery(rig, allowed_failures=2)
        pair = await pair_of(pairs, result)
        check = LightingAudit(rig.sim.cfg, rig.sim.world_dir).check(pair)
        assert check.ok, check.problems


async def test_a_white_lamp_slow_to_light_is_calibrated_at_its_real_level(caplog: pytest.LogCaptureFixture) -> None:
    # 250 ms from command to light, from a rig that starts with every lamp
    # off: for eight frames after the first switch to white the frames are
    # dark and agree with each other, which must not pass for white.
    caplog.set_level(logging.WARNING)
    async with rig_with_plugs({"white": (0.25, 0.25)}) as rig:
        warnings = [r.getMessage() for r in caplog.records if r.name == "luvd.capture.sequencer"]
        cal = rig.sim.daemon_obj.calibration["cam0"]
        assert not any("check the" in w for w in warnings), (warnings, cal)
        assert cal.white > 4 * cal.dark and cal.white > 2 * cal.uv, cal
        pairs = rig.pairs()
        result = await capture_after_recovery(rig, allowed_failures=2)
        check = LightingAudit(rig.sim.cfg, rig.sim.world_dir).check(await pair_of(pairs, result))
        assert check.ok, check.problems


# ------------------------------------------------------------------ camera


async def test_a_dead_camera_gets_camera_unavailable_and_its_feed_reopens() -> None:
    async with sim_rig() as rig:
        fault = camera_fault_file(rig.sim.world_dir, "cam0")
        fault.touch()
        try:
            await rig.status(lambda s: not s.cameras["cam0"].ok, "cam0 is not ok")
            with pytest.raises(CameraUnavailable) as info:
                await rig.robot.capture("r1", timeout=FAULT_DEADLINE_S)
            assert "cam0" in str(info.value)
            assert not rig.sim.plug("uv").relay_on
        finally:
            fault.unlink(missing_ok=True)
        await rig.status(lambda s: s.cameras["cam0"].ok, "cam0 is ok again", timeout=15.0)
        pairs = rig.pairs()
        result = await capture_after_recovery(rig)
        pair = await pair_of(pairs, result)
        assert LightingAudit(rig.sim.cfg, rig.sim.world_dir).check(pair).ok


# --------------------------------------------------------- lying UV plug


@pytest.mark.parametrize("plugs", ["iot", "smart"])
async def test_a_uv_plug_that_ignores_commands_gets_lighting_not_verified_and_nothing_is_published(plugs: str) -> None:
    async with sim_rig(protocol=plugs, capture={"max_attempts": 1}) as rig:
        pairs = rig.pairs()
        uv = rig.sim.plug("uv")
        uv.set_fault("ignore")
        with pytest.raises(LightingNotVerified):
            await rig.robot.capture("r1", timeout=FAULT_DEADLINE_S + 2)
        assert not uv.relay_on

        uv.set_fault(None)
        result = await capture_after_recovery(rig)
        # Pairs go out in order: anything from the failed captures would
        # have arrived before this one.
        await pair_of(pairs, result)
        assert pairs.get_nowait() is None


# ------------------------------------------------------------------ motion


async def test_motion_during_capture_is_caught_or_retried_cleanly(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="luvd.capture.attempts")
    async with sim_rig(capture={"max_attempts": 2}, cameras={"cam0": {"sim": {"motion_during_capture": 1.0}}}) as rig:
        pairs = rig.pairs()
        audit = LightingAudit(rig.sim.cfg, rig.sim.world_dir)
        outcomes: list[str] = []
        for _ in range(4):
            try:
                result = await rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S)
            except SceneMoved:
                outcomes.append("SCENE_MOVED")
                continue
            pair = await pair_of(pairs, result)
            check = audit.check(pair)
            assert check.ok, check.problems
            outcomes.append(f"pair after {result.reply.attempts} attempt(s)")
        assert pairs.get_nowait() is None
        status = await rig.sim.status()
    # Every UV switch-on moves the scene: the check must have fired.
    assert scene_moved_attempts(caplog), f"motion was never detected: {outcomes}"
    # The status counts every failed attempt, the retried ones too, and the pairs per robot.
    attempts = [m for m in scene_moved_attempts(caplog) if m.startswith("attempt ")]
    assert status.verification_failures.get("SCENE_MOVED", 0) == len(attempts), (status.verification_failures, attempts)
    assert status.pairs_per_robot.get("r1", 0) == sum(o.startswith("pair") for o in outcomes)


async def test_a_still_scene_never_counts_as_moved(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="luvd.capture.attempts")
    async with sim_rig(capture={"max_attempts": 2}, cameras={"cam0": {"sim": {"motion_during_capture": 0.0}}}) as rig:
        for _ in range(6):
            await rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S)
    assert scene_moved_attempts(caplog) == []


async def test_a_robot_that_moves_the_scene_before_each_request_gets_clean_pairs(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger="luvd.capture.attempts")
    async with sim_rig() as rig:
        pairs = rig.pairs()
        offset = time.time() - time.monotonic()
        for seed in range(101, 106):
            t_move = time.monotonic()
            move_scene(rig.sim.world_dir, seed, t=t_move)
            result = await rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S)
            pair = await pair_of(pairs, result)
            shot = pair.cameras["cam0"]
            # Every frame of the pair was exposed after the move: none is a
            # buffered frame of the old scene.
            assert min([shot.t_std, *shot.t_uv]) - offset >= t_move
    assert scene_moved_attempts(caplog) == []


async def test_a_move_between_the_std_frame_and_the_first_uv_frame_is_not_published() -> None:
    """A move while the lamps switch is seen in the white-lit frames after the std frame."""
    async with sim_rig(capture={"max_attempts": 1}) as rig:
        pairs = rig.pairs()
        uv = rig.sim.plug("uv")
        lamp = LampReader(uv.lamp_path)
        for seed in (77, 78, 79):
            await wait_until(lambda: not uv.relay_on, "UV off between captures", 5.0)
            request = asyncio.create_task(rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S))
            # The std frame is in hand before UV is switched on, and the lamp
            # lights only after the relay's latency: move in between.
            await wait_until(lambda: uv.relay_on, "UV switched on by the capture", 5.0, interval=0.001)
            t_move = time.monotonic()
            lights_at = lamp.state().transitions[-1].t  # when the relay closes
            if t_move < lights_at:
                move_scene(rig.sim.world_dir, seed, t=t_move)
            try:
                result = await request
            except SceneMoved:
                return  # caught: what should happen
            except LightingNotVerified:
                continue  # an attempt lost for another reason; try again
            pair = await pair_of(pairs, result)
            if t_move >= lights_at:
                continue  # this loop saw the switch too late to move in time
            assert not (mixed := mixes_scenes(rig, pair, t_move)), f"a pair mixes scenes (True: moved): {mixed}"
            return
        pytest.skip("could not place a move between the std frame and the first UV frame")


async def test_a_move_while_both_lamps_are_dark_is_not_published() -> None:
    # A UV relay 40 ms slower than the white one: after white goes off there
    # are ~30 ms in which neither lamp is lit.
    # Only the closing white frame of a white-first cycle sees it.
    capture = {"max_attempts": 1, "ordering": "white_first"}
    async with rig_with_plugs({"white": (0.04, 0.04), "uv": (0.08, 0.08)}, capture=capture) as rig:
        pairs = rig.pairs()
        uv, white = rig.sim.plug("uv"), rig.sim.plug("white")
        uv_lamp, white_lamp = LampReader(uv.lamp_path), LampReader(white.lamp_path)
        ramp = rig.sim.cfg.sim.led_ramp_ms / 1000.0
        for seed in (81, 82, 83):
            await wait_until(lambda: not uv.relay_on, "UV off between captures", 5.0)
            request = asyncio.create_task(rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S))
            await wait_until(lambda: uv.relay_on, "UV switched on by the capture", 5.0, interval=0.001)
            white_dark, uv_lit = white_lamp.state().transitions[-1].t + ramp, uv_lamp.state().transitions[-1].t
            t_move = (white_dark + uv_lit) / 2  # the middle of the dark gap, still ahead
            assert white_dark < t_move < uv_lit
            late = time.monotonic() >= t_move
            if not late:
                move_scene(rig.sim.world_dir, seed, t=t_move)
            try:
                result = await request
            except SceneMoved:
                return  # caught: what should happen
            except LightingNotVerified:
                continue  # an attempt lost for another reason; try again
            pair = await pair_of(pairs, result)
            if late:
                continue
            assert not (mixed := mixes_scenes(rig, pair, t_move)), f"a pair mixes scenes (True: moved): {mixed}"
            return
        pytest.skip("could not place a move inside the dark gap")
