"""UV is off whenever the daemon is not inside a UV exposure.

On a clean stop, on SIGTERM mid-exposure, after SIGKILL (the plug's own
countdown rule), at the next start-up, and in between: UV-on time is
bounded by ``max_uv_s`` and the plug's dead-man is armed on every switch-on.
The plugs are simulators in this process, so the tests read their relays,
rules and lamp files directly; the daemon runs as a child process where it
must be killed, and as a task elsewhere.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import time
from typing import Any

import kasa
import pytest
from luvd_clients.robot import CaptureResult, RigClient

from luvd import protocol
from luvd.bus import Bus, client_config
from luvd.config import LightConfig
from luvd.errors import RigUnreachable, ShuttingDown
from luvd.lights.iot import DEADMAN_RULE_NAME
from luvd.sim.harness import SimRig
from luvd.sim.plug import SimPlug
from luvd.sim.relay import CountdownRule
from luvd.sim.world import LampReader, camera_fault_file
from tests.support import sim_rig, wait_until

pytestmark = pytest.mark.slow

CAPTURE_DEADLINE_S = 8.0


def armed_deadman(plug: SimPlug, max_uv_s: float) -> CountdownRule | None:
    """luvd's countdown rule if the plug holds it armed: off after floor(max_uv_s)."""
    for rule in plug.countdown_rules:
        if (
            rule.name == DEADMAN_RULE_NAME
            and rule.enabled
            and not rule.turn_on
            and rule.delay_s == max(1, math.floor(max_uv_s))
            and rule.remain_s > 0
        ):
            return rule
    return None


def on_periods(plug: SimPlug, since: float) -> list[tuple[float, float]]:
    """The lamp's continuous on-periods that began after ``since`` (end inf if still on)."""
    periods: list[tuple[float, float]] = []
    start: float | None = None
    for tr in LampReader(plug.lamp_path).state().transitions:
        if tr.on and start is None:
            start = tr.t
        elif not tr.on and start is not None:
            periods.append((start, tr.t))
            start = None
    if start is not None:
        periods.append((start, math.inf))
    return [p for p in periods if p[0] > since]


async def kasa_device(cfg: LightConfig) -> kasa.Device:
    """A python-kasa client of our own, as a person at the rig would use."""
    return await kasa.Device.connect(
        config=kasa.DeviceConfig(
            host=cfg.host,
            port_override=cfg.port,
            timeout=2,
            connection_type=kasa.DeviceConnectionParameters(
                kasa.DeviceFamily.IotSmartPlugSwitch, kasa.DeviceEncryptionType.Xor
            ),
        )
    )


# ------------------------------------------------------------- signals


@pytest.mark.parametrize("plugs", ["iot", "smart"])
async def test_sigterm_during_a_uv_exposure_switches_uv_off_and_exits_cleanly(plugs: str) -> None:
    async with sim_rig("process", protocol=plugs) as rig:
        request = asyncio.create_task(rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S))
        await wait_until(lambda: rig.uv.relay_on, "UV on for the capture", 10.0, interval=0.002)
        proc = rig.sim.process
        assert proc is not None
        proc.send_signal(signal.SIGTERM)
        returncode = await asyncio.wait_for(proc.wait(), 15.0)
        assert returncode == 0, rig.sim.log_tail()
        assert not rig.uv.relay_on
        assert rig.uv.countdown_rules == (), "a clean stop clears its dead-man rule"
        await wait_until(lambda: rig.sim.uv_lamp_output() < 0.01, "UV lamp dark", 2.0)
        try:
            result: CaptureResult | None = await request
        except ShuttingDown:
            result = None  # the usual case: the cycle was cut short
        if result is not None:
            assert result.reply.cameras == ["cam0"]  # it finished just before the signal


