"""``luvd demo``: a complete simulated rig with robots capturing pairs.

Everything is real except the hardware: simulated Kasa plugs on loopback
TCP, the daemon as its own process on a rig file, and K robots, each with
its own Zenoh session, that move the scene and ask for pairs. Every
published pair is checked against the lamps' real switching history.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import random
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

from luvd import protocol
from luvd.bus import Bus, client_config
from luvd.config import RigConfig
from luvd.demo.labels import LabelWatcher, SceneLog, stored, worker_process
from luvd.errors import CaptureError, LightingNotVerified, LuvdError, SceneMoved
from luvd.metrics import percentile
from luvd.programs import program_attr
from luvd.runtime.tasks import run_until_signalled, until_stopped
from luvd.sim.audit import LightingAudit
from luvd.sim.harness import PlugProtocol, SimRig
from luvd.sim.world import move_scene


@dataclass
class RobotStats:
    name: str
    pairs: int = 0
    cycle_s: list[float] = field(default_factory=list)
    round_trip_s: list[float] = field(default_factory=list)
    attempts: int = 0
    verification_failures: int = 0
    errors: dict[str, int] = field(default_factory=dict)
    pair_ids: set[str] = field(default_factory=set)

    def summary(self, toggles_per_pair: float) -> dict[str, Any]:
        return {
            "pairs": self.pairs,
            "cycle_s_p50": percentile(self.cycle_s, 50),
            "cycle_s_p95": percentile(self.cycle_s, 95),
            "round_trip_s_p50": percentile(self.round_trip_s, 50),
            "verification_failures": self.verification_failures,
            "errors": self.errors,
            "toggles_per_pair": toggles_per_pair,
        }


async def robot_loop(
    rig: SimRig, name: str, pairs: int, stats: RobotStats, rng: random.Random, stop: asyncio.Event, scenes: SceneLog
) -> None:
    """One robot: move the scene, ask for a pair, wait for it, repeat."""
    RigClient = program_attr("robot", "RigClient")

    async with RigClient(rig.cfg.rig, client_config(rig.cfg.zenoh)) as client:
        await client.wait_for_daemon()
        while stats.pairs < pairs and not stop.is_set():
            # The robot rearranges its objects, then holds still until the reply.
            seed, t = rng.randrange(1 << 30), time.monotonic()
            scenes.record(t, seed)
            move_scene(rig.world_dir, seed, t=t)
            try:
                result = await client.capture(name, meta={"robot_step": stats.pairs}, timeout=10.0)
            except CaptureError as exc:
                stats.errors[exc.code] = stats.errors.get(exc.code, 0) + 1
                if isinstance(exc, (LightingNotVerified, SceneMoved)):
                    stats.verification_failures += 1
                continue
            stats.pairs += 1
            stats.attempts += result.reply.attempts
            stats.verification_failures += result.reply.attempts - 1
            stats.cycle_s.append(result.timings["cycle_ms"] / 1000.0)
            stats.round_trip_s.append(result.round_trip_ms / 1000.0)
            stats.pair_ids.add(result.pair_id)


class PairWatcher:
    """Subscribes to every pair and audits it against the lamps."""

    def __init__(self, rig: SimRig) -> None:
        self.rig = rig
        self.audit = LightingAudit(rig.cfg, rig.world_dir)
        self.pairs: dict[str, protocol.PairMessage] = {}
        self.audit_failures: list[str] = []

    async def run(self, bus: Bus) -> None:
        inbox = bus.subscribe(protocol.pairs_selector(self.rig.cfg.rig), capacity=256, policy="block")
        async for sample in inbox:
            pair = protocol.PairMessage.decode(sample.payload.to_bytes())
            self.pairs[pair.pair_id] = pair
            result = self.audit.check(pair)
            if not result.ok:
                self.audit_failures.append(f"{pair.pair_id}: {'; '.join(result.problems)}")


async def run_demo(
    base: RigConfig,
    *,
    robots: int,
    pairs: int,
    as_json: bool,
    out: Path | None = None,
    view_port: int | None = None,
    model: Path | None = None,
    plugs: PlugProtocol | None = None,
) -> int:
    """The demo; with ``view_port`` the rig is also served as a web page (``luvd view``), and with
    ``model`` a live inference worker runs on it, so the page shows predictions too; ``plugs`` makes every
    plug speak that protocol family (``smart``: KLAP v2 over HTTP, as Tapo plugs do)."""
    if robots < 1 or pairs < 1:
        raise ValueError("--robots and --pairs must be at least 1")
    if model is not None and not model.is_file():
        raise LuvdError(f"--model {model}: no such file (train one with 'luvd train')")
    out = out if out is not None else Path(tempfile.mkdtemp(prefix="luvd-demo-"))
    console = Console(stderr=True)
    names = [f"robot{i}" for i in range(robots)]
    stats = {n: RobotStats(n) for n in names}
    t0 = time.monotonic()
    async with SimRig(base, daemon="process", plugs="process", protocol=plugs) as rig:
        async with contextlib.AsyncExitStack() as extras:
            bus = await extras.enter_async_context(Bus(client_config(rig.cfg.zenoh)))
            await extras.enter_async_context(worker_process(rig, bus, "label", "demo-labeller"))
            await extras.enter_async_context(worker_process(rig, bus, "store", "demo-store", "--out", str(out)))
            if model is not None:
                await extras.enter_async_context(worker_process(rig, bus, "infer", "demo-infer", "--model", str(model)))
            viewer = None
            if view_port is not None:
                viewing = program_attr("viewer", "viewing")

                viewer = await extras.enter_async_context(viewing(rig.cfg, port=view_port))
                console.print(f"luvd demo: watch the rig at {viewer.url}")
            watcher = PairWatcher(rig)
            watch = asyncio.create_task(watcher.run(bus))
            labels = LabelWatcher(rig)
            watch_labels = asyncio.create_task(labels.run(bus))
            scenes = SceneLog(initial_seed=next(iter(rig.cfg.cameras.values())).sim.seed)
            changes0 = (await rig.status()).light_changes  # calibration's own changes
            stop = asyncio.Event()
            rngs = {n: random.Random(i) for i, n in enumerate(names)}
            loops = [asyncio.create_task(robot_loop(rig, n, pairs, stats[n], rngs[n], stop, scenes)) for n in names]
            with Live(_progress(stats, pairs, t0), console=console, refresh_per_second=4, transient=as_json) as live:
                while not all(loop.done() for loop in loops):
                    await asyncio.wait(loops, timeout=0.25)
                    live.update(_progress(stats, pairs, t0))
            for loop in loops:
                loop.result()
            # Let the last pairs arrive before judging.
            total = sum(s.pairs for s in stats.values())
            deadline = time.monotonic() + 10.0
            while len(watcher.pairs) < total and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
            watch.cancel()
            await labels.drain(set(watcher.pairs))
            watch_labels.cancel()
            scores = labels.score(watcher.pairs, scenes)
            store = await stored(bus, rig.cfg.rig, "demo-store", len(watcher.pairs))
            status = await rig.status()
            if viewer is not None:
                console.print(f"luvd demo: the robots are done; the rig stays up at {viewer.url} until Ctrl-C")
                task = viewer.task  # a crashed viewer ends the wait too, with its error
                await run_until_signalled(lambda stop: until_stopped(stop, [task], error=LuvdError, what="viewer"))
        code = await rig.stop_daemon()
        uv_off = rig.uv_lamp_output() < 0.01
    elapsed = time.monotonic() - t0
    verified = set().union(*(s.pair_ids for s in stats.values()))
    unverified = [pid for pid in watcher.pairs if pid not in verified] + watcher.audit_failures
    toggles = status.light_changes - changes0
    toggles_per_pair = round(toggles / total, 2) if total else None
    summary = {
        "pairs_total": total,
        "plugs": sorted({light.protocol for light in rig.cfg.lights.values()}),
        "pairs_per_robot": {n: s.pairs for n, s in stats.items()},
        "cycle_s_p50": percentile([c for s in stats.values() for c in s.cycle_s], 50),
        "cycle_s_p95": percentile([c for s in stats.values() for c in s.cycle_s], 95),
        "unverified_published": len(unverified),
        # Which, and why (the audit's words, or "no robot got it"): a failure seen once must be explainable.
        "unverified_details": [
            u if ":" in u else f"{u}: published, but no robot got it in a reply" for u in unverified
        ][:20],
        "pairs_received": len(watcher.pairs),
        "verification_failures": sum(s.verification_failures for s in stats.values()),
        "toggles_per_pair": toggles_per_pair,
        "robots": {n: s.summary(toggles_per_pair or 0.0) for n, s in stats.items()},
        "elapsed_s": round(elapsed, 2),
        "daemon_exit_code": code,
        "uv_off_at_exit": uv_off,
        "daemon_errors": status.errors,
        **scores.summary(total),
        "dataset": str(out),
        "dataset_pairs": store.written_pairs if store else 0,
        "dataset_labelled": store.written_labels if store else 0,
    }
    problems = [
        text
        for failed, text in (
            (summary["unverified_published"] > 0, f"{summary['unverified_published']} unverified pair(s) published"),
            (not uv_off, "UV was not off after the daemon stopped"),
            (total != robots * pairs, f"{total} of {robots * pairs} pairs captured"),
            (summary["labels"] < len(watcher.pairs), f"{summary['labels']} of {len(watcher.pairs)} pairs labelled"),
            (
                summary["dataset_labelled"] < len(watcher.pairs),
                f"{summary['dataset_labelled']} labelled pairs in the dataset",
            ),
        )
        if failed
    ]
    summary["problems"] = problems
    if as_json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(console, summary, unverified)
        for text in problems:
            console.print(f"[red]problem:[/red] {text}")
    return 1 if problems else 0


def _progress(stats: dict[str, RobotStats], pairs: int, t0: float) -> Table:
    table = Table(title=f"luvd demo - {time.monotonic() - t0:.1f} s", expand=False)
    for col in ("robot", "pairs", "cycle p50 (s)", "failures", "errors"):
        table.add_column(col)
    for s in stats.values():
        table.add_row(
            s.name,
            f"{s.pairs}/{pairs}",
            f"{percentile(s.cycle_s, 50) or 0:.3f}",
            str(s.verification_failures),
            ", ".join(f"{k} {v}" for k, v in s.errors.items()) or "-",
        )
    return table


def _print_summary(console: Console, summary: dict[str, Any], unverified: list[str]) -> None:
    table = Table(title="luvd demo summary")
    for col in ("robot", "pairs", "cycle p50 (s)", "cycle p95 (s)", "verification failures", "toggles/pair"):
        table.add_column(col)
    for name, r in summary["robots"].items():
        table.add_row(
            name,
            str(r["pairs"]),
            f"{r['cycle_s_p50'] or 0:.3f}",
            f"{r['cycle_s_p95'] or 0:.3f}",
            str(r["verification_failures"]),
            f"{r['toggles_per_pair']}",
        )
    console.print(table)
    console.print(
        f"{summary['pairs_total']} pairs in {summary['elapsed_s']} s; "
        f"unverified published: {summary['unverified_published']}; UV off at exit: {summary['uv_off_at_exit']}"
    )
    iou = ", ".join(f"{k} {v:.3f}" for k, v in summary["iou"].items()) or "-"
    console.print(
        f"labels: {summary['labels']} ({summary['labels_per_pair']} per pair), "
        f"seconds per label p50 {summary['spl_s_p50']}, IoU against ground truth: {iou}"
    )
    console.print(
        f"dataset: {summary['dataset']} ({summary['dataset_pairs']} pairs, {summary['dataset_labelled']} labelled); "
        f"check it with: luvd dataset info {summary['dataset']}"
    )
    for line in unverified[:10]:
        console.print(f"[red]unverified:[/red] {line}")
