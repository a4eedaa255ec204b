"""``luvd eval-labels``: how good a rig's colour rules are, against ground truth.

HSV thresholds are picked by hand (the paper names automatic picking as
future work), so a rig file's ``[labels]`` needs a check that says, in
numbers, whether its rules label the paint and nothing else. The simulated
scenes carry exact ground truth, so this renders UV frames of them, labels
them with the rig's :class:`~luvd.labelling.Labeller` and scores:

- ``iou_towel``, ``iou_towel_corner``, ``iou_cable``, ``iou_needle``: mask
  IoU per class (``towel`` is the whole cloth, ``towel_corner`` its corner
  dots), averaged over scenes;
- ``kp_err_px``: mean distance between predicted towel-corner keypoints and
  the true dot centres, after an optimal one-to-one matching; keypoints with
  no partner within ``match_px`` are counted as missing or extra instead;
- pixels labelled on distractors (blocks whose visible colour matches a
  paint, a white cloth that glows blue, dark plastics that glow faintly).

Frames are rendered at the rig's first UV exposure (linear factor 1) and,
for the ``hdr`` section, as the rig's whole UV set fused with its
``labels.hdr`` method. ``hdr_scenes`` repeats that on scenes whose paint
glow spans a wide range (weak on dark materials, clipping on light ones),
where one exposure cannot get everything and fusion must.
"""

from __future__ import annotations

import argparse
import json
import time
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from luvd.commands import Subcommands
from luvd.config import RigConfig, load_rig
from luvd.config.labels import LabelConfig, LeakModel
from luvd.errors import LuvdError
from luvd.labelling.folder_eval import parse_gt_classes, score_folder
from luvd.labelling.hdr import Fuser
from luvd.labelling.scoring import MATCH_PX, KeypointMatch, match_keypoints
from luvd.labelling.threshold import Labeller, LabelSet
from luvd.metrics import iou
from luvd.scenes import TASKS, Scene, generate_scene, render

__all__ = [
    "DISTRACTORS",
    "TARGETS",
    "KeypointMatch",
    "SceneScore",
    "add_command",
    "distractor_pixels",
    "evaluate",
    "hdr_comparison",
    "match_keypoints",
    "score_scene",
]

#: What the shipped rules must reach on the simulated scenes.
TARGETS: dict[str, float] = {
    "iou_towel": 0.95,
    "iou_towel_corner": 0.95,
    "iou_cable": 0.95,
    "iou_needle": 0.90,
    "kp_err_px": 2.0,
}
#: JSON field for each class's IoU.
IOU_FIELDS: dict[str, str] = {
    "towel": "iou_towel",
    "towel_corner": "iou_towel_corner",
    "cable": "iou_cable",
    "needle": "iou_needle",
}
#: Scene regions that must never carry a label.
DISTRACTORS = ("lookalike_block", "lookalike_ball", "white_cloth", "paper", "dark_object", "occluder", "dark_cloth")
#: The camera the frames are rendered with: the simulated rig's UV settings
#: (uv_gain 20 is gain 1; ambient and read noise as in its sim camera).
AMBIENT = 0.02
NOISE = 2.0
GAIN = 1.0
#: Exposures, relative to the first, when a rig has no camera to take them from.
DEFAULT_EXPOSURES = (1.0, 0.8, 0.6, 0.4, 0.2)
#: Paint glow factors of the HDR scenes: wide enough that no single exposure
#: of a 5:1 set labels everything, not so wide that the halo of the strongest
#: paint passes the V floors even at the reference exposure, which no
#: fusion on the reference scale can undo.
HDR_GLOW_RANGE = (0.8, 5.0)


# --------------------------------------------------------------------------- scoring


def distractor_pixels(scene: Scene, labels: LabelSet) -> dict[str, dict[str, int]]:
    """Label pixels per class on each distractor region (all should be 0)."""
    out: dict[str, dict[str, int]] = {}
    for region in DISTRACTORS:
        where = scene.regions.get(region)
        if where is None or not where.any():
            continue
        out[region] = {name: int(np.count_nonzero(where & (c.mask != 0))) for name, c in labels.classes.items()}
    return out


