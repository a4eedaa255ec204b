"""The command line, run as a user would: real processes, real clients."""

from __future__ import annotations

import asyncio
import json
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from luvd.dataset.reader import open_dataset
from luvd.sim.harness import free_port, wait_for_port
from luvd.sim.world import LampReader, lamp_file
from tests.support import run_kasa_cli

KASA = Path(sys.executable).parent / "kasa"


def run_kasa(port: int, *args: str) -> str:
    # --host and --type keep the kasa CLI from ever broadcasting discovery.
    out = subprocess.run(
        [str(KASA), "--host", "127.0.0.1", "--port", str(port), "--type", "plug", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return out.stdout


async def test_sim_plug_command_serves_the_kasa_cli(tmp_path: Path) -> None:
    port = free_port()
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd",
        "sim-plug",
        "--port",
        str(port),
        "--world",
        str(tmp_path),
        "--latency-ms",
        "1",
        "2",
    )
    try:
        await wait_for_port("127.0.0.1", port, timeout=20)
        await asyncio.to_thread(run_kasa, port, "on")
        state = await asyncio.to_thread(run_kasa, port, "state")
        assert "Device state: True" in state or "State (state): True" in state, state
        lamp = LampReader(lamp_file(tmp_path, "127.0.0.1", port)).state()
        assert lamp.transitions[-1].on is True
        await asyncio.to_thread(run_kasa, port, "off")
        lamp = LampReader(lamp_file(tmp_path, "127.0.0.1", port)).state()
        assert lamp.transitions[-1].on is False
    finally:
        proc.terminate()
        assert await asyncio.wait_for(proc.wait(), 10) in (0, -15)


async def test_sim_plug_command_serves_a_smart_plug_to_the_kasa_cli(tmp_path: Path) -> None:
    port = free_port()
    account = ["--username", "lab@example.org", "--password", "uv-s3cret"]
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "luvd", "sim-plug", "--protocol", "smart", "--model", "KP125M", "--port", str(port),
        "--world", str(tmp_path), *account,
    )  # fmt: skip
    try:
        await wait_for_port("127.0.0.1", port, timeout=20)
        code, out = await run_kasa_cli(port, "--type", "smart", *account, "on")
        assert code == 0, out
        code, out = await run_kasa_cli(port, "--type", "smart", *account, "state")
        assert code == 0 and "KP125M" in out and "State (state): True" in out, out
        assert LampReader(lamp_file(tmp_path, "127.0.0.1", port)).state().transitions[-1].on is True
    finally:
        proc.terminate()
        assert await asyncio.wait_for(proc.wait(), 10) in (0, -15)


async def test_sim_plug_command_serves_a_strip_whose_sockets_the_kasa_cli_switches_one_by_one(tmp_path: Path) -> None:
    port = free_port()
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "luvd", "sim-plug", "--model", "HS300", "--port", str(port), "--alias", "rack",
        "--world", str(tmp_path),
    )  # fmt: skip
    try:
        await wait_for_port("127.0.0.1", port, timeout=20)
        code, out = await run_kasa_cli(port, "--type", "strip", "on", "--index", "3")
        assert code == 0, out
        lamps = [LampReader(lamp_file(tmp_path, "127.0.0.1", port, i)).state().transitions[-1].on for i in range(6)]
        assert lamps == [False, False, False, True, False, False]
        code, out = await run_kasa_cli(port, "--type", "strip", "state")
        assert code == 0 and "HS300" in out and "rack 4" in out, out
    finally:
        proc.terminate()
        assert await asyncio.wait_for(proc.wait(), 10) in (0, -15)


def test_sim_plug_refuses_a_model_of_the_other_protocol() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "luvd", "sim-plug", "--protocol", "iot", "--model", "P110", "--port", "1"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert out.returncode == 2 and "--model P110 speaks smart, not iot" in out.stderr


def test_sim_plug_smart_without_an_account_says_what_it_needs() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "luvd", "sim-plug", "--protocol", "smart", "--port", "1"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert out.returncode == 2
    assert "--protocol smart needs --username and --password" in out.stderr


@pytest.mark.slow
async def test_demo_runs_the_rig_end_to_end_prints_its_json_summary_and_serves_the_page_until_ctrl_c(
    tmp_path: Path,
) -> None:
    port = free_port()
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd",
        "demo",
        "--robots",
        "2",
        "--pairs",
        "3",
        "--json",
        "--view",
        str(port),
        "--out",
        str(tmp_path / "ds"),
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        assert proc.stderr is not None and proc.stdout is not None
        seen = ""
        while "Ctrl-C" not in seen:  # the robots are done; the rig stays up for the page
            line = (await asyncio.wait_for(proc.stderr.readline(), 240)).decode()
            assert line, f"the demo ended early: {seen[-2000:]}"
            seen += line
        page = await asyncio.to_thread(
            lambda: urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).read().decode()
        )
        assert "<title>luvd viewer</title>" in page
        proc.send_signal(signal.SIGINT)
        out, err = await asyncio.wait_for(proc.communicate(), 60)
        assert proc.returncode == 0, err.decode()[-3000:]
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    summary = json.loads(out)
    assert summary["problems"] == [] and summary["plugs"] == ["iot"], "the embedded rig's own plugs"
    assert summary["pairs_total"] == 6
    assert summary["pairs_per_robot"] == {"robot0": 3, "robot1": 3}
    assert summary["unverified_published"] == 0
    assert summary["pairs_received"] == 6
    assert summary["uv_off_at_exit"] is True
    assert summary["daemon_exit_code"] == 0
    assert 0 < summary["cycle_s_p50"] < 10
    for robot in summary["robots"].values():
        assert robot["pairs"] == 3 and robot["cycle_s_p95"] >= robot["cycle_s_p50"]
    # A labeller worker labels every pair, scored against the simulated scenes.
    assert summary["labels"] == 6 and summary["labels_per_pair"] == 1.0
    assert 0 < summary["spl_s_p50"] < 1.0
    assert set(summary["iou"]) == {"towel", "towel_corner", "cable", "needle"}
    # against the simulator's truth; needles are 1-2 pixels wide at 640x360
    assert min(summary["iou"].values()) > 0.75 and summary["iou"]["towel"] > 0.95
    # ... and a storage writer puts every pair and its labels in a dataset.
    assert summary["dataset_pairs"] == summary["dataset_labelled"] == 6
    ds = open_dataset(summary["dataset"])
    assert len(ds) == 6 and all(item.labelled for item in ds)
    assert {item.robot for item in ds} == {"robot0", "robot1"}


def test_demo_with_a_missing_model_says_so(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "luvd", "demo", "--model", str(tmp_path / "none.pt")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 1
    assert "none.pt: no such file" in out.stderr and "Traceback" not in out.stderr


def test_bad_config_is_reported_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "rig.toml"
    bad.write_text('rig = "x"\n[lights.uv]\nrole = "uvv"\nhost = "127.0.0.1"\n')
    out = subprocess.run(
        [sys.executable, "-m", "luvd", "demo", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 2
    assert f"{bad}: lights.uv.role" in out.stderr
    assert "Traceback" not in out.stderr
