"""Live inference on a real bus: predictions of live frames, the newest frame first, the quality metric.

Everything is real: Zenoh sessions on loopback (the test listens where the
daemon would and publishes live frames, pairs and labels itself), real
U-Nets whose output the tests control by setting the head's weights to
zero and its bias to +-20 (every pixel in, or none), real PNG masks.
Nothing waits by sleeping: tests wait for predictions and statuses, each
with a deadline that only turns a broken worker into a failure.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

torch = pytest.importorskip("torch")

from luvd_clients.infer import (
    InferError,
    InferSettings,
    InferWorker,
    Matcher,
    PairPrediction,
    Predictor,
    add_command,
    model_hash,
    settings_from,
)

from luvd import protocol
from luvd.bus import Bus
from luvd.config import RigConfig
from luvd.learn.model import Model
from luvd.metrics import iou
from luvd.sim.harness import sim_rig_config, write_rig
from tests.support import HANG_S, H, W, cable_mask, subscription
from tests.support import label_message as label
from tests.support import pair_message as pair

REPO = Path(__file__).resolve().parents[2]
PERIOD = 0.2

CLASSES = ["cable", "towel"]


def const_model(value: float, classes: list[str] = CLASSES, task: str = "seg") -> Model:
    """A small U-Net that says ``value`` (1: every pixel is every class, 0: none) whatever it sees."""
    model = Model.new(task, classes, depth=2, base=4, card={"name": f"const{int(value)}"})  # type: ignore[arg-type]
    with torch.no_grad():
        model.net.head.weight.zero_()
        model.net.head.bias.fill_(20.0 if value else -20.0)
    return model


def frame(
    rig: str, seq: int, *, t: float | None = None, camera: str = "cam0", image: np.ndarray | None = None
) -> bytes:
    if image is None:
        image = np.random.default_rng(seq).integers(0, 256, (H, W, 3), dtype=np.uint8)
    return protocol.LiveFrame(
        rig=rig, camera=camera, seq=seq, t=time.time() if t is None else t, exposure=100.0, gain=1.0, image=image
    ).encode()


class Watch:
    """Predictions, quality metrics and the latest status of the workers, as they arrive."""

    def __init__(self) -> None:
        self.queue: asyncio.Queue[tuple[str, bytes]] = asyncio.Queue()
        self.preds: list[protocol.PredMessage] = []
        self.quality: list[protocol.PredQuality] = []
        self.status: protocol.InferStatus | None = None

    def _take(self, kind: str, data: bytes) -> None:
        if kind == "pred":
            self.preds.append(protocol.PredMessage.decode(data))
        elif kind == "quality":
            self.quality.append(protocol.PredQuality.decode(data))
        else:
            self.status = protocol.InferStatus.decode(data)

    async def until(self, check: Callable[[Watch], bool], what: str, timeout: float = HANG_S) -> None:
        deadline = time.monotonic() + timeout
        while True:
            while not self.queue.empty():
                self._take(*self.queue.get_nowait())
            if check(self):
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pytest.fail(f"no {what} within {timeout} s; status {self.status}, {len(self.preds)} preds")
            with contextlib.suppress(TimeoutError):
                self._take(*await asyncio.wait_for(self.queue.get(), remaining))

    def status_where(self, check: Callable[[protocol.InferStatus], bool]) -> Callable[[Watch], bool]:
        return lambda w: w.status is not None and check(w.status)


@contextlib.asynccontextmanager
async def daemon_side(cfg: RigConfig) -> AsyncIterator[tuple[Bus, Watch]]:
    """The daemon's session (where clients connect) and what the workers publish, copied out on arrival."""
    watch = Watch()
    loop = asyncio.get_running_loop()
    async with Bus(cfg.zenoh) as bus:
        subs = []
        for kind, key in (
            ("pred", protocol.pred_selector(cfg.rig)),
            ("quality", protocol.pred_quality_selector(cfg.rig)),
            ("status", protocol.worker_status_selector(cfg.rig, protocol.INFER_KIND)),
        ):

            def on_sample(sample: zenoh.Sample, kind: str = kind) -> None:
                item = (kind, sample.payload.to_bytes())
                with contextlib.suppress(RuntimeError):  # the loop is gone: the test is over
                    loop.call_soon_threadsafe(watch.queue.put_nowait, item)

            subs.append(bus.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample)))
        try:
            yield bus, watch
        finally:
            for sub in subs:
                await asyncio.to_thread(sub.undeclare)