@dataclass(frozen=True, slots=True)
class SceneScore:
    """One labelled scene against its ground truth."""

    task: str
    seed: int
    iou: dict[str, float]  # classes the scene has
    stray_px: dict[str, int]  # label pixels of classes the scene does not have
    keypoints: KeypointMatch | None  # towel-corner keypoints, scenes with a towel only
    distractors: dict[str, dict[str, int]]
    label_ms: float

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "seed": self.seed,
            "iou": {k: round(v, 4) for k, v in self.iou.items()},
            "label_ms": round(self.label_ms, 2),
        }
        if self.stray_px:
            out["stray_px"] = self.stray_px
        if self.keypoints is not None:
            kp = self.keypoints
            out["kp_err_px"] = round(float(np.mean(kp.distances)), 3) if kp.distances else None
            out["kp_missing"], out["kp_extra"] = kp.missing, kp.extra
        bad = {r: {c: n for c, n in px.items() if n} for r, px in self.distractors.items()}
        out["distractor_px"] = {r: px for r, px in bad.items() if px}
        return out


def _scene_iou(pred: np.ndarray, truth: np.ndarray) -> float:
    """IoU against a scene's truth, where nothing to find and nothing found is a perfect score."""
    value = iou(pred, truth)
    return 1.0 if value is None else value


def score_scene(scene: Scene, labels: LabelSet, match_px: float = MATCH_PX) -> SceneScore:
    """Score one scene's labels: IoU per class, keypoints, distractors."""
    ious = {
        cls: _scene_iou(labels.classes[cls].mask, truth) for cls, truth in scene.masks.items() if cls in labels.classes
    }
    stray = {name: int(cv2.countNonZero(c.mask)) for name, c in labels.classes.items() if name not in scene.masks}
    kp = None
    corners = labels.classes.get("towel_corner")
    if corners is not None and "towel_corner" in scene.masks:
        kp = match_keypoints(corners.keypoints, scene.keypoints["towel_corner"], match_px)
    return SceneScore(
        task=scene.task,
        seed=scene.seed,
        iou=ious,
        stray_px={k: v for k, v in stray.items() if v},
        keypoints=kp,
        distractors=distractor_pixels(scene, labels),
        label_ms=labels.ms,
    )


# --------------------------------------------------------------------------- rendering


def uv_exposures(rig: RigConfig) -> tuple[float, ...]:
    """The rig's UV exposures as linear factors relative to the first.

    Thresholds are tuned on the first exposure, so that one renders at the
    factor the scenes' paint is calibrated for (1); the rest keep their
    ratios. A rig with no camera gets the original code's 100..20 set.
    """
    cams = list(rig.cameras.values())
    if not cams:
        return DEFAULT_EXPOSURES
    exps = [float(e) for e in cams[0].uv_exposures]
    return tuple(e / exps[0] for e in exps)


def render_uv(
    scene: Scene, exposures: Iterable[float], rng: np.random.Generator
) -> tuple[np.ndarray, list[np.ndarray]]:
    """The std frame (white lamp on) and one UV frame per exposure (white lamp off, a little room light)."""
    look: dict[str, Any] = {"ambient": AMBIENT, "gain": GAIN, "noise": NOISE, "rng": rng}
    std = render(scene, white=1.0, uv=0.0, exposure=1.0, **look)
    return std, [render(scene, white=0.0, uv=1.0, exposure=e, **look) for e in exposures]


def _rng(task: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(task.encode()), seed, 0x0E7A1])


# --------------------------------------------------------------------------- aggregation


def _mean(xs: Iterable[float]) -> float | None:
    v = [float(x) for x in xs]
    return float(np.mean(v)) if v else None


def _summary(scores: Sequence[SceneScore]) -> dict[str, Any]:
    """The headline metrics over some scenes: IoU per class, keypoint error, counts."""
    out: dict[str, Any] = {}
    for cls, key in IOU_FIELDS.items():
        m = _mean(s.iou[cls] for s in scores if cls in s.iou)
        out[key] = None if m is None else round(m, 4)
        worst = [s.iou[cls] for s in scores if cls in s.iou]
        out[f"{key}_min"] = round(min(worst), 4) if worst else None
    kps = [s.keypoints for s in scores if s.keypoints is not None]
    dists = [d for kp in kps for d in kp.distances]
    out["kp_err_px"] = round(float(np.mean(dists)), 3) if dists else None
    out["kp_err_px_max"] = round(float(np.max(dists)), 3) if dists else None
    out["kp_matched"] = len(dists)
    out["kp_missing"] = sum(kp.missing for kp in kps)
    out["kp_extra"] = sum(kp.extra for kp in kps)
    out["distractor_px"] = sum(n for s in scores for px in s.distractors.values() for n in px.values())
    out["stray_px"] = sum(n for s in scores for n in s.stray_px.values())
    return out


