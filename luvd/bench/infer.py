"""``luvd bench infer``: live inference speed at 640x360, and frame-to-prediction latency over Zenoh.

- ``fps_640x360``: frames per second of the inference worker's predictor
  (:class:`luvd_clients.infer.Predictor`: batch norm folded, traced and frozen,
  bf16 autocast, channels_last) on a U-Net of base width 16 and depth 4
  with random weights; what ``luvd infer`` runs. Target: 20 on 2 cores.
- ``fps_640x360_model_predict``: :meth:`luvd.learn.model.Model.predict`
  itself (bf16 autocast, channels_last), and ``fps_640x360_fp32``: the
  same network in plain fp32, as same-run references.
- ``latency_ms_p50`` / ``latency_ms_p95``: from a live frame put on a
  real Zenoh session (loopback, the rig's ``raw`` encoding) to its
  :class:`~luvd.protocol.PredMessage` received by a subscriber, at the
  daemon's live rate (``publish.live_fps``). The bench plays the daemon:
  it listens where the daemon would and publishes the frames itself; the
  worker is a real :class:`luvd_clients.infer.InferWorker`, a Zenoh client of it.
- ``overload``: the same at several times the rate the model can take.
  The worker's ring of one frame keeps it on the newest frame: it skips
  (``ring_skipped``) instead of falling behind, so latency stays bounded.

Random weights cost what trained weights cost: the network's work does
not depend on its values.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import platform
import statistics
import tempfile
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch
import zenoh
from rich.console import Console

from luvd import protocol
from luvd.bench import BenchError
from luvd.bench.report import report
from luvd.bus import Bus
from luvd.config import RigConfig
from luvd.learn.model import Model, bf16_supported
from luvd.programs import program_attr
from luvd.sim.harness import sim_rig_config

#: The figures its report prints, besides the targets.
FIGURES: Final = (
    "fps_640x360",
    "latency_ms_p50",
    "latency_ms_p95",
    "fps_640x360_model_predict",
    "fps_640x360_fp32",
    "ring_skipped",
)

WIDTH, HEIGHT = 640, 360
#: A segmentation model of the simulated rig learns its mask classes.
CLASSES = ["towel", "cable", "needle"]
TARGET_FPS = 20.0
#: Frames timed per fps figure, after warm-up.
REPEATS = 30
#: Frames for the latency figures, at the live rate, and in the overload run.
LATENCY_FRAMES = 60
OVERLOAD_FRAMES = 90
OVERLOAD_FPS = 60.0
STATUS_PERIOD_S = 0.25
#: How long the bench waits for something that should come at once, before it gives up.
WAIT_S = 30.0


def bench_model(*, depth: int = 4, base: int = 16, classes: list[str] | None = None, seed: int = 0) -> Model:
    """A U-Net of the deployed size with random (seeded) weights."""
    torch.manual_seed(seed)
    return Model.new("seg", list(classes or CLASSES), depth=depth, base=base, card={"name": "bench"})


def frame_image(width: int = WIDTH, height: int = HEIGHT, seed: int = 0) -> np.ndarray:
    """A BGR frame of noise: every pixel different, as a camera's is."""
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def fps(
    predict: Callable[[np.ndarray], object], image: np.ndarray, *, repeats: int = REPEATS, warmup: int = 3
) -> dict[str, float]:
    """Frames per second of ``predict`` on ``image``, one frame at a time, and its median ms."""
    for _ in range(warmup):
        predict(image)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        predict(image)
        times.append(time.perf_counter() - t0)
    return {"fps": len(times) / sum(times), "ms_p50": statistics.median(times) * 1e3}


def percentile(values: list[float], q: float) -> float:
    """The ``q``-th percentile (0 to 100), linear between samples; NaN for none."""
    if not values:
        return float("nan")
    return float(np.percentile(np.asarray(values, dtype=np.float64), q))


