"""``luvd sim-pairs``: simulated scenes written as a pair folder, with their ground truth.

The offline tools (``luvd calibrate --dir``, ``luvd label --dir``, ``luvd
eval-labels --dir``) work on a lab's own pairs; this writes the simulator's
in the same layout (:mod:`luvd.dataset.pairfolder`), with ``NAME_gt.png``
and ``NAME_kp.json``, so the whole offline chain can be tried, and scored,
on scenes the labeller has never seen. Each pair is shot as the rig's
camera would (its exposures, gains, room light and noise).

Ground-truth ids are fixed: towel 1, towel_corner 2, cable 3, needle 4. A
corner dot lies on the painted towel, so the towel's truth is ids 1 and 2:
``--gt-classes towel=1+2,towel_corner=2,cable=3,needle=4``, which
``classes.json`` spells out for the classes the scenes paint.
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rich.console import Console
from rich.progress import Progress

from luvd.commands import Subcommands
from luvd.config import CameraConfig, load_rig
from luvd.dataset.pairfolder import write_png
from luvd.errors import LuvdError
from luvd.scenes import CLASS_KINDS, TASKS, generate_scene, resolve_paints
from luvd.scenes.shots import camera_frames

__all__ = ["GT_IDS", "add_command", "gt_classes", "write_sim_pairs"]

#: Ground-truth id of each class in ``NAME_gt.png``.
GT_IDS: dict[str, int] = {"towel": 1, "towel_corner": 2, "cable": 3, "needle": 4}


class SimPairsError(LuvdError):
    """Simulated pairs that cannot be written as asked."""


def gt_classes(classes: Sequence[str]) -> str:
    """The ``--gt-classes`` argument that scores ``classes`` against this module's ids."""
    parts = []
    for cls in classes:
        ids = [GT_IDS[cls]] + ([GT_IDS["towel_corner"]] if cls == "towel" and "towel_corner" in classes else [])
        parts.append(f"{cls}={'+'.join(map(str, ids))}")
    return ",".join(parts)


def _one(job: tuple[Path, str, int, int, int, CameraConfig, Mapping[Any, Any] | None]) -> tuple[str, list[str]]:
    out, task, seed, width, height, camera, paints = job
    cv2.setNumThreads(1)
    scene = generate_scene(task, seed, width, height, paints=paints)
    std, uvs = camera_frames(scene, camera, np.random.default_rng([seed, 0x5A1E5]))
    name = f"{task}{seed}"
    write_png(out / f"{name}_std.png", std)
    if len(uvs) == 1:
        write_png(out / f"{name}_uv.png", uvs[0])
    else:
        for e, image in zip(camera.uv_exposures, uvs):
            write_png(out / f"{name}_uv_{e:g}.png", image)
    ids = np.zeros((height, width), np.uint8)
    for cls in CLASS_KINDS:  # the dots last: they lie on the towel
        if cls in scene.masks:
            ids[scene.masks[cls]] = GT_IDS[cls]
    write_png(out / f"{name}_gt.png", ids)
    kp = {
        cls: [[round(float(x), 3), round(float(y), 3)] for x, y in pts]
        for cls, pts in scene.keypoints.items()
        if cls == "towel_corner"
    }
    (out / f"{name}_kp.json").write_text(json.dumps(kp))
    return name, list(scene.masks)