def _verdict(summary: Mapping[str, Any]) -> dict[str, bool | None]:
    """Which targets are met; ``None`` where the scenes had no such class."""
    out: dict[str, bool | None] = {}
    for key, target in TARGETS.items():
        value = summary.get(key)
        if value is None:
            out[key] = None
        elif key == "kp_err_px":
            out[key] = bool(value <= target and summary["kp_missing"] == 0 and summary["kp_extra"] == 0)
        else:
            out[key] = bool(value >= target)
    return out


# --------------------------------------------------------------------------- evaluation


@dataclass
class _Run:
    """Scores collected while evaluating, per task and per view."""

    single: dict[str, list[SceneScore]] = field(default_factory=dict)
    fused: dict[str, list[SceneScore]] = field(default_factory=dict)


def evaluate(
    rig: RigConfig | None = None,
    *,
    scenes: int = 4,
    seed: int = 0,
    width: int = 1280,
    height: int = 720,
    tasks: Sequence[str] = TASKS,
    hdr_scenes: bool = True,
    match_px: float = MATCH_PX,
) -> dict[str, Any]:
    """Score ``rig``'s label rules on ``scenes`` simulated scenes per task.

    Scenes of task ``t`` use seeds ``seed .. seed + scenes - 1``. The
    top-level figures (``iou_towel``, ``iou_towel_corner``, ``iou_cable``,
    ``iou_needle``, ``kp_err_px``) are from the first UV exposure alone;
    ``hdr`` holds the same for the whole exposure set fused with
    ``labels.hdr``, and ``hdr_scenes`` the comparison on wide-glow scenes.
    Deterministic for a given rig, ``scenes`` and ``seed``.
    """
    rig = load_rig(None) if rig is None else rig
    if scenes < 1:
        raise ValueError(f"scenes must be at least 1, got {scenes}")
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"unknown task(s) {', '.join(unknown)}; expected some of {', '.join(TASKS)}")
    camera = next(iter(rig.cameras), None)
    labeller = Labeller(rig.labels, rig.labels.leak_for(camera))
    paints = rig.cameras[camera].sim.paints if camera is not None else None
    exposures = uv_exposures(rig)
    fuser = Fuser(rig.labels.hdr)
    run = _Run()
    t0 = time.perf_counter()
    for task in tasks:
        run.single[task], run.fused[task] = [], []
        for s in range(seed, seed + scenes):
            scene = generate_scene(task, s, width, height, paints=paints)
            std, frames = render_uv(scene, exposures, _rng(task, s))
            run.single[task].append(score_scene(scene, labeller.label(frames[0], std), match_px))
            fused = fuser.fuse(frames, exposures)
            run.fused[task].append(score_scene(scene, labeller.label(fused, std, over=fuser.over), match_px))
    single = [s for v in run.single.values() for s in v]
    fused_scores = [s for v in run.fused.values() for s in v]
    head = _summary(single)
    report: dict[str, Any] = {
        **{k: head[k] for k in (*IOU_FIELDS.values(), "kp_err_px")},
        "threshold_hash": rig.labels.threshold_hash(),
        "rig": rig.rig,
        "scenes_per_task": scenes,
        "seed": seed,
        "size": [width, height],
        "exposures": list(exposures),
        "summary": head,
        "targets": dict(TARGETS),
        "met": _verdict(head),
        "tasks": {task: {**_summary(v), "scenes": [s.to_json() for s in v]} for task, v in run.single.items()},
        "hdr": {"method": rig.labels.hdr, **_summary(fused_scores), "met": _verdict(_summary(fused_scores))},
        "label_ms_p50": round(float(np.median([s.label_ms for s in single])), 2),
    }
    if hdr_scenes:
        report["hdr_scenes"] = hdr_comparison(
            rig.labels,
            tasks=tasks,
            seeds=range(seed, seed + scenes),
            width=width,
            height=height,
            exposures=exposures,
            leak=rig.labels.leak_for(camera),
            paints=paints,
        )
    report["ok"] = all(v is not False for v in report["met"].values())
    report["elapsed_s"] = round(time.perf_counter() - t0, 2)
    return report


