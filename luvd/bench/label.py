"""``luvd bench label``: labelling time per UV image, next to its primitive floor.

- ``ms_720p`` / ``ms_2k``: :class:`~luvd.labelling.Labeller` on a simulated
  mixed scene at 1280x720 and 2208x1242, median over repeats, one OpenCV
  thread, with the three classes the targets are for (towel corners, cables
  and needles); ``ms_720p_all`` / ``ms_2k_all`` with every class of the rig
  (the sim's towel, painted all over, is a fourth).
- ``floor_ms_720p`` / ``floor_ms_2k``: the bare primitives the same rules
  call for on the same pair: the leak subtraction (one matrix transform of
  the std image and one subtraction), one HSV conversion, one
  three-channel ``inRange`` per configured range (a hue range that wraps
  through red counts as two, as OpenCV needs), one local peak (a 3 x 3
  smoothing and a maximum filter) per class with a local cut, and one
  transform per class painted on another. No
  cleanup, no blobs, no statistics. ``floor_ms_720p_uv_only`` is the older,
  smaller floor (HSV and ``inRange`` alone) of a rule set without a leak
  model or local cuts, for comparison.
- ``hard_ms_720p`` / ``hard_floor_ms_720p`` / ``hard_over_floor``: the same on
  hard scenes (look-alikes, brighteners, dim paint on dark cloth, exposure
  that varies): six simulated 1280x720 scenes with yellow dots on towel
  corners, green cables and red needles; rules calibrated on three of them
  (``luvd calibrate``'s method), timed on the other three.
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

import platform
import statistics
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rich.console import Console

from luvd.bench.cpu import cpu_info
from luvd.bench.report import report
from luvd.config import LabelConfig, LeakModel, RigConfig, load_rig
from luvd.labelling import Labeller
from luvd.labelling.evaluate import render_uv
from luvd.labelling.hdr import Fuser
from luvd.scenes import generate_scene, render

PAPER_MS = 178.0
SIZES = {"720p": (1280, 720), "2k": (2208, 1242)}
#: Targets from the labelling issue, for a UV image with 3 classes (set on a machine with AVX-512).
TARGET_MS = {"720p": 4.0, "2k": 12.0}
#: Labelling may cost at most this multiple of its primitive floor.
FLOOR_RATIO = 1.3
#: The three classes the labelling targets were set for (the sim's
#: before its towel was painted all over): timed for the targets when the rig
#: has them all; every class of the rig is timed as well (``*_all``).
TARGET_CLASSES = ("towel_corner", "cable", "needle")


def pair_images(width: int, height: int, *, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """The std frame and a UV frame of a mixed scene at the sim's nominal exposure."""
    std, (uv,) = render_uv(generate_scene("mixed", seed, width, height), [1.0], np.random.default_rng(seed))
    return std, uv


