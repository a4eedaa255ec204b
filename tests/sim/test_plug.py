"""The simulated plug, seen the way luvd sees a real one: through python-kasa.

Every test talks TCP to a live SimPlug, either with python-kasa's Device
class, the ``kasa`` command line tool, or a raw socket using python-kasa's
own cipher, so the simulator's framing is checked against an implementation
it does not share.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import logging
import struct
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import kasa
import pytest
from kasa.transports.xortransport import XorEncryption

from luvd.sim.plug import (
    ERR_METHOD,
    ERR_MODULE,
    ERR_NO_ENTRY,
    ERR_TABLE_FULL,
    SimPlug,
    xor_decrypt,
    xor_encrypt,
)
from luvd.sim.world import LampReader, Transition, lamp_file
from tests.support import run_kasa_cli, wait_until

LATENCY = (0.040, 0.080)


# -- helpers -----------------------------------------------------------------


def kasa_config(port: int) -> kasa.DeviceConfig:
    return kasa.DeviceConfig(host="127.0.0.1", port_override=port, timeout=1)


async def raw_query(port: int, request: dict[str, Any]) -> dict[str, Any]:
    """One request on a fresh connection, framed by python-kasa's own code."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(XorEncryption.encrypt(json.dumps(request)))
        await writer.drain()
        async with asyncio.timeout(2):
            (length,) = struct.unpack(">I", await reader.readexactly(4))
            return json.loads(XorEncryption.decrypt(await reader.readexactly(length)))
    finally:
        writer.close()


def transitions(plug: SimPlug) -> tuple[Transition, ...]:
    return LampReader(plug.lamp_path).state().transitions


def causes(exc: BaseException) -> list[BaseException]:
    chain = []
    cur: BaseException | None = exc
    while cur is not None:
        chain.append(cur)
        cur = cur.__cause__ or cur.__context__
    return chain


async def run_cli(port: int, *args: str) -> tuple[int, str]:
    return await run_kasa_cli(port, "--type", "plug", *args)


def arm(delay: float, act: int = 0, name: str = "test") -> dict[str, Any]:
    return {"count_down": {"add_rule": {"enable": 1, "delay": delay, "act": act, "name": name}}}


@pytest.fixture
async def plug(tmp_path: Path) -> AsyncIterator[SimPlug]:
    async with SimPlug(world_dir=tmp_path, relay_latency_s=LATENCY, rng_seed=1) as p:
        yield p


@pytest.fixture
async def dev(plug: SimPlug) -> AsyncIterator[kasa.Device]:
    device = await kasa.Device.connect(config=kasa_config(plug.port))
    yield device
    await device.disconnect()


# -- protocol ----------------------------------------------------------------


def test_cipher_agrees_with_python_kasa() -> None:
    for text in ['{"system":{"get_sysinfo":{}}}', "", "ünïcødé ✓", "x" * 5000]:
        framed = XorEncryption.encrypt(text)
        assert xor_encrypt(text.encode()) == framed[4:]
        assert xor_decrypt(framed[4:]).decode() == text
        assert XorEncryption.decrypt(xor_encrypt(text.encode())) == text


async def test_python_kasa_accepts_the_plug(plug: SimPlug, dev: kasa.Device) -> None:
    assert isinstance(dev, kasa.iot.IotPlug)
    assert dev.device_type is kasa.DeviceType.Plug
    assert dev.alias == "luvd-sim"
    assert dev.model == "HS103"
    assert dev.mac.startswith("02:")
    assert dev.is_on is False
    assert dev.has_emeter is False
    assert dev.time.tzinfo is not None
    # Supported modules work, unsupported ones were recognised as such.
    assert set(dev.modules) == {"Time", "Led"}
    assert "state" in dev.features


