"""``luvd bench infer``: its helpers, one short real latency run, and how it judges its figures.

The run is real (an inference worker on loopback Zenoh, frames published
as the daemon does); only the figures' values are not asserted, being the
bench's business, not CI's.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from luvd_clients.infer import Predictor

from luvd.bench.infer import (
    HEIGHT,
    WIDTH,
    bench_model,
    fps,
    frame_image,
    measure_latency,
    percentile,
    targets,
)
from luvd.sim.harness import sim_rig_config


def test_the_bench_model_is_the_deployed_unet_and_frames_are_640x360() -> None:
    model = bench_model()
    assert (model.arch["base"], model.arch["depth"], model.task) == (16, 4, "seg")
    assert 1.8e6 < sum(p.numel() for p in model.net.parameters()) < 2.1e6
    image = frame_image()
    assert image.shape == (HEIGHT, WIDTH, 3) and image.dtype == np.uint8
    assert torch.equal(
        bench_model(depth=1, base=4).net.head.weight, bench_model(depth=1, base=4).net.head.weight
    )  # seeded


def test_fps_and_percentiles() -> None:
    calls = []
    result = fps(calls.append, np.zeros((2, 2, 3), np.uint8), repeats=5, warmup=2)
    assert len(calls) == 7 and result["fps"] > 0 and result["ms_p50"] >= 0
    assert percentile([1.0, 2.0, 3.0, 4.0], 50) == 2.5 and percentile([5.0], 95) == 5.0
    assert math.isnan(percentile([], 50))


async def test_a_short_latency_run_predicts_the_newest_frame_and_counts_the_skipped(tmp_path: Path) -> None:
    cfg = sim_rig_config(world_dir=tmp_path)
    predictor = Predictor(bench_model(depth=2, base=4), name="tiny")
    run = await measure_latency(cfg, predictor, frame_image(64, 48), frames=8, rate=200.0)
    assert run["frames"] == 8 and 1 <= run["predicted"] <= 8
    assert run["predicted"] + run["ring_skipped"] == 8  # every frame predicted or skipped by the ring, none lost
    assert run["latency_ms_p50"] > 0 and run["latency_ms_p95"] >= run["latency_ms_p50"]
    assert run["malformed"] == run["failed"] == 0


def passing() -> dict[str, Any]:
    return {
        "fps_640x360": 25.0,
        "overload": {"ring_skipped": 40, "failed": 0, "latency_ms_p95": 90.0, "total_ms_p50": 40.0},
    }


@pytest.mark.parametrize(
    ("change", "failing"),
    [
        (lambda r: r.update(fps_640x360=19.9), "fps_640x360 >= 20"),
        (lambda r: r["overload"].update(ring_skipped=0), "skipped"),
        (lambda r: r["overload"].update(latency_ms_p95=500.0), "latency"),
    ],
)
def test_targets_fail_on_the_figure_that_misses(change: Any, failing: str) -> None:
    assert all(targets(passing()).values())
    result = copy.deepcopy(passing())
    change(result)
    missed = [name for name, ok in targets(result).items() if not ok]
    assert len(missed) == 1 and failing in missed[0], missed
