"""``luvd bench store``: its pairs, one short real run, and how it judges its figures.

The run is real (a ``luvd store`` process, the daemon's own publishers on
loopback); only its figures' values are not asserted, being the bench's
business, not CI's.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rich.progress import Progress

from luvd.bench.cycle import BENCH_SIM, bench_rig
from luvd.bench.store import (
    HEIGHT,
    SCENES,
    WIDTH,
    Sample,
    measure_store,
    samples,
    targets,
)
from luvd.dataset import open_dataset


@pytest.fixture(scope="module")
def data() -> list[Sample]:
    return samples(bench_rig())


def test_bench_pairs_are_720p_with_every_exposure_and_real_labels(data: list[Sample]) -> None:
    assert len(data) == SCENES
    for sample in data:
        shot = sample.shot
        assert shot.std.shape == (HEIGHT, WIDTH, 3)
        assert len(shot.uv) == len(BENCH_SIM["uv_exposures"]) and all(uv.shape == (HEIGHT, WIDTH, 3) for uv in shot.uv)
        assert sample.labels.shape == (HEIGHT, WIDTH)
        # The mixed scene's painted classes, found by the labeller.
        assert sample.labels.classes and all(lab.area > 0 for lab in sample.labels.classes.values())


async def test_a_short_run_stores_every_pair_and_its_labels_once(tmp_path: Path, data: list[Sample]) -> None:
    with Progress(disable=True) as progress:
        run = await measure_store(bench_rig(), tmp_path / "png", "png", 5, data[:2], progress)
    assert run["pairs"] == 5 and run["gaps"] == 0 and run["failed"] == 0 and run["duplicates"] == 0
    assert run["pairs_per_s"] > 0 and run["peak_rss_mb"] >= run["rss_start_mb"] > 0
    # PNGs are written as they came: the dataset holds about what the wire carried.
    assert run["disk_mb_per_pair"] == pytest.approx(run["wire_mb_per_pair"], rel=0.05)
    dataset = open_dataset(tmp_path / "png" / "dataset")
    assert sorted(item.seq for item in dataset) == [1000, 1001, 1002, 1003, 1004] and not dataset.problems
    item = dataset[0]
    assert np.array_equal(item.std("cam0"), data[0].shot.std)
    cls = next(iter(data[0].labels.classes))
    assert item.mask("cam0", cls).shape == (HEIGHT, WIDTH)


def passing() -> dict[str, Any]:
    run = {
        "gaps": 0,
        "failed": 0,
        "peak_rss_mb": 300.0,
        "peak_rss_mb_at_half": 280.0,
        "wire_mb_per_pair": 7.5,
        "queue_limit": 16,
    }
    return {"pairs_per_s": 32.0, "over_capture": 18.0, "runs": {"png": [dict(run), dict(run)], "raw": [dict(run)]}}


@pytest.mark.parametrize(
    ("change", "failing"),
    [
        (lambda r: r.update(pairs_per_s=29.0), "pairs_per_s >= 30"),
        (lambda r: r.update(over_capture=9.9), "10 x capture"),
        (lambda r: r["runs"]["raw"][0].update(peak_rss_mb=400.0), "queue's worth"),
        (lambda r: r["runs"]["png"][1].update(gaps=1), "lost"),
    ],
)
def test_targets_fail_on_the_figure_that_misses(change: Any, failing: str) -> None:
    assert all(targets(passing()).values())
    result = copy.deepcopy(passing())
    change(result)
    missed = [name for name, ok in targets(result).items() if not ok]
    assert len(missed) == 1 and failing in missed[0], missed
