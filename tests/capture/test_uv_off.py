"""``luvd uv-off``: the real command, python-kasa over TCP to the simulated plugs."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import pytest

from luvd.capture.drivers import make_lights
from luvd.capture.uv_off import uv_off
from luvd.errors import LightsUnavailable
from luvd.lights.iot import IotLight
from luvd.sim.harness import SimRig, free_port, write_rig

REPO = Path(__file__).resolve().parents[2]


async def luvd(*args: str) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd",
        *args,
        cwd=REPO,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        out, err = await asyncio.wait_for(proc.communicate(), 60)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


async def uv_on(rig: SimRig) -> None:
    name = next(n for n, c in rig.cfg.lights.items() if c.role == "uv")
    async with IotLight(name, rig.cfg.lights[name]) as light:
        await light.set(True)
    assert rig.plug("uv").relay_on


@pytest.mark.parametrize("plugs", ["iot", "smart", "strip"])
async def test_uv_goes_off_and_white_is_left_as_it_was(tmp_path: Path, plugs: str) -> None:
    async with SimRig(daemon="none", protocol=plugs) as rig:  # type: ignore[arg-type]
        for light in make_lights(rig.cfg):
            async with light:
                await light.set(True)  # as a daemon that died mid-exposure left them
        assert rig.relay("uv").on and rig.relay("white").on
        code, out, err = await luvd("uv-off", "--config", str(write_rig(rig.cfg, tmp_path / "rig.toml")))
        assert code == 0, err
        assert "UV plug 'uv': off" in out
        assert not rig.relay("uv").on
        assert rig.relay("white").on  # only UV is a hazard; white is the daemon's business


async def test_an_unreachable_uv_plug_is_named_and_the_command_fails(tmp_path: Path) -> None:
    async with SimRig(daemon="none") as rig:
        cfg = rig.cfg.model_copy(deep=True)
        name = next(n for n, c in cfg.lights.items() if c.role == "uv")
        cfg.lights[name] = cfg.lights[name].model_copy(update={"port": free_port(), "timeout_s": 0.5})  # nobody there
        code, _out, err = await luvd("uv-off", "--config", str(write_rig(cfg, tmp_path / "rig.toml")))
    assert code == 1
    assert f"{name}:" in err and "could not switch UV off" in err and "countdown" in err, err


async def test_a_plug_that_acknowledges_but_stays_on_is_caught_by_the_read_back() -> None:
    async with SimRig(daemon="none") as rig:
        await uv_on(rig)
        rig.plug("uv").set_fault("ignore")  # says yes to "off", keeps the relay on
        with pytest.raises(LightsUnavailable, match=r"uv: plug at \S+ still reports its relay on"):
            await uv_off(rig.cfg)
        assert rig.plug("uv").relay_on


async def test_a_frozen_plug_is_named_within_the_deadline_not_waited_for() -> None:
    async with SimRig(daemon="none") as rig:
        rig.plug("uv").set_fault("freeze")  # accepts the connection, never answers
        # Its own retries would take about 4 s; the command's deadline ends them.
        with pytest.raises(LightsUnavailable, match=r"uv: no answer within 0.5 s"):
            await uv_off(rig.cfg, deadline_s=0.5)
