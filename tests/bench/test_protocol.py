"""``luvd bench protocol``: the shape of its figures and JSON, with a baseline loaded beside luvd (not its speed)."""

from __future__ import annotations

import argparse
import asyncio
import json
from pathlib import Path

import pytest

from luvd.bench.protocol import load_baseline, run_bench
from luvd.errors import LuvdError

CASES = {"request_decode", "request_decode_reordered", "request_encode", "reply_decode", "pair_header_decode"}


def test_the_bench_times_every_case_against_a_baseline_and_writes_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    baseline = tmp_path / "baseline_protocol.py"
    baseline.write_text("from .protocol import *  # noqa: F403 - a baseline whose relative import must resolve\n")
    out = tmp_path / "bench.json"
    args = argparse.Namespace(baseline=baseline, repeats=1, json=True, out=out)
    assert asyncio.run(run_bench(args)) == 0
    result = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == result
    assert set(result["us_per_message"]) == CASES
    for row in result["us_per_message"].values():
        assert set(row) == {"new_us", "baseline_us", "msgpack_us", "ratio"}
        assert all(value > 0 for value in row.values())
    assert {"model", "flags", "cpus", "machine"} <= set(result["machine"]["cpu"])
    assert list(result["targets"]) == ["request_decode at least as fast as the baseline"]


def test_a_missing_baseline_is_a_luvd_error(tmp_path: Path) -> None:
    with pytest.raises(LuvdError, match="not a file"):
        load_baseline(tmp_path / "nope.py")
