"""``luvd bench store``: how fast the storage writer commits 1280x720 pairs with labels.

The bench plays the daemon and a labeller, as the store's tests do: it
listens where the daemon would, publishes pairs through the daemon's own
:class:`~luvd.capture.outlets.PairOutlet` (advanced publishers, retention, congestion
control BLOCK) with the daemon's status beside them, and publishes each
pair's labels as a labeller does. The storage writer is a real ``luvd
store`` process. A pair is what the simulated rig captures, at 1280x720: a
std image and five UV exposures of a painted scene, and its labels come
from the real labeller.

Pairs go out as fast as the writer takes them (back-pressure), and the
figure is pairs committed per second, from the first publish to the last
index line. Runs for each wire encoding:

- ``png`` (``publish.encoding = "png"``), ``--runs`` times (the median is
  the figure: the machine is shared, and one run can lose a fifth of its
  rate to a neighbour): the writer checks each PNG's header and end chunk
  and writes it as it came;
- ``raw``, once: the writer compresses every image itself, on its encoder
  threads.

References measured in the same run: the disk's own rate for the same
files (write, fsync, rename, as the writer commits them, nothing else) and
the simulated rig's capture rate (two robots back to back, as the demo).
``peak_rss_mb`` is the writer's peak resident memory (``VmHWM``); it must
stay bounded by its queue, whatever the number of pairs.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import os
import shutil
import sys
import tempfile
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any, Final

import numpy as np
from rich.console import Console
from rich.progress import Progress

from luvd import __version__, protocol
from luvd.bench import BenchError
from luvd.bench.cycle import BENCH_SIM, bench_rig, measure_throughput
from luvd.bench.report import report
from luvd.bus import Bus, Inbox, Message, RetainingPublisher
from luvd.capture.outlets import PairOutlet
from luvd.config import RigConfig
from luvd.dataset import layout
from luvd.dataset.files import commit_files
from luvd.dataset.index import read_index
from luvd.dataset.records import pair_draft
from luvd.programs import program_attr
from luvd.scenes import generate_scene
from luvd.scenes.shots import painted_shot
from luvd.sim.harness import sim_rig_config, write_rig

#: The figures its report prints, besides the targets.
FIGURES: Final = (
    "pairs_per_s",
    "pairs_per_s_raw",
    "peak_rss_mb",
    "capture_pairs_per_s",
    "over_capture",
    "disk_pairs_per_s",
    "store_over_disk",
)

WIDTH, HEIGHT = 1280, 720
#: Distinct scenes the published pairs cycle through.
SCENES = 4
#: The writer's status period during the bench: its statuses are how the bench sees it.
STATUS_PERIOD_S = 0.25
#: Seconds a run may take before the bench gives up on it.
RUN_TIMEOUT_S = 300.0
TARGET_PAIRS_PER_S = 30.0
TARGET_OVER_CAPTURE = 10.0


@dataclasses.dataclass(frozen=True)
class Sample:
    """One scene's shot and labels, published again and again under new ids."""

    shot: protocol.CameraShot
    labels: protocol.CameraLabels


def samples(cfg: RigConfig) -> list[Sample]:
    """Rendered 1280x720 pairs of the mixed scene, labelled by the real labeller."""
    LabellerWorker = program_attr("labeller", "LabellerWorker")
    WorkerSettings = program_attr("labeller", "WorkerSettings")

    labeller = LabellerWorker(cfg, WorkerSettings(name="bench"))
    exposures = list(BENCH_SIM["uv_exposures"])
    rng = np.random.default_rng(0)
    out = []
    for seed in range(SCENES):
        shot = painted_shot(
            generate_scene("mixed", seed, WIDTH, HEIGHT),
            std_exposure=BENCH_SIM["std_exposure"],
            std_gain=BENCH_SIM["std_gain"],
            uv_exposures=exposures,
            uv_gain=BENCH_SIM["uv_gain"],
            rng=rng,
            t=time.time(),
        )
        label = labeller.label(_pair(cfg.rig, 0, shot))
        out.append(Sample(shot, label.cameras["cam0"]))
    return out


def _pair(rig: str, seq: int, shot: protocol.CameraShot) -> protocol.PairMessage:
    now = time.time()
    return protocol.PairMessage(
        pair_id=f"{seq:032x}",
        seq=seq,
        rig=rig,
        robot="bench",
        request_id=f"bench:{seq}",
        t_request=now,
        t_published=now,
        lights={"uv": {"role": "uv"}, "white": {"role": "white"}},
        cameras={"cam0": shot},
    )


