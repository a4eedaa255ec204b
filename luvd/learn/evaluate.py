"""``luvd eval MODEL DATASET``: how good a trained model is, against labels it never saw.

The paper's yardstick is IoU against human labels on *unpainted* execution
images (cable 0.755, needle 0.666): whatever the network learnt from LUV
labels must hold where there is no paint to see. Here the held-out test set
of :mod:`luvd.learn.testset` plays that part, with the simulator's exact
ground truth for the human labels; any other labelled dataset works too,
and the report's ``ground_truth`` says which kind of labels it was scored
against, so a score on LUV labels (painted images, where a model may lean
on the tint of the paint) is never taken for a test score.

Scoring, per class of the model, reusing the labeller evaluation's
:func:`~luvd.labelling.evaluate.iou` and
:func:`~luvd.labelling.evaluate.match_keypoints`:

- ``seg`` models: each probability map thresholded (0.5) into a mask.
  ``iou`` is the micro IoU over the whole set (all intersections over all
  unions, so big and small scenes weigh by their pixels and a false
  positive on a scene without the class counts); ``iou_mean_per_image``
  averages the per-image IoU over the images whose truth holds the class,
  as the labeller evaluation averages over the scenes that have it.
  Keypoint classes (towel corners) also get keypoints: the centroids of
  the predicted mask's blobs.
- ``keypoints`` models: each heatmap's peaks (:func:`~luvd.learn.heatmaps.peaks`).

Keypoints are matched one to one to the true ones; a prediction farther than
``match_px`` from every true one is *extra* and leaves that true one
*missed*, so a stray blob cannot hide in an average.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
from rich.console import Console
from rich.progress import track

from luvd.dataset import Dataset, Item, open_dataset
from luvd.errors import LuvdError
from luvd.labelling.evaluate import MATCH_PX, KeypointMatch, match_keypoints
from luvd.learn.heatmaps import peaks
from luvd.learn.model import Model
from luvd.learn.testset import is_ground_truth
from luvd.metrics import iou

__all__ = [
    "PAPER",
    "TARGETS",
    "ClassScore",
    "EvalError",
    "Scores",
    "blob_centres",
    "evaluate",
    "run",
]

#: The targets for a model trained from 500 simulated pairs: (class, minimum micro IoU).
#: Towels are judged on the whole painted cloth; its corner dots, a keypoint
#: class, are judged by keypoint error (``kp_err_px``), which has no target.
TARGETS: Final[dict[str, tuple[str, float]]] = {
    "iou cable >= 0.85": ("cable", 0.85),
    "iou towel >= 0.90": ("towel", 0.90),
    "iou needle >= 0.75": ("needle", 0.75),
}
#: The paper's network on unpainted test images, IoU against human labels.
PAPER: Final[dict[str, Any]] = {
    "iou": {"cable": 0.755, "needle": 0.666},
    "what": "LUV paper: network predictions on unpainted test images, IoU against human labels",
}
#: Predicted-mask blobs smaller than this are noise, not a keypoint (a towel-corner dot is 30+ px at 640x360).
MIN_BLOB_PX: Final = 10


class EvalError(LuvdError):
    """An evaluation that cannot run: no such dataset, nothing labelled, or labels that do not fit the model."""


# --------------------------------------------------------------------------- scoring


def blob_centres(mask: np.ndarray, min_area_px: int = MIN_BLOB_PX) -> list[tuple[float, float]]:
    """``(x, y)`` centroids of a mask's 8-connected blobs of at least ``min_area_px`` pixels, largest first.

    That is how the labeller turns a keypoint class's mask into points, so
    a seg model's towel-corner mask is read the way its labels were made.
    """
    n, _, stats, centroids = cv2.connectedComponentsWithStats(mask.astype(np.uint8, copy=False), connectivity=8)
    keep = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_area_px]
    keep.sort(key=lambda i: -int(stats[i, cv2.CC_STAT_AREA]))
    return [(float(centroids[i, 0]), float(centroids[i, 1])) for i in keep]


@dataclass
class ClassScore:
    """Running totals of one class over a test set."""

    kind: str  # "mask" or "keypoints", as the dataset labels the class
    images: int = 0
    present: int = 0  # images whose truth holds the class
    inter_px: int = 0
    union_px: int = 0
    truth_px: int = 0
    pred_px: int = 0
    pred_px_absent: int = 0  # predicted pixels on images without the class
    per_image: list[float] = field(default_factory=list)  # IoU, images with the class only
    truth_kp: int = 0
    distances: list[float] = field(default_factory=list)
    missed: int = 0
    extra: int = 0
    masks_scored: bool = False
    keypoints_scored: bool = False

    @property
    def iou(self) -> float | None:
        """Micro IoU; ``None`` when no mask was scored or neither truth nor prediction ever held the class."""
        if not self.masks_scored or self.union_px == 0:
            return None
        return self.inter_px / self.union_px

    @property
    def iou_mean_per_image(self) -> float | None:
        return float(np.mean(self.per_image)) if self.per_image else None

    @property
    def kp_err_px(self) -> float | None:
        return float(np.mean(self.distances)) if self.distances else None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "kind": self.kind,
            "images": self.images,
            "present": self.present,
            "iou": _round(self.iou, 4),
            "iou_mean_per_image": _round(self.iou_mean_per_image, 4),
            "iou_min_per_image": _round(min(self.per_image), 4) if self.per_image else None,
            "truth_px": self.truth_px,
            "pred_px": self.pred_px,
            "pred_px_absent": self.pred_px_absent,
        }
        if self.keypoints_scored:
            out.update(
                truth_keypoints=self.truth_kp,
                kp_err_px=_round(self.kp_err_px, 3),
                kp_err_px_max=_round(max(self.distances), 3) if self.distances else None,
                kp_matched=len(self.distances),
                kp_missed=self.missed,
                kp_extra=self.extra,
            )
        return out


class Scores:
    """Scores of a test set, class by class, fed one image at a time.

    Kept apart from the model so that anything that yields masks and points
    (a model, a labeller, the ground truth itself) is scored the same way.
    """

    def __init__(self, kinds: dict[str, str], *, match_px: float = MATCH_PX) -> None:
        self.classes = {c: ClassScore(kind) for c, kind in kinds.items()}
        self.match_px = match_px

    def add_mask(self, cls: str, pred: np.ndarray, truth: np.ndarray) -> float | None:
        """Score one image's mask; returns its IoU (``None`` when its truth lacks the class)."""
        if pred.shape != truth.shape:
            raise EvalError(f"class {cls!r}: a {pred.shape} prediction for a {truth.shape} mask")
        s = self.classes[cls]
        p, t = pred.astype(bool, copy=False), truth.astype(bool, copy=False)
        inter = int(np.count_nonzero(p & t))
        union = int(np.count_nonzero(p | t))
        n_t, n_p = int(np.count_nonzero(t)), int(np.count_nonzero(p))
        s.masks_scored = True
        s.images += 1
        s.inter_px += inter
        s.union_px += union
        s.truth_px += n_t
        s.pred_px += n_p
        if n_t == 0:
            s.pred_px_absent += n_p
            return None
        s.present += 1
        value = iou(p, t)
        assert value is not None  # the truth has pixels
        s.per_image.append(value)
        return value

    def add_keypoints(
        self, cls: str, pred: Sequence[Sequence[float]], truth: Sequence[Sequence[float]], *, counted: bool = True
    ) -> KeypointMatch:
        """Score one image's keypoints; ``counted=False`` when :meth:`add_mask` already counted the image."""
        s = self.classes[cls]
        m = match_keypoints(pred, truth, self.match_px)
        s.keypoints_scored = True
        if counted:
            s.images += 1
            s.present += bool(len(truth))
        s.truth_kp += len(truth)
        s.distances.extend(m.distances)
        s.missed += m.missing
        s.extra += m.extra
        return m

    def summary(self) -> dict[str, Any]:
        """The headline figures (JSON-ready): IoU per class, pooled keypoint error, targets."""
        cs = self.classes
        scored_kp = [s for s in cs.values() if s.keypoints_scored]
        dists = [d for s in scored_kp for d in s.distances]
        targets: dict[str, bool | None] = {}
        for name, (cls, minimum) in TARGETS.items():
            value = cs[cls].iou if cls in cs else None
            targets[name] = None if value is None else bool(value >= minimum)
        return {
            "iou": {c: _round(s.iou, 4) for c, s in cs.items()},
            "iou_mean_per_image": {c: _round(s.iou_mean_per_image, 4) for c, s in cs.items()},
            "kp_err_px": _round(float(np.mean(dists)), 3) if dists else None,
            "kp_err_px_max": _round(float(np.max(dists)), 3) if dists else None,
            "kp_matched": len(dists),
            "kp_missed": sum(s.missed for s in scored_kp),
            "kp_extra": sum(s.extra for s in scored_kp),
            "classes": {c: s.to_json() for c, s in cs.items()},
            "targets": targets,
        }


