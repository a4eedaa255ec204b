"""``luvd testset DIR``: a held-out test set of unpainted simulated scenes, labelled with ground truth.

The paper scores its networks on *execution* images: scenes the robot
meets at work, with no paint on them, labelled by hand. The simulator plays
both parts at once. ``generate_scene(..., painted=False)`` lays a scene out
exactly as its painted twin but leaves the paint off (no tint under white
light, no glow under UV), and its masks and keypoints say where the paint
would be: a human's perfect labels, for free. A model that learnt to spot
the faint tint of dried paint instead of the object would score well on
painted images and fail here, which is the point of testing on these.

The set is an ordinary luvd dataset (docs/dataset.md): ``luvd dataset info``
checks it, :func:`luvd.dataset.open_dataset` reads it, and training code
could read it like any other. Each pair is one scene, rendered as the
embedded simulated rig's camera ``cam0`` sees it (its std and UV exposures
and gains, room light and read noise); its labels are the scene's ground
truth, every class on every pair (an empty mask where the scene has none of
it, because that too is true). Ground truth is marked twice, so nothing
mistakes LUV labels for it or the other way round: the labels' ``worker``
and ``threshold_hash`` are both :data:`GROUND_TRUTH`, and the pair's request
meta has ``ground_truth: true`` with the scene's ``task``, ``seed`` and
``painted: false``. :func:`is_ground_truth` checks both.

Held out by seed: pair ``i`` shows scene ``first_seed + i``. The default
first seed, :data:`DEFAULT_FIRST_SEED` = 2**30, is the first one a demo
robot can never set (robots draw ``randrange(2**30)``, see
:mod:`luvd.demo.run`), and is far above the small seed ranges training sets are
generated from; ``exclude`` (``--exclude-seeds A:B``) refuses a test set that
would share a seed with a given training range. Same arguments, same set:
pair ids derive from task, seed and size, and images from the seed, so
running the command again on a directory adds nothing.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from rich.console import Console
from rich.progress import track

from luvd import __version__, protocol
from luvd.commands import Subcommands
from luvd.config import CameraConfig, load_rig
from luvd.dataset import DatasetWriter, Item
from luvd.errors import LuvdError
from luvd.scenes import TASKS, Scene, generate_scene, resolve_paints
from luvd.scenes.shots import camera_frames

__all__ = [
    "CAMERA",
    "DEFAULT_FIRST_SEED",
    "GROUND_TRUTH",
    "ROBOT",
    "GroundTruthPair",
    "HeldOutError",
    "add_command",
    "is_ground_truth",
    "scene_pair",
    "seeds",
    "testset_pair_id",
    "write_testset",
]

#: Worker name and threshold hash of ground-truth labels: no labeller has them.
GROUND_TRUTH: Final = "ground-truth"
#: First scene seed of a default test set: no demo robot draws it or any above (``randrange(2**30)``).
DEFAULT_FIRST_SEED: Final = 1 << 30
#: The robot the pairs are filed under, and the rig.
ROBOT: Final = "testset"
RIG: Final = "sim"
#: The camera of every pair: the simulated rig's.
CAMERA: Final = "cam0"
#: Keypoint classes (the rest are masks), as the simulated rig labels them.
KEYPOINT_CLASSES: Final = frozenset({"towel_corner"})


class HeldOutError(LuvdError):
    """A test set that could not be made as asked: bad arguments, or seeds a training set also uses."""


def seeds(pairs: int, first_seed: int = DEFAULT_FIRST_SEED, exclude: range | None = None) -> range:
    """The scene seeds of a test set of ``pairs`` pairs; refuses any overlap with ``exclude``."""
    if pairs < 1:
        raise HeldOutError(f"a test set needs at least 1 pair, got {pairs}")
    if first_seed < 0:
        raise HeldOutError(f"seeds are non-negative, got first seed {first_seed}")
    out = range(first_seed, first_seed + pairs)
    if exclude is not None and len(exclude) and out.start < exclude.stop and exclude.start < out.stop:
        lo, hi = max(out.start, exclude.start), min(out.stop, exclude.stop) - 1
        raise HeldOutError(
            f"test seeds {out.start}..{out.stop - 1} overlap the excluded (training) seeds "
            f"{exclude.start}..{exclude.stop - 1} at {lo}..{hi}; pick --seed {exclude.stop} or above"
        )
    return out


@dataclass(frozen=True, slots=True)
class GroundTruthPair:
    """One scene of the test set, as the dataset stores it."""

    pair: protocol.PairMessage
    labels: protocol.LabelMessage
    scene: Scene


def scene_pair(
    task: str,
    seed: int,
    index: int,
    camera: CameraConfig,
    *,
    width: int,
    height: int,
    all_uv: bool = False,
    now: float | None = None,
) -> GroundTruthPair:
    """Render the unpainted scene ``(task, seed)`` as ``camera`` would and label it with ground truth.

    UV is rendered at the camera's first exposure only unless ``all_uv``:
    nothing evaluates a test set's UV images (unpainted, they show no
    glow), and each noisy PNG costs about 300 kB at 640x360. The noise
    generator is seeded from the scene's seed, so the images, like the
    layout, are the same every time.
    """
    scene = generate_scene(task, seed, width, height, painted=False, paints=camera.sim.paints)
    rng = np.random.default_rng([seed, 0x7E57])
    uv_exposures = list(camera.uv_exposures) if all_uv else list(camera.uv_exposures[:1])
    std, uvs = camera_frames(scene, camera, rng, uv_exposures=uv_exposures)
    t = time.time() if now is None else now
    pair_id = testset_pair_id(task, seed, width, height)
    shot = protocol.CameraShot(
        std=std,
        t_std=t,
        std_exposure=float(camera.std_exposure),
        std_gain=float(camera.std_gain),
        uv=list[protocol.Image](uvs),
        uv_exposures=[float(e) for e in uv_exposures],
        uv_gain=float(camera.uv_gain),
        t_uv=[t + 0.05 * (i + 1) for i in range(len(uvs))],
        white_balance_k=camera.white_balance_k,
        verify={"white_ratio": 1.0, "uv_ratio": 1.0, "motion": 0.0},
    )
    classes = list(resolve_paints(camera.sim.paints))
    meta = {
        "ground_truth": True,
        "task": task,
        "seed": int(seed),
        "painted": False,
        "source": f"luvd testset {__version__}",
    }
    pair = protocol.PairMessage(
        pair_id=pair_id,
        seq=index,
        rig=RIG,
        robot=ROBOT,
        request_id=f"{ROBOT}:{task}:{seed}",
        t_request=t,
        t_published=t,
        lights={"uv": {"role": "uv"}, "white": {"role": "white"}},
        cameras={CAMERA: shot},
        meta=meta,
    )
    labels = protocol.LabelMessage(
        pair_id=pair_id,
        seq=index,
        rig=RIG,
        robot=ROBOT,
        worker=GROUND_TRUTH,
        labeller_version=f"sim-ground-truth {__version__}",
        threshold_hash=GROUND_TRUTH,
        hdr="first",
        t_labelled=t,
        label_ms=0.0,
        cameras={CAMERA: _truth(scene, classes)},
    )
    return GroundTruthPair(pair, labels, scene)


def testset_pair_id(task: str, seed: int, width: int, height: int) -> str:
    """The pair id of a scene: the same scene always gets the same id, so writing again adds nothing."""
    return hashlib.md5(f"luvd-testset/{task}/{seed}/{width}x{height}".encode()).hexdigest()


def _truth(scene: Scene, names: Sequence[str]) -> protocol.CameraLabels:
    """Every class's true mask and keypoints; classes the scene lacks get an empty mask."""
    h, w = scene.height, scene.width
    classes: dict[str, protocol.ClassLabels] = {}
    for cls in names:
        truth = scene.masks.get(cls)
        mask = np.zeros((h, w), np.uint8) if truth is None else truth.astype(np.uint8) * 255
        area = int(np.count_nonzero(mask))
        bbox = None
        if area:
            ys, xs = np.nonzero(mask)
            bbox = (int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1))
        fields: dict[str, Any] = {"kind": "mask"}
        if cls in KEYPOINT_CLASSES:
            points = np.asarray(scene.keypoints.get(cls, np.zeros((0, 2))), np.float64).reshape(-1, 2)
            inside = (points[:, 0] >= 0) & (points[:, 0] <= w) & (points[:, 1] >= 0) & (points[:, 1] <= h)
            fields = {"kind": "keypoints", "keypoints": tuple((float(x), float(y)) for x, y in points[inside])}
        classes[cls] = protocol.ClassLabels.from_mask(mask, area=area, bbox=bbox, **fields)
    return protocol.CameraLabels(shape=(h, w), classes=classes)