async def test_sigkill_with_uv_on_leaves_it_to_the_plugs_countdown_then_a_new_daemon_cleans_up() -> None:
    max_uv_s = 2.0
    async with sim_rig("process", capture={"max_uv_s": max_uv_s}) as rig:
        uv = rig.uv
        request = asyncio.create_task(rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S))
        await wait_until(lambda: uv.relay_on, "UV on for the capture", 10.0, interval=0.002)
        rule = armed_deadman(uv, max_uv_s)
        assert rule is not None, f"no armed dead-man while UV is on: {uv.countdown_rules}"
        proc = rig.sim.process
        assert proc is not None
        proc.send_signal(signal.SIGKILL)
        await asyncio.wait_for(proc.wait(), 10.0)
        t_kill = time.monotonic()
        request.cancel()  # nobody is left to answer it
        with contextlib.suppress(asyncio.CancelledError, RigUnreachable):
            await request
        assert uv.relay_on, "the daemon died before it could switch UV off: only the plug can now"
        # Nothing of luvd's is running: the plug's own rule must do it.
        await wait_until(lambda: not uv.relay_on, "the countdown switching UV off", max_uv_s + 1.5)
        assert time.monotonic() - t_kill <= max_uv_s + 1.5
        await wait_until(lambda: rig.sim.uv_lamp_output() < 0.01, "UV lamp dark", 1.0)
        fired = [r for r in uv.countdown_rules if r.name == DEADMAN_RULE_NAME]
        assert fired and not fired[0].enabled, f"the dead-man rule should have fired: {uv.countdown_rules}"

        # Someone switches UV on by hand and leaves a rule that would switch
        # it on again later; the new daemon must undo both before it serves,
        # even though it cannot calibrate (its camera is unplugged).
        device = await kasa_device(rig.sim.cfg.lights["uv"])
        try:
            await device.turn_on()
            await device.protocol.query(
                {
                    "count_down": {
                        "delete_all_rules": {},
                        "add_rule": {"enable": 1, "delay": 600, "act": 1, "name": "stale"},
                    }
                }
            )
        finally:
            await device.disconnect()
        assert uv.relay_on and [r.name for r in uv.countdown_rules] == ["stale"]

        fault = camera_fault_file(rig.sim.world_dir, "cam0")
        fault.touch()
        start = asyncio.create_task(rig.sim.start_daemon())
        try:
            await wait_until(lambda: not uv.relay_on, "UV switched off by the starting daemon", 20.0)
            await wait_until(lambda: uv.countdown_rules == (), "stale countdown rules cleared", 5.0)
            assert not start.done(), "the daemon reported ready without a camera"
        finally:
            fault.unlink(missing_ok=True)
        await start  # calibrates once the camera is back, then serves
        result = await rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S)
        assert result.reply.cameras == ["cam0"]


async def test_sigkill_with_uv_on_smart_plugs_leaves_it_to_their_countdown() -> None:
    max_uv_s = 2.0
    async with sim_rig("process", protocol="smart", capture={"max_uv_s": max_uv_s}) as rig:
        uv = rig.uv
        request = asyncio.create_task(rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S))
        await wait_until(lambda: uv.relay_on, "UV on for the capture", 10.0, interval=0.002)
        [rule] = uv.countdown_rules
        assert rule.enabled and not rule.turn_on and rule.delay_s == math.floor(max_uv_s), rule
        proc = rig.sim.process
        assert proc is not None
        proc.send_signal(signal.SIGKILL)
        await asyncio.wait_for(proc.wait(), 10.0)
        t_kill = time.monotonic()
        request.cancel()
        with contextlib.suppress(asyncio.CancelledError, RigUnreachable):
            await request
        await wait_until(lambda: not uv.relay_on, "the SMART plug's countdown switching UV off", max_uv_s + 1.5)
        assert time.monotonic() - t_kill <= max_uv_s + 1.5
        await wait_until(lambda: rig.sim.uv_lamp_output() < 0.01, "UV lamp dark", 1.0)
        await rig.sim.start_daemon()  # clears the spent rule, which would block the next one
        result = await rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S)
        assert result.reply.cameras == ["cam0"] and not uv.relay_on


async def test_a_rig_on_one_strip_switches_each_role_on_its_socket_and_sigkill_leaves_uv_to_that_sockets_countdown() -> (
    None
):
    max_uv_s = 2.0
    async with sim_rig("process", protocol="strip", capture={"max_uv_s": max_uv_s}) as rig:
        strip, uv, white = rig.uv, rig.sim.relay("uv"), rig.sim.relay("white")
        assert strip.relays.index(uv) == rig.sim.cfg.lights["uv"].outlet and uv is not white
        # The camera sees each lamp by its socket: a pair verifies only if each role switched its own.
        result = await rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S)
        assert result.reply.cameras == ["cam0"]
        spare = [socket for socket in strip.relays if socket not in (uv, white)]
        assert spare and all(socket.flips == 0 for socket in spare), "no other socket was ever switched"

        request = asyncio.create_task(rig.robot.capture("r1", timeout=CAPTURE_DEADLINE_S))
        await wait_until(lambda: uv.on, "UV on for the capture", 10.0, interval=0.002)
        [rule] = uv.snapshot()
        assert rule.name == DEADMAN_RULE_NAME and rule.enabled and not rule.turn_on, rule
        assert not white.on and all(not socket.rules for socket in strip.relays if socket is not uv)
        proc = rig.sim.process
        assert proc is not None
        proc.send_signal(signal.SIGKILL)
        await asyncio.wait_for(proc.wait(), 10.0)
        request.cancel()
        with contextlib.suppress(asyncio.CancelledError, RigUnreachable):
            await request
        await wait_until(lambda: not uv.on, "the UV socket's countdown switching it off", max_uv_s + 1.5)
        await wait_until(lambda: rig.sim.uv_lamp_output() < 0.01, "UV lamp dark", 1.0)
        assert all(socket.flips == 0 for socket in spare)


# ----------------------------------------------------------- UV bounds