def _round(x: float | None, digits: int) -> float | None:
    return None if x is None else round(float(x), digits)


# --------------------------------------------------------------------------- the dataset


def _open(path: Dataset | Path | str) -> Dataset:
    if isinstance(path, Dataset):
        return path
    root = Path(path)
    if not root.is_dir():
        raise EvalError(f"{root}: no such dataset directory; write a test set with 'luvd testset {root}'")
    return open_dataset(root)


def _check(ds: Dataset, model: Model, camera: str) -> tuple[list[Item], dict[str, str]]:
    """The labelled items, and each model class's kind; an error naming what is missing otherwise."""
    items = list(ds.filter(labelled=True))
    if not items:
        raise EvalError(
            f"{ds.root}: no labelled pairs to evaluate on ({len(ds)} pair(s), none labelled); "
            f"write a test set with 'luvd testset DIR'"
        )
    lacking = [it for it in items if camera not in it.cameras]
    if lacking:
        have = sorted({c for it in items for c in it.cameras})
        raise EvalError(
            f"{ds.root}: camera {camera!r} is not in {len(lacking)} of {len(items)} labelled pair(s) "
            f"(cameras: {', '.join(have)}); pick one with --camera"
        )
    missing: dict[str, int] = {}
    for it in items:
        for cls in set(model.classes).difference(it.classes(camera)):
            missing[cls] = missing.get(cls, 0) + 1
    if missing:
        have = sorted({c for it in items for c in it.classes(camera)})
        what = ", ".join(f"{c} (missing on {n} of {len(items)} pairs)" for c, n in sorted(missing.items()))
        raise EvalError(
            f"{ds.root}: the model's class(es) {what} have no labels on camera {camera!r}; "
            f"the dataset labels {', '.join(have) or 'no class'}"
        )
    kinds = {cls: str(items[0].class_labels(camera, cls)["kind"]) for cls in model.classes}
    if model.task == "keypoints":
        masks = [c for c, k in kinds.items() if k != "keypoints"]
        if masks:
            raise EvalError(
                f"a keypoints model, but the dataset labels {', '.join(masks)} as masks: there are no keypoints to score"
            )
    return items, kinds


