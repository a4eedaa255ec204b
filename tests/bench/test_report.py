"""Every bench ends the same way: its JSON says where it ran, and each target reads PASS or MISS."""

from __future__ import annotations

import io
import json
from pathlib import Path

from rich.console import Console

from luvd.bench.cpu import cpu_info
from luvd.bench.report import report


def _run(tmp_path: Path, *, as_json: bool) -> tuple[dict, str, str]:
    out = tmp_path / "bench.json"
    text = io.StringIO()
    result = {"fps": 31.5, "ms": 12.0, "targets": {"fps >= 30": True, "ms <= 10": False}, "machine": {"threads": 2}}
    rc = report(result, out=out, as_json=as_json, figures=("fps", "ms"), console=Console(file=text, width=200))
    assert rc == 0  # a missed target is a figure, not a failure
    return json.loads(out.read_text(encoding="utf-8")), text.getvalue(), str(out)


def test_the_json_names_the_cpu_and_keeps_the_benchs_own_machine_fields(tmp_path: Path) -> None:
    written, _, _ = _run(tmp_path, as_json=False)
    machine = written["machine"]
    cpu = cpu_info()
    assert machine["cpu_model"] == cpu["model"] and machine["cpu_flags"] == cpu["flags"]
    assert machine["cpus"] == cpu["cpus"] and machine["threads"] == 2 and machine["python"].count(".") == 2
    assert written["fps"] == 31.5 and written["targets"] == {"fps >= 30": True, "ms <= 10": False}


def test_the_figures_and_each_target_are_printed_as_pass_or_miss(tmp_path: Path) -> None:
    _, printed, where = _run(tmp_path, as_json=False)
    lines = [line.strip() for line in printed.splitlines()]
    assert "fps: 31.5" in lines and "ms: 12.0" in lines
    assert "PASS  fps >= 30" in lines and "MISS  ms <= 10" in lines
    assert lines[-1] == f"written to {where}"


def test_as_json_prints_the_same_json_it_writes(tmp_path: Path, capsys) -> None:
    written, printed, _ = _run(tmp_path, as_json=True)
    assert json.loads(capsys.readouterr().out) == written
    assert "PASS" not in printed