def _labels(rig: str, seq: int, labels: protocol.CameraLabels) -> protocol.LabelMessage:
    return protocol.LabelMessage(
        pair_id=f"{seq:032x}",
        seq=seq,
        rig=rig,
        robot="bench",
        worker="bench",
        labeller_version=__version__,
        threshold_hash="0" * 16,
        hdr="best",
        t_labelled=time.time(),
        label_ms=1.0,
        cameras={"cam0": labels},
    )


class Publisher:
    """The daemon's and a labeller's side of the bus: pairs, labels and the daemon's status."""

    def __init__(self, cfg: RigConfig, seq_start: int) -> None:
        self.cfg = cfg
        self.bus = Bus(cfg.zenoh)
        self.seq_start = seq_start
        self.outlet: PairOutlet | None = None
        self.labels: RetainingPublisher | None = None
        self.published = 0

    @contextlib.asynccontextmanager
    async def running(self) -> AsyncIterator[Publisher]:
        LABEL_RETENTION_MAX_BYTES = program_attr("labeller", "LABEL_RETENTION_MAX_BYTES")

        async with self.bus:
            self.outlet = PairOutlet(self.bus, self.cfg.publish, seq_start=self.seq_start)
            self.labels = self.bus.retaining_publisher(
                limit=self.cfg.publish.retention_labels, max_bytes=LABEL_RETENTION_MAX_BYTES
            )
            status = asyncio.create_task(self._status())
            try:
                yield self
            finally:
                status.cancel()
                await asyncio.gather(status, return_exceptions=True)

    async def publish(self, seq: int, sample: Sample, enc: str) -> None:
        assert self.outlet is not None and self.labels is not None
        pair = _pair(self.cfg.rig, seq, sample.shot)
        await self.outlet.publish(pair, await asyncio.to_thread(pair.encode, enc))
        labels = _labels(self.cfg.rig, seq, sample.labels)
        await asyncio.to_thread(self.labels.put, labels.key, labels.encode(), seq)
        self.published += 1

    async def _status(self) -> None:
        assert self.outlet is not None
        while True:
            status = protocol.Status(
                rig=self.cfg.rig,
                version=__version__,
                state="idle",
                t=time.time(),
                uptime_s=1.0,
                queue=protocol.QueueStatus(length=0),
                lights={},
                cameras={},
                uv_on=False,
                pairs_published=self.published,
                retention=self.outlet.status(),
            )
            await self.bus.put_control(protocol.status_key(self.cfg.rig), status.encode())
            await asyncio.sleep(self.cfg.publish.status_period_s)  # the publication period


class StoreProcess:
    """A ``luvd store`` process, and its latest status."""

    def __init__(self, config: Path, out: Path, log: Path) -> None:
        self.config, self.out, self.log = config, out, log
        self.proc: asyncio.subprocess.Process | None = None
        self.latest: protocol.StoreStatus | None = None
        self._news = asyncio.Event()

    @contextlib.asynccontextmanager
    async def running(self, bus: Bus, rig: str) -> AsyncIterator[StoreProcess]:
        inbox = bus.subscribe(protocol.worker_status_key(rig, protocol.STORE_KIND, "bench"), capacity=1)
        with self.log.open("ab") as log:
            self.proc = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "luvd",
                "store",
                "--config",
                str(self.config),
                "--out",
                str(self.out),
                "--name",
                "bench",
                "--status-period",
                str(STATUS_PERIOD_S),
                stdout=log,
                stderr=asyncio.subprocess.STDOUT,
            )
        reader = asyncio.create_task(self._read(inbox))
        try:
            yield self
        finally:
            reader.cancel()
            await asyncio.gather(reader, return_exceptions=True)
            if self.proc.returncode is None:
                self.proc.terminate()
                try:
                    await asyncio.wait_for(self.proc.wait(), 15.0)
                except TimeoutError:
                    self.proc.kill()
                    await self.proc.wait()

    async def _read(self, inbox: Inbox[Message]) -> None:
        while True:
            message = await inbox.get()
            self.latest = protocol.StoreStatus.decode(message.payload.to_bytes())
            self._news.set()

    async def until(
        self, check: Callable[[protocol.StoreStatus], bool], what: str, timeout: float
    ) -> protocol.StoreStatus:
        """The first status from now on that passes ``check``."""
        assert self.proc is not None
        deadline = time.monotonic() + timeout
        while True:
            self._news.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._news.wait(), 1.0)
            if self._news.is_set() and self.latest is not None and check(self.latest):
                return self.latest
            if self.proc.returncode is not None:
                raise BenchError(f"luvd store exited with code {self.proc.returncode}; see {self.log}")
            if time.monotonic() > deadline:
                raise BenchError(
                    f"luvd store did not reach {what} within {timeout:.0f} s (last: {self.latest}); see {self.log}"
                )

    def cpu_s(self) -> float:
        """User plus system CPU seconds the writer has used so far."""
        assert self.proc is not None
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def rss_mb(self, field: str = "VmHWM") -> float:
        assert self.proc is not None
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith(f"{field}:"):
                return int(line.split()[1]) / 1024
        raise BenchError(f"no {field} for the store process")