class Received:
    """Predictions as they arrive, each stamped on the Zenoh thread that delivered it."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self.items: list[tuple[float, bytes]] = []
        self._news = asyncio.Event()

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.items.append((time.time(), sample.payload.to_bytes()))  # list.append is atomic
        with contextlib.suppress(RuntimeError):  # the loop is gone
            self._loop.call_soon_threadsafe(self._news.set)

    async def until(
        self, check: Callable[[list[protocol.PredMessage]], bool], what: str, timeout: float
    ) -> list[protocol.PredMessage]:
        deadline = time.monotonic() + timeout
        while True:
            preds = [protocol.PredMessage.decode(data) for _, data in self.items]
            if check(preds):
                return preds
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise BenchError(f"no {what} within {timeout:.0f} s ({len(preds)} predictions received)")
            self._news.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._news.wait(), remaining)


@contextlib.asynccontextmanager
async def received(bus: Bus, key: str) -> AsyncIterator[Received]:
    got = Received(asyncio.get_running_loop())
    sub = bus.session.declare_subscriber(key, zenoh.handlers.Callback(got.on_sample, indirect=False))
    try:
        yield got
    finally:
        await asyncio.to_thread(sub.undeclare)


@contextlib.asynccontextmanager
async def running_worker(cfg: RigConfig, predictor: Any, *, camera: str = "cam0") -> AsyncIterator[Any]:
    """An inference worker on ``cfg`` in this process, its own Zenoh client; stopped on the way out."""
    InferSettings = program_attr("infer", "InferSettings")
    InferWorker = program_attr("infer", "InferWorker")

    worker = InferWorker(
        cfg, InferSettings(name="bench", camera=camera, status_period_s=STATUS_PERIOD_S, quality=False), predictor
    )
    stop = asyncio.Event()
    task = asyncio.create_task(worker.run(stop), name="infer")
    try:
        yield worker
    finally:
        stop.set()
        await asyncio.wait_for(task, WAIT_S)


async def wait_running(bus: Bus, rig: str, name: str) -> None:
    """Until worker ``name`` publishes a status: by then it is subscribed to the live stream."""
    inbox = bus.subscribe(protocol.worker_status_key(rig, protocol.INFER_KIND, name), capacity=1)
    try:
        await asyncio.wait_for(inbox.get(), WAIT_S)
    except TimeoutError:
        raise BenchError(f"the inference worker sent no status within {WAIT_S:.0f} s") from None


async def publish_frames(
    bus: Bus, rig: str, camera: str, image: np.ndarray, *, seq0: int, frames: int, rate: float
) -> None:
    """``frames`` live frames at ``rate`` per second, as the daemon's live stream sends them.

    With congestion control BLOCK, unlike the daemon's stream: the figures
    are about the worker's ring, so no frame may be lost before it (a
    loaded machine's send queue would drop one, the last one included, and
    the run would wait for a prediction that cannot come).
    """
    pub = bus.publisher(protocol.live_key(rig, camera), express=True, congestion=zenoh.CongestionControl.BLOCK)
    period = 1.0 / rate
    start = time.monotonic()
    for i in range(frames):
        frame = protocol.LiveFrame(
            rig=rig, camera=camera, seq=seq0 + i, t=time.time(), exposure=100.0, gain=1.0, image=image
        )
        pub.put(frame.encode("raw"))
        delay = start + (i + 1) * period - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)  # the frame rate, not synchronisation


async def measure_latency(
    cfg: RigConfig, predictor: Any, image: np.ndarray, *, frames: int, rate: float, seq0: int = 0, camera: str = "cam0"
) -> dict[str, Any]:
    """Frame-to-prediction latency over loopback Zenoh, and what the ring skipped, at ``rate`` frames/s."""
    async with (
        Bus(cfg.zenoh) as bus,
        received(bus, protocol.pred_key(cfg.rig, camera)) as got,
        running_worker(cfg, predictor, camera=camera) as worker,
    ):
        await wait_running(bus, cfg.rig, worker.name)
        skipped0 = worker.status().frames_skipped
        t0 = time.monotonic()
        await publish_frames(bus, cfg.rig, camera, image, seq0=seq0, frames=frames, rate=rate)
        last = seq0 + frames - 1
        # The newest frame is always predicted in the end: that is what the ring is for.
        preds = await got.until(lambda ps: any(p.seq == last for p in ps), f"prediction of frame {last}", WAIT_S)
        elapsed = time.monotonic() - t0
        status = worker.status()
    latencies = [(t_recv - pred.t) * 1e3 for (t_recv, _), pred in zip(got.items, preds)]
    return {
        "frames": frames,
        "rate_fps": rate,
        "predicted": len(preds),
        "ring_skipped": status.frames_skipped - skipped0,
        "pred_fps": len(preds) / elapsed,
        "latency_ms_p50": percentile(latencies, 50),
        "latency_ms_p95": percentile(latencies, 95),
        "latency_ms_max": max(latencies) if latencies else float("nan"),
        "infer_ms_p50": statistics.median(p.infer_ms for p in preds),
        "total_ms_p50": statistics.median(p.total_ms for p in preds),
        "malformed": status.malformed,
        "failed": status.failed,
    }


def measure_fps(model: Model, image: np.ndarray, *, repeats: int = REPEATS) -> dict[str, Any]:
    """The worker's predictor, ``Model.predict`` and plain fp32, interleaved on one image."""
    Predictor = program_attr("infer", "Predictor")

    fast = Predictor(model, name="bench")
    fp32 = Predictor(model, name="bench", fast=False, bf16=False)
    return {
        "worker": fps(fast.predict, image, repeats=repeats),
        "model_predict": fps(model.predict, image, repeats=repeats),
        "fp32": fps(fp32.predict, image, repeats=repeats),
    }