@contextlib.asynccontextmanager
async def infer_task(cfg: RigConfig, predictor: Predictor, **settings: Any) -> AsyncIterator[InferWorker]:
    worker = InferWorker(cfg, InferSettings(name="inf", camera="cam0", status_period_s=PERIOD, **settings), predictor)
    stop = asyncio.Event()
    task = asyncio.create_task(worker.run(stop), name="infer")
    try:
        yield worker
    finally:
        stop.set()
        await asyncio.wait_for(task, HANG_S)


async def started(watch: Watch) -> None:
    """Until the worker's first status: it is subscribed by then."""
    await watch.until(watch.status_where(lambda s: s.state == "running"), "a running status")


@pytest.fixture
def cfg(tmp_path: Path) -> RigConfig:
    return sim_rig_config(world_dir=tmp_path)


# -- pure ----------------------------------------------------------------------------------


def test_the_fast_predictor_agrees_with_model_predict_and_the_hash_survives_a_file(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = Model.new("seg", CLASSES, depth=2, base=4, card={"name": "tiny"})
    image = np.random.default_rng(0).integers(0, 256, (H - 3, W + 5, 3), dtype=np.uint8)  # not a multiple of 4
    want = model.predict(image)
    for fast in (True, False):
        got = Predictor(model, fast=fast).predict(image)
        assert got.shape == want.shape == (2, H - 3, W + 5) and got.dtype == np.float32
        assert np.abs(got - want).max() < 2e-2, fast  # bf16 rounding, folded or not
    model.save(tmp_path / "m.pt")
    loaded = Predictor.load(tmp_path / "m.pt")
    assert (loaded.name, loaded.hash, loaded.classes, loaded.task) == ("tiny", model_hash(model), CLASSES, "seg")
    assert len(loaded.hash) == 16 and model_hash(const_model(1)) != model_hash(const_model(0))


def test_iou_and_the_quality_of_an_all_zeros_model(cfg: RigConfig) -> None:
    assert iou(cable_mask(), cable_mask()) == 1.0
    assert iou(np.zeros((H, W), np.uint8), np.zeros((H, W), np.uint8)) is None
    worker = InferWorker(cfg, InferSettings(name="z", camera="cam0"), Predictor(const_model(0)))
    ref, prediction = worker.predict_pair(protocol.pair_key(cfg.rig, "arm-1", 5), pair(cfg.rig, 5).encode())
    assert ref == ("arm-1", 5) and not prediction.masks["cam0"].any()
    quality = worker.quality_of(prediction, label(cfg.rig, 5))
    assert quality.cameras == {"cam0": {"cable": 0.0, "towel": None}} and quality.miou == 0.0


def test_the_matcher_pairs_either_order_and_stays_bounded() -> None:
    def pp(seq: int) -> PairPrediction:
        return PairPrediction(f"{seq:032x}", {}, 1.0)

    m = Matcher(limit=2)
    assert m.add_label(("a", 1), label("lab", 1)) is None
    assert m.add_pred(("a", 1), pp(1)) is not None  # label first
    assert m.add_pred(("a", 2), pp(2)) is None
    assert m.add_label(("a", 2), label("lab", 2)) is not None  # pair first
    assert m.add_label(("a", 2), label("lab", 2)) is None and not m.labels  # a second label of a matched pair
    assert m.add_pred(("a", 3), pp(3)) is None
    assert m.add_label(("a", 3), label("lab", 3, pair_id="f" * 32)) is None  # another pair on the key: stale
    assert m.unmatched == 1 and ("a", 3) not in m.preds
    for seq in (4, 5, 6):
        m.add_pred(("a", seq), pp(seq))
    assert list(m.preds) == [("a", 5), ("a", 6)] and m.unmatched == 2
    assert len(m.labels) == 1  # the stale label waits for a pair with its id, or for its bound


def test_keypoint_models_publish_heatmap_peaks(cfg: RigConfig) -> None:
    worker = InferWorker(
        cfg, InferSettings(name="k", camera="cam0"), Predictor(const_model(1, ["corner"], "keypoints"))
    )
    probs = np.zeros((1, H, W), np.float32)
    probs[0, 30, 12] = 0.9
    probs[0, 30, 11] = probs[0, 30, 13] = 0.6
    live = protocol.LiveFrame.decode(frame(cfg.rig, 3, t=12.5))
    pred = worker.pred_message(live, probs, 1.0, time.perf_counter())
    (point,) = pred.classes["corner"].keypoints
    assert point == pytest.approx((12.0, 30.0), abs=0.01)
    assert pred.classes["corner"].area == 3 and pred.classes["corner"].score == pytest.approx(0.9)
    assert (pred.seq, pred.t, pred.task) == (3, 12.5, "keypoints")


def test_infer_command_registers_its_flags(cfg: RigConfig, tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_command(parser.add_subparsers())
    args = parser.parse_args(["infer", "--model", "m.pt", "--threshold", "0.7"])
    assert asyncio.iscoroutinefunction(args.run) and args.model == Path("m.pt") and args.config is None
    settings = settings_from(args, cfg)
    assert (settings.name, settings.camera, settings.threshold, settings.quality) == ("cam0", "cam0", 0.7, True)
    with pytest.raises(SystemExit):
        parser.parse_args(["infer"])  # --model is required
    for bad in (["--name", "a/b"], ["--threshold", "1.5"], ["--camera", "x*"]):
        with pytest.raises(InferError):
            settings_from(parser.parse_args(["infer", "--model", "m", *bad]), cfg)
    with pytest.raises(InferError, match="no camera 'cam9'"):
        InferWorker(
            cfg,
            settings_from(parser.parse_args(["infer", "--model", "m", "--camera", "cam9"]), cfg),
            Predictor(const_model(1)),
        )


def test_importing_the_client_imports_no_torch() -> None:
    code = (
        "import sys, luvd_clients.infer; sys.exit(any(m == 'torch' or m.startswith('luvd.learn') for m in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO, check=False).returncode == 0


# -- on the bus ------------------------------------------------------------------------------


async def test_live_frames_become_predictions_with_their_timestamps(cfg: RigConfig) -> None:
    predictor = Predictor(const_model(1))
    async with daemon_side(cfg) as (bus, watch), infer_task(cfg, predictor):
        await started(watch)
        live = bus.publisher(protocol.live_key(cfg.rig, "cam0"))
        for seq in (1, 2, 3):  # one at a time: each is predicted
            live.put(frame(cfg.rig, seq, t=1000.0 + seq))
            await watch.until(lambda w, seq=seq: any(p.seq == seq for p in w.preds), f"the prediction of frame {seq}")
        await watch.until(watch.status_where(lambda s: s.frames_predicted == 3), "3 frames predicted")
    assert [(p.seq, p.t, p.skipped) for p in watch.preds] == [(1, 1001.0, 0), (2, 1002.0, 0), (3, 1003.0, 0)]
    pred = watch.preds[0]
    assert (pred.rig, pred.camera, pred.worker, pred.task, pred.threshold) == (cfg.rig, "cam0", "inf", "seg", 0.5)
    assert (pred.model, pred.model_hash, pred.shape) == ("const1", predictor.hash, (H, W))
    assert set(pred.classes) == set(CLASSES)
    for cls in pred.classes.values():
        assert cls.area == H * W and cls.mask().min() == 255 and cls.score > 0.99 and cls.keypoints == ()
    assert pred.t_pred > time.time() - 60 and pred.infer_ms > 0 and pred.total_ms >= pred.infer_ms
    status = watch.status
    assert status is not None and (status.frames_received, status.frames_skipped, status.malformed) == (3, 0, 0)
    assert (status.model, status.model_hash, status.camera, status.quality_n) == ("const1", predictor.hash, "cam0", 0)


class GatedPredictor(Predictor):
    """A real predictor that holds its first prediction until the test lets it go."""

    def __init__(self, model: Model) -> None:
        super().__init__(model)
        self.entered = threading.Event()
        self.gate = threading.Event()
        self._armed = False

    def arm(self) -> None:
        self._armed = True

    def predict(self, image_bgr: np.ndarray) -> np.ndarray:
        if self._armed:
            self._armed = False
            self.entered.set()
            self.gate.wait(HANG_S)
        return super().predict(image_bgr)


async def test_a_burst_while_predicting_skips_to_the_newest_frame(cfg: RigConfig) -> None:
    predictor = GatedPredictor(const_model(0))
    async with (
        daemon_side(cfg) as (bus, watch),
        infer_task(cfg, predictor, quality=False) as worker,
        subscription(bus, protocol.live_key(cfg.rig, "cam0")) as seen,
    ):
        await started(watch)
        predictor.arm()
        live = bus.publisher(protocol.live_key(cfg.rig, "cam0"))
        live.put(frame(cfg.rig, 0))
        assert await asyncio.to_thread(predictor.entered.wait, HANG_S), "the first frame was never predicted"
        for seq in range(1, 21):  # all of it while frame 0 is being predicted
            live.put(frame(cfg.rig, seq))
        for _ in range(21):
            await asyncio.wait_for(seen.get(), HANG_S)  # the burst is on the wire before the gate opens
        predictor.gate.set()
        await watch.until(lambda w: any(p.seq == 20 for p in w.preds), "the newest frame predicted")
        # The count follows the publication by a moment (it is counted once the thread is back).
        await watch.until(
            watch.status_where(lambda s: s.frames_predicted + s.frames_skipped == 21), "every frame counted"
        )
        status = worker.status()
    seqs = [p.seq for p in watch.preds]
    assert seqs[0] == 0 and seqs[-1] == 20 and seqs == sorted(seqs)
    assert len(seqs) < 21 / 2, seqs  # it skipped ahead instead of working through the burst
    assert sum(p.skipped for p in watch.preds) + len(seqs) == 21  # every frame predicted or said skipped
    assert (
        status.frames_received == 21
        and status.frames_skipped == 21 - len(seqs) == status.frames_received - status.frames_predicted
    )


async def test_pairs_and_their_labels_in_either_order_give_the_iou_of_the_deployed_model(cfg: RigConfig) -> None:
    predictor = Predictor(const_model(1))  # every pixel of every class
    async with daemon_side(cfg) as (bus, watch), infer_task(cfg, predictor):
        await started(watch)
        # Label first: it waits for its pair.
        await bus.put(protocol.label_key(cfg.rig, "arm-1", 7), label(cfg.rig, 7).encode())
        await watch.until(watch.status_where(lambda s: s.labels_received == 1), "the label received")
        await bus.put(protocol.pair_key(cfg.rig, "arm-1", 7), pair(cfg.rig, 7).encode())
        await watch.until(lambda w: len(w.quality) == 1, "the quality of pair 7")
        # Pair first: its masks wait for the label.
        await bus.put(protocol.pair_key(cfg.rig, "arm-1", 8), pair(cfg.rig, 8).encode())
        await watch.until(watch.status_where(lambda s: s.pairs_received == 2), "the pair received")
        await bus.put(protocol.label_key(cfg.rig, "arm-1", 8), label(cfg.rig, 8).encode())
        await watch.until(watch.status_where(lambda s: s.quality_n == 2), "two quality measurements in the status")
    cable = 100 / (H * W)
    assert [(q.seq, q.robot, q.pair_id) for q in watch.quality] == [
        (7, "arm-1", f"{7:032x}"),
        (8, "arm-1", f"{8:032x}"),
    ]
    for q in watch.quality:
        assert q.key == protocol.pred_quality_key(cfg.rig, "arm-1", q.seq)
        assert q.cameras["cam0"]["cable"] == pytest.approx(cable) and q.cameras["cam0"]["towel"] == 0.0
        assert q.miou == pytest.approx(cable / 2)
        assert (q.model_hash, q.threshold, q.threshold_hash, q.worker) == (predictor.hash, 0.5, "0" * 16, "inf")
    status = watch.status
    assert status is not None and status.quality_published == 2 and status.unmatched == 0 and status.failed == 0
    assert status.iou == {"cable": pytest.approx(cable), "towel": 0.0} and status.miou == pytest.approx(cable / 2)


async def test_malformed_frames_pairs_and_labels_are_counted_and_it_goes_on(cfg: RigConfig) -> None:
    async with daemon_side(cfg) as (bus, watch), infer_task(cfg, Predictor(const_model(1))):
        await started(watch)
        live = protocol.live_key(cfg.rig, "cam0")
        bad = [
            (live, b"\xc1 not msgpack"),
            (live, frame(cfg.rig, 1, camera="cam1")),  # another camera's frame on this key
            (live, frame(cfg.rig, 2)[:-10]),  # truncated
            (protocol.pair_key(cfg.rig, "arm-1", 1), b"junk"),
            (protocol.pair_key(cfg.rig, "arm-1", 2), pair(cfg.rig, 3).encode()),  # not its key
            (protocol.label_key(cfg.rig, "arm-1", 1), b"\x81\xa1v\x01"),
        ]
        for n, (key, payload) in enumerate(bad, 1):  # one at a time: a ring of one would drop some
            await bus.put(key, payload)
            await watch.until(watch.status_where(lambda s, n=n: s.malformed == n), f"{n} malformed")
        grey = np.full((H, W), 40000, np.uint16)  # 16-bit mono: predicted as BGR8
        await bus.put(live, frame(cfg.rig, 9, image=grey))
        await watch.until(lambda w: any(p.seq == 9 for p in w.preds), "a prediction after the bad ones")
    assert watch.status is not None and watch.status.failed == 0 and watch.status.state == "running"


async def test_luvd_infer_serves_a_model_file_and_stops_cleanly_on_sigterm(cfg: RigConfig, tmp_path: Path) -> None:
    config = write_rig(cfg, tmp_path / "rig.toml")
    const_model(1).save(tmp_path / "model.pt")
    main = (
        "import argparse, asyncio, sys; from clients import infer; p = argparse.ArgumentParser();"
        " infer.add_command(p.add_subparsers()); a = p.parse_args(sys.argv[1:]); sys.exit(asyncio.run(a.run(a)))"
    )
    async with daemon_side(cfg) as (bus, watch):
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-c",
            main,
            "infer",
            "--model",
            str(tmp_path / "model.pt"),
            "--config",
            str(config),
            "--name",
            "proc",
            "--status-period",
            str(PERIOD),
            cwd=REPO,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            stdout=asyncio.subprocess.DEVNULL,
            stderr=asyncio.subprocess.PIPE,
        )
        try:
            await watch.until(watch.status_where(lambda s: s.worker == "proc"), "the process's status", timeout=30.0)
            await bus.put(protocol.live_key(cfg.rig, "cam0"), frame(cfg.rig, 1, t=5.0))
            await watch.until(lambda w: any(p.seq == 1 and p.worker == "proc" for p in w.preds), "its prediction")
            proc.send_signal(signal.SIGTERM)
            _, err = await asyncio.wait_for(proc.communicate(), HANG_S)
            assert proc.returncode == 0, err.decode()
            await watch.until(watch.status_where(lambda s: s.state == "stopping"), "its last status")
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
    assert watch.preds[-1].model == "const1" and watch.preds[-1].t == 5.0