# --------------------------------------------------------------------------- evaluation


def evaluate(
    model: Model | Path | str,
    dataset: Dataset | Path | str,
    *,
    camera: str | None = None,
    threshold: float = 0.5,
    match_px: float = MATCH_PX,
    min_distance: int = 3,
    min_blob_px: int = MIN_BLOB_PX,
    progress: bool = False,
) -> dict[str, Any]:
    """Run ``model`` on every labelled pair's std image of ``camera`` and score it (JSON-ready dict).

    ``camera`` defaults to the one the model was trained on (its card's), else ``cam0``.

    ``threshold`` cuts masks (seg) and heatmap peaks (keypoints); ``min_distance``
    keeps peaks apart; ``min_blob_px`` drops specks before a seg model's
    keypoint-class mask is read as points. The timing is the model's
    :meth:`~luvd.learn.model.Model.predict` alone, after one untimed warm-up.
    """
    if not 0.0 < threshold < 1.0:
        raise EvalError(f"--threshold must be between 0 and 1, got {threshold}")
    model_path = None if isinstance(model, Model) else Path(model)
    net = model if isinstance(model, Model) else Model.load(Path(model))
    ds = _open(dataset)
    camera = camera or str(net.card.get("camera") or "cam0")
    items, kinds = _check(ds, net, camera)
    scores = Scores(kinds, match_px=match_px)
    t0 = time.perf_counter()
    ms: list[float] = []
    gt = [is_ground_truth(it) for it in items]
    sources = _sources(items)
    bar = track(items, "evaluating", console=Console(stderr=True), transient=True, disable=not progress)
    for i, it in enumerate(bar):
        image = it.std(camera)
        if i == 0:
            net.predict(image)  # warm-up: first-call costs are not the model's speed
        t = time.perf_counter()
        probs = net.predict(image)
        ms.append((time.perf_counter() - t) * 1e3)
        _score_item(scores, net, it, camera, probs, threshold, min_distance, min_blob_px)
    summary = scores.summary()
    ground_truth = all(gt)
    report: dict[str, Any] = {
        "ground_truth": ground_truth,
        "labels": _labels_word(ground_truth, sum(gt), len(gt)),
        "trained_on_this_dataset": _trained_on(net, ds),
        "pairs": len(items),
        "iou": summary["iou"],
        "iou_mean_per_image": summary["iou_mean_per_image"],
        "kp_err_px": summary["kp_err_px"],
        "kp_err_px_max": summary["kp_err_px_max"],
        "kp_matched": summary["kp_matched"],
        "kp_missed": summary["kp_missed"],
        "kp_extra": summary["kp_extra"],
        "ms_per_image": round(float(np.mean(ms)), 2),
        "ms_per_image_p50": round(float(statistics.median(ms)), 2),
        "targets": summary["targets"],
        "ok": all(v is not False for v in summary["targets"].values()),
        "classes": summary["classes"],
        "model": _model_summary(net, model_path),
        "dataset": {
            "path": str(ds.root),
            "camera": camera,
            "pairs": len(ds),
            "labelled": len(items),
            "labels_by": sources,
        },
        "settings": {
            "threshold": threshold,
            "match_px": match_px,
            "min_distance": min_distance,
            "min_blob_px": min_blob_px,
        },
        "paper": PAPER,
        "elapsed_s": round(time.perf_counter() - t0, 2),
    }
    return report


