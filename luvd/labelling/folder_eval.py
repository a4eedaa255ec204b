"""``luvd eval-labels --dir``: labels of a pair folder scored against its ground truth.

Ground truth is ``NAME_gt.png`` (one uint8 class id per pixel, 0 for
background) and, for keypoints, ``NAME_kp.json``; labels are what ``luvd
label --dir`` wrote (``NAME_<class>.png``, ``NAME_labels.json``).
``--gt-classes towel_corner=1,cable=2,needle=3`` says which id is which
class; ``towel=1+2`` makes a class the union of several ids (a towel with
its corner dots painted on it). Per class:

- ``iou``: pooled over every image (total intersection over total union),
  so large and small images weigh by their pixels; ``iou_mean``: the mean of
  the per-image IoUs, over images where the class is in the truth or the
  labels;
- ``fp_ratio`` and ``fn_ratio``: labelled pixels outside the truth, and
  true pixels left out, each as a share of the true area;
- for keypoint classes with ``NAME_kp.json``: keypoints matched one to one
  within ``--match-px``, their error, and the missing and false ones.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from luvd.dataset.pairfolder import PairFolderError, read_ids, read_image, read_keypoints, scan
from luvd.labelling.scoring import MATCH_PX, match_keypoints

__all__ = ["parse_gt_classes", "score_folder"]


def parse_gt_classes(text: str) -> dict[str, tuple[int, ...]]:
    """``"towel=1+2,cable=3"`` -> {"towel": (1, 2), "cable": (3,)}."""
    out: dict[str, tuple[int, ...]] = {}
    for item in (t.strip() for t in text.split(",")):
        if not item:
            continue
        name, sep, ids = item.partition("=")
        try:
            values = tuple(int(x) for x in ids.split("+"))
        except ValueError:
            values = ()
        if not sep or not name.strip() or not values or not all(1 <= v <= 255 for v in values):
            raise PairFolderError(
                f"--gt-classes {item!r}: expected CLASS=ID or CLASS=ID+ID with ids 1-255, e.g. cable=2"
            )
        out[name.strip()] = values
    if not out:
        raise PairFolderError("--gt-classes names no class; e.g. --gt-classes towel_corner=1,cable=2,needle=3")
    return out


def _mask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    image = read_image(path)  # a mask PNG may be 1-bit: read as any image
    if image.shape[:2] != shape:
        raise PairFolderError(
            f"{path}: {image.shape[1]}x{image.shape[0]} but the ground truth is {shape[1]}x{shape[0]}"
        )
    return image.max(axis=2) > 127


def score_folder(
    directory: Path, labels: Path, gt_classes: Mapping[str, Sequence[int]], *, match_px: float = MATCH_PX
) -> dict[str, Any]:
    """Score every pair of ``directory`` that has ``NAME_gt.png`` against its labels in ``labels``."""
    pairs = [p for p in scan(directory) if p.gt().is_file()]
    if not pairs:
        raise PairFolderError(f"{directory}: no pair has a NAME_gt.png to score against")
    sums = {c: {"inter": 0, "union": 0, "fp": 0, "fn": 0, "gt": 0, "pred": 0} for c in gt_classes}
    per_image: dict[str, list[float]] = {c: [] for c in gt_classes}
    kp: dict[str, dict[str, Any]] = {}
    label_ms: list[float] = []
    for pair in pairs:
        meta_path = labels / f"{pair.name}_labels.json"
        if not meta_path.is_file():
            raise PairFolderError(
                f"{meta_path}: no labels for pair {pair.name!r}; run luvd label --dir {directory} --out {labels}"
            )
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        label_ms.append(float(meta.get("label_ms", 0.0)))
        ids = read_ids(pair.gt())
        for cls, wanted in gt_classes.items():
            if cls not in meta["classes"]:
                raise PairFolderError(f"{meta_path}: no class {cls!r}; its labels have {', '.join(meta['classes'])}")
            truth = np.isin(ids, np.asarray(wanted, np.uint8))
            pred = _mask(labels / f"{pair.name}_{cls}.png", ids.shape)
            inter, union = int(np.count_nonzero(truth & pred)), int(np.count_nonzero(truth | pred))
            s = sums[cls]
            s["inter"] += inter
            s["union"] += union
            s["fp"] += int(np.count_nonzero(pred & ~truth))
            s["fn"] += int(np.count_nonzero(truth & ~pred))
            s["gt"] += int(np.count_nonzero(truth))
            s["pred"] += int(np.count_nonzero(pred))
            if union:
                per_image[cls].append(inter / union)
            if meta["classes"][cls]["kind"] == "keypoints" and pair.kp().is_file():
                true_kp = read_keypoints(pair.kp()).get(cls)
                if true_kp is not None:
                    m = match_keypoints(meta["classes"][cls]["keypoints"], true_kp, match_px)
                    k = kp.setdefault(cls, {"distances": [], "missing": 0, "extra": 0, "images": 0})
                    k["distances"] += list(m.distances)
                    k["missing"] += m.missing
                    k["extra"] += m.extra
                    k["images"] += 1
    classes = {}
    for cls, s in sums.items():
        classes[cls] = {
            "iou": round(s["inter"] / s["union"], 4) if s["union"] else None,
            "iou_mean": round(float(np.mean(per_image[cls])), 4) if per_image[cls] else None,
            "fp_ratio": round(s["fp"] / s["gt"], 4) if s["gt"] else None,
            "fn_ratio": round(s["fn"] / s["gt"], 4) if s["gt"] else None,
            "gt_px": s["gt"],
            "label_px": s["pred"],
            "images": len(per_image[cls]),
        }
    keypoints = {}
    for cls, k in kp.items():
        d = np.asarray(k["distances"], np.float64)
        keypoints[cls] = {
            "matched": int(d.size),
            "missing": k["missing"],
            "false": k["extra"],
            "images": k["images"],
            "false_per_30_images": round(30.0 * k["extra"] / k["images"], 2),
            "err_px_mean": round(float(d.mean()), 3) if d.size else None,
            "err_px_p95": round(float(np.percentile(d, 95)), 3) if d.size else None,
            "err_px_max": round(float(d.max()), 3) if d.size else None,
        }
    ms = sorted(label_ms)
    return {
        "dir": str(directory),
        "labels": str(labels),
        "pairs": len(pairs),
        "gt_classes": {c: list(v) for c, v in gt_classes.items()},
        "classes": classes,
        "keypoints": keypoints,
        "match_px": match_px,
        "label_ms_p50": round(ms[len(ms) // 2], 3) if ms else None,
    }