def write_testset(
    root: Path,
    *,
    pairs: int,
    first_seed: int = DEFAULT_FIRST_SEED,
    width: int = 640,
    height: int = 360,
    tasks: Sequence[str] = ("mixed",),
    exclude: range | None = None,
    camera: CameraConfig | None = None,
    all_uv: bool = False,
    progress: bool = False,
) -> dict[str, Any]:
    """Write (or complete) the test set in ``root``; returns what it holds, JSON-ready.

    Pair ``i`` is scene ``first_seed + i`` of task ``tasks[i % len(tasks)]``,
    so a mixed list interleaves tasks and every seed appears once. ``camera``
    defaults to ``cam0`` of the embedded simulated rig, whose look the
    demo's pairs have. A directory holding pairs of other robots (a capture
    dataset) is refused: LUV labels and ground truth must never mix.
    """
    tasks = list(tasks)
    unknown = [t for t in tasks if t not in TASKS]
    if not tasks or unknown:
        raise HeldOutError(
            f"unknown task(s) {', '.join(unknown) or '(none given)'}; expected some of {', '.join(TASKS)}"
        )
    if width < 64 or height < 64:
        raise HeldOutError(f"scenes are at least 64x64 pixels, got {width}x{height}")
    scene_seeds = seeds(pairs, first_seed, exclude)
    camera = camera if camera is not None else next(iter(load_rig(None).cameras.values()))
    t0 = time.perf_counter()
    written = 0
    counts = {t: 0 for t in tasks}
    with DatasetWriter(Path(root)) as writer:
        others = sorted(set(writer.seqs()) - {ROBOT})
        if others:
            raise HeldOutError(
                f"{root} already holds pairs of robot(s) {', '.join(others)}: a test set needs a directory of its own"
            )
        bar = track(scene_seeds, "test set", console=Console(stderr=True), transient=True, disable=not progress)
        for i, seed in enumerate(bar):
            task = tasks[i % len(tasks)]
            pid = testset_pair_id(task, seed, width, height)
            if not (writer.has_pair(pid) and writer.has_labels(pid)):
                tp = scene_pair(task, seed, i, camera, width=width, height=height, all_uv=all_uv)
                written += writer.add_pair(tp.pair)
                writer.add_labels(tp.labels)
            counts[task] += 1
        total = len(writer)
    return {
        "dir": str(root),
        "pairs": pairs,
        "written": written,
        "dataset_pairs": total,
        "tasks": counts,
        "seeds": [scene_seeds.start, scene_seeds.stop - 1],
        "size": [width, height],
        "camera": CAMERA,
        "uv_exposures": len(camera.uv_exposures) if all_uv else 1,
        "painted": False,
        "ground_truth": True,
        "elapsed_s": round(time.perf_counter() - t0, 2),
    }


