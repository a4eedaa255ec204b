"""Labeller workers sharing the load: labelled pairs per second with 1, 2, ... workers.

Each count is one run of its own: ``luvd label`` processes, as deployed,
on the embedded simulated rig's bus, fed by this process playing the
daemon. The pairs are the sim rig's own (std plus every UV exposure of a
painted mixed scene, raw on the wire), each with a new consecutive seq.
The feeder keeps a few pairs ahead of the labels coming back, fewer than
a worker's inbox holds, so no worker ever falls behind: what is measured
is how fast the workers together label, from the first pair sent to the
last label heard. Every pair must come back labelled exactly once, by the
worker that owns it. The split between workers is the rendezvous hash's,
not exactly even (81 and 69 of 150 pairs for two), so two workers top out
a little below twice one.
"""

from __future__ import annotations

import asyncio
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any, Self

import numpy as np
import zenoh

from luvd import protocol
from luvd.bench import BenchError
from luvd.bus import Bus, Inbox, Message
from luvd.config import RigConfig
from luvd.programs import program_attr
from luvd.runtime.tasks import terminate
from luvd.scenes import generate_scene
from luvd.scenes.shots import painted_shot
from luvd.sim.harness import sim_rig_config, write_rig

#: Pairs the feeder may have out without a label, per worker; the workers'
#: inboxes are sized to hold all of them.
AHEAD_PER_WORKER = 3
#: Distinct scenes the pairs cycle through.
SCENES = 4
#: Seconds to wait for the workers to see each other, and for any one label.
WAIT_S = 60.0


def camera_shots(cfg: RigConfig, seed: int) -> dict[str, protocol.CameraShot]:
    """What the sim rig's daemon would send for a painted mixed scene: every camera, every UV exposure."""
    return {
        name: painted_shot(
            generate_scene("mixed", seed, cam.width, cam.height),
            std_exposure=cam.std_exposure,
            std_gain=cam.std_gain,
            uv_exposures=cam.uv_exposures,
            uv_gain=cam.uv_gain,
            rng=np.random.default_rng(seed),
            t=1.0,
        )
        for name, cam in cfg.cameras.items()
    }


class Workers:
    """``luvd label`` processes, each logging beside the rig config; all stopped on the way out, error or not."""

    def __init__(self, config: Path, names: list[str], inbox: int) -> None:
        self.config, self.names, self.inbox = config, names, inbox
        self.procs: dict[str, asyncio.subprocess.Process] = {}

    def log(self, name: str) -> Path:
        return self.config.parent / f"labeller-{name}.log"

    def tails(self, names: list[str]) -> str:
        """The end of these workers' logs: the bench's temporary directory goes when it fails."""
        return "".join(f"\n--- {n} ---\n{self.log(n).read_text(errors='replace')[-1500:]}" for n in names)

    async def __aenter__(self) -> Self:
        try:
            for name in self.names:
                with self.log(name).open("ab") as log:
                    self.procs[name] = await asyncio.create_subprocess_exec(
                        sys.executable,
                        "-m",
                        "luvd",
                        "label",
                        "--config",
                        str(self.config),
                        "--name",
                        name,
                        "--status-period",
                        "0.2",
                        "--inbox",
                        str(self.inbox),
                        stdout=log,
                        stderr=asyncio.subprocess.STDOUT,
                    )
        except BaseException:
            await self.__aexit__(None, None, None)
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.gather(*(terminate(proc) for proc in self.procs.values()))

    def check(self) -> None:
        """Raise if a worker has exited: waiting on would only end in a timeout."""
        for name, proc in self.procs.items():
            if proc.returncode is not None:
                raise BenchError(f"labeller worker {name} exited with code {proc.returncode}:{self.tails([name])}")

    async def next(self, inbox: Inbox[Message], what: str) -> Message:
        """The next message of ``inbox``, checking the workers every second, for up to :data:`WAIT_S`."""
        deadline = time.monotonic() + WAIT_S
        while True:
            self.check()
            try:
                return await asyncio.wait_for(inbox.get(), min(1.0, max(0.0, deadline - time.monotonic())))
            except TimeoutError:
                if time.monotonic() >= deadline:
                    raise BenchError(
                        f"{what} within {WAIT_S:.0f} s; the workers said:{self.tails(self.names)}"
                    ) from None