def hdr_comparison(
    labels: LabelConfig,
    *,
    tasks: Sequence[str] = TASKS,
    seeds: Iterable[int] = range(3),
    width: int = 640,
    height: int = 360,
    exposures: Sequence[float] = DEFAULT_EXPOSURES,
    glow_range: tuple[float, float] = HDR_GLOW_RANGE,
    methods: Sequence[str] = ("best", "mertens"),
    leak: LeakModel | None = None,
    paints: Mapping[Any, Any] | None = None,
) -> dict[str, Any]:
    """Mask IoU of every single exposure against every fusion, on HDR scenes.

    Each scene's score is its mean IoU over its classes. Returned: per
    scene the single-exposure scores and the fused ones, and over all
    scenes the mean for each single exposure, for the best single exposure
    of each scene (an oracle no fixed setting can beat) and for each method,
    plus the smallest margin of each method over the best *fixed* exposure.
    """
    labeller = Labeller(labels, leak)
    fusers = {m: Fuser(m) for m in methods}
    rows: list[dict[str, Any]] = []
    seeds = list(seeds)
    for task in tasks:
        for s in seeds:
            scene = generate_scene(task, s, width, height, paints=paints, glow_range=glow_range)
            std, frames = render_uv(scene, exposures, _rng(task, s))
            singles = [_mean_iou(scene, labeller.label(f, std)) for f in frames]
            fused = {
                m: _mean_iou(scene, labeller.label(f.fuse(frames, exposures), std, over=f.over))
                for m, f in fusers.items()
            }
            rows.append({"task": task, "seed": s, "single": singles, "fused": fused})
    single = np.array([r["single"] for r in rows])  # scenes x exposures
    fixed = int(np.argmax(single.mean(axis=0)))
    out: dict[str, Any] = {
        "glow_range": list(glow_range),
        "exposures": list(exposures),
        "size": [width, height],
        "single_mean": [round(float(x), 4) for x in single.mean(axis=0)],
        "best_fixed_exposure": exposures[fixed],
        "best_single_mean": round(float(single.max(axis=1).mean()), 4),
    }
    for m in methods:
        f = np.array([r["fused"][m] for r in rows])
        out[f"{m}_mean"] = round(float(f.mean()), 4)
        out[f"{m}_min_margin_vs_fixed"] = round(float((f - single[:, fixed]).min()), 4)
        out[f"{m}_min_margin_vs_best_single"] = round(float((f - single.max(axis=1)).min()), 4)
    out["scenes"] = [
        {**r, "single": [round(x, 4) for x in r["single"]], "fused": {k: round(v, 4) for k, v in r["fused"].items()}}
        for r in rows
    ]
    return out


def _mean_iou(scene: Scene, labels: LabelSet) -> float:
    return float(
        np.mean([_scene_iou(labels.classes[c].mask, m) for c, m in scene.masks.items() if c in labels.classes])
    )


# --------------------------------------------------------------------------- command line


def add_command(sub: Subcommands) -> None:
    """Register ``luvd eval-labels`` on the CLI's subcommand parser."""
    p = sub.add_parser(
        "eval-labels",
        help="score label rules against ground truth: simulated scenes, or a pair folder's (--dir)",
        description="Without --dir, render simulated scenes and score --config's rules on them. With --dir DIR "
        "--labels OUT --gt-classes CLASS=ID,..., score the labels luvd label --dir wrote into OUT against DIR's "
        "NAME_gt.png (and NAME_kp.json for keypoints).",
    )
    p.add_argument("--config", type=Path, default=None, help="rig TOML file (default: the embedded simulated rig)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--scenes", type=int, default=4, help="scenes per task (default 4)")
    p.add_argument("--seed", type=int, default=0, help="first scene seed (default 0)")
    p.add_argument("--dir", type=Path, default=None, help="a pair folder with ground truth (NAME_gt.png)")
    p.add_argument("--labels", type=Path, default=None, help="the labels of --dir, from luvd label --dir --out")
    p.add_argument(
        "--gt-classes",
        default=None,
        metavar="CLASS=ID,...",
        help="which ground-truth id is which class; CLASS=ID+ID for a union (towel=1+2)",
    )
    p.add_argument(
        "--match-px",
        type=float,
        default=MATCH_PX,
        help=f"a keypoint further than this from every true one is false (default {MATCH_PX:g})",
    )
    p.set_defaults(run=_run)