async def test_unsupported_modules_and_methods_answer_with_errors(plug: SimPlug) -> None:
    reply = await raw_query(
        plug.port,
        {
            "system": {"get_sysinfo": {}, "set_relay_state": {"state": 1}, "no_such_method": {}},
            "time": {"get_time": {}},
            "emeter": {"get_realtime": {}},
            "schedule": {"get_rules": {}},
            "anti_theft": {"get_rules": {}},
            "cnCloud": {"get_info": {}},
        },
    )
    system = reply["system"]
    assert system["get_sysinfo"]["err_code"] == 0
    assert system["get_sysinfo"]["relay_state"] == 0  # answered before the switch, in request order
    assert system["set_relay_state"] == {"err_code": 0}
    assert system["no_such_method"]["err_code"] == ERR_METHOD
    assert reply["time"]["get_time"]["err_code"] == 0
    for module in ("emeter", "schedule", "anti_theft", "cnCloud"):
        assert reply[module] == {"err_code": ERR_MODULE, "err_msg": "module not support"}
    assert plug.relay_on


async def test_on_off_read_back(plug: SimPlug, dev: kasa.Device) -> None:
    await dev.turn_on()
    assert plug.relay_on
    await dev.update()
    assert dev.is_on
    await dev.turn_off()
    assert not plug.relay_on
    await dev.update()
    assert not dev.is_on


async def test_kasa_cli_switches_the_relay(plug: SimPlug) -> None:
    rc, out = await run_cli(plug.port, "on")
    assert rc == 0, out
    assert plug.relay_on
    rc, out = await run_cli(plug.port, "state")
    assert rc == 0, out
    assert "Device state: True" in out
    assert "luvd-sim" in out
    rc, out = await run_cli(plug.port, "off")
    assert rc == 0, out
    assert not plug.relay_on


# -- the lamp ----------------------------------------------------------------


async def test_lamp_flips_after_relay_latency(plug: SimPlug, dev: kasa.Device, tmp_path: Path) -> None:
    assert plug.lamp_path == lamp_file(tmp_path, "127.0.0.1", plug.port)
    first = transitions(plug)
    assert len(first) == 1 and first[0].on is False  # written off at start

    for on in (True, False, True, False):
        before = time.monotonic()
        await (dev.turn_on() if on else dev.turn_off())
        after = time.monotonic()
        last = transitions(plug)[-1]
        assert last.on is on
        # The contacts close no sooner than the lowest latency after the
        # command could have arrived, no later than the highest after it did.
        assert before + LATENCY[0] <= last.t <= after + LATENCY[1]
    assert len(transitions(plug)) == 5


async def test_last_command_wins(tmp_path: Path) -> None:
    # A wide latency range makes a later command often "overtake" an earlier one.
    async with SimPlug(world_dir=tmp_path, relay_latency_s=(0.0, 0.080), rng_seed=3) as plug:
        device = await kasa.Device.connect(config=kasa_config(plug.port))
        try:
            for _ in range(10):
                await device.turn_on()
                await device.turn_off()
        finally:
            await device.disconnect()
        trs = transitions(plug)
        assert [tr.t for tr in trs] == sorted(tr.t for tr in trs)
        assert trs[-1].on is False
        assert LampReader(plug.lamp_path).state().output_at(trs[-1].t + 1.0) < 1e-6
        # The scenario did happen: some commands were clamped behind earlier ones.
        assert any(a.t == b.t for a, b in itertools.pairwise(trs))
        assert not plug.relay_on


# -- countdown rules -----------------------------------------------------------


