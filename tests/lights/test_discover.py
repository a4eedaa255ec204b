"""luvd plugs discover against discoverable simulators, each on a loopback address of its own (never a broadcast)."""

from __future__ import annotations

import asyncio
import sys
import tomllib
from pathlib import Path

import pytest

from luvd.config import LightConfig
from luvd.lights.discover import UnsupportedPlug, discover, rig_block
from luvd.sim.plug import SimPlug
from luvd.sim.smart import SmartSimPlug
from luvd.sim.strip import SimStrip

USER, PASSWORD = "lab@example.org", "uv-s3cret"


async def test_a_smart_plug_tells_its_transport_and_port(tmp_path: Path) -> None:
    async with SmartSimPlug("127.0.0.21", username=USER, password=PASSWORD, world_dir=tmp_path, discoverable=True) as p:
        found = await discover("127.0.0.21", username=USER, password=PASSWORD, timeout=2)
        assert (found["protocol"], found["encryption"], found["login_version"]) == ("smart", "klap", 2)
        assert found["port"] == p.port and found["account"] == "accepted" and found["model"] == "P110"
        refused = await discover("127.0.0.21", username=USER, password="not-it", timeout=2)
        assert refused["account"] == "refused"
        assert not p.relay_on, "discovery switches nothing"


async def test_a_legacy_plug_on_another_port(tmp_path: Path) -> None:
    async with SimPlug("127.0.0.22", world_dir=tmp_path, discoverable=True) as plug:
        found = await discover("127.0.0.22", port=plug.port, timeout=2)
    assert (found["protocol"], found["encryption"], found["port"]) == ("iot", "xor", plug.port)
    assert found["model"] == "HS103" and found["account"] is None


async def test_the_block_it_prints_is_a_valid_light(tmp_path: Path) -> None:
    async with SmartSimPlug("127.0.0.23", username=USER, password=PASSWORD, world_dir=tmp_path, discoverable=True):
        found = await discover("127.0.0.23", timeout=2)
    block = rig_block(found, name="uv", role="uv", username=USER)
    light = LightConfig.model_validate(tomllib.loads(block)["lights"]["uv"])
    assert light.protocol == "smart" and light.encryption == "klap" and light.password_env == "LUVD_PLUG_PASSWORD"


async def test_silence_is_an_error_that_says_where_to_look() -> None:
    with pytest.raises(LookupError, match="no plug answered discovery at 127.0.0.24"):
        await discover("127.0.0.24", timeout=0.5)


async def test_the_command_prints_the_block_to_paste(tmp_path: Path) -> None:
    async with SmartSimPlug("127.0.0.25", username=USER, password=PASSWORD, world_dir=tmp_path, discoverable=True) as p:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "luvd", "plugs", "discover", "--host", "127.0.0.25", "--username", USER,
            "--password", PASSWORD, "--timeout", "2", "--name", "uv_left",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        out, err = await asyncio.wait_for(proc.communicate(), 60)
    assert proc.returncode == 0, err.decode()
    text = out.decode()
    assert "the account is accepted" in text and "[lights.uv_left]" in text and f"port = {p.port}" in text


async def test_older_firmware_says_it_speaks_aes(tmp_path: Path) -> None:
    async with SmartSimPlug(
        "127.0.0.26", username=USER, password=PASSWORD, encryption="aes", world_dir=tmp_path, discoverable=True
    ):
        found = await discover("127.0.0.26", username=USER, password=PASSWORD, timeout=2)
    assert (found["protocol"], found["encryption"], found["account"]) == ("smart", "aes", "accepted")


class TpapPlug(SmartSimPlug):
    """Newer firmware whose discovery names TPAP, a transport python-kasa does not speak."""

    def _discovered(self, data: bytes) -> bytes | None:
        answer = super()._discovered(data)
        return None if answer is None else answer.replace(b'"encrypt_type": "KLAP"', b'"encrypt_type": "TPAP"')


async def test_an_encryption_python_kasa_lacks_is_named_with_its_advice(tmp_path: Path) -> None:
    async with TpapPlug("127.0.0.27", username=USER, password=PASSWORD, world_dir=tmp_path, discoverable=True):
        with pytest.raises(UnsupportedPlug, match="TPAP.*third-party compatibility"):
            await discover("127.0.0.27", timeout=2)


async def test_a_strip_lists_its_sockets_and_the_block_names_one(tmp_path: Path) -> None:
    async with SimStrip("127.0.0.28", alias="rack", world_dir=tmp_path, discoverable=True) as strip:
        found = await discover("127.0.0.28", port=strip.port, timeout=2)
    assert found["model"] == "HS300" and found["outlets"] == [f"rack {i}" for i in range(1, 7)]
    block = rig_block(found, name="uv", role="uv", username=None)
    assert "0 'rack 1', 1 'rack 2'" in block
    assert LightConfig.model_validate(tomllib.loads(block)["lights"]["uv"]).outlet == 0
