"""``luvd bench train``: its step is a real training step, and a tiny run writes every figure (values unasserted)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from luvd.bench.train import machine, make_step, measure, run_train_bench


def test_a_bench_step_trains_the_network() -> None:
    step = make_step(batch=2, size=32, base=4, depth=2, classes=2, bf16=True)
    losses = [step() for _ in range(8)]
    assert losses[-1] < losses[0]


def test_measure_reports_both_modes_and_their_ratio() -> None:
    figures = measure(batch=2, size=32, base=4, depth=2, classes=1, steps=2, warmup=1)
    assert figures["s_per_step"] > 0 and figures["fp32_s_per_step"] > 0
    assert figures["imgs_per_s"] == pytest.approx(2 / figures["s_per_step"], rel=0.01)
    # The figures are rounded (step times of ~0.03 s to 3 decimals, 1.5 % each;
    # the speedup to 2): their ratio can differ from the speedup by 3 %.
    assert figures["speedup_bf16"] == pytest.approx(figures["fp32_s_per_step"] / figures["s_per_step"], rel=0.05)
    assert figures["settings"]["batch"] == 2 and figures["settings"]["params"] > 0


def test_a_tiny_run_prints_and_writes_the_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "bench-train.json"
    assert run_train_bench(as_json=True, out=out, steps=2, warmup=1, batch=2, size=32, base=4, depth=2) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert {"s_per_step", "imgs_per_s", "fp32_s_per_step", "speedup_bf16", "machine"} <= set(printed)
    assert printed["machine"]["cpu_capability"] == machine()["cpu_capability"] and printed["machine"]["threads"] >= 1
    assert "targets" not in printed  # targets are for the sizes only
