"""LightController over real IOT plug drivers and live SimPlugs on loopback.

One UV plug and one white plug, each a simulator speaking the Kasa IOT
protocol over TCP; the assertions read the plugs' relays, countdown rules and
lamp files, never the controller's own idea of what it did.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from luvd.capture.lighting import LightController
from luvd.config import LightConfig
from luvd.errors import LightingNotVerified, LightsUnavailable
from luvd.lights.iot import IotLight
from luvd.sim.plug import SimPlug
from luvd.sim.world import LampReader
from tests.support import on_intervals, wait_until

FAST = (0.001, 0.002)
TIMEOUT_S = 0.3
MAX_UV_S = 5.0


def overlaps(a: SimPlug, b: SimPlug) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    return [(x, y) for x in on_intervals(a) for y in on_intervals(b) if x[0] < y[1] and y[0] < x[1]]


@dataclass
class Rig:
    uv_plug: SimPlug
    white_plug: SimPlug
    uv: IotLight
    white: IotLight

    def controller(self, max_uv_s: float = MAX_UV_S) -> LightController:
        return LightController([self.uv], [self.white], max_uv_s=max_uv_s)


@contextlib.asynccontextmanager
async def make_rig(tmp_path: Path, latency: tuple[float, float] = FAST) -> AsyncIterator[Rig]:
    async with (
        SimPlug(port=0, alias="uv", world_dir=tmp_path, relay_latency_s=latency) as uv_plug,
        SimPlug(port=0, alias="white", world_dir=tmp_path, relay_latency_s=latency) as white_plug,
    ):
        uv_cfg = LightConfig(role="uv", host="127.0.0.1", port=uv_plug.port, timeout_s=TIMEOUT_S)
        white_cfg = LightConfig(role="white", host="127.0.0.1", port=white_plug.port, timeout_s=TIMEOUT_S)
        async with IotLight("uv1", uv_cfg) as uv, IotLight("white1", white_cfg) as white:
            yield Rig(uv_plug, white_plug, uv, white)


@pytest.fixture
async def rig(tmp_path: Path) -> AsyncIterator[Rig]:
    async with make_rig(tmp_path) as r:
        yield r


@pytest.fixture
async def ctl(rig: Rig) -> AsyncIterator[LightController]:
    controller = rig.controller()
    yield controller
    rig.uv_plug.set_fault(None)
    rig.white_plug.set_fault(None)
    await controller.safe()


def relays(rig: Rig) -> tuple[bool, bool]:
    return rig.uv_plug.relay_on, rig.white_plug.relay_on


# -- switching ---------------------------------------------------------------


async def test_white_uv_off_set_both_plugs(rig: Rig, ctl: LightController) -> None:
    assert ctl.state == "unknown" and ctl.toggles == 0

    t = await ctl.to_white()
    assert relays(rig) == (False, True)
    assert ctl.state == "white" and ctl.since == t and ctl.toggles == 1
    assert t <= time.monotonic()

    t = await ctl.to_uv()
    assert relays(rig) == (True, False)
    assert ctl.state == "uv" and ctl.since == t and ctl.toggles == 2

    t = await ctl.to_off()
    assert relays(rig) == (False, False)
    assert ctl.state == "off" and ctl.since == t and ctl.toggles == 3

    t = await ctl.to_uv()
    t = await ctl.to_white()
    assert relays(rig) == (False, True)
    assert ctl.state == "white" and ctl.since == t and ctl.toggles == 5


async def test_same_state_is_a_no_op(rig: Rig, ctl: LightController) -> None:
    for target in ("white", "uv", "off"):
        switch = getattr(ctl, f"to_{target}")
        t = await switch()
        toggles = ctl.toggles
        flips = (
            len(LampReader(rig.uv_plug.lamp_path).state().transitions),
            len(LampReader(rig.white_plug.lamp_path).state().transitions),
        )
        assert await switch() == t
        assert ctl.toggles == toggles and ctl.since == t and ctl.state == target
        assert (
            len(LampReader(rig.uv_plug.lamp_path).state().transitions),
            len(LampReader(rig.white_plug.lamp_path).state().transitions),
        ) == flips


async def test_white_and_uv_are_never_commanded_on_together(tmp_path: Path) -> None:
    # Zero relay latency: the lamp files then record exactly when each plug
    # acted on its command, so an overlap means both were commanded on.
    async with make_rig(tmp_path, latency=(0.0, 0.0)) as rig:
        ctl = rig.controller()
        try:
            for _ in range(10):
                await ctl.to_white()
                await ctl.to_uv()
                await ctl.to_white()
                await ctl.to_off()
                await ctl.to_uv()
                await ctl.to_off()
        finally:
            await ctl.safe()
        assert len(on_intervals(rig.uv_plug)) == 20 and len(on_intervals(rig.white_plug)) == 20
        assert overlaps(rig.uv_plug, rig.white_plug) == []


# -- UV bookkeeping and the dead-man -----------------------------------------


async def test_to_uv_arms_the_deadman_and_tracks_the_budget(rig: Rig, ctl: LightController) -> None:
    assert ctl.uv_on_since is None and ctl.uv_budget_left() == MAX_UV_S
    t = await ctl.to_uv()
    assert ctl.uv_on_since == t
    (rule,) = rig.uv_plug.countdown_rules
    assert rule.enabled and not rule.turn_on and rule.delay_s == math.floor(MAX_UV_S)
    assert rig.white_plug.countdown_rules == ()
    assert rig.uv.supports_deadman is True

    first = ctl.uv_budget_left()
    assert 0 < first < MAX_UV_S
    await wait_until(lambda: ctl.uv_budget_left() < first - 0.02, "budget going down")
    assert ctl.uv_budget_left(now=t + 1.5) == pytest.approx(MAX_UV_S - 1.5)

    await ctl.to_white()
    assert ctl.uv_on_since is None and ctl.uv_budget_left() == MAX_UV_S
    assert rig.uv_plug.countdown_rules == ()


async def test_max_uv_s_guard_switches_uv_off(rig: Rig) -> None:
    ctl = rig.controller(max_uv_s=0.5)
    try:
        t_on = await ctl.to_uv()
        assert rig.uv_plug.relay_on is True
        t_off = await wait_until(lambda: not rig.uv_plug.relay_on, "the guard switched UV off", timeout=2.0)
        await wait_until(lambda: ctl.state == "unknown", "state unknown after the guard")
        assert t_off - t_on >= 0.45
        # The controller did it (and cleared the rule), not the plug's own 1 s countdown.
        assert rig.uv_plug.countdown_rules == ()
        assert ctl.uv_on_since is None
        assert rig.uv.wanted is False

        # And UV can be switched on again afterwards.
        await ctl.to_uv()
        assert ctl.state == "uv" and rig.uv_plug.relay_on is True
    finally:
        await ctl.safe()
    assert rig.uv_plug.relay_on is False


# -- safety on failure -------------------------------------------------------


async def test_safe_switches_uv_off_while_white_is_frozen(rig: Rig, ctl: LightController) -> None:
    await ctl.to_uv()
    rig.white_plug.set_fault("freeze")
    t0 = time.monotonic()
    await ctl.safe()
    assert time.monotonic() - t0 < TIMEOUT_S, "safe() must not wait on the white plug"
    assert rig.uv_plug.relay_on is False
    assert rig.uv_plug.countdown_rules == ()
    assert ctl.state == "unknown" and ctl.uv_on_since is None


async def test_safe_never_raises_when_uv_refuses(
    rig: Rig, ctl: LightController, caplog: pytest.LogCaptureFixture
) -> None:
    await ctl.to_uv()
    rig.uv_plug.set_fault("refuse")
    await ctl.safe()  # must not raise
    errors = [
        r.getMessage() for r in caplog.records if r.name == "luvd.capture.lighting" and r.levelno == logging.ERROR
    ]
    assert any("uv1" in m for m in errors), errors
    assert ctl.state == "unknown"
    # It could not switch UV off, so the plug's own countdown is all that is left.
    assert rig.uv_plug.relay_on is True
    (rule,) = rig.uv_plug.countdown_rules
    assert rule.enabled

    rig.uv_plug.set_fault(None)
    await ctl.safe()
    assert rig.uv_plug.relay_on is False


@pytest.mark.parametrize("fault", ["refuse", "drop"])
async def test_to_uv_with_white_down_leaves_uv_off(rig: Rig, ctl: LightController, fault: str) -> None:
    await ctl.to_off()
    rig.white_plug.set_fault(fault)  # type: ignore[arg-type]
    with pytest.raises(LightsUnavailable, match="white1"):
        await ctl.to_uv()
    assert rig.uv_plug.relay_on is False
    # The white lamp's state is unknown, so UV must not even have flashed on.
    assert on_intervals(rig.uv_plug) == []
    assert ctl.state == "unknown"
    assert ctl.uv_on_since is None
    assert ctl.toggles == 1
    assert rig.uv.wanted is False

    rig.white_plug.set_fault(None)
    await ctl.to_uv()
    assert relays(rig) == (True, False)


# -- read-back ---------------------------------------------------------------


async def test_verify_after_normal_switches(rig: Rig, ctl: LightController) -> None:
    for switch in (ctl.to_white, ctl.to_uv, ctl.to_off):
        await switch()
        await ctl.verify()


async def test_verify_catches_a_plug_that_ignores_commands(rig: Rig, ctl: LightController) -> None:
    await ctl.to_white()
    await ctl.verify()
    rig.uv_plug.set_fault("ignore")
    await ctl.to_uv()  # the UV plug says ok
    assert rig.uv_plug.relay_on is False
    with pytest.raises(LightingNotVerified, match="uv1") as info:
        await ctl.verify()
    assert "off" in str(info.value) and "told on" in str(info.value)


def test_uv_budget_follows_the_plugs_whole_second_countdown() -> None:
    # A plug counts whole seconds, so with max_uv_s = 2.5 its rule fires at 2 s:
    # the daemon must not plan UV time the plug will cut short.
    assert LightController([], [], max_uv_s=2.5).uv_budget_left() == 2.0
    assert LightController([], [], max_uv_s=0.5).uv_budget_left() == 0.5
    assert LightController([], [], max_uv_s=5.0).uv_budget_left() == 5.0