def _score_item(
    scores: Scores,
    net: Model,
    it: Item,
    camera: str,
    probs: np.ndarray,
    threshold: float,
    min_distance: int,
    min_blob_px: int,
) -> None:
    for k, cls in enumerate(net.classes):
        kind = scores.classes[cls].kind
        truth_kp = it.keypoints(camera, cls) if kind == "keypoints" else []
        if net.task == "keypoints":
            scores.add_keypoints(cls, peaks(probs[k], threshold=threshold, min_distance=min_distance), truth_kp)
            continue
        pred = probs[k] >= threshold
        scores.add_mask(cls, pred, it.mask(camera, cls))
        if kind == "keypoints":
            scores.add_keypoints(cls, blob_centres(pred, min_blob_px), truth_kp, counted=False)


def _sources(items: Sequence[Item]) -> list[dict[str, Any]]:
    """Who made the labels: worker, version and threshold hash, with their pair counts."""
    counts: dict[tuple[str, str, str], int] = {}
    for it in items:
        labels = it.meta["labels"] or {}
        key = (str(labels.get("worker")), str(labels.get("labeller_version")), str(labels.get("threshold_hash")))
        counts[key] = counts.get(key, 0) + 1
    return [{"worker": w, "labeller_version": v, "threshold_hash": h, "pairs": n} for (w, v, h), n in counts.items()]