def floor_ops(cfg: LabelConfig, leak: LeakModel | None) -> Callable[[np.ndarray, np.ndarray], None]:
    """The primitive floor for ``cfg``: leak subtraction, HSV, one 3-channel inRange per range, one local peak per cut.

    A local peak is a 3 x 3 smoothing and a maximum filter
    (:func:`luvd.labelling.threshold.local_peak`): what a cut is relative to.
    """
    boxes: list[tuple[tuple[int, int, int], tuple[int, int, int]]] = []
    kernels = []
    unmix = []
    for rule in cfg.classes.values():
        for r in rule.ranges:
            s_lo, v_lo = max(r.s[0], rule.min_s), max(r.v[0], rule.min_v)
            lo, hi = r.h
            hues = [(lo, hi)] if lo <= hi else [(lo, 180), (0, hi)]
            boxes += [((h0, s_lo, v_lo), (h1, r.s[1], r.v[1])) for h0, h1 in hues]
        if rule.cut is not None:
            kernels.append(np.ones((2 * rule.peak_radius_px + 1,) * 2, np.uint8))
        if rule.on is not None:
            unmix.append(np.ones((1, 3), np.float32) / 3)
    ratio = None if leak is None else np.diag(np.asarray(leak.ratio, np.float32))

    def run(image: np.ndarray, std: np.ndarray) -> None:
        if ratio is not None:
            image = cv2.subtract(image, cv2.transform(std, ratio))
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        v = hsv[..., 2]
        for lo, hi in boxes:
            cv2.inRange(hsv, lo, hi)
        for k in kernels:
            cv2.dilate(cv2.GaussianBlur(v, (3, 3), 0), k)
        for m in unmix:
            cv2.transform(image, m)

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
    leak = cfg.labels.leak_for(next(iter(cfg.cameras), None))
    labeller = Labeller(cfg.labels, leak)
    floor = floor_ops(cfg.labels, leak)
    plain = floor_ops(_plain(cfg.labels), None)
    out: dict[str, Any] = {}
    # Interleave the measurements, size by size, so that all see the same load on a shared machine.
    for name, (w, h) in SIZES.items():
        std, image = pair_images(w, h)
        out[f"ms_{name}"] = round(median_ms(partial(labeller.label, image, std), repeats=repeats), 3)
        out[f"floor_ms_{name}"] = round(median_ms(partial(floor, image, std), repeats=repeats), 3)
        if name == "720p":
            out["floor_ms_720p_uv_only"] = round(median_ms(partial(plain, image, std), repeats=repeats), 3)
    out["paper_ms"] = PAPER_MS
    out["speedup_vs_paper"] = round(PAPER_MS / out["ms_720p"], 1)
    out["over_floor_720p"] = round(out["ms_720p"] / out["floor_ms_720p"], 2)
    return out


def _plain(labels: LabelConfig) -> LabelConfig:
    """The rules as a UV-only, global-floor rule set: what the older floor times."""
    classes = {n: c.model_copy(update={"cut": None, "peak_v": 0, "on": None}) for n, c in labels.classes.items()}
    return labels.model_copy(update={"classes": classes, "leak": {}})


#: The hard scenes: three paints as a lab might choose them, on everything that fools a labeller.
HARD_PAINTS = {"towel_corner": "yellow", "cable": "green", "needle": "red"}
HARD_CLASSES = ["towel_corner=yellow:keypoints", "cable=green", "needle=red"]


def measure_hard(*, repeats: int, width: int = 1280, height: int = 720) -> dict[str, Any]:
    """Labelling time on hard scenes, against its floor, with rules calibrated on other hard scenes."""
    from luvd.labelling.calibrate import Sweep, calibrate, parse_hints

    exposures = (100.0, 80.0, 60.0, 40.0, 20.0)
    sweeps, held = [], []
    for i in range(6):
        scene = generate_scene(("mixed", "cables", "needles")[i % 3], 31000 + i, width, height, paints=HARD_PAINTS)
        std, uvs = render_uv(scene, [e / 100.0 for e in exposures], np.random.default_rng(i))
        if i % 2 == 0:
            sweeps.append(Sweep(std, tuple(uvs), exposures, source=f"hard{i}"))
        else:
            held.append((std, uvs))
    hints, kinds = parse_hints(HARD_CLASSES)
    labels = calibrate(sweeps, None, hints, kinds=kinds, leave_one_out=False).labels
    leak = labels.leak_for("cam0")
    labeller, floor, fuser = Labeller(labels, leak), floor_ops(labels, leak), Fuser(labels.hdr)
    ms, floors = [], []
    for std, uvs in held:
        image = fuser.fuse(uvs, exposures)
        ms.append(median_ms(partial(labeller.label, image, std, over=fuser.over), repeats=repeats))
        floors.append(median_ms(partial(floor, image, std), repeats=repeats))
    hard_ms, hard_floor = statistics.median(ms), statistics.median(floors)
    return {
        "hard_ms_720p": round(hard_ms, 3),
        "hard_floor_ms_720p": round(hard_floor, 3),
        "hard_over_floor": round(hard_ms / hard_floor, 2),
        "hard_classes": list(labels.classes),
    }


def _hdr() -> dict[str, Any]:
    return {k: round(v, 3) for k, v in bench_hdr().items()}