async def _run(args: argparse.Namespace) -> int:
    """Exit 0 when every target is met, 1 when one is missed (the simulated mode); 0 once scored (--dir)."""
    cv2.setNumThreads(1)
    if args.dir is not None or args.labels is not None or args.gt_classes is not None:
        return _run_folder(args)
    if args.scenes < 1:
        raise SystemExit("luvd eval-labels: --scenes must be at least 1")
    report = evaluate(load_rig(args.config), scenes=args.scenes, seed=args.seed)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_report(report)
    return 0 if report["ok"] else 1


def _run_folder(args: argparse.Namespace) -> int:
    if args.dir is None or args.labels is None or args.gt_classes is None:
        raise LuvdError("luvd eval-labels: --dir, --labels and --gt-classes go together")
    report = score_folder(args.dir, args.labels, parse_gt_classes(args.gt_classes), match_px=args.match_px)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"luvd eval-labels: {report['pairs']} pairs of {report['dir']}")
    for col in ("class", "IoU pooled", "IoU per image", "false pos / true area", "false neg / true area", "images"):
        table.add_column(col)
    for cls, c in report["classes"].items():
        table.add_row(
            cls,
            _fmt(c["iou"], 4),
            _fmt(c["iou_mean"], 4),
            _fmt(c["fp_ratio"], 4),
            _fmt(c["fn_ratio"], 4),
            str(c["images"]),
        )
    console = Console()
    console.print(table)
    for cls, k in report["keypoints"].items():
        console.print(
            f"keypoints {cls}: {k['matched']} matched, error {_fmt(k['err_px_mean'], 2)} px mean, "
            f"{_fmt(k['err_px_max'], 2)} max; {k['missing']} missing, {k['false']} false "
            f"({k['false_per_30_images']} per 30 images)"
        )
    return 0


def _fmt(x: Any, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def _print_report(report: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    table = Table(title=f"luvd eval-labels: rig {report['rig']}, rules {report['threshold_hash']}")
    cols = (
        "task",
        "IoU towel",
        "IoU corners",
        "IoU cable",
        "IoU needle",
        "kp err px",
        "kp miss/extra",
        "distractor px",
    )
    for col in cols:
        table.add_column(col)

    def row(name: str, s: Mapping[str, Any]) -> None:
        table.add_row(
            name,
            *(_fmt(s[key]) for key in IOU_FIELDS.values()),
            _fmt(s["kp_err_px"], 2),
            f"{s['kp_missing']}/{s['kp_extra']}",
            str(s["distractor_px"]),
        )

    for task, s in report["tasks"].items():
        row(task, s)
    row("all", report["summary"])
    row(f"all, {report['hdr']['method']} HDR", report["hdr"])
    console.print(table)
    met = report["met"]
    for key, target in report["targets"].items():
        op = "<=" if key == "kp_err_px" else ">="
        status = {True: "[green]met[/green]", False: "[red]MISSED[/red]", None: "n/a"}[met[key]]
        console.print(f"{key} = {_fmt(report[key])} (target {op} {target}): {status}")
    h = report.get("hdr_scenes")
    if h:
        singles = ", ".join(f"{e:g}: {v:.3f}" for e, v in zip(h["exposures"], h["single_mean"]))
        console.print(
            f"HDR scenes (glow x{h['glow_range'][0]:g}-{h['glow_range'][1]:g}): single exposures {singles}; "
            f"best single per scene {h['best_single_mean']:.3f}; fused best {h['best_mean']:.3f}, "
            f"mertens {h['mertens_mean']:.3f}"
        )
