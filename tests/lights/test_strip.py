"""IotLight on one socket of a live simulated HS300: real python-kasa, real TCP, every assertion about the sockets' relays."""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from luvd.config import LightConfig
from luvd.errors import LightsUnavailable
from luvd.lights.iot import DEADMAN_RULE_NAME, IotLight
from luvd.sim.plug import SimPlug
from luvd.sim.strip import HS300_OUTLETS, SimStrip
from tests.support import wait_until

FAST = (0.001, 0.002)


def on_socket(port: int, outlet: int | str | None) -> LightConfig:
    return LightConfig(role="uv", host="127.0.0.1", port=port, timeout_s=0.3, outlet=outlet)


@pytest.fixture
async def strip(tmp_path: Path) -> AsyncIterator[SimStrip]:
    async with SimStrip(world_dir=tmp_path, alias="rack", relay_latency_s=FAST, rng_seed=5) as s:
        yield s


@pytest.mark.parametrize("outlet", [3, "rack 4"], ids=["by-index", "by-name"])
async def test_a_light_switches_and_reads_its_socket_only(strip: SimStrip, outlet: int | str) -> None:
    strip.outlets[0].switch(True)  # another light's lamps, on: they must stay on
    async with IotLight("uv", on_socket(strip.port, outlet)) as light:
        await light.set(True)
        assert strip.sockets_on == [True, False, False, True, False, False]
        assert await light.state() is True
        await light.set(False)
        assert strip.sockets_on == [True, False, False, False, False, False]
        assert await light.state() is False


async def test_the_deadman_is_its_sockets_and_fires_there_alone(strip: SimStrip) -> None:
    strip.outlets[5].switch(True)
    async with IotLight("uv", on_socket(strip.port, 2)) as light:
        assert await light.probe_deadman() is True
        await light.set(True, deadman_s=0.3)
        assert [r.name for r in strip.outlets[2].snapshot()] == [DEADMAN_RULE_NAME]
        assert all(not socket.rules for i, socket in enumerate(strip.outlets) if i != 2)
        await wait_until(lambda: not strip.outlets[2].on, "the socket's countdown switches it off")
    assert strip.sockets_on == [False, False, False, False, False, True]


async def test_a_restarted_strip_gets_the_sockets_wanted_state_back(strip: SimStrip) -> None:
    async with IotLight("white", on_socket(strip.port, 1)) as light:
        await light.set(True)
        await strip.restart()
        assert await light.ensure() is True
        assert strip.sockets_on == [False, True, False, False, False, False]


async def test_a_strip_without_an_outlet_is_refused_before_anything_is_switched(strip: SimStrip) -> None:
    async with IotLight("uv", on_socket(strip.port, None)) as light:
        with pytest.raises(LightsUnavailable, match="is a strip with sockets 0 'rack 1'"):
            await light.set(True)
        wrong = await light.misconfigured()
        assert wrong is not None and wrong[0] == "outlet" and "name one, or luvd would switch them all" in wrong[1]
    assert strip.sockets_on == [False] * HS300_OUTLETS


@pytest.mark.parametrize(
    ("outlet", "reason"),
    [(6, "has no socket 6; its sockets are 0 'rack 1'"), ("2", "without quotes: outlet = 2")],
)
async def test_a_socket_the_strip_lacks_is_named_with_the_ones_it_has(
    strip: SimStrip, outlet: int | str, reason: str
) -> None:
    async with IotLight("uv", on_socket(strip.port, outlet)) as light:
        with pytest.raises(LightsUnavailable, match=reason):
            await light.state()
        wrong = await light.misconfigured()
        assert wrong is not None and wrong[0] == "outlet" and reason in wrong[1]
    assert strip.sockets_on == [False] * HS300_OUTLETS


async def test_an_outlet_on_a_single_plug_is_refused(tmp_path: Path) -> None:
    async with SimPlug(world_dir=tmp_path, relay_latency_s=FAST) as plug:
        async with IotLight("uv", on_socket(plug.port, 0)) as light:
            with pytest.raises(LightsUnavailable, match="is a single plug, not a strip: remove outlet"):
                await light.set(True)
        assert plug.relay_on is False