def _labels_word(ground_truth: bool, n_gt: int, n: int) -> str:
    if ground_truth:
        return "ground truth of unpainted simulated scenes (a held-out test set)"
    if n_gt:
        return f"mixed: {n_gt} of {n} pairs ground truth, the rest LUV labels; not a test score"
    return "LUV labels (painted scenes): not a test score, the paint may be visible to the model"


def _model_summary(net: Model, path: Path | None) -> dict[str, Any]:
    """What the model is and what it was trained on: its card, less the per-epoch history."""
    card = net.card
    hashes = card.get("threshold_hashes")
    if hashes is None and card.get("threshold_hash") is not None:
        hashes = [card["threshold_hash"]]
    return {
        "path": None if path is None else str(path),
        "task": net.task,
        "classes": list(net.classes),
        "threshold_hashes": hashes,
        "arch": dict(net.arch),
        "card": {k: v for k, v in card.items() if k != "history"},
    }


def _trained_on(net: Model, ds: Dataset) -> bool:
    """Whether the card names this very dataset as the training set: then it is no held-out test."""
    dataset = net.card.get("dataset")
    trained = dataset.get("path") if isinstance(dataset, dict) else None
    return trained is not None and Path(trained).resolve() == Path(ds.root).resolve()


# --------------------------------------------------------------------------- command line


async def run(args: argparse.Namespace) -> int:
    """``luvd eval`` (parsed in :mod:`luvd.learn.commands`): exit 0 when no target is missed, 1 when one is."""
    report = evaluate(args.model, args.dataset, camera=args.camera, threshold=args.threshold, progress=True)
    text = json.dumps(report, indent=2)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    if args.json:
        print(text)
    else:
        _print_report(report)
    return 0 if report["ok"] else 1


def _fmt(x: Any, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def _rows(report: dict[str, Any]) -> Iterator[tuple[str, ...]]:
    minimum = {cls: m for cls, m in TARGETS.values()}
    for cls, c in report["classes"].items():
        kp = f"{_fmt(c.get('kp_err_px'), 2)} ({c['kp_missed']}/{c['kp_extra']})" if "kp_missed" in c else "-"
        yield (
            cls,
            _fmt(c["iou"]),
            _fmt(c["iou_mean_per_image"]),
            _fmt(minimum.get(cls), 2),
            _fmt(report["paper"]["iou"].get(cls), 3),
            kp,
            f"{c['present']}/{c['images']}",
        )


def _print_report(report: dict[str, Any]) -> None:
    from rich.table import Table

    console = Console()
    m = report["model"]
    table = Table(title=f"luvd eval: {m['task']} model {m['path'] or ''} on {report['pairs']} pairs")
    for col in ("class", "IoU", "IoU mean/image", "target", "paper", "kp err px (missed/extra)", "present/images"):
        table.add_column(col)
    for row in _rows(report):
        table.add_row(*row)
    console.print(table)
    colour = "green" if report["ground_truth"] else "yellow"
    console.print(f"labels: [{colour}]{report['labels']}[/{colour}]")
    for name, met in report["targets"].items():
        console.print(f"{name}: {({True: '[green]met[/green]', False: '[red]MISSED[/red]', None: 'n/a'})[met]}")
    console.print(
        f"{report['ms_per_image']:.1f} ms per image (p50 {report['ms_per_image_p50']:.1f}); "
        f"model trained on labels of rules {', '.join(m['threshold_hashes'] or []) or 'unknown'}"
    )
    if report["trained_on_this_dataset"]:
        console.print(
            "[yellow]the model was trained on this dataset: these are training scores, not test scores[/yellow]"
        )
