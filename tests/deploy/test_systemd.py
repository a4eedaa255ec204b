"""The systemd units in deploy/systemd: systemd's own checker, the flags they pass, and the hardening they promise.

``systemd-analyze verify`` needs every ``ExecStart`` binary to exist, so
each unit is checked as installed with ``/opt/luvd/bin/luvd`` pointing at
this checkout's ``luvd``. It prints what it dislikes (unknown keys, bad
values) and still exits 0, so any output fails the test.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from luvd.cli import _parser

REPO = Path(__file__).resolve().parents[2]
UNITS = sorted((REPO / "deploy" / "systemd").glob("*.service"))
INSTALLED = "/opt/luvd/bin/luvd"
LUVD = Path(sys.executable).with_name("luvd")
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="no systemd-analyze (Debian's systemd package)")


def settings(unit: Path) -> dict[str, list[str]]:
    """Every ``Key=value`` of a unit, by key (a key may repeat)."""
    out: dict[str, list[str]] = {}
    for line in unit.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, value = line.split("=", 1)
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def as_installed(unit: Path, into: Path, instance: str = "lab1") -> Path:
    text = unit.read_text().replace(INSTALLED, str(LUVD))
    name = unit.name.replace("@.", f"@{instance}.")
    path = into / name
    path.write_text(text)
    return path


def test_every_unit_the_issue_names_is_there() -> None:
    names = {u.name for u in UNITS}
    assert {
        "luvd.service",
        "luvd-label@.service",
        "luvd-store.service",
        "luvd-infer.service",
        "luvd-router.service",
    } <= names


@needs_analyze
@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
def test_systemd_analyze_verify_finds_nothing_to_say(unit: Path, tmp_path: Path) -> None:
    path = as_installed(unit, tmp_path)
    out = subprocess.run(
        [ANALYZE, "verify", "--man=no", str(path)], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0 and not (out.stdout + out.stderr).strip(), out.stdout + out.stderr


@needs_analyze
@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
def test_each_unit_is_hardened(unit: Path, tmp_path: Path) -> None:
    path = as_installed(unit, tmp_path)
    out = subprocess.run(
        [ANALYZE, "security", "--offline=yes", "--no-pager", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    level = re.search(r"Overall exposure level for \S+: ([0-9.]+)", out.stdout)
    assert level is not None, out.stdout[-2000:] + out.stderr
    assert float(level.group(1)) <= 2.5, out.stdout[-3000:]  # systemd calls up to 3.9 "OK"


@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
def test_exec_start_is_a_luvd_command_whose_flags_parse(unit: Path) -> None:
    s = settings(unit)
    env = dict(pair.split("=", 1) for value in s.get("Environment", []) for pair in shlex.split(value))
    for line in s["ExecStart"] + s.get("ExecStopPost", []):
        argv = shlex.split(line.replace("%i", "lab1"))
        assert argv[0] == INSTALLED
        argv = [re.sub(r"\$\{(\w+)\}", lambda m: env[m.group(1)], a) for a in argv[1:]]
        args = _parser().parse_args(argv)  # an unknown flag or command exits here
        assert hasattr(args, "run"), argv


def test_the_daemon_unit_is_what_the_lab_pc_needs() -> None:
    s = settings(REPO / "deploy" / "systemd" / "luvd.service")
    assert s["Type"] == ["notify"] and s["Restart"] == ["on-failure"]
    assert int(s["WatchdogSec"][0]) > 0 and s["StateDirectory"] == ["luvd"]
    assert s["ProtectSystem"] == ["strict"] and s["NoNewPrivileges"] == ["true"]
    assert s["DevicePolicy"] == ["closed"] and "char-video4linux rw" in s["DeviceAllow"]
    assert "PrivateDevices" not in s  # it would hide /dev/video*
    assert s["SupplementaryGroups"] == ["video"]
    # UV off as soon as the daemon is gone, from the same rig file it served.
    assert s["ExecStopPost"] == [s["ExecStart"][0].replace(" serve ", " uv-off ")]