async def measure_store(
    base: RigConfig, run_dir: Path, enc: str, pairs: int, data: list[Sample], progress: Progress
) -> dict[str, Any]:
    """One run: ``pairs`` pairs with labels, on the wire as ``enc``, into a fresh dataset in ``run_dir``."""
    run_dir.mkdir(parents=True)
    cfg = sim_rig_config(base, world_dir=run_dir, publish={"encoding": enc})
    config = write_rig(cfg, run_dir / "rig.toml")
    out = run_dir / "dataset"
    seq0 = 1000
    publisher = Publisher(cfg, seq0)
    async with publisher.running():
        store = StoreProcess(config, out, run_dir / "store.log")
        async with store.running(publisher.bus, cfg.rig):
            await store.until(lambda s: s.state == "running", "running", 60.0)
            rss_start = store.rss_mb("VmRSS")
            cpu_start, own_start = store.cpu_s(), time.process_time()
            task = progress.add_task(f"{enc}: {pairs} pairs", total=pairs)
            t0 = time.time()
            queued = []
            peak_half: float | None = None
            for i in range(pairs):
                await publisher.publish(seq0 + i, data[i % len(data)], enc)
                progress.update(task, completed=i + 1)
                if store.latest is not None:
                    queued.append(store.latest.queued)
                    if peak_half is None and store.latest.written_pairs >= pairs // 2:
                        peak_half = store.rss_mb("VmHWM")
            t_published = time.time()

            def written(status: protocol.StoreStatus) -> bool:
                return status.written_pairs >= pairs and status.written_labels >= pairs and status.queued == 0

            done = await store.until(written, f"{pairs} pairs and labels written", RUN_TIMEOUT_S)
            peak = store.rss_mb("VmHWM")
            cpu, own = store.cpu_s() - cpu_start, time.process_time() - own_start
            progress.remove_task(task)
    t_end = os.stat(out / layout.INDEX).st_mtime  # the last commit
    records = read_index(out).records
    on_disk = sum(f.size for r in records for f in r.files)
    elapsed = max(t_end - t0, 1e-6)
    pair_bytes = len(_pair(cfg.rig, seq0, data[0].shot).encode(enc))
    return {
        "pairs": pairs,
        "pairs_per_s": pairs / elapsed,
        "elapsed_s": elapsed,
        "publish_s": t_published - t0,
        "queued_median": float(np.median(queued)) if queued else 0.0,
        "store_cpu_ms_per_pair": cpu / pairs * 1e3,
        "publisher_cpu_ms_per_pair": own / pairs * 1e3,
        "peak_rss_mb": peak,
        "rss_start_mb": rss_start,
        "peak_rss_mb_at_half": peak if peak_half is None else peak_half,
        "wire_mb_per_pair": pair_bytes / 1e6,
        "disk_mb_per_pair": on_disk / pairs / 1e6,
        "disk_mb_per_s": on_disk / elapsed / 1e6,
        "queue_limit": done.queue_limit,
        "deferred": done.deferred,
        "recovered": done.recovered,
        "gaps": done.gaps,
        "failed": done.failed,
        "duplicates": done.duplicates,
    }


def measure_disk(cfg: RigConfig, work: Path, sample: Sample, pairs: int) -> dict[str, Any]:
    """The disk alone: the same files, committed as the writer commits them, and nothing else."""
    pair = _pair(cfg.rig, 0, sample.shot)
    pair.cameras["cam0"].to_map("png")  # compressed before the clock starts
    files = pair_draft(pair).files
    root = work / "disk"
    t0 = time.perf_counter()
    for i in range(pairs):
        directory = root / f"{i:05d}"
        directory.mkdir(parents=True)
        commit_files(directory, files)
    elapsed = time.perf_counter() - t0
    size = sum(len(b) for b in files.values())
    shutil.rmtree(root, ignore_errors=True)
    return {"pairs_per_s": pairs / elapsed, "mb_per_s": pairs * size / elapsed / 1e6, "mb_per_pair": size / 1e6}


