"""Labeller workers sharing the load: labelled pairs per second with 1, 2, ... workers.

Each count is one run of its own: ``luvd label`` processes, as deployed,
on the embedded simulated rig's bus, fed by this process playing the
daemon. The pairs are the sim rig's own (std plus every UV exposure of a
painted mixed scene, raw on the wire), each with a new consecutive seq.
The feeder keeps a few pairs ahead of the labels coming back, fewer than
a worker's inbox holds, so no worker ever falls behind: what is measured
is how fast the workers together label, from the first pair sent to the
last label heard. Every pair must come back labelled exactly once.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import tempfile
import time
from collections import Counter
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from .. import protocol
from ..bus import Bus
from ..config import RigConfig
from ..sim.harness import sim_rig_config, write_rig
from ..sim.scene import generate_scene, render
from ..tasks import terminate

#: Pairs the feeder may have out without a label: under every worker's inbox.
AHEAD = 6
#: Distinct scenes the pairs cycle through.
SCENES = 4
#: Seconds to wait for the workers to see each other, and for any one label.
WAIT_S = 60.0


def camera_shots(cfg: RigConfig, seed: int) -> dict[str, protocol.CameraShot]:
    """What the sim rig's daemon would send for a painted mixed scene: every camera, every UV exposure."""
    shots = {}
    for name, cam in cfg.cameras.items():
        scene = generate_scene("mixed", seed, cam.width, cam.height)
        rng = np.random.default_rng(seed)
        exposures = [e / 100 for e in cam.uv_exposures]
        uv = [render(scene, white=0.0, uv=1.0, ambient=0.02, exposure=e, gain=1.0, noise=2.0, rng=rng) for e in exposures]
        std = render(scene, white=1.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)
        shots[name] = protocol.CameraShot(
            std=std, t_std=1.0, std_exposure=cam.std_exposure, std_gain=cam.std_gain, uv=uv,
            uv_exposures=list(cam.uv_exposures), uv_gain=cam.uv_gain, t_uv=[1.1 + i / 10 for i in range(len(uv))],
            verify={"white_ratio": 1.0, "uv_ratio": 0.2, "motion": 0.0},
        )
    return shots


@contextlib.asynccontextmanager
async def workers(config: Path, names: list[str]) -> AsyncIterator[None]:
    procs = [
        await asyncio.create_subprocess_exec(
            sys.executable, "-m", "luvd", "label", "--config", str(config), "--name", name, "--status-period", "0.2",
            stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
        )
        for name in names
    ]
    try:
        yield
    finally:
        for proc in procs:
            await terminate(proc)


async def _sharing(statuses: Any, names: list[str]) -> None:
    """Until every worker's status names all of them as its peers."""
    seen: dict[str, list[str]] = {}
    deadline = time.monotonic() + WAIT_S
    while any(sorted(seen.get(n, [])) != sorted(names) for n in names):
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f"the labeller workers did not all see each other within {WAIT_S:.0f} s: {seen}")
        status = protocol.LabellerStatus.decode((await asyncio.wait_for(statuses.get(), remaining)).payload.to_bytes())
        seen[status.worker] = list(status.peers)


async def run_count(cfg: RigConfig, config: Path, count: int, pairs: int) -> dict[str, Any]:
    """``pairs`` pairs through ``count`` workers; their labelled pairs per second."""
    robot = f"bench-{count}w"
    names = [f"bench-{count}w-{i}" for i in range(count)]
    scenes = [camera_shots(cfg, seed) for seed in range(1, SCENES + 1)]
    async with Bus(cfg.zenoh) as hub:
        labels = hub.subscribe(protocol.labels_selector(cfg.rig, robot), capacity=4 * pairs, policy="ring")
        statuses = hub.subscribe(protocol.worker_status_selector(cfg.rig, protocol.LABELLER_KIND), capacity=256)
        async with workers(config, names):
            await _sharing(statuses, names)
            by: Counter[str] = Counter()
            done: set[int] = set()
            sent = 0
            t0 = time.monotonic()
            while len(done) < pairs:
                while sent < pairs and sent - len(done) < AHEAD:
                    sent += 1
                    message = protocol.PairMessage(
                        pair_id=f"{count:08x}{sent:024x}", seq=sent, rig=cfg.rig, robot=robot, request_id=f"{robot}:{sent}",
                        t_request=time.time(), t_published=time.time(),
                        lights={n: {"role": light.role} for n, light in cfg.lights.items()}, cameras=scenes[sent % SCENES],
                    )
                    await hub.put(message.key, message.encode(), congestion_control=zenoh.CongestionControl.BLOCK)
                label = protocol.LabelMessage.decode((await asyncio.wait_for(labels.get(), WAIT_S)).payload.to_bytes())
                by[label.worker] += 1
                if label.seq in done:
                    raise RuntimeError(f"pair {label.seq} was labelled twice with {count} workers")
                done.add(label.seq)
            elapsed = time.monotonic() - t0
    return {"pairs_per_s": round(pairs / elapsed, 2), "labels_by_worker": dict(by), "elapsed_s": round(elapsed, 2)}


async def measure_workers(counts: list[int], pairs: int, *, hdr: str | None = None) -> dict[str, Any]:
    """One run per worker count, on a rig config (free loopback ports) of their own; ``hdr`` overrides its fusion."""
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="luvd-bench-workers-") as tmp:
        cfg = sim_rig_config(world_dir=Path(tmp))
        if hdr is not None:
            cfg = cfg.model_copy(update={"labels": cfg.labels.model_copy(update={"hdr": hdr})})
        config = write_rig(cfg, Path(tmp) / "rig.toml")
        for count in counts:
            out[str(count)] = await run_count(cfg, config, count, pairs)
    return out
