"""luvd serve refuses to start when a UV plug answers, but not as the rig file says; a plug that is down does not."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path
from typing import Any

from luvd.sim.harness import SIM_ACCOUNT, free_port, sim_rig_config, write_rig
from luvd.sim.smart import SmartSimPlug
from luvd.sim.strip import SimStrip

UV_HOST = "127.0.0.41"  # a loopback address of its own, so that the SMART plug may answer discovery


async def serve(tmp_path: Path, **uv: Any) -> tuple[int, str]:
    cfg = sim_rig_config(world_dir=tmp_path, lights={"uv": {"host": UV_HOST, **uv}})
    rig = write_rig(cfg, tmp_path / "rig.toml")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "luvd", "serve", "--config", str(rig),
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    try:
        _, err = await asyncio.wait_for(proc.communicate(), 60)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    return proc.returncode or 0, err.decode()


async def test_an_iot_setting_for_a_smart_uv_plug_stops_the_start(tmp_path: Path) -> None:
    port = free_port()
    user, password = SIM_ACCOUNT
    async with SmartSimPlug(
        UV_HOST, port, username=user, password=password, world_dir=tmp_path, discoverable=True
    ) as uv:
        code, err = await serve(tmp_path, port=port, protocol="iot", encryption="xor")
        assert code == 2, err
        assert "lights.uv.protocol" in err and "protocol = 'smart'" in err and "encryption = 'klap'" in err, err
        assert "luvd plugs discover --host 127.0.0.41" in err
        assert uv.flips == 0, "UV was never switched"


async def test_a_uv_plug_that_refuses_the_account_stops_the_start(tmp_path: Path) -> None:
    port = free_port()
    async with SmartSimPlug(UV_HOST, port, username=SIM_ACCOUNT[0], password="the real one", world_dir=tmp_path):
        code, err = await serve(
            tmp_path, port=port, protocol="smart", encryption="klap", username=SIM_ACCOUNT[0], password=SIM_ACCOUNT[1]
        )
    assert code == 2, err
    assert "lights.uv.username" in err and "refuses this account" in err, err


async def test_a_uv_light_on_a_strip_without_an_outlet_stops_the_start(tmp_path: Path) -> None:
    async with SimStrip(UV_HOST, free_port(), alias="rack", world_dir=tmp_path) as strip:
        code, err = await serve(tmp_path, port=strip.port)
        assert code == 2, err
        assert "lights.uv.outlet" in err and "is a strip with sockets 0 'rack 1'" in err, err
        assert all(socket.flips == 0 for socket in strip.relays), "no socket was switched"