async def test_uv_on_time_stays_within_max_uv_s_with_two_robots_back_to_back() -> None:
    max_uv_s = 2.0
    async with sim_rig(capture={"max_uv_s": max_uv_s, "coalesce": False, "ordering": "alternate"}) as rig:
        t0 = time.monotonic()

        async def robot(name: str) -> list[CaptureResult]:
            return [await rig.robot.capture(name, timeout=CAPTURE_DEADLINE_S) for _ in range(4)]

        results = await asyncio.gather(robot("r1"), robot("r2"))
        await wait_until(lambda: not rig.uv.relay_on, "UV off once idle", 5.0)
        await wait_until(lambda: rig.sim.uv_lamp_output() < 0.01, "UV lamp dark", 1.0)
        periods = on_periods(rig.uv, t0)
    pairs = sum(len(r) for r in results)
    lo, hi = rig.sim.cfg.sim.latency_s("uv")
    # The lamp follows each command after the relay's latency, so a period
    # can outlast the commanded one by the latency's spread.
    longest = max(end - start for start, end in periods)
    assert longest <= max_uv_s + (hi - lo), f"UV on for {longest:.3f} s"
    # Back-to-back requests from two robots really kept UV on across cycles.
    assert len(periods) < pairs, f"{len(periods)} UV periods for {pairs} pairs: UV never stayed on"


async def test_the_dead_man_is_armed_whenever_uv_is_on() -> None:
    max_uv_s = 3.0
    async with sim_rig(capture={"max_uv_s": max_uv_s, "coalesce": False}) as rig:
        uv = rig.uv
        seen_on = 0
        unarmed: list[tuple[CountdownRule, ...]] = []
        done = asyncio.Event()

        async def watch() -> None:
            # Relay and rule change in one request, atomically for this loop.
            nonlocal seen_on
            was_on = False
            while not done.is_set():
                if uv.relay_on:
                    if armed_deadman(uv, max_uv_s) is None:
                        unarmed.append(uv.countdown_rules)
                    if not was_on:
                        seen_on += 1
                was_on = uv.relay_on
                await asyncio.sleep(0.002)

        watcher = asyncio.create_task(watch())
        try:
            for _ in range(2):
                await asyncio.gather(*(rig.robot.capture(r, timeout=CAPTURE_DEADLINE_S) for r in ("r1", "r2")))
            await wait_until(lambda: not uv.relay_on, "UV off once idle", 5.0)
        finally:
            done.set()
            await watcher
        assert seen_on >= 2
        assert unarmed == [], f"UV on without an armed dead-man: {unarmed[:3]}"
        assert uv.countdown_rules == (), "switching UV off clears the rule"


# ------------------------------------------------- plug without countdown


class NoCountdownPlug(SimPlug):
    """A plug whose firmware has no count_down module at all."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        del self._modules["count_down"]


async def test_a_uv_plug_without_countdown_rules_is_named_in_a_warning_and_still_works(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING)
    async with SimRig(daemon="none", publish={"status_period_s": 0.25}) as sim:
        uv_cfg = sim.cfg.lights["uv"]
        # Swap the UV plug for one without countdown rules, on the same port
        # (so on the same lamp file the camera watches).
        await sim.plugs["uv"].stop()
        plug = NoCountdownPlug(
            uv_cfg.host,
            uv_cfg.port,
            alias="uv",
            world_dir=sim.world_dir,
            relay_latency_s=sim.cfg.sim.latency_s("uv"),
            led_ramp_s=sim.cfg.sim.led_ramp_ms / 1000.0,
        )
        await plug.start()
        sim.plugs["uv"] = plug  # the rig stops it on the way out
        sim.mode = "task"
        await sim.start_daemon()

        warnings = [
            r.getMessage()
            for r in caplog.records
            if r.levelno == logging.WARNING and r.name.startswith("luvd") and "countdown" in r.getMessage()
        ]
        assert any("'uv'" in w for w in warnings), f"no warning naming the UV plug: {warnings}"

        async with Bus(client_config(sim.cfg.zenoh)) as bus:
            robot = RigClient(sim.cfg.rig, bus=bus)
            pairs = bus.subscribe(protocol.pairs_selector(sim.cfg.rig), capacity=8)
            for _ in range(2):
                result = await robot.capture("r1", timeout=CAPTURE_DEADLINE_S)
                sample = await asyncio.wait_for(pairs.get(), 5.0)
                assert protocol.PairMessage.decode(sample.payload.to_bytes()).pair_id == result.pair_id
            statuses = bus.subscribe(protocol.status_key(sim.cfg.rig), capacity=1)
            status = protocol.Status.decode((await asyncio.wait_for(statuses.get(), 5.0)).payload.to_bytes())
        assert status.lights["uv"].deadman is False, "status tells the operator the UV plug has no dead-man"
        await wait_until(lambda: not plug.relay_on, "UV off once idle", 5.0)