async def _sharing(workers: Workers, statuses: Inbox[Message]) -> None:
    """Until every worker's status names all of them as its peers."""
    seen: dict[str, list[str]] = {}
    while any(sorted(seen.get(n, [])) != sorted(workers.names) for n in workers.names):
        message = await workers.next(statuses, f"the labeller workers did not all see each other (so far: {seen})")
        status = protocol.LabellerStatus.decode(message.payload.to_bytes())
        seen[status.worker] = list(status.peers)


async def run_count(cfg: RigConfig, config: Path, count: int, pairs: int) -> dict[str, Any]:
    """``pairs`` pairs through ``count`` workers; their labelled pairs per second."""
    owner = program_attr("labeller", "owner")

    robot = f"bench-{count}w"
    names = [f"bench-{count}w-{i}" for i in range(count)]
    ahead = AHEAD_PER_WORKER * count
    scenes = [camera_shots(cfg, seed) for seed in range(1, SCENES + 1)]
    async with Bus(cfg.zenoh) as hub:
        labels = hub.subscribe(protocol.labels_selector(cfg.rig, robot), capacity=4 * pairs, policy="ring")
        statuses = hub.subscribe(protocol.worker_status_selector(cfg.rig, protocol.LABELLER_KIND), capacity=256)
        async with Workers(config, names, inbox=ahead + 2) as workers:
            await _sharing(workers, statuses)
            by: Counter[str] = Counter()
            done: set[int] = set()
            sent = 0
            t0 = time.monotonic()
            while len(done) < pairs:
                while sent < pairs and sent - len(done) < ahead:
                    sent += 1
                    message = protocol.PairMessage(
                        pair_id=f"{count:08x}{sent:024x}",
                        seq=sent,
                        rig=cfg.rig,
                        robot=robot,
                        request_id=f"{robot}:{sent}",
                        t_request=time.time(),
                        t_published=time.time(),
                        lights={n: {"role": light.role} for n, light in cfg.lights.items()},
                        cameras=scenes[sent % SCENES],
                    )
                    await hub.put(message.key, message.encode(), congestion_control=zenoh.CongestionControl.BLOCK)
                missing = sorted(set(range(1, sent + 1)) - done)
                got = await workers.next(labels, f"no label for pairs {missing[:10]} with {count} worker(s)")
                label = protocol.LabelMessage.decode(got.payload.to_bytes())
                if label.seq in done or label.worker != owner(label.seq, names):
                    raise BenchError(
                        f"pair {label.seq} labelled by {label.worker}, its owner is {owner(label.seq, names)}"
                        + (" (twice)" if label.seq in done else "")
                    )
                by[label.worker] += 1
                done.add(label.seq)
            elapsed = time.monotonic() - t0
    return {"pairs_per_s": round(pairs / elapsed, 2), "labels_by_worker": dict(by), "elapsed_s": round(elapsed, 2)}


async def measure_workers(counts: list[int], pairs: int, *, hdr: str | None = None) -> dict[str, Any]:
    """One run per worker count, on a rig config (free loopback ports) of their own; ``hdr`` overrides its fusion."""
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="luvd-bench-workers-") as tmp:
        overrides: dict[str, Any] = {"labels": {"hdr": hdr}} if hdr is not None else {}
        cfg = sim_rig_config(world_dir=Path(tmp), **overrides)
        config = write_rig(cfg, Path(tmp) / "rig.toml")
        for count in counts:
            out[str(count)] = await run_count(cfg, config, count, pairs)
    return out
