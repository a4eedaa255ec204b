"""The simulated SMART plug, seen the way luvd sees a real one: through python-kasa over KLAP v2 on HTTP.

Every test talks HTTP to a live SmartSimPlug with python-kasa's Device class,
its SMART protocol and KLAP transport, or its ``kasa`` command line tool, so
the simulator's handshake, cipher and answers are checked against a client
it shares no code with.
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import kasa
import pytest
from kasa.exceptions import SmartErrorCode

from luvd.sim.smart import SmartSimPlug
from luvd.sim.world import LampReader
from tests.support import run_kasa_cli, wait_until

USER, PASSWORD = "lab@example.org", "uv-s3cret"
LATENCY = (0.040, 0.080)


def smart_config(port: int, password: str = PASSWORD) -> kasa.DeviceConfig:
    return kasa.DeviceConfig(
        host="127.0.0.1",
        port_override=port,
        timeout=2,
        credentials=kasa.Credentials(USER, password),
        connection_type=kasa.DeviceConnectionParameters(
            kasa.DeviceFamily.SmartTapoPlug, kasa.DeviceEncryptionType.Klap, login_version=2
        ),
    )


def countdown(delay: float, on: bool = False) -> dict[str, Any]:
    return {"add_countdown_rule": {"enable": True, "delay": delay, "desired_states": {"on": on}}}


@pytest.fixture
async def plug(tmp_path: Path) -> AsyncIterator[SmartSimPlug]:
    async with SmartSimPlug(
        username=USER, password=PASSWORD, world_dir=tmp_path, relay_latency_s=LATENCY, rng_seed=1
    ) as p:
        yield p


@pytest.fixture
async def dev(plug: SmartSimPlug) -> AsyncIterator[kasa.Device]:
    device = await kasa.Device.connect(config=smart_config(plug.port))
    yield device
    await device.disconnect()


async def test_python_kasa_takes_it_for_a_p110(plug: SmartSimPlug, dev: kasa.Device) -> None:
    assert dev.model == "P110" and dev.alias == "luvd-sim" and dev.is_on is False
    assert {"DeviceModule", "Time", "AutoOff", "Cloud"} <= set(dev.modules)
    assert dev.mac.startswith("02:"), "a locally administered MAC, never a real TP-Link one"


async def test_a_kp125m_answers_as_a_kasa_plug(tmp_path: Path) -> None:
    async with SmartSimPlug(username=USER, password=PASSWORD, model="KP125M", world_dir=tmp_path) as plug:
        device = await kasa.Device.connect(config=smart_config(plug.port))
        try:
            assert device.model == "KP125M"
            assert device.sys_info["type"] == "SMART.KASAPLUG"
        finally:
            await device.disconnect()


async def test_on_and_off_reach_the_relay_and_then_the_lamp(plug: SmartSimPlug, dev: kasa.Device) -> None:
    sent = time.monotonic()
    await dev.turn_on()
    answered = time.monotonic()
    assert plug.relay_on
    await dev.update()
    assert dev.is_on
    [dark, lit] = LampReader(plug.lamp_path).state().transitions
    assert (dark.on, lit.on) == (False, True)
    assert sent + LATENCY[0] <= lit.t <= answered + LATENCY[1], "the contacts close after the relay answers"
    await dev.turn_off()
    assert not plug.relay_on
    assert [t.on for t in LampReader(plug.lamp_path).state().transitions][-1] is False


async def test_kasa_cli_switches_the_relay(plug: SmartSimPlug) -> None:
    code, out = await run_kasa_cli(plug.port, "--type", "smart", "--username", USER, "--password", PASSWORD, "on")
    assert code == 0, out
    assert plug.relay_on
    code, out = await run_kasa_cli(plug.port, "--type", "smart", "--username", USER, "--password", PASSWORD, "state")
    assert code == 0 and "P110" in out, out


async def test_wrong_password_is_an_authentication_error(plug: SmartSimPlug) -> None:
    with pytest.raises(kasa.AuthenticationError, match="did not match our challenge"):
        await kasa.Device.connect(config=smart_config(plug.port, password="not-it"))
    assert not plug.relay_on


async def test_countdown_fires_and_a_spent_rule_blocks_the_next(plug: SmartSimPlug, dev: kasa.Device) -> None:
    await dev.turn_on()
    added = await dev.protocol.query(countdown(0.2))
    [rule] = plug.countdown_rules
    assert rule.id == added["add_countdown_rule"]["id"] and rule.enabled and not rule.turn_on
    await wait_until(lambda: not plug.relay_on, "countdown switched the relay off", timeout=2)
    listed = await dev.protocol.query({"get_countdown_rules": {"start_index": 0}})
    assert listed["get_countdown_rules"]["rule_list"][0]["enable"] is False, "a fired rule stays, disabled"
    with pytest.raises(kasa.DeviceError) as info:
        await dev.protocol.query(countdown(5))
    assert info.value.error_code is SmartErrorCode.COUNTDOWN_CONFLICT_ERROR
    await dev.protocol.query({"remove_countdown_rules": {"remove_all": True}})
    assert plug.countdown_rules == ()
    await dev.protocol.query(countdown(5))
    assert len(plug.countdown_rules) == 1


async def test_countdown_runs_on_after_the_client_is_gone(plug: SmartSimPlug, dev: kasa.Device) -> None:
    await dev.turn_on()
    await dev.protocol.query(countdown(0.2))
    await dev.disconnect()
    await wait_until(lambda: not plug.relay_on, "countdown fired with no client connected", timeout=2)


async def test_countdown_rules_need_params_as_a_p110_does(plug: SmartSimPlug, dev: kasa.Device) -> None:
    with pytest.raises(kasa.DeviceError) as info:
        await dev.protocol.query({"get_countdown_rules": None})
    assert info.value.error_code is SmartErrorCode.PARAMS_ERROR


async def test_unknown_methods_answer_with_an_error(plug: SmartSimPlug, dev: kasa.Device) -> None:
    with pytest.raises(kasa.DeviceError) as info:
        await dev.protocol.query({"get_energy_usage": None})
    assert info.value.error_code is SmartErrorCode.UNKNOWN_METHOD_ERROR


async def test_auto_off_is_set_through_python_kasa(plug: SmartSimPlug, dev: kasa.Device) -> None:
    auto_off = dev.modules["AutoOff"]
    await auto_off.set_delay(3)  # type: ignore[attr-defined]
    await dev.update()  # python-kasa sends each setting with the other as it last read it
    await auto_off.set_enabled(True)  # type: ignore[attr-defined]
    assert plug.auto_off == (True, 3)
    await dev.update()
    assert auto_off.enabled and auto_off.delay == 3  # type: ignore[attr-defined]


async def test_a_closed_plug_is_dark_and_forgets_its_rules(tmp_path: Path) -> None:
    plug = SmartSimPlug(username=USER, password=PASSWORD, world_dir=tmp_path)
    async with plug:
        device = await kasa.Device.connect(config=smart_config(plug.port))
        await device.turn_on()
        await device.protocol.query(countdown(60))
        await device.disconnect()
    assert not plug.relay_on and plug.countdown_rules == ()
    state = LampReader(plug.lamp_path).state()
    assert state.output_at(state.transitions[-1].t + 1.0) < 1e-6