async def run_store_bench(*, pairs: int, runs: int, as_json: bool, out: Path, directory: Path | None) -> int:
    console = Console(stderr=True)
    base = bench_rig()
    console.print(f"rendering and labelling {SCENES} scenes at {WIDTH}x{HEIGHT} ...")
    data = await asyncio.to_thread(samples, base)
    work = Path(tempfile.mkdtemp(prefix="luvd-bench-store-", dir=directory))
    try:
        console.print("the sim rig's capture rate: 2 robots back to back ...")
        capture = await measure_throughput(base, robots=2, pairs=4, coalesce=True)
        console.print(f"  {capture['pairs_per_s']:.2f} pairs/s")
        png_runs: list[dict[str, Any]] = []
        with Progress(console=console, transient=True) as progress:
            for i in range(runs):
                png_runs.append(await measure_store(base, work / f"png-{i}", "png", pairs, data, progress))
                console.print(
                    f"  png {i + 1}/{runs}: {png_runs[-1]['pairs_per_s']:.1f} pairs/s,"
                    f" peak RSS {png_runs[-1]['peak_rss_mb']:.0f} MB"
                )
            raw = await measure_store(base, work / "raw", "raw", pairs, data, progress)
            console.print(f"  raw: {raw['pairs_per_s']:.1f} pairs/s, peak RSS {raw['peak_rss_mb']:.0f} MB")
        console.print("the disk alone, same files ...")
        disk = await asyncio.to_thread(measure_disk, base, work, data[0], pairs)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    # The machine is shared: the median run is the figure, the others are kept beside it.
    png = sorted(png_runs, key=lambda r: r["pairs_per_s"])[(len(png_runs) - 1) // 2]
    result: dict[str, Any] = {
        "pairs_per_s": round(png["pairs_per_s"], 2),
        "peak_rss_mb": round(max(png["peak_rss_mb"], raw["peak_rss_mb"]), 1),
        "pairs_per_s_raw": round(raw["pairs_per_s"], 2),
        "capture_pairs_per_s": round(capture["pairs_per_s"], 3),
        "over_capture": round(png["pairs_per_s"] / capture["pairs_per_s"], 1),
        "over_capture_raw": round(raw["pairs_per_s"] / capture["pairs_per_s"], 1),
        "disk_pairs_per_s": round(disk["pairs_per_s"], 2),
        "store_over_disk": round(png["pairs_per_s"] / disk["pairs_per_s"], 3),
        "image": [HEIGHT, WIDTH, 3],
        "images_per_pair": 1 + len(BENCH_SIM["uv_exposures"]),
        "pairs_per_s_each_run": [round(r["pairs_per_s"], 2) for r in png_runs],
        "runs": {
            enc: [{k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()} for r in rs]
            for enc, rs in (("png", png_runs), ("raw", [raw]))
        },
        "disk": {k: round(v, 3) for k, v in disk.items()},
    }
    result["targets"] = targets(result)
    return report(result, out=out, as_json=as_json, figures=FIGURES, console=console)


def targets(result: dict[str, Any]) -> dict[str, bool]:
    """The targets. Memory is bounded when, while the second half of
    the pairs comes in, the writer's peak grows by less than its own queue's
    worth (allocator slack); unbounded, it would grow by all of them."""

    def bounded(run: dict[str, Any]) -> bool:
        growth = run["peak_rss_mb"] - run["peak_rss_mb_at_half"]
        return growth < run["queue_limit"] * run["wire_mb_per_pair"] * 1e6 / (1 << 20)

    runs = [run for each in result["runs"].values() for run in each]
    lost = sum(r["gaps"] + r["failed"] for r in runs)
    return {
        f"pairs_per_s >= {TARGET_PAIRS_PER_S:g}": result["pairs_per_s"] >= TARGET_PAIRS_PER_S,
        f"pairs_per_s >= {TARGET_OVER_CAPTURE:g} x capture_pairs_per_s": result["over_capture"] >= TARGET_OVER_CAPTURE,
        "peak_rss_mb grows less than a queue's worth in each run's second half": all(bounded(r) for r in runs),
        "no pair lost or failed": lost == 0,
    }