def bench_hdr(
    width: int = 1280,
    height: int = 720,
    exposures: Sequence[float] = (1.0, 0.8, 0.6, 0.4, 0.2),
    repeats: int = 10,
) -> dict[str, float]:
    """Median milliseconds per fused set: ``{"hdr_best_ms", "hdr_mertens_ms"}``.

    On a simulated HDR mixed scene (wide paint glow range) at 1280x720, five
    exposures, OpenCV on one thread as in the daemon (the caller's thread
    count is restored afterwards). Each method reuses its :class:`Fuser`, as
    a labeller does, so the figures are steady-state.
    """
    scene = generate_scene("mixed", 0, width, height, glow_range=(0.8, 5.0))
    rng = np.random.default_rng(0)
    images = [
        render(scene, white=0.0, uv=1.0, ambient=0.02, exposure=e, gain=1.0, noise=2.0, rng=rng) for e in exposures
    ]
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return {f"hdr_{m}_ms": _median_ms(Fuser(m), images, exposures, repeats) for m in ("best", "mertens")}
    finally:
        cv2.setNumThreads(threads)


def _median_ms(fuser: Fuser, images: Sequence[np.ndarray], exposures: Sequence[float], repeats: int) -> float:
    fuser.fuse(images, exposures)  # warm-up: buffers, the Mertens object
    times = []
    for _ in range(max(repeats, 1)):
        t0 = time.perf_counter()
        fuser.fuse(images, exposures)
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def target_config(cfg: RigConfig) -> RigConfig:
    """``cfg`` with only :data:`TARGET_CLASSES`, if it has them all (else ``cfg``)."""
    classes = cfg.labels.classes
    if set(classes) == set(TARGET_CLASSES) or not set(TARGET_CLASSES) <= set(classes):
        return cfg
    kept = {name: classes[name] for name in TARGET_CLASSES}
    # a marker painted on a class left out is timed as a plain class
    kept = {n: c if c.on in kept or c.on is None else c.model_copy(update={"on": None}) for n, c in kept.items()}
    labels = cfg.labels.model_copy(update={"classes": kept})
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
        console.print("hard scenes: calibrating on three, timing on three more ...")
        figures.update(measure_hard(repeats=max(5, repeats // 3)))
        if cfg is not full:
            console.print(f"and all {len(full.labels.classes)} of the rig's ({', '.join(full.labels.classes)}) ...")
            every = measure(full, repeats=repeats)
            figures.update({f"{key}_all": every[key] for key in every if key.startswith(("ms_", "floor_ms_"))})
        figures.update(_hdr())
    finally:
        cv2.setNumThreads(threads)
    if workers > 0:
        from luvd.bench.workers import measure_workers

        counts = sorted({1, workers})
        shared: dict[str, Any] = {"pairs": worker_pairs}
        for hdr in dict.fromkeys(("mertens", full.labels.hdr)):
            console.print(f"labeller workers {counts}, {worker_pairs} pairs each, {hdr} fusion ...")
            runs = await measure_workers(counts, worker_pairs, hdr=hdr)
            shared[hdr] = {
                **{n: run["pairs_per_s"] for n, run in runs.items()},
                "speedup": round(runs[str(counts[-1])]["pairs_per_s"] / runs["1"]["pairs_per_s"], 2),
                "labels_by_worker": {n: run["labels_by_worker"] for n, run in runs.items()},
            }
        figures["workers"] = shared
        figures["workers_speedup"] = shared["mertens"]["speedup"]
    result = {
        **figures,
        "classes": list(cfg.labels.classes),
        "classes_all": list(full.labels.classes),
        "threshold_hash": cfg.labels.threshold_hash(),
        "repeats": repeats,
        "machine": {"python": platform.python_version(), "opencv": cv2.__version__, "threads": 1, "cpu": cpu_info()},
        "targets": {
            **{f"ms_{k} <= {v:g}": figures[f"ms_{k}"] <= v for k, v in TARGET_MS.items()},
            f"over_floor_720p <= {FLOOR_RATIO:g}": figures["over_floor_720p"] <= FLOOR_RATIO,
            f"hard_over_floor <= {FLOOR_RATIO:g}": figures["hard_over_floor"] <= FLOOR_RATIO,
        },
    }
    if "workers_speedup" in figures:
        result["targets"]["adding a worker raises throughput (mertens)"] = figures["workers_speedup"] > 1.0
    return report(result, out=out, as_json=as_json, figures=figures, console=console)