async def test_countdown_fires_and_turns_the_lamp_off(plug: SimPlug, dev: kasa.Device) -> None:
    await dev.turn_on()
    armed = time.monotonic()
    reply = await dev.protocol.query(arm(0.3))
    added = reply["count_down"]["add_rule"]
    assert added["err_code"] == 0 and isinstance(added["id"], str)
    int(added["id"], 16)

    listed = (await dev.protocol.query({"count_down": {"get_rules": {}}}))["count_down"]["get_rules"]
    assert listed["err_code"] == 0
    [rule] = listed["rule_list"]
    assert rule["id"] == added["id"] and rule["enable"] == 1 and rule["act"] == 0
    assert 0 < rule["remain"] <= 0.3
    assert plug.countdown_rules[0].id == added["id"]

    fired = await wait_until(lambda: not plug.relay_on, "countdown switched the relay off")
    assert fired - armed >= 0.3
    last = transitions(plug)[-1]
    assert last.on is False and last.t >= armed + 0.3 + LATENCY[0]
    # Fired rules stay, disabled, as on a real plug.
    [after] = plug.countdown_rules
    assert not after.enabled and after.remain_s == 0
    await dev.update()
    assert not dev.is_on


async def test_only_one_countdown_at_a_time(plug: SimPlug, dev: kasa.Device) -> None:
    first = await dev.protocol.query(arm(30))
    assert first["count_down"]["add_rule"]["err_code"] == 0
    second = await dev.protocol.query(arm(30, name="second"))
    assert second["count_down"]["add_rule"]["err_code"] == ERR_TABLE_FULL
    assert [r.name for r in plug.countdown_rules] == ["test"]

    # luvd's way of replacing the rule: delete all and add, in one request.
    replace = {"count_down": {"delete_all_rules": {}, **arm(30, name="third")["count_down"]}}
    reply = await dev.protocol.query(replace)
    assert all(v["err_code"] == 0 for v in reply["count_down"].values())
    assert [r.name for r in plug.countdown_rules] == ["third"]

    # python-kasa turns an err_code into a KasaException for its own helpers.
    with pytest.raises(kasa.KasaException, match="-10"):
        await dev._query_helper("count_down", "add_rule", arm(30)["count_down"]["add_rule"])


async def test_countdown_edit_and_delete(plug: SimPlug, dev: kasa.Device) -> None:
    rule_id = (await dev.protocol.query(arm(0.15, act=1)))["count_down"]["add_rule"]["id"]
    reply = await dev.protocol.query({"count_down": {"delete_rule": {"id": rule_id}}})
    assert reply["count_down"]["delete_rule"]["err_code"] == 0
    assert plug.countdown_rules == ()
    missing = await dev.protocol.query({"count_down": {"delete_rule": {"id": rule_id}}})
    assert missing["count_down"]["delete_rule"]["err_code"] == ERR_NO_ENTRY

    # A second rule, edited to fire later than the deleted one would have.
    rule_id = (await dev.protocol.query(arm(30, act=0)))["count_down"]["add_rule"]["id"]
    reply = await dev.protocol.query({"count_down": {"edit_rule": {"id": rule_id, "delay": 0.3}}})
    assert reply["count_down"]["edit_rule"]["err_code"] == 0
    assert plug.countdown_rules[0].remain_s <= 0.3
    await wait_until(lambda: not plug.countdown_rules[0].enabled, "edited rule fired", timeout=2)
    # The deleted turn-on rule never fired: the lamp was never switched on.
    assert all(not tr.on for tr in transitions(plug))


async def test_countdown_runs_on_after_the_client_is_gone(plug: SimPlug, dev: kasa.Device) -> None:
    await dev.turn_on()
    await dev.protocol.query(arm(0.3))
    await dev.disconnect()
    await wait_until(lambda: plug.connection_count == 0, "the client's connection closed")
    await wait_until(lambda: not plug.relay_on, "countdown fired with no client connected")
    assert transitions(plug)[-1].on is False


async def test_countdown_fires_while_the_network_is_frozen(plug: SimPlug, dev: kasa.Device) -> None:
    await dev.turn_on()
    await dev.protocol.query(arm(0.3))
    plug.set_fault("freeze")
    await wait_until(lambda: not plug.relay_on, "countdown fired behind a frozen network stack")
    assert transitions(plug)[-1].on is False