def write_sim_pairs(
    out: Path,
    *,
    scenes: int,
    first_seed: int = 0,
    tasks: Sequence[str] = ("mixed",),
    camera: CameraConfig | None = None,
    width: int = 1280,
    height: int = 720,
    paints: Mapping[Any, Any] | None = None,
    workers: int | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Write ``scenes`` pairs into ``out``; returns what it wrote, JSON-ready.

    Pair ``i`` is scene ``first_seed + i`` of task ``tasks[i % len(tasks)]``,
    named ``<task><seed>``. ``camera`` defaults to the embedded simulated
    rig's ``cam0``; ``paints`` to that camera's.
    """
    unknown = [t for t in tasks if t not in TASKS]
    if not tasks or unknown:
        raise SimPairsError(f"unknown task(s) {', '.join(unknown) or '(none)'}; expected some of {', '.join(TASKS)}")
    if scenes < 1:
        raise SimPairsError(f"--scenes must be at least 1, got {scenes}")
    camera = camera if camera is not None else next(iter(load_rig(None).cameras.values()))
    paints = paints if paints is not None else camera.sim.paints
    try:
        resolve_paints(paints)
    except ValueError as exc:
        raise SimPairsError(f"--paint: {exc}") from None
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(out, tasks[i % len(tasks)], first_seed + i, width, height, camera, paints) for i in range(scenes)]
    names: list[str] = []
    classes: list[str] = []
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    with Progress(console=Console(stderr=True), transient=True, disable=not progress) as bar:
        task = bar.add_task("sim pairs", total=len(jobs))
        if workers > 1:
            with ProcessPoolExecutor(workers) as pool:
                done = pool.map(_one, jobs)
                for name, cls in done:
                    names.append(name)
                    classes = classes or cls
                    bar.advance(task)
        else:
            for job in jobs:
                name, cls = _one(job)
                names.append(name)
                classes = classes or cls
                bar.advance(task)
    ordered = [c for c in CLASS_KINDS if c in set(classes)]
    summary = {
        "dir": str(out),
        "pairs": names,
        "size": [width, height],
        "tasks": list(tasks),
        "seeds": [first_seed, first_seed + scenes - 1],
        "uv_exposures": list(camera.uv_exposures),
        "classes": ordered,
        "gt_ids": {c: GT_IDS[c] for c in ordered},
        "gt_classes": gt_classes(ordered),
    }
    (out / "classes.json").write_text(
        json.dumps({k: summary[k] for k in ("classes", "gt_ids", "gt_classes")}, indent=2)
    )
    return summary


def _paint_args(items: Sequence[str]) -> dict[str, str | float] | None:
    if not items:
        return None
    out: dict[str, str | float] = {}
    for item in items:
        cls, sep, colour = item.partition("=")
        if not sep or cls not in CLASS_KINDS:
            raise SimPairsError(f"--paint {item!r}: expected CLASS=COLOUR with CLASS one of {', '.join(CLASS_KINDS)}")
        try:
            out[cls] = float(colour)
        except ValueError:
            out[cls] = colour.strip().lower()
    return out


def add_command(sub: Subcommands) -> None:
    """Register ``luvd sim-pairs``."""
    p = sub.add_parser("sim-pairs", help="write simulated scenes as a pair folder, with ground truth (NAME_gt.png)")
    p.add_argument("dir", type=Path, metavar="DIR", help="the pair folder to write (created)")
    p.add_argument("--scenes", type=int, default=30, help="pairs to write (default 30)")
    p.add_argument("--seed", type=int, default=0, help="first scene seed (default 0)")
    p.add_argument(
        "--tasks", default="mixed", help=f"comma-separated, taken in turn (default mixed; any of {','.join(TASKS)})"
    )
    p.add_argument("--width", type=int, default=1280, help="image width (default 1280)")
    p.add_argument("--height", type=int, default=720, help="image height (default 720)")
    p.add_argument("--config", type=Path, help="rig TOML file whose camera to shoot with (default: the simulated rig)")
    p.add_argument("--camera", help="that rig's camera (default: its first)")
    p.add_argument(
        "--paint",
        action="append",
        default=[],
        metavar="CLASS=COLOUR",
        help="paint CLASS (towel, towel_corner, cable, needle) with COLOUR; repeatable; "
        "naming any leaves the others unpainted (default: the camera's paints)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(run=_run)


async def _run(args: argparse.Namespace) -> int:
    cfg = load_rig(args.config)
    name = args.camera or next(iter(cfg.cameras))
    if name not in cfg.cameras:
        raise SimPairsError(f"no camera {name!r} in rig {cfg.rig!r}; it has {', '.join(cfg.cameras)}")
    summary = write_sim_pairs(
        args.dir,
        scenes=args.scenes,
        first_seed=args.seed,
        tasks=[t.strip() for t in args.tasks.split(",") if t.strip()],
        camera=cfg.cameras[name],
        width=args.width,
        height=args.height,
        paints=_paint_args(args.paint),
        progress=True,
    )
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"{len(summary['pairs'])} pairs in {summary['dir']} ({summary['size'][0]}x{summary['size'][1]}, "
            f"classes {', '.join(summary['classes'])}); score labels with --gt-classes {summary['gt_classes']}"
        )
    return 0