def is_ground_truth(item: Item) -> bool:
    """Whether a dataset item's labels are simulator ground truth on an unpainted scene (not LUV labels)."""
    labels = item.meta.get("labels")
    if not labels or labels.get("worker") != GROUND_TRUTH or labels.get("threshold_hash") != GROUND_TRUTH:
        return False
    meta = item.meta.get("meta") or {}
    return meta.get("ground_truth") is True and meta.get("painted") is False


# --------------------------------------------------------------------------- command line


def _seed_range(text: str) -> range:
    lo, sep, hi = text.partition(":")
    try:
        start, stop = int(lo), int(hi)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FIRST:LAST seeds (inclusive), got {text!r}") from None
    if not sep or stop < start:
        raise argparse.ArgumentTypeError(f"expected FIRST:LAST seeds with FIRST <= LAST, got {text!r}")
    return range(start, stop + 1)


def add_command(sub: Subcommands) -> None:
    """Register ``luvd testset`` on the CLI's subcommand parser."""
    p = sub.add_parser(
        "testset", help="write a held-out test set of unpainted simulated scenes with ground-truth labels"
    )
    p.add_argument("dir", type=Path, metavar="DIR", help="the dataset directory to write (created, or completed)")
    p.add_argument("--pairs", type=int, default=200, help="scenes in the set (default 200)")
    p.add_argument(
        "--seed",
        type=int,
        default=DEFAULT_FIRST_SEED,
        help=f"first scene seed (default {DEFAULT_FIRST_SEED} = 2**30, above every demo robot's)",
    )
    p.add_argument("--width", type=int, default=640, help="image width (default 640, the simulated rig's)")
    p.add_argument("--height", type=int, default=360, help="image height (default 360)")
    p.add_argument(
        "--tasks", default="mixed", help=f"comma-separated, taken in turn (default mixed; any of {','.join(TASKS)})"
    )
    p.add_argument(
        "--exclude-seeds",
        type=_seed_range,
        default=None,
        metavar="FIRST:LAST",
        help="training seeds the test set must not use (inclusive); overlap is an error",
    )
    p.add_argument(
        "--all-uv",
        action="store_true",
        help="store every UV exposure of the rig, not just the first (about 2.5x the disk)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(run=_run)


async def _run(args: argparse.Namespace) -> int:
    summary = write_testset(
        args.dir,
        pairs=args.pairs,
        first_seed=args.seed,
        width=args.width,
        height=args.height,
        tasks=[t.strip() for t in args.tasks.split(",") if t.strip()],
        exclude=args.exclude_seeds,
        all_uv=args.all_uv,
        progress=True,
    )
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        tasks = ", ".join(f"{t} {n}" for t, n in summary["tasks"].items())
        print(
            f"test set {summary['dir']}: {summary['dataset_pairs']} pairs ({summary['written']} new; {tasks}), "
            f"seeds {summary['seeds'][0]}..{summary['seeds'][1]}, {summary['size'][0]}x{summary['size'][1]}, "
            f"unpainted, ground-truth labels, in {summary['elapsed_s']} s"
        )
    return 0
