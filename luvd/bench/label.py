"""``luvd bench label``: labelling time per UV image, next to its primitive floor.

- ``ms_720p`` / ``ms_2k``: :class:`~luvd.labelling.Labeller` on a simulated
  mixed scene at 1280x720 and 2208x1242, median over repeats, one OpenCV
  thread, with the three classes the targets are for (towel corners, cables
  and needles); ``ms_720p_all`` / ``ms_2k_all`` with every class of the rig
  (the sim's towel, painted all over, is a fourth).
- ``floor_ms_720p`` / ``floor_ms_2k``: the bare primitives for the same image
  and rules: one HSV conversion plus one three-channel ``inRange`` per
  configured range (a hue range that wraps through red counts as two, as
  OpenCV needs). No cleanup, no blobs, no statistics.
- ``paper_ms``: the paper's seconds per label for cable masks (178 ms, the
  middle of its 125-221 ms), and ``speedup_vs_paper`` = paper_ms / ms_720p.
- ``hdr_best_ms`` / ``hdr_mertens_ms``: fusing the five UV exposures of a
  1280x720 pair with each method, when HDR fusion is available.
- ``workers``: labelled pairs per second with 1 and more ``luvd label``
  processes sharing the sim rig's pairs (:mod:`luvd.bench.workers`), with
  the paper's Mertens fusion and with the rig's own; ``workers_speedup`` is
  the Mertens ratio of the most workers to one. On a 2-core machine the
  rig's cheap fusion gains less: feeding a pair costs about as much CPU as
  labelling it, and the feeder shares the cores.
"""

from __future__ import annotations

import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rich.console import Console

from ..config import LabelConfig, RigConfig, load_rig
from ..labelling import Labeller
from ..sim.scene import generate_scene, render

PAPER_MS = 178.0
SIZES = {"720p": (1280, 720), "2k": (2208, 1242)}
#: Targets from the labelling issue, for a UV image with 3 classes.
TARGET_MS = {"720p": 4.0, "2k": 12.0}
#: The three classes the labelling issue's targets were set for (the sim's
#: before its towel was painted all over): timed for the targets when the rig
#: has them all; every class of the rig is timed as well (``*_all``).
TARGET_CLASSES = ("towel_corner", "cable", "needle")


def uv_image(width: int, height: int, *, seed: int = 7) -> np.ndarray:
    """A UV frame of a mixed scene at the sim's nominal exposure."""
    scene = generate_scene("mixed", seed, width, height)
    rng = np.random.default_rng(seed)
    return render(scene, white=0.0, uv=1.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)


def floor_ops(cfg: LabelConfig) -> Callable[[np.ndarray], None]:
    """The primitive floor for ``cfg``: HSV plus one 3-channel inRange per range."""
    boxes: list[tuple[tuple[int, int, int], tuple[int, int, int]]] = []
    for rule in cfg.classes.values():
        for r in rule.ranges:
            s_lo, v_lo = max(r.s[0], rule.min_s), max(r.v[0], rule.min_v)
            lo, hi = r.h
            hues = [(lo, hi)] if lo <= hi else [(lo, 180), (0, hi)]
            boxes += [((h0, s_lo, v_lo), (h1, r.s[1], r.v[1])) for h0, h1 in hues]

    def run(image: np.ndarray) -> None:
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        for lo, hi in boxes:
            cv2.inRange(hsv, lo, hi)

    return run


def median_ms(fn: Callable[[], object], *, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def measure(cfg: RigConfig, *, repeats: int) -> dict[str, Any]:
    if not cfg.labels.classes:
        raise ValueError("the rig config has no [labels.classes]; nothing to label")
    labeller = Labeller(cfg.labels)
    floor = floor_ops(cfg.labels)
    out: dict[str, Any] = {}
    # Interleave the two measurements, size by size, so that both see the
    # same load on a shared machine.
    for name, (w, h) in SIZES.items():
        image = uv_image(w, h)
        out[f"ms_{name}"] = round(median_ms(lambda: labeller.label(image), repeats=repeats), 3)
        out[f"floor_ms_{name}"] = round(median_ms(lambda: floor(image), repeats=repeats), 3)
    out["paper_ms"] = PAPER_MS
    out["speedup_vs_paper"] = round(PAPER_MS / out["ms_720p"], 1)
    out["over_floor_720p"] = round(out["ms_720p"] / out["floor_ms_720p"], 2)
    return out


def _hdr() -> dict[str, Any]:
    try:
        from ..labelling.hdr import bench_hdr
    except ImportError:
        return {}
    return {k: round(v, 3) for k, v in bench_hdr().items()}


def target_config(cfg: RigConfig) -> RigConfig:
    """``cfg`` with only :data:`TARGET_CLASSES`, if it has them all (else ``cfg``)."""
    classes = cfg.labels.classes
    if set(classes) == set(TARGET_CLASSES) or not set(TARGET_CLASSES) <= set(classes):
        return cfg
    labels = cfg.labels.model_copy(update={"classes": {name: classes[name] for name in TARGET_CLASSES}})
    return cfg.model_copy(update={"labels": labels})


async def run_label_bench(
    *, config: Path | None, repeats: int, as_json: bool, out: Path, workers: int = 2, worker_pairs: int = 150
) -> int:
    full = load_rig(config)
    cfg = target_config(full)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    console = Console(stderr=as_json)
    try:
        console.print(f"labelling {len(cfg.labels.classes)} classes ({', '.join(cfg.labels.classes)}), one thread ...")
        figures = measure(cfg, repeats=repeats)
        if cfg is not full:
            console.print(f"and all {len(full.labels.classes)} of the rig's ({', '.join(full.labels.classes)}) ...")
            every = measure(full, repeats=repeats)
            figures.update({f"{key}_all": every[key] for key in every if key.startswith(("ms_", "floor_ms_"))})
        figures.update(_hdr())
    finally:
        cv2.setNumThreads(threads)
    if workers > 0:
        from .workers import measure_workers

        counts = sorted({1, workers})
        shared: dict[str, Any] = {"pairs": worker_pairs}
        for hdr in dict.fromkeys(("mertens", full.labels.hdr)):
            console.print(f"labeller workers {counts}, {worker_pairs} pairs each, {hdr} fusion ...")
            runs = await measure_workers(counts, worker_pairs, hdr=hdr)
            shared[hdr] = {**{n: run["pairs_per_s"] for n, run in runs.items()},
                           "speedup": round(runs[str(counts[-1])]["pairs_per_s"] / runs["1"]["pairs_per_s"], 2),
                           "labels_by_worker": {n: run["labels_by_worker"] for n, run in runs.items()}}
        figures["workers"] = shared
        figures["workers_speedup"] = shared["mertens"]["speedup"]
    result = {
        **figures,
        "classes": list(cfg.labels.classes),
        "classes_all": list(full.labels.classes),
        "threshold_hash": cfg.labels.threshold_hash(),
        "repeats": repeats,
        "machine": {"python": platform.python_version(), "opencv": cv2.__version__, "threads": 1},
        "targets": {
            f"ms_{k} <= {v:g}": figures[f"ms_{k}"] <= v for k, v in TARGET_MS.items()
        },
    }
    if "workers_speedup" in figures:
        result["targets"]["adding a worker raises throughput (mertens)"] = figures["workers_speedup"] > 1.0
    out.write_text(json.dumps(result, indent=2))
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in figures.items():
            console.print(f"{key:>18}: {value}")
        for target, ok in result["targets"].items():
            console.print(f"  {'PASS' if ok else 'MISS'}  {target}")
    console.print(f"written to {out}")
    return 0