def targets(result: dict[str, Any]) -> dict[str, bool]:
    """The target, and that the ring keeps latency bounded under overload."""
    overload = result["overload"]
    return {
        f"fps_640x360 >= {TARGET_FPS:g}": result["fps_640x360"] >= TARGET_FPS,
        "overload: frames skipped, not queued": overload["ring_skipped"] > 0 and overload["failed"] == 0,
        "overload: latency_ms_p95 within 4 inference times": (
            overload["latency_ms_p95"] <= 4 * max(overload["total_ms_p50"], 1.0) + 50.0
        ),
    }


async def run_infer_bench(*, as_json: bool, out: Path) -> int:
    """``luvd bench infer``: print (and write to ``out``) the figures above as JSON or a table."""
    Predictor = program_attr("infer", "Predictor")

    console = Console(stderr=True)
    model = bench_model()
    image = frame_image()
    params = sum(p.numel() for p in model.net.parameters())
    console.print(
        f"U-Net base 16 depth 4 ({params / 1e6:.2f} M parameters) at {WIDTH}x{HEIGHT},"
        f" {torch.get_num_threads()} torch threads, bf16 {'on' if bf16_supported() else 'off'} ..."
    )
    speed = await asyncio.to_thread(measure_fps, model, image)
    console.print(
        f"  worker {speed['worker']['fps']:.1f} fps, Model.predict {speed['model_predict']['fps']:.1f} fps,"
        f" fp32 {speed['fp32']['fps']:.1f} fps"
    )
    predictor = Predictor(model, name="bench")
    with tempfile.TemporaryDirectory(prefix="luvd-bench-infer-") as tmp:
        cfg = sim_rig_config(world_dir=Path(tmp))
        live_fps = cfg.publish.live_fps
        console.print(f"latency over loopback Zenoh at the live rate ({live_fps:g} fps, {LATENCY_FRAMES} frames) ...")
        paced = await measure_latency(cfg, predictor, image, frames=LATENCY_FRAMES, rate=live_fps)
        console.print(f"overload: {OVERLOAD_FRAMES} frames at {OVERLOAD_FPS:g} fps ...")
        overload = await measure_latency(
            cfg, predictor, image, frames=OVERLOAD_FRAMES, rate=OVERLOAD_FPS, seq0=LATENCY_FRAMES
        )
    result: dict[str, Any] = {
        "fps_640x360": round(speed["worker"]["fps"], 2),
        "latency_ms_p50": round(paced["latency_ms_p50"], 2),
        "latency_ms_p95": round(paced["latency_ms_p95"], 2),
        "fps_640x360_model_predict": round(speed["model_predict"]["fps"], 2),
        "fps_640x360_fp32": round(speed["fp32"]["fps"], 2),
        "ms_p50": {name: round(s["ms_p50"], 2) for name, s in speed.items()},
        "ring_skipped": overload["ring_skipped"],
        "paced": {k: round(v, 3) if isinstance(v, float) else v for k, v in paced.items()},
        "overload": {k: round(v, 3) if isinstance(v, float) else v for k, v in overload.items()},
        "model": {
            "arch": "unet",
            "base": 16,
            "depth": 4,
            "classes": len(CLASSES),
            "params": params,
            "bf16": bf16_supported(),
            "channels_last": True,
        },
        "image": [HEIGHT, WIDTH, 3],
        "machine": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "cpus": os.cpu_count(),
            "torch_threads": torch.get_num_threads(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        },
    }
    result["targets"] = targets(result)
    return report(result, out=out, as_json=as_json, figures=FIGURES, console=console)


async def run_bench(args: argparse.Namespace) -> int:
    """``luvd bench infer``, as parsed in :mod:`luvd.cli` (which must not import torch)."""
    return await run_infer_bench(as_json=args.json, out=args.out)
