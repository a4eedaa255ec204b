"""The simulated HS300 strip, driven by python-kasa's own strip classes over real TCP: what a real strip does."""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path

import kasa
import pytest

from luvd.sim.strip import HS300_OUTLETS, SimStrip
from luvd.sim.world import LampReader, lamp_file
from tests.support import wait_until

FAST = (0.001, 0.002)


@pytest.fixture
async def strip(tmp_path: Path) -> AsyncIterator[SimStrip]:
    async with SimStrip(world_dir=tmp_path, alias="bench", relay_latency_s=FAST, rng_seed=3) as s:
        yield s


@pytest.fixture
async def device(strip: SimStrip) -> AsyncIterator[kasa.Device]:
    connection = kasa.DeviceConnectionParameters(kasa.DeviceFamily.IotSmartPlugSwitch, kasa.DeviceEncryptionType.Xor)
    config = kasa.DeviceConfig(host="127.0.0.1", port_override=strip.port, connection_type=connection)
    dev = await kasa.Device.connect(config=config)
    try:
        yield dev
    finally:
        await dev.disconnect()


async def test_python_kasa_sees_a_strip_of_six_named_sockets(strip: SimStrip, device: kasa.Device) -> None:
    assert device.device_type is kasa.DeviceType.Strip and device.model == "HS300"
    assert [child.alias for child in device.children] == [f"bench {i}" for i in range(1, HS300_OUTLETS + 1)]
    assert "relay_state" not in device.sys_info, "a strip has no top-level relay state"


async def test_a_socket_switched_by_its_context_switches_alone(strip: SimStrip, device: kasa.Device) -> None:
    await device.children[2].turn_on()
    assert strip.sockets_on == [False, False, True, False, False, False]
    await device.update()
    assert [child.is_on for child in device.children] == strip.sockets_on


async def test_a_request_without_context_switches_every_socket(strip: SimStrip, device: kasa.Device) -> None:
    await device.protocol.query({"system": {"set_relay_state": {"state": 1}}})
    assert strip.sockets_on == [True] * HS300_OUTLETS


async def test_an_unknown_socket_is_an_error_and_switches_nothing(strip: SimStrip, device: kasa.Device) -> None:
    reply = await device.protocol.query(
        {"context": {"child_ids": ["not-a-socket"]}, "system": {"set_relay_state": {"state": 1}}}
    )
    assert reply["system"]["err_code"] != 0
    assert strip.sockets_on == [False] * HS300_OUTLETS


async def test_each_socket_has_its_own_countdown(strip: SimStrip, device: kasa.Device) -> None:
    arm = {"delete_all_rules": {}, "add_rule": {"enable": 1, "delay": 0.2, "act": 0, "name": "deadman"}}
    await device.protocol.query({"system": {"set_relay_state": {"state": 1}}})  # every socket on
    reply = await device.protocol.query({"context": {"child_ids": [strip.child_id(4)]}, "count_down": arm})
    assert reply["count_down"]["add_rule"]["err_code"] == 0
    assert [len(socket.rules) for socket in strip.outlets] == [0, 0, 0, 0, 1, 0]
    await wait_until(lambda: not strip.outlets[4].on, "socket 4's countdown fires")
    assert strip.sockets_on == [True, True, True, True, False, True]


async def test_each_socket_lights_its_own_lamp_found_by_index_or_name(strip: SimStrip, device: kasa.Device) -> None:
    await device.children[1].turn_on()
    for key in (1, "bench 2"):
        lamp = LampReader(lamp_file(strip.world_dir, strip.host, strip.port, key))
        assert lamp.state().transitions[-1].on is True
    assert LampReader(strip.outlet_lamp(0)).state().transitions[-1].on is False


async def test_a_restart_leaves_every_socket_off_and_dark(strip: SimStrip, device: kasa.Device) -> None:
    await device.protocol.query({"system": {"set_relay_state": {"state": 1}}})
    await strip.restart()
    assert strip.sockets_on == [False] * HS300_OUTLETS
    assert all(LampReader(strip.outlet_lamp(i)).state().transitions[-1].on is False for i in range(HS300_OUTLETS))