# -- faults --------------------------------------------------------------------


async def test_refuse_then_recover(plug: SimPlug, dev: kasa.Device) -> None:
    assert plug.connection_count == 1
    plug.set_fault("refuse")
    with pytest.raises(ConnectionRefusedError):
        await asyncio.open_connection("127.0.0.1", plug.port)
    # Like a crashed network stack: established connections go too.
    await wait_until(lambda: plug.connection_count == 0, "existing connection closed")
    with pytest.raises(kasa.KasaException) as info:
        await dev.update()
    assert isinstance(info.value.__cause__, ConnectionRefusedError)
    with pytest.raises(kasa.KasaException) as info:
        await dev.turn_on()  # wrapped once more by python-kasa's query helper
    assert any(isinstance(e, ConnectionRefusedError) for e in causes(info.value))
    assert not plug.relay_on

    plug.set_fault(None)
    await dev.turn_on()
    await dev.update()
    assert dev.is_on and plug.relay_on


async def test_freeze_stalls_then_recovers(plug: SimPlug, dev: kasa.Device) -> None:
    plug.set_fault("freeze")
    with pytest.raises(TimeoutError):
        async with asyncio.timeout(0.3):
            await dev.turn_on()
    assert not plug.relay_on  # a swallowed request never reaches the relay
    assert plug.connection_count >= 1  # accepted and held open

    # Without an outer bound python-kasa gives up after its own timeout.
    started = time.monotonic()
    with pytest.raises(kasa.TimeoutError):
        await dev.protocol.query({"system": {"get_sysinfo": {}}}, retry_count=0)
    assert 0.9 <= time.monotonic() - started < 2

    plug.set_fault(None)
    await dev.turn_on()
    await dev.update()
    assert dev.is_on and plug.relay_on


async def test_garbage_then_recover(plug: SimPlug, dev: kasa.Device) -> None:
    plug.set_fault("garbage")
    with pytest.raises(kasa.KasaException) as info:
        await dev.update()
    assert any(isinstance(e, UnicodeDecodeError) for e in causes(info.value))

    plug.set_fault(None)
    await dev.turn_on()
    await dev.update()
    assert dev.is_on


async def test_drop_then_recover(plug: SimPlug, dev: kasa.Device) -> None:
    plug.set_fault("drop")
    with pytest.raises(kasa.KasaException) as info:
        await dev.turn_on()
    assert any(isinstance(e, asyncio.IncompleteReadError) for e in causes(info.value))
    assert not plug.relay_on

    plug.set_fault(None)
    await dev.turn_on()
    await dev.update()
    assert dev.is_on


async def test_ignore_acknowledges_but_changes_nothing(plug: SimPlug, dev: kasa.Device) -> None:
    before = transitions(plug)
    plug.set_fault("ignore")
    await dev.turn_on()  # no exception: the plug said err_code 0
    reply = await dev.protocol.query(arm(0.1, act=1))
    assert reply["count_down"]["add_rule"]["err_code"] == 0
    await dev.update()
    assert not dev.is_on and not plug.relay_on
    assert plug.countdown_rules == ()
    assert transitions(plug) == before

    plug.set_fault(None)
    await dev.turn_on()
    await dev.update()
    assert dev.is_on


async def test_restart_is_a_power_cycle(plug: SimPlug, dev: kasa.Device) -> None:
    port = plug.port
    await dev.turn_on()
    await dev.protocol.query(arm(30))
    assert plug.connection_count == 1

    await plug.restart()
    assert plug.port == port
    assert not plug.relay_on
    assert plug.countdown_rules == ()
    assert plug.connection_count == 0
    assert transitions(plug)[-1].on is False

    # python-kasa only notices on its next call, and reconnects by itself.
    await dev.update()
    assert not dev.is_on
    await dev.turn_on()
    assert plug.relay_on


