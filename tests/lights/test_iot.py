"""IotLight against a live SimPlug: real python-kasa, real TCP on loopback.

Nothing here is mocked. The plug is the simulator from ``luvd.sim.plug``,
which speaks the IOT protocol, runs countdown rules on real timers and
misbehaves on demand, so every assertion is about what the plug's relay
actually did.
"""

from __future__ import annotations

import logging
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from luvd.config import LightConfig
from luvd.errors import LightsUnavailable
from luvd.lights.iot import DEADMAN_RULE_NAME, IotLight
from luvd.sim.plug import SimPlug
from luvd.sim.world import LampReader
from tests.support import wait_until

FAST = (0.001, 0.002)
TIMEOUT_S = 0.3


# -- helpers -----------------------------------------------------------------


def light_config(port: int, role: str = "uv") -> LightConfig:
    return LightConfig(role=role, host="127.0.0.1", port=port, timeout_s=TIMEOUT_S)  # type: ignore[arg-type]


class NoCountdownPlug(SimPlug):
    """A plug whose firmware has no count_down module (as some models ship)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        del self._modules["count_down"]


def kasa_warnings(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "luvd.lights.kasa" and r.levelno == logging.WARNING]


@pytest.fixture
async def plug(tmp_path: Path) -> AsyncIterator[SimPlug]:
    async with SimPlug(port=0, world_dir=tmp_path, relay_latency_s=FAST, rng_seed=7) as p:
        yield p


@pytest.fixture
async def light(plug: SimPlug) -> AsyncIterator[IotLight]:
    async with IotLight("uv1", light_config(plug.port)) as lt:
        yield lt


# -- switching ---------------------------------------------------------------


async def test_on_off_read_back_over_one_connection(plug: SimPlug, light: IotLight) -> None:
    assert light.role == "uv"
    assert plug.connection_count == 1
    assert await light.state() is False

    await light.set(True)
    assert plug.relay_on is True
    assert await light.state() is True
    assert light.wanted is True and light.reachable is True

    await light.set(False)
    assert plug.relay_on is False
    assert await light.state() is False
    assert light.wanted is False

    for _ in range(5):
        await light.set(True)
        await light.set(False)
    # The lamp really followed the relay, through the world file.
    assert LampReader(plug.lamp_path).state().transitions[-1].on is False
    assert len(LampReader(plug.lamp_path).state().transitions) >= 13
    assert plug.connection_count == 1, "every call must reuse the one persistent connection"


async def test_context_manager_opens_and_closes(plug: SimPlug) -> None:
    async with IotLight("white1", light_config(plug.port, "white")) as lt:
        assert lt.role == "white"
        await wait_until(lambda: plug.connection_count == 1, "connected on open()")
    await wait_until(lambda: plug.connection_count == 0, "disconnected on exit")


async def test_close_is_idempotent(plug: SimPlug) -> None:
    never_opened = IotLight("spare", light_config(plug.port))
    await never_opened.close()
    await never_opened.close()

    lt = IotLight("uv1", light_config(plug.port))
    await lt.open()
    await lt.set(True)
    await lt.close()
    await wait_until(lambda: plug.connection_count == 0, "connection closed")
    await lt.close()
    await lt.close()
    assert plug.connection_count == 0
    assert plug.relay_on is True, "closing must not switch the plug"


# -- the dead-man countdown --------------------------------------------------


async def test_deadman_arms_a_countdown_rule_and_set_false_clears_it(plug: SimPlug, light: IotLight) -> None:
    assert light.supports_deadman is None
    await light.set(True, deadman_s=7.9)
    assert plug.relay_on is True
    (rule,) = plug.countdown_rules
    assert rule.name == DEADMAN_RULE_NAME
    assert rule.enabled and rule.turn_on is False
    assert rule.delay_s == 7  # whole seconds, rounded down so the bound holds
    assert 0 < rule.remain_s <= 7
    assert light.supports_deadman is True

    # Re-arming replaces the rule (plugs hold only one) instead of failing.
    await light.set(True, deadman_s=3.2)
    (rule,) = plug.countdown_rules
    assert rule.delay_s == 3 and rule.enabled

    await light.set(False)
    assert plug.relay_on is False
    assert plug.countdown_rules == (), "a stale rule could cut a later manual switch-on"


async def test_deadman_really_fires(plug: SimPlug, light: IotLight) -> None:
    t0 = time.monotonic()
    await light.set(True, deadman_s=1)
    assert plug.relay_on is True
    t_off = await wait_until(lambda: not plug.relay_on, "countdown switched the relay off", timeout=2.5)
    assert t_off - t0 >= 0.9, "fired too early for a 1 s rule"
    assert await light.state() is False
    (rule,) = plug.countdown_rules
    assert not rule.enabled  # fired rules stay, disabled, like firmware


async def test_probe_deadman_clears_a_stale_rule(plug: SimPlug, light: IotLight) -> None:
    # A rule left behind by a daemon that died.
    plug.handle({"count_down": {"add_rule": {"enable": 1, "delay": 30, "act": 0, "name": "stale"}}})
    assert len(plug.countdown_rules) == 1
    assert await light.probe_deadman() is True
    assert plug.countdown_rules == ()
    assert light.supports_deadman is True


async def test_plug_without_countdown_still_switches(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="luvd.lights.kasa")
    async with (
        NoCountdownPlug(port=0, world_dir=tmp_path, relay_latency_s=FAST) as plug,
        IotLight("uv-old", light_config(plug.port)) as lt,
    ):
        await lt.set(True, deadman_s=5)
        assert plug.relay_on is True
        assert await lt.state() is True
        assert lt.supports_deadman is False
        warnings = kasa_warnings(caplog)
        assert any("'uv-old'" in m and "countdown" in m for m in warnings), warnings

        # Known now: later switch-ons do not ask again, and still work.
        await lt.set(False)
        await lt.set(True, deadman_s=5)
        assert plug.relay_on is True
        await lt.set(False)
        assert plug.relay_on is False
        assert len([m for m in kasa_warnings(caplog) if "countdown" in m]) == 1, "warn once, not per switch"

        assert await lt.probe_deadman() is False
        assert lt.supports_deadman is False


async def test_probe_deadman_on_a_plug_without_countdown(tmp_path: Path) -> None:
    async with (
        NoCountdownPlug(port=0, world_dir=tmp_path, relay_latency_s=FAST) as plug,
        IotLight("uv-old", light_config(plug.port)) as lt,
    ):
        assert await lt.probe_deadman() is False
        assert lt.supports_deadman is False
        await lt.set(True, deadman_s=5)  # must not even try to arm
        assert plug.relay_on is True


# -- faults ------------------------------------------------------------------

CAUSES = {
    "refuse": "refused",
    "freeze": "no answer",
    "garbage": "not a Kasa answer",
    "drop": "closed",
}


@pytest.mark.parametrize("mode", sorted(CAUSES))
async def test_fault_is_bounded_named_and_recovers(plug: SimPlug, light: IotLight, mode: str) -> None:
    await light.set(True)
    assert light.reachable is True
    plug.set_fault(mode)  # type: ignore[arg-type]

    for call in (light.state, lambda: light.set(False)):
        t0 = time.monotonic()
        with pytest.raises(LightsUnavailable) as info:
            await call()
        elapsed = time.monotonic() - t0
        message = str(info.value)
        assert "'uv1'" in message and f"127.0.0.1:{plug.port}" in message, message
        assert CAUSES[mode] in message, message
        if mode == "freeze":
            assert elapsed < TIMEOUT_S * 2 + 0.5, f"{mode}: stalled {elapsed:.2f} s"
        else:
            assert elapsed < 0.5, f"{mode}: took {elapsed:.2f} s"
        assert light.reachable is False
    assert plug.relay_on is True, "no command got through the fault"

    plug.set_fault(None)
    await light.set(False)
    assert light.reachable is True
    assert plug.relay_on is False
    assert await light.state() is False
    await wait_until(lambda: plug.connection_count == 1, "back to one connection")


async def test_ignore_fault_acknowledges_but_relay_stays(plug: SimPlug, light: IotLight) -> None:
    plug.set_fault("ignore")
    await light.set(True)  # the plug says ok
    assert light.reachable is True
    assert plug.relay_on is False
    assert await light.state() is False, "state() must read the relay, not echo the command"
    plug.set_fault(None)
    await light.set(True)
    assert await light.state() is True


# -- restarts and late plugs -------------------------------------------------


async def test_restart_is_noticed_and_wanted_state_restored(plug: SimPlug, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="luvd.lights.kasa")
    async with IotLight("white1", light_config(plug.port, "white")) as lt:
        await lt.set(True)
        assert await lt.ensure() is True
        assert kasa_warnings(caplog) == [], "nothing to restore yet"

        await plug.restart()
        assert plug.relay_on is False
        assert await lt.ensure() is True
        assert plug.relay_on is True
        warnings = kasa_warnings(caplog)
        assert len(warnings) == 1 and "'white1'" in warnings[0] and "restarted" in warnings[0], warnings
        assert await lt.state() is True
        await wait_until(lambda: plug.connection_count == 1, "one connection after the restart")

        # Wanted off: a restart needs no repair.
        await lt.set(False)
        await plug.restart()
        assert await lt.ensure() is False
        assert plug.relay_on is False
        assert len(kasa_warnings(caplog)) == 1


async def test_restart_restores_uv_with_its_deadman(plug: SimPlug, light: IotLight) -> None:
    await light.set(True, deadman_s=5)
    await plug.restart()  # rules vanish with the power
    assert plug.relay_on is False and plug.countdown_rules == ()
    assert await light.ensure() is True
    assert plug.relay_on is True
    # Back on only with the countdown re-armed, and not for longer than was left.
    (rule,) = plug.countdown_rules
    assert rule.enabled and rule.turn_on is False
    assert 1 <= rule.delay_s <= 4


async def test_ensure_does_not_undo_a_fired_deadman(plug: SimPlug, light: IotLight) -> None:
    await light.set(True, deadman_s=1)
    await wait_until(lambda: not plug.relay_on, "countdown fired", timeout=2.5)
    assert await light.ensure() is False
    assert plug.relay_on is False, "the plug's own bound switched UV off; luvd must not switch it back on"
    assert light.wanted is False
    assert await light.ensure() is False


async def test_plug_down_at_open_connects_later(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="luvd.lights.kasa")
    plug = SimPlug(port=0, world_dir=tmp_path, relay_latency_s=FAST)
    await plug.start()
    port = plug.port
    await plug.stop()  # the port is free again: nothing listens there

    lt = IotLight("uv1", light_config(port))
    try:
        t0 = time.monotonic()
        await lt.open()  # must not raise
        assert time.monotonic() - t0 < 1.0
        warnings = kasa_warnings(caplog)
        assert any("'uv1'" in m and "refused" in m for m in warnings), warnings
        assert lt.reachable is False

        with pytest.raises(LightsUnavailable, match="refused"):
            await lt.set(True)
        assert lt.reachable is False

        await plug.start()
        try:
            await lt.set(True)
            assert plug.relay_on is True
            assert await lt.state() is True
            assert lt.reachable is True
            assert plug.connection_count == 1
        finally:
            await lt.close()
    finally:
        await plug.stop()
