"""SmartLight against a live SMART plug simulator: real python-kasa, KLAP v2 over real HTTP on loopback."""

from __future__ import annotations

import os
import stat
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest

from luvd.capture.drivers import make_lights
from luvd.config import LightConfig, RigConfig
from luvd.errors import LightsUnavailable
from luvd.lights.smart import SmartLight
from luvd.sim.harness import free_port
from luvd.sim.plug import SimPlug
from luvd.sim.smart import SmartSimPlug
from tests.support import wait_until

USER, PASSWORD = "lab@example.org", "uv-s3cret"
TIMEOUT_S = 1.0


def smart_config(port: int, role: str = "uv", **changes: Any) -> LightConfig:
    fields = {"role": role, "protocol": "smart", "host": "127.0.0.1", "port": port, "timeout_s": TIMEOUT_S}
    return LightConfig.model_validate(fields | {"username": USER, "password": PASSWORD} | changes)


@pytest.fixture
async def plug(tmp_path: Path) -> AsyncIterator[SmartSimPlug]:
    async with SmartSimPlug(username=USER, password=PASSWORD, world_dir=tmp_path, rng_seed=1) as p:
        yield p


@pytest.fixture
async def light(plug: SmartSimPlug) -> AsyncIterator[SmartLight]:
    async with SmartLight("uv1", smart_config(plug.port)) as lt:
        yield lt


async def test_on_off_read_back(plug: SmartSimPlug, light: SmartLight) -> None:
    assert light.reachable and await light.state() is False
    await light.set(True)
    assert plug.relay_on and await light.state() is True and light.wanted is True
    await light.set(False)
    assert not plug.relay_on and await light.state() is False


async def test_the_dead_man_rides_in_the_switch_on_round_trip(plug: SmartSimPlug, light: SmartLight) -> None:
    await light.set(True, deadman_s=30.9)  # the first arm also sets the plug's auto-off
    await light.set(False)
    before = plug.requests
    await light.set(True, deadman_s=30.9)
    assert plug.requests == before + 1, "switch, clear and rule in one multipleRequest"
    [rule] = plug.countdown_rules
    assert rule.enabled and rule.delay_s == 30 and not rule.turn_on  # whole seconds, rounded down
    assert light.supports_deadman is True
    await light.set(False)
    assert plug.countdown_rules == (), "an off clears the rule, so it cannot cut a later manual switch-on"


async def test_the_countdown_turns_uv_off_when_luvd_is_gone(plug: SmartSimPlug) -> None:
    light = SmartLight("uv1", smart_config(plug.port))
    await light.open()
    await light.set(True, deadman_s=1.2)
    del light  # killed: no off, no close
    await wait_until(lambda: not plug.relay_on, "the plug's own countdown switched UV off", timeout=3)


async def test_auto_off_is_a_coarser_backstop_and_the_labs_setting_comes_back(plug: SmartSimPlug) -> None:
    async with SmartLight("uv1", smart_config(plug.port)) as light:
        await light.set(True, deadman_s=150)
        assert plug.auto_off == (True, 3), "whole minutes, just past the dead-man"
        await light.set(False)
    assert plug.auto_off == (False, 120)


async def test_probe_clears_a_stale_rule(plug: SmartSimPlug) -> None:
    async with SmartLight("uv1", smart_config(plug.port)) as first:
        await first.set(True, deadman_s=60)
    assert len(plug.countdown_rules) == 1, "a daemon that died left its rule"
    async with SmartLight("uv1", smart_config(plug.port)) as light:
        assert await light.probe_deadman() is True
    assert plug.countdown_rules == ()


async def test_wrong_password_says_so(plug: SmartSimPlug) -> None:
    light = SmartLight("uv1", smart_config(plug.port, password="not-it"))
    with pytest.raises(LightsUnavailable, match=r"does not accept the account: check lights\.uv1\.username"):
        await light.set(True)
    assert not plug.relay_on and not light.reachable


async def test_an_iot_setting_against_a_smart_plug_points_at_the_protocol(plug: SmartSimPlug) -> None:
    cfg = LightConfig(role="uv", host="127.0.0.1", port=plug.port, timeout_s=TIMEOUT_S)
    [light] = make_lights(RigConfig.model_construct(lights={"uv1": cfg}))
    with pytest.raises(LightsUnavailable, match=r"protocol = 'iot'.*luvd plugs discover --host 127\.0\.0\.1"):
        await light.set(True)
    assert not plug.relay_on


async def test_a_smart_setting_against_an_iot_plug_points_at_the_protocol(tmp_path: Path) -> None:
    async with SimPlug(world_dir=tmp_path) as iot, SmartLight("uv1", smart_config(iot.port)) as light:
        with pytest.raises(LightsUnavailable, match=r"protocol = 'smart'.*luvd plugs discover"):
            await light.set(True)
        assert not iot.relay_on


async def test_nothing_listening_is_told_apart() -> None:
    light = SmartLight("uv1", smart_config(free_port()))
    with pytest.raises(LightsUnavailable, match="connection refused"):
        await light.state()


