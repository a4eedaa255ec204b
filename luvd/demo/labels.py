"""The demo's workers (a labeller and a storage writer), and labels scored against ground truth.

The simulated world knows what it rendered, so every label the worker
publishes can be scored: the scene of a pair is the last one a robot set
before the middle of the pair's std exposure (where the simulated camera
picks its scene, :mod:`luvd.sim.camera`), regenerated from its seed.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import statistics
import sys
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from luvd import protocol
from luvd.bus import Bus
from luvd.errors import LuvdError
from luvd.runtime.tasks import terminate
from luvd.scenes import Scene, generate_scene
from luvd.sim.camera import EXPOSURE_FULL
from luvd.sim.harness import SimRig

#: Seconds a worker has to come up, and later to finish the last pairs.
WORKER_START_S = 30.0
LABELS_DRAIN_S = 15.0


@dataclass
class SceneLog:
    """Every scene the robots set, in order: ``(monotonic time, seed)``.

    ``clock_offset`` (wall minus monotonic) is taken when the log starts,
    just after the daemon took its own to stamp frames: an offset taken at
    scoring time, a minute later, may have drifted by milliseconds under
    NTP slewing, and a robot's move lands milliseconds before the frames of
    a cycle it shares with another.
    """

    initial_seed: int
    moves: list[tuple[float, int]] = field(default_factory=list)
    clock_offset: float = field(default_factory=lambda: time.time() - time.monotonic())

    def record(self, t: float, seed: int) -> None:
        self.moves.append((t, seed))
        self.moves.sort()

    def seed_at(self, t: float) -> int:
        i = bisect.bisect_right([m[0] for m in self.moves], t)
        return self.initial_seed if i == 0 else self.moves[i - 1][1]

    def seed_of(self, shot: protocol.CameraShot, fps: float) -> int:
        """The scene a simulated camera showed in ``shot``'s std frame: the one set by the middle of its exposure."""
        exposure = min(max(shot.std_exposure, 0.0), EXPOSURE_FULL) / EXPOSURE_FULL
        return self.seed_at(shot.t_std - self.clock_offset + exposure / fps / 2.0)


@dataclass
class LabelScores:
    labels: int = 0
    spl_s: list[float] = field(default_factory=list)
    iou: dict[str, list[float]] = field(default_factory=dict)
    count_ok: list[bool] = field(default_factory=list)

    def summary(self, pairs: int) -> dict[str, Any]:
        return {
            "labels": self.labels,
            "labels_per_pair": round(self.labels / pairs, 3) if pairs else None,
            "spl_s_p50": round(statistics.median(self.spl_s), 5) if self.spl_s else None,
            "iou": {k: round(float(np.mean(v)), 4) for k, v in sorted(self.iou.items())},
            "keypoint_count_ok": round(sum(self.count_ok) / len(self.count_ok), 3) if self.count_ok else None,
        }


@contextlib.asynccontextmanager
async def worker_process(rig: SimRig, bus: Bus, kind: str, name: str, *args: str) -> AsyncIterator[None]:
    """``luvd <kind> --config RIG ...`` as its own process, until it has joined the bus.

    ``kind`` is the command and the worker kind of its liveliness token
    (``label`` runs a ``labeller``). Workers declare their token after their
    subscriptions, so once it shows, no pair is missed.
    """
    log = open(rig.world_dir / f"{name}.log", "ab")  # noqa: SIM115, ASYNC230 - the child's log, closed below
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd",
        kind,
        "--config",
        str(rig.config_path),
        "--name",
        name,
        *args,
        stdout=log,
        stderr=asyncio.subprocess.STDOUT,
    )
    try:
        await _wait_for_token(bus, rig.cfg.rig, "labeller" if kind == "label" else kind, proc)
        yield
    finally:
        await terminate(proc)
        log.close()


async def _wait_for_token(bus: Bus, rig: str, kind: str, proc: asyncio.subprocess.Process) -> None:
    selector = protocol.worker_tokens_selector(rig, kind)
    deadline = time.monotonic() + WORKER_START_S

    def present() -> bool:
        return any(r.ok is not None for r in bus.session.liveliness().get(selector, timeout=0.5))

    while not await asyncio.to_thread(present):
        if proc.returncode is not None:
            raise LuvdError(f"the {kind} worker exited with code {proc.returncode} before joining the bus")
        if time.monotonic() > deadline:
            raise LuvdError(f"the {kind} worker did not join the bus within {WORKER_START_S:.0f} s")


async def stored(
    bus: Bus, rig: str, name: str, pairs: int, timeout: float = LABELS_DRAIN_S
) -> protocol.StoreStatus | None:
    """The store's first status that counts ``pairs`` pairs and labels written, or its last before ``timeout``."""
    inbox = bus.subscribe(protocol.worker_status_key(rig, protocol.STORE_KIND, name), capacity=4)
    deadline = time.monotonic() + timeout
    last = None
    while (remaining := deadline - time.monotonic()) > 0:
        try:
            sample = await asyncio.wait_for(inbox.get(), remaining)
        except TimeoutError:
            break
        last = protocol.StoreStatus.decode(sample.payload.to_bytes())
        if last.written_pairs >= pairs and last.written_labels >= pairs:
            break
    return last


class LabelWatcher:
    """Collects every label message of the rig."""

    def __init__(self, rig: SimRig) -> None:
        self.rig = rig
        self.labels: dict[str, protocol.LabelMessage] = {}
        self._arrived = asyncio.Event()

    async def run(self, bus: Bus) -> None:
        inbox = bus.subscribe(protocol.labels_selector(self.rig.cfg.rig), capacity=256, policy="block")
        async for sample in inbox:
            label = protocol.LabelMessage.decode(sample.payload.to_bytes())
            self.labels[label.pair_id] = label
            self._arrived.set()

    async def drain(self, pair_ids: set[str], timeout: float = LABELS_DRAIN_S) -> None:
        """Wait until every pair in ``pair_ids`` has its label, or ``timeout`` passes."""
        deadline = time.monotonic() + timeout
        while not pair_ids <= self.labels.keys():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self._arrived.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._arrived.wait(), remaining)

    def score(self, pairs: dict[str, protocol.PairMessage], scenes: SceneLog) -> LabelScores:
        """Each label against the ground truth of the scene its pair showed."""
        cams = self.rig.cfg.cameras
        scores = LabelScores()
        for pair_id, label in self.labels.items():
            scores.labels += 1
            scores.spl_s.append(label.label_ms / 1e3)
            pair = pairs.get(pair_id)
            if pair is None:
                continue
            for cam_name, cam_labels in label.cameras.items():
                cam = cams[cam_name]
                seed = scenes.seed_of(pair.cameras[cam_name], cam.fps)
                truth = _scene(cam.sim.task, seed, cam.width, cam.height)
                for cls, got in cam_labels.classes.items():
                    if got.count_ok is not None:
                        scores.count_ok.append(bool(got.count_ok))
                    want = truth.masks.get(cls)
                    if want is None:
                        continue
                    mask = got.mask() > 0
                    union = int((mask | want).sum())
                    if union:
                        scores.iou.setdefault(cls, []).append(float((mask & want).sum()) / union)
        return scores


@lru_cache(maxsize=64)
def _scene(task: str, seed: int, width: int, height: int) -> Scene:
    return generate_scene(task, seed, width, height)
