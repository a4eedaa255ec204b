"""``luvd label --dir``: every pair of a pair folder labelled with a rig's rules, on every core.

For each pair ``NAME`` it writes ``OUT/NAME_<class>.png`` (0 or 255, one per
class, keypoint classes included: their blobs) and ``OUT/NAME_labels.json``
(per class: kind, area, bounding box, keypoints, whether the count was met,
contrast and clipped share; and the labeller version, the rules' hash and
the time it took). Several UV exposures are fused with the rig's
``labels.hdr``, longest first. Pairs are spread over worker processes,
each on one OpenCV thread.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeRemainingColumn,
)

from luvd import __version__
from luvd.config import LabelConfig
from luvd.dataset.pairfolder import PairFiles, PairFolderError, scan, write_png
from luvd.labelling.hdr import Fuser
from luvd.labelling.threshold import Labeller

__all__ = ["label_folder"]


@dataclass(frozen=True, slots=True)
class _Job:
    pair: PairFiles
    out: Path


_worker: tuple[Labeller, Fuser] | None = None


def _start(labels: dict[str, Any], camera: str | None) -> None:
    """Each worker process builds its labeller once: it keeps its buffers from pair to pair."""
    global _worker
    cv2.setNumThreads(1)
    cfg = LabelConfig.model_validate(labels)
    _worker = (Labeller(cfg, cfg.leak_for(camera)), Fuser(cfg.hdr))


def _label(job: _Job) -> dict[str, Any]:
    assert _worker is not None, "worker not started"
    labeller, fuser = _worker
    t0 = time.perf_counter()
    std, uvs = job.pair.read()
    exposures = job.pair.exposures
    if len(uvs) > 1:
        if any(e is None for e in exposures):
            raise PairFolderError(f"pair {job.pair.name!r}: several UV images need their exposures")
        uv = fuser.fuse(uvs, [float(e) for e in exposures if e is not None])
    else:
        uv = uvs[0]
    fuse_ms = (time.perf_counter() - t0) * 1e3
    result = labeller.label(uv, std, over=fuser.over if len(uvs) > 1 else None)
    classes: dict[str, Any] = {}
    for name, label in result.classes.items():
        write_png(job.out / f"{job.pair.name}_{name}.png", label.mask, bilevel=True)
        classes[name] = {
            "kind": label.kind,
            "area": label.area,
            "bbox": None if label.bbox is None else list(label.bbox),
            "keypoints": [[round(x, 3), round(y, 3)] for x, y in label.keypoints],
            "count_ok": label.count_ok,
            "contrast": round(label.contrast, 3),
            "saturated": round(label.saturated, 4),
        }
    body = {
        "pair": job.pair.name,
        "labeller_version": __version__,
        "threshold_hash": labeller.threshold_hash,
        "hdr": fuser.method,
        "shape": [int(uv.shape[0]), int(uv.shape[1])],
        "exposures": [e for e in exposures],
        "leak": labeller.leak is not None,
        "read_fuse_ms": round(fuse_ms, 3),
        "label_ms": round(result.ms, 3),
        "classes": classes,
    }
    (job.out / f"{job.pair.name}_labels.json").write_text(json.dumps(body, indent=1))
    return body


def label_folder(
    directory: Path,
    labels: LabelConfig,
    out: Path,
    *,
    camera: str | None,
    workers: int | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Label every pair of ``directory`` into ``out``; returns a summary, JSON-ready.

    ``camera`` picks the leak model of ``labels``; without one the pairs are
    labelled from their UV images alone.
    """
    if not labels.classes:
        raise PairFolderError("the rig has no [labels.classes]: nothing to label (luvd calibrate --dir makes them)")
    pairs = scan(directory)
    out.mkdir(parents=True, exist_ok=True)
    workers = max(1, min(workers or os.cpu_count() or 1, len(pairs)))
    jobs = [_Job(p, out) for p in pairs]
    t0 = time.perf_counter()
    done: list[dict[str, Any]] = []
    columns = (TextColumn("labelling"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, console=Console(stderr=True), transient=True, disable=not progress) as bar:
        task = bar.add_task("labelling", total=len(jobs))
        args = (labels.model_dump(mode="json"), camera)
        if workers == 1:
            _start(*args)
            for job in jobs:
                done.append(_label(job))
                bar.advance(task)
        else:
            with ProcessPoolExecutor(workers, initializer=_start, initargs=args) as pool:
                for body in pool.map(_label, jobs):
                    done.append(body)
                    bar.advance(task)
    ms = sorted(d["label_ms"] for d in done)
    return {
        "dir": str(directory),
        "out": str(out),
        "pairs": len(done),
        "workers": workers,
        "camera": camera,
        "leak": bool(done and done[0]["leak"]),
        "classes": list(labels.classes),
        "threshold_hash": labels.threshold_hash(),
        "label_ms_p50": ms[len(ms) // 2] if ms else None,
        "elapsed_s": round(time.perf_counter() - t0, 2),
    }