async def test_the_password_can_come_from_the_environment(plug: SmartSimPlug, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = smart_config(plug.port, password=None, password_env="LUVD_TEST_PLUG_PASSWORD")
    monkeypatch.delenv("LUVD_TEST_PLUG_PASSWORD", raising=False)
    with pytest.raises(LightsUnavailable, match="password_env: the environment variable LUVD_TEST_PLUG_PASSWORD"):
        await SmartLight("uv1", cfg).state()
    monkeypatch.setenv("LUVD_TEST_PLUG_PASSWORD", PASSWORD)
    async with SmartLight("uv1", cfg) as light:
        assert await light.state() is False


async def test_a_password_file_others_can_read_is_refused(plug: SmartSimPlug, tmp_path: Path) -> None:
    secret = tmp_path / "plug-password"
    secret.write_text(PASSWORD + "\n")
    os.chmod(secret, 0o644)
    cfg = smart_config(plug.port, password=None, password_file=str(secret))
    with pytest.raises(LightsUnavailable, match="can be read by others.*chmod 600"):
        await SmartLight("uv1", cfg).state()
    os.chmod(secret, stat.S_IRUSR | stat.S_IWUSR)
    async with SmartLight("uv1", cfg) as light:
        assert await light.state() is False


def test_make_lights_picks_the_driver_by_protocol() -> None:
    rig = RigConfig.model_construct(
        lights={"uv": smart_config(80), "white": LightConfig(role="white", host="127.0.0.1", port=9999)}
    )
    assert [type(light).__name__ for light in make_lights(rig)] == ["SmartLight", "IotLight"]


# -- faults and restarts -------------------------------------------------------

CAUSES = {
    "refuse": "refused",
    "freeze": "no answer",
    "garbage": "not a Kasa answer",
    "drop": "closed|disconnected",
}


@pytest.mark.parametrize("mode", sorted(CAUSES))
async def test_fault_is_bounded_named_and_recovers(plug: SmartSimPlug, light: SmartLight, mode: str) -> None:
    await light.set(True)
    plug.set_fault(mode)  # type: ignore[arg-type]
    for call in (light.state, lambda: light.set(False)):
        t0 = time.monotonic()
        with pytest.raises(LightsUnavailable, match=CAUSES[mode]) as info:
            await call()
        assert "'uv1'" in str(info.value) and f"127.0.0.1:{plug.port}" in str(info.value)
        assert time.monotonic() - t0 < TIMEOUT_S * 2 + 0.5, "bounded, whatever the fault"
        assert light.reachable is False
    assert plug.relay_on is True, "no command got through the fault"
    plug.set_fault(None)
    await light.set(False)
    assert light.reachable and not plug.relay_on and await light.state() is False


async def test_ignore_fault_acknowledges_but_the_relay_stays(plug: SmartSimPlug, light: SmartLight) -> None:
    plug.set_fault("ignore")
    await light.set(True)  # the plug says ok
    assert not plug.relay_on and await light.state() is False, "state() reads the relay, never echoes the command"
    plug.set_fault(None)
    await light.set(True)
    assert await light.state() is True


async def test_restart_is_noticed_and_uv_comes_back_only_with_its_dead_man(
    plug: SmartSimPlug, light: SmartLight
) -> None:
    await light.set(True, deadman_s=5)
    await plug.restart()  # sessions, rules and relay go with the power
    assert not plug.relay_on and plug.countdown_rules == ()
    assert await light.ensure() is True, "a new KLAP handshake, then the wanted state again"
    assert plug.relay_on
    [rule] = plug.countdown_rules
    assert rule.enabled and not rule.turn_on and 1 <= rule.delay_s <= 4


async def test_a_restarted_plug_slow_at_the_handshake_answers_the_very_next_call(plug: SmartSimPlug) -> None:
    # Each handshake request takes 60 % of the call's timeout: the two of them and the
    # call overrun one call's budget, and fit the budget of a new session.
    async with SmartLight("uv1", smart_config(plug.port, timeout_s=0.25)) as light:
        await light.set(True)
        plug.handshake_delay_s = 0.15
        await plug.restart()
        await light.set(True)  # the old session is refused; a new one, then the call again
        assert plug.relay_on and light.reachable


async def test_ensure_does_not_undo_a_fired_dead_man(plug: SmartSimPlug, light: SmartLight) -> None:
    await light.set(True, deadman_s=1)
    await wait_until(lambda: not plug.relay_on, "countdown fired", timeout=2.5)
    assert await light.ensure() is False
    assert not plug.relay_on and light.wanted is False


# -- older firmware: the AES transport -----------------------------------------


async def test_older_firmware_over_aes(tmp_path: Path) -> None:
    async with SmartSimPlug(username=USER, password=PASSWORD, encryption="aes", world_dir=tmp_path) as plug:
        async with SmartLight("uv1", smart_config(plug.port, encryption="aes")) as light:
            await light.set(True, deadman_s=10)
            assert plug.relay_on and await light.state() is True
            [rule] = plug.countdown_rules
            assert rule.enabled and rule.delay_s == 10 and not rule.turn_on
            await light.set(False)
            assert not plug.relay_on and plug.countdown_rules == ()
        wrong = SmartLight("uv1", smart_config(plug.port, encryption="aes", password="not-it"))
        with pytest.raises(LightsUnavailable, match="does not accept the account"):
            await wrong.state()