async def test_restart_while_refusing_stays_refused(plug: SimPlug) -> None:
    plug.set_fault("refuse")
    await plug.restart()
    with pytest.raises(ConnectionRefusedError):
        await asyncio.open_connection("127.0.0.1", plug.port)
    plug.set_fault(None)
    assert (await raw_query(plug.port, {"system": {"get_sysinfo": {}}}))["system"]["get_sysinfo"]["relay_state"] == 0


def test_bad_settings_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        SimPlug(world_dir=tmp_path, relay_latency_s=(0.08, 0.04))
    plug = SimPlug(world_dir=tmp_path)
    with pytest.raises(ValueError):
        plug.set_fault("melt")  # type: ignore[arg-type]


# -- robustness ----------------------------------------------------------------


@pytest.mark.parametrize(
    "payload",
    [
        struct.pack(">I", 0xFFFFFFFF),  # absurd length
        struct.pack(">I", 5) + xor_encrypt(b"{nope"),  # not JSON
        struct.pack(">I", 9) + xor_encrypt(b"[1, 2, 3]"),  # JSON, not an object
        struct.pack(">I", 4) + xor_encrypt(b"\xff\xfe{}"),  # not UTF-8
        struct.pack(">I", 100) + b"short",  # truncated, then closed
        b"GET / HTTP/1.1\r\nHost: x\r\n\r\n",  # not even the protocol
    ],
    ids=["huge-length", "not-json", "json-array", "not-utf8", "truncated", "http"],
)
async def test_malformed_input_costs_one_connection(plug: SimPlug, payload: bytes) -> None:
    reader, writer = await asyncio.open_connection("127.0.0.1", plug.port)
    writer.write(payload)
    if payload.endswith(b"short"):
        writer.write_eof()
    await writer.drain()
    async with asyncio.timeout(2):
        rest = await reader.read()
    writer.close()
    assert rest == b""  # hung up without an answer
    await wait_until(lambda: plug.connection_count == 0, "malformed connection closed")

    device = await kasa.Device.connect(config=kasa_config(plug.port))
    try:
        await device.turn_on()
        assert plug.relay_on
    finally:
        await device.disconnect()


async def test_stop_leaves_no_tasks_and_no_listener(tmp_path: Path) -> None:
    async with SimPlug(world_dir=tmp_path, relay_latency_s=LATENCY) as plug:
        device = await kasa.Device.connect(config=kasa_config(plug.port))
        await device.turn_on()
        await device.protocol.query(arm(30))
        _, idle = await asyncio.open_connection("127.0.0.1", plug.port)
        await wait_until(lambda: plug.connection_count == 2, "both clients connected")
        port = plug.port
    assert asyncio.all_tasks() == {asyncio.current_task()}
    assert plug.countdown_rules == ()
    # An unplugged plug leaves the world dark.
    assert transitions(plug)[-1].on is False
    with pytest.raises(ConnectionRefusedError):
        await asyncio.open_connection("127.0.0.1", port)
    idle.close()
    await device.disconnect()


async def test_serve_forever_serves_until_cancelled(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, unused_tcp_port: int
) -> None:
    port = unused_tcp_port
    caplog.set_level(logging.INFO, logger="luvd.sim.relay")
    plug = SimPlug("127.0.0.1", port, alias="uv", world_dir=tmp_path, relay_latency_s=LATENCY, led_ramp_s=0.01)
    task = asyncio.create_task(plug.serve_forever())
    try:
        await wait_until(lambda: any("listening" in m for m in caplog.messages), "plug says it listens")
        reply = await raw_query(port, {"system": {"get_sysinfo": {}}})
        assert reply["system"]["get_sysinfo"]["alias"] == "uv"
        assert f"sim plug uv (HS103) listening on 127.0.0.1:{port}" in caplog.messages
    finally:
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
    with pytest.raises(ConnectionRefusedError):
        await asyncio.open_connection("127.0.0.1", port)
