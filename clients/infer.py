"""Live inference: a trained model on the rig's live frames, and its agreement with fresh labels.

Run one per camera, beside the daemon or on a GPU-less box near it::

    luvd infer --model runs/cable.pt --config rig.toml --camera cam0

**Newest frame first.** The worker subscribes to ``luv/<rig>/live/<camera>``
through a ring channel of one frame: while it predicts, a newer frame
replaces the waiting one, so it never works through a backlog and a
prediction is at most about two inference times behind the camera. It
publishes a :class:`~luvd.protocol.PredMessage` at ``luv/<rig>/pred/<camera>``
per predicted frame, with the frame's own ``seq`` and ``t`` and the number
of frames it passed over.

**A live quality metric.** It also subscribes to pairs and labels. For each
new pair it predicts on every camera's std image and keeps the thresholded
masks (not the pair) until the labeller's :class:`~luvd.protocol.LabelMessage`
for the same ``pair_id`` arrives, before or after the pair; then it
publishes the IoU per class at ``luv/<rig>/pred/quality/<robot>/<seq>``
(:class:`~luvd.protocol.PredQuality`) and folds it into the running means of
its :class:`~luvd.protocol.InferStatus` at ``luv/<rig>/worker/infer/<name>/status``.
Only the last few unmatched pairs and labels are kept, so a rig without a
labeller costs a bounded amount of memory, and counts what it let go.

**Torch stays optional.** Importing this module imports neither torch nor
``luvd.learn``: ``luvd`` registers every command at start, and the daemon,
the labeller and the storage writer must run on a rig without torch. Only
loading a model (:meth:`Predictor.load`) does.

Malformed messages are logged and counted; the worker goes on. SIGTERM and
SIGINT let the prediction in flight finish, then the last status goes out.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import copy
import hashlib
import logging
import time
import warnings
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import zenoh

from luvd import protocol
from luvd.bus import Bus, Inbox, Message
from luvd.commands import Subcommands
from luvd.config import RigConfig, ZenohConfig, load_rig
from luvd.errors import LuvdError
from luvd.metrics import iou, mean
from luvd.runtime.tasks import cancel_all, run_until_signalled

from .worker import Worker, add_common_arguments, status_period

if TYPE_CHECKING:  # torch only where a model is loaded
    import torch

    from luvd.learn.model import Model

log = logging.getLogger(__name__)

KIND = protocol.INFER_KIND

#: Pairs and labels key by (robot, seq): the key they travel on.
PairRef = tuple[str, int]

DEFAULT_THRESHOLD = 0.5
DEFAULT_PENDING = 4
DEFAULT_QUALITY_WINDOW = 100
#: Input shapes whose traced network is kept: a camera streams one size, its pairs another at most.
TRACED_SHAPES = 4


class InferError(LuvdError):
    """The inference worker cannot run as asked (bad name, camera, threshold or model)."""


class PredictionFailed(LuvdError):
    """A well-formed frame or pair the model could not predict on; counted, and the worker goes on."""


# --------------------------------------------------------------------------
# The model, made fast for one frame at a time.


def model_hash(model: Model) -> str:
    """16 hex digits over the weights, classes and task: the same model file gives the same hash.

    Computed from the loaded tensors, not the file's bytes, so a model built
    in memory (tests, the bench) has one too, and re-saving a model does
    not change it.
    """
    h = hashlib.blake2b(digest_size=8)
    h.update(f"{model.task}/{','.join(model.classes)}/{sorted(model.arch.items())}".encode())
    for name, tensor in sorted(model.net.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().contiguous().cpu().numpy().tobytes())
    return h.hexdigest()


def fold_batch_norm(net: torch.nn.Module) -> torch.nn.Module:
    """A copy of ``net`` with every eval-mode BatchNorm folded into the convolution before it.

    A U-Net block is conv, BN, ReLU twice; folding takes a third of the
    layers out of every forward pass (about 10% on a 2-core CPU) and
    changes the outputs by float rounding only.
    """
    from torch import nn
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    folded = copy.deepcopy(net).eval()
    for module in folded.modules():
        if isinstance(module, nn.Sequential):
            for i in range(len(module) - 1):
                if isinstance(module[i], nn.Conv2d) and isinstance(module[i + 1], nn.BatchNorm2d):
                    conv, bn = module[i], module[i + 1]
                    assert isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d)
                    module[i] = fuse_conv_bn_eval(conv, bn)
                    module[i + 1] = nn.Identity()
    return folded


class Predictor:
    """One model's per-class probabilities for one BGR image, as fast as this CPU goes.

    :meth:`luvd.learn.model.Model.predict` is the reference; this runs the
    same preprocessing, padding and bf16 autocast, on a network with its
    batch norms folded and, with ``fast``, traced and frozen per input
    shape, which lets oneDNN fuse convolution and ReLU and keep the bf16
    weights instead of casting them per call (about 35 ms instead of 55 ms
    per 640x360 frame on 2 cores). Not thread-safe: the worker runs one
    prediction at a time.
    """

    def __init__(self, model: Model, *, name: str | None = None, fast: bool = True, bf16: bool = True) -> None:
        import torch

        from luvd.learn.model import bf16_supported

        self.model = model
        self.task: protocol.PredTask = model.task
        self.classes: list[str] = list(model.classes)
        self.name = name or str(model.card.get("name") or "model")
        self.hash = model_hash(model)
        self.fast = fast
        self.bf16 = bf16 and bf16_supported()
        self._torch = torch
        if fast:
            # The stubs of Module.to omit memory_format.
            self._net = fold_batch_norm(model.net).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        else:
            self._net = model.net.eval()
        self._multiple: int = model.net.multiple
        self._traced: OrderedDict[tuple[int, ...], Any] = OrderedDict()

    @classmethod
    def load(cls, path: Path, *, fast: bool = True) -> Predictor:
        """The model at ``path``, named by its card (or the file's stem)."""
        from luvd.learn.model import Model

        model = Model.load(Path(path))
        return cls(model, name=str(model.card.get("name") or Path(path).stem), fast=fast)

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        torch = self._torch
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            if not self.fast:
                return self._net(x)
            shape = tuple(x.shape)
            traced = self._traced.get(shape)
            if traced is None:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # TracerWarnings about a net with no shape-dependent branch
                    traced = torch.jit.freeze(torch.jit.trace(self._net, x, check_trace=False))
                self._traced[shape] = traced
                while len(self._traced) > TRACED_SHAPES:
                    self._traced.popitem(last=False)
            return traced(x)

    def warm_up(self, height: int, width: int) -> None:
        """Trace for frames of this size now: tracing takes a second or two, which the first frame should not wait."""
        self.predict(np.zeros((height, width, 3), np.uint8))

    def predict(self, image_bgr: np.ndarray) -> np.ndarray:
        """``C x H x W`` float32 probabilities in [0, 1] for one ``H x W x 3`` uint8 BGR image."""
        from torch.nn import functional as F

        from luvd.learn.model import to_input

        torch = self._torch
        with torch.inference_mode():
            x = to_input(image_bgr)
            h, w = x.shape[-2:]
            ph, pw = (-h) % self._multiple, (-w) % self._multiple
            if ph or pw:
                x = F.pad(x, (0, pw, 0, ph), mode="replicate").contiguous(memory_format=torch.channels_last)
            logits = self._forward(x)
            return torch.sigmoid(logits.float())[0, :, :h, :w].numpy()


def as_bgr8(image: np.ndarray) -> np.ndarray:
    """Any image the wire carries as the ``H x W x 3`` uint8 BGR a model takes."""
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.ndim == 2 or image.shape[2] == 1:
        return cv2.cvtColor(image.reshape(image.shape[:2]), cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def binary_masks(probs: np.ndarray, threshold: float) -> np.ndarray:
    """``C x H x W`` uint8 masks of 0 and 255: probability above ``threshold``."""
    return (probs > threshold).astype(np.uint8) * np.uint8(255)


# --------------------------------------------------------------------------
# Pairs and labels, waiting for each other.


@dataclass(slots=True)
class PairPrediction:
    """A pair's thresholded masks per camera and class: what its label is compared with."""

    pair_id: str
    masks: dict[str, np.ndarray]  # camera -> C x H x W uint8, in the model's class order
    infer_ms: float


class Matcher:
    """Pair predictions and labels by ``(robot, seq)``, each side waiting for the other.

    A label may arrive before its pair (the labeller is quicker than this
    worker's prediction) or after it. Each side holds at most ``limit``
    entries; the oldest one goes when a bound is hit and is counted in
    ``unmatched``. Entries match only on the same ``pair_id``: a daemon
    that restarted reuses keys, and a stale entry on a key is let go
    (counted) when a new one arrives. Pair ids already matched are
    remembered for a while, so a second label of one pair (two labellers
    around a crash) is not held for a pair that will not come again.
    """

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.preds: OrderedDict[PairRef, PairPrediction] = OrderedDict()
        self.labels: OrderedDict[PairRef, protocol.LabelMessage] = OrderedDict()
        self._matched: OrderedDict[str, None] = OrderedDict()
        self.unmatched = 0

    def _remember(self, pair_id: str) -> None:
        self._matched[pair_id] = None
        while len(self._matched) > 16 * self.limit:
            self._matched.popitem(last=False)

    def _hold(self, side: OrderedDict[PairRef, Any], ref: PairRef, item: Any) -> None:
        if side.pop(ref, None) is not None:
            self.unmatched += 1
        side[ref] = item
        while len(side) > self.limit:
            side.popitem(last=False)
            self.unmatched += 1

    def add_pred(self, ref: PairRef, pred: PairPrediction) -> protocol.LabelMessage | None:
        """Hold ``pred``; its label if that came first."""
        label = self.labels.get(ref)
        if label is not None and label.pair_id == pred.pair_id:
            del self.labels[ref]
            self._remember(pred.pair_id)
            return label
        if label is not None:  # a label of another pair on this key: stale now
            del self.labels[ref]
            self.unmatched += 1
        self._hold(self.preds, ref, pred)
        return None

    def add_label(self, ref: PairRef, label: protocol.LabelMessage) -> PairPrediction | None:
        """Hold ``label``; its pair's prediction if that came first."""
        if label.pair_id in self._matched:
            return None
        pred = self.preds.get(ref)
        if pred is not None and pred.pair_id == label.pair_id:
            del self.preds[ref]
            self._remember(label.pair_id)
            return pred
        if pred is not None:
            del self.preds[ref]
            self.unmatched += 1
        self._hold(self.labels, ref, label)
        return None


# --------------------------------------------------------------------------
# The worker.


@dataclass(frozen=True, slots=True)
class InferSettings:
    """How one inference worker runs."""

    name: str
    #: The camera whose live stream it follows.
    camera: str
    #: Probability above which a pixel is in a class's mask (and a heatmap peak a keypoint).
    threshold: float = DEFAULT_THRESHOLD
    #: Keypoint peaks at least this many pixels apart.
    min_distance: int = 3
    #: Unmatched pairs (their masks) and labels held, each side.
    pending: int = DEFAULT_PENDING
    #: Quality measurements the status's running means cover.
    quality_window: int = DEFAULT_QUALITY_WINDOW
    #: Seconds between status messages.
    status_period_s: float = 1.0
    #: Whether to predict on pairs and publish the quality metric at all.
    quality: bool = True

    def __post_init__(self) -> None:
        for kind, value in (("worker", self.name), ("camera", self.camera)):
            try:
                protocol.validate_name(kind, value)
            except LuvdError as exc:
                raise InferError(f"{kind} name: {exc}") from None
        if not 0.0 < self.threshold < 1.0:
            raise InferError(f"threshold must be between 0 and 1 (exclusive), got {self.threshold}")
        for key in ("min_distance", "pending", "quality_window"):
            if getattr(self, key) < 1:
                raise InferError(f"{key} must be at least 1, got {getattr(self, key)}")
        if not self.status_period_s > 0:
            raise InferError(f"status_period_s must be positive, got {self.status_period_s}")


@dataclass(slots=True)
class Counters:
    """What the worker did since it started; see :class:`~luvd.protocol.InferStatus`."""

    frames_got: int = 0  # taken out of the ring (the ring's own drops are added in the status)
    frames_predicted: int = 0
    pairs_received: int = 0
    labels_received: int = 0
    quality_published: int = 0
    malformed: int = 0
    failed: int = 0


@dataclass(slots=True)
class _Quality:
    """The last quality measurements, per class and overall."""

    window: int
    per_pair: deque[tuple[dict[str, float | None], float | None]] = field(default_factory=deque)

    def add(self, ious: dict[str, float | None], miou: float | None) -> None:
        self.per_pair.append((ious, miou))
        while len(self.per_pair) > self.window:
            self.per_pair.popleft()

    def means(self) -> tuple[dict[str, float | None], float | None]:
        classes: dict[str, list[float | None]] = {}
        for ious, _ in self.per_pair:
            for name, value in ious.items():
                classes.setdefault(name, []).append(value)
        return {name: mean(values) for name, values in classes.items()}, mean([m for _, m in self.per_pair])


class InferWorker(Worker[InferSettings]):
    """One live inference worker on one rig and camera; :meth:`run` serves until ``stop`` is set.

    On stop the prediction in flight finishes, and none starts after it.
    """

    kind = KIND
    error = InferError
    state: protocol.InferState

    def __init__(
        self, cfg: RigConfig, settings: InferSettings, predictor: Predictor, zenoh_cfg: ZenohConfig | None = None
    ) -> None:
        if settings.camera not in cfg.cameras:
            raise InferError(f"rig {cfg.rig!r} has no camera {settings.camera!r} (it has: {', '.join(cfg.cameras)})")
        super().__init__(cfg, settings, zenoh_cfg)
        self.camera = settings.camera
        self.predictor = predictor
        self.counters = Counters()
        self.matcher = Matcher(settings.pending)
        self.quality = _Quality(settings.quality_window)
        self._frames: Inbox[Message] | None = None
        self._last_seq: int | None = None
        self._last_infer_ms: float | None = None
        # One prediction at a time: two would share two cores and both be late.
        self._lock = asyncio.Lock()

    # -- lifecycle -----------------------------------------------------------

    async def run(self, stop: asyncio.Event) -> None:
        cam = self.cfg.cameras[self.camera]
        await asyncio.to_thread(self.predictor.warm_up, cam.height, cam.width)
        await super().run(stop)

    async def start(
        self, bus: Bus, stack: contextlib.AsyncExitStack, stop: asyncio.Event
    ) -> list[asyncio.Task[Any]] | None:
        preds = bus.publisher(
            protocol.pred_key(self.rig, self.camera), express=True, congestion=zenoh.CongestionControl.DROP
        )
        # A ring of one: whatever waits is the newest frame, never a backlog.
        self._frames = bus.subscribe(protocol.live_key(self.rig, self.camera), capacity=1, policy="ring")
        tasks = [asyncio.create_task(self._take_frames(self._frames, preds), name="live")]
        if self.settings.quality:
            labels = bus.subscribe(protocol.labels_selector(self.rig), capacity=64, policy="ring")
            # Pairs are megabytes: a short ring, and never "block" (the daemon must not wait for us).
            pairs = bus.subscribe(protocol.pairs_selector(self.rig), capacity=2, policy="ring")
            tasks += [
                asyncio.create_task(self._take_pairs(bus, pairs), name="pairs"),
                asyncio.create_task(self._take_labels(bus, labels), name="labels"),
            ]
        self.declare_token(bus)
        log.info(
            "infer %r on rig %r camera %r: model %s (%s, %s), threshold %g",
            self.name,
            self.rig,
            self.camera,
            self.predictor.name,
            self.predictor.hash,
            self.predictor.task,
            self.settings.threshold,
        )
        return tasks

    async def finish(self, tasks: list[asyncio.Task[Any]]) -> None:
        async with self._lock:  # the prediction in flight finishes; none starts after it
            await cancel_all(tasks)

    # -- live frames ---------------------------------------------------------

    async def _take_frames(self, inbox: Inbox[Message], out: zenoh.Publisher) -> None:
        async for message in inbox:
            self.counters.frames_got += 1
            async with self._lock:
                if self.state != "running":
                    return
                try:
                    await asyncio.to_thread(self.on_frame, message.payload.to_bytes(), out)
                except protocol.ProtocolError as exc:
                    self.counters.malformed += 1
                    log.warning("ignoring a malformed live frame: %s", exc)
                except PredictionFailed as exc:
                    self.counters.failed += 1
                    log.warning("%s", exc)
                else:
                    self.counters.frames_predicted += 1

    def on_frame(self, payload: bytes, out: zenoh.Publisher | None) -> protocol.PredMessage:
        """Decode, predict, encode and publish one live frame (in a worker thread); the prediction.

        Publishing from here saves the prediction a hop through the event
        loop. A frame that does not decode raises :class:`~luvd.protocol.ProtocolError`,
        one the model cannot take :class:`PredictionFailed`.
        """
        t0 = time.perf_counter()
        frame = protocol.LiveFrame.decode(payload)
        if (frame.rig, frame.camera) != (self.rig, self.camera):
            raise protocol.ProtocolError(f"frame of {frame.rig}/{frame.camera} on the key of {self.rig}/{self.camera}")
        try:
            t1 = time.perf_counter()
            probs = self.predictor.predict(as_bgr8(frame.image))
            infer_ms = (time.perf_counter() - t1) * 1e3
            pred = self.pred_message(frame, probs, infer_ms, t0)
            data = pred.encode()
        except (ValueError, RuntimeError, cv2.error, protocol.ProtocolError) as exc:
            raise PredictionFailed(f"live frame {frame.seq} could not be predicted: {exc}") from exc
        if out is not None:
            try:
                out.put(data)
            except zenoh.ZError as exc:  # the bus is closing
                log.debug("prediction %d not published: %s", frame.seq, exc)
        self._last_infer_ms = infer_ms
        return pred

    def pred_message(
        self, frame: protocol.LiveFrame, probs: np.ndarray, infer_ms: float, t0: float
    ) -> protocol.PredMessage:
        """The wire form of one frame's probabilities: masks, keypoints and scores per class."""
        skipped = 0
        if self._last_seq is not None and frame.seq > self._last_seq:
            skipped = frame.seq - self._last_seq - 1
        self._last_seq = frame.seq
        masks = binary_masks(probs, self.settings.threshold)
        classes = {}
        for i, name in enumerate(self.predictor.classes):
            keypoints: tuple[tuple[float, float], ...] = ()
            if self.predictor.task == "keypoints":
                from luvd.learn.heatmaps import peaks

                found = peaks(probs[i], threshold=self.settings.threshold, min_distance=self.settings.min_distance)
                keypoints = tuple(found[: protocol.MAX_PRED_KEYPOINTS])
            classes[name] = protocol.PredClass.from_mask(
                masks[i], score=float(probs[i].max(initial=0.0)), keypoints=keypoints
            )
        return protocol.PredMessage(
            rig=self.rig,
            camera=frame.camera,
            seq=frame.seq,
            t=frame.t,
            t_pred=time.time(),
            worker=self.name,
            model=self.predictor.name,
            model_hash=self.predictor.hash,
            task=self.predictor.task,
            threshold=self.settings.threshold,
            shape=(int(probs.shape[1]), int(probs.shape[2])),
            classes=classes,
            infer_ms=infer_ms,
            total_ms=(time.perf_counter() - t0) * 1e3,
            skipped=skipped,
        )

    # -- pairs and labels ----------------------------------------------------

    async def _take_pairs(self, bus: Bus, inbox: Inbox[Message]) -> None:
        async for message in inbox:
            self.counters.pairs_received += 1
            async with self._lock:
                if self.state != "running":
                    return
                try:
                    ref, prediction = await asyncio.to_thread(
                        self.predict_pair, message.key_expr, message.payload.to_bytes()
                    )
                except protocol.ProtocolError as exc:
                    self.counters.malformed += 1
                    log.warning("ignoring a malformed pair on %s: %s", message.key_expr, exc)
                    continue
                except PredictionFailed as exc:
                    self.counters.failed += 1
                    log.warning("%s", exc)
                    continue
            label = self.matcher.add_pred(ref, prediction)
            if label is not None:
                await self._publish_quality(bus, prediction, label)

    def predict_pair(self, key: str, payload: bytes) -> tuple[PairRef, PairPrediction]:
        """The thresholded masks of every camera's std image (in a worker thread)."""
        _, robot, seq = protocol.parse_pair_key(key)
        pair = protocol.PairMessage.decode(payload)
        if (pair.rig, pair.robot, pair.seq) != (self.rig, robot, seq):
            raise protocol.ProtocolError(f"pair {pair.rig}/{pair.robot}/{pair.seq} on the key {key}")
        try:
            t0 = time.perf_counter()
            masks = {}
            for name, shot in pair.cameras.items():
                std = shot.std if isinstance(shot.std, np.ndarray) else shot.std.decode()
                masks[name] = binary_masks(self.predictor.predict(as_bgr8(std)), self.settings.threshold)
            infer_ms = (time.perf_counter() - t0) * 1e3
        except (ValueError, RuntimeError, cv2.error, protocol.ProtocolError) as exc:
            raise PredictionFailed(f"pair {robot}/{seq} could not be predicted: {exc}") from exc
        return (robot, seq), PairPrediction(pair.pair_id, masks, infer_ms)

    async def _take_labels(self, bus: Bus, inbox: Inbox[Message]) -> None:
        async for message in inbox:
            self.counters.labels_received += 1
            try:
                label = protocol.LabelMessage.decode(message.payload.to_bytes())
                if label.rig != self.rig:
                    raise protocol.ProtocolError(f"a label of rig {label.rig!r} on {message.key_expr}")
            except protocol.ProtocolError as exc:
                self.counters.malformed += 1
                log.warning("ignoring a malformed label on %s: %s", message.key_expr, exc)
                continue
            prediction = self.matcher.add_label((label.robot, label.seq), label)
            if prediction is not None:
                await self._publish_quality(bus, prediction, label)

    def quality_of(self, prediction: PairPrediction, label: protocol.LabelMessage) -> protocol.PredQuality:
        """IoU per camera and class, for the classes both the model and the label have."""
        cameras: dict[str, dict[str, float | None]] = {}
        for cam, masks in prediction.masks.items():
            labels = label.cameras.get(cam)
            if labels is None:
                continue
            if labels.shape != masks.shape[1:]:
                raise protocol.ProtocolError(
                    f"camera {cam}: labels are {labels.shape}, its std image {masks.shape[1:]}"
                )
            cameras[cam] = {
                name: iou(masks[i], labels.classes[name].mask())
                for i, name in enumerate(self.predictor.classes)
                if name in labels.classes
            }
        if not cameras:
            raise protocol.ProtocolError(f"the label of pair {label.robot}/{label.seq} has none of its cameras")
        return protocol.PredQuality(
            pair_id=label.pair_id,
            seq=label.seq,
            rig=self.rig,
            robot=label.robot,
            worker=self.name,
            model=self.predictor.name,
            model_hash=self.predictor.hash,
            threshold=self.settings.threshold,
            threshold_hash=label.threshold_hash,
            t=time.time(),
            infer_ms=prediction.infer_ms,
            cameras=cameras,
            miou=mean([v for ious in cameras.values() for v in ious.values()]),
        )

    async def _publish_quality(self, bus: Bus, prediction: PairPrediction, label: protocol.LabelMessage) -> None:
        try:
            quality = await asyncio.to_thread(self.quality_of, prediction, label)
        except protocol.ProtocolError as exc:
            self.counters.failed += 1
            log.warning("no quality for pair %s/%d: %s", label.robot, label.seq, exc)
            return
        per_class: dict[str, list[float | None]] = {}
        for ious in quality.cameras.values():
            for name, value in ious.items():
                per_class.setdefault(name, []).append(value)
        self.quality.add({name: mean(values) for name, values in per_class.items()}, quality.miou)
        # Small and wanted: BLOCK, like labels.
        await bus.put(quality.key, quality.encode(), congestion_control=zenoh.CongestionControl.BLOCK)
        self.counters.quality_published += 1

    # -- status --------------------------------------------------------------

    def status(self) -> protocol.InferStatus:
        c = self.counters
        skipped = self._frames.dropped if self._frames is not None else 0
        ious, miou = self.quality.means()
        return protocol.InferStatus(
            **self.status_head(),
            camera=self.camera,
            model=self.predictor.name,
            model_hash=self.predictor.hash,
            task=self.predictor.task,
            threshold=self.settings.threshold,
            frames_received=c.frames_got + skipped,
            frames_predicted=c.frames_predicted,
            frames_skipped=skipped,
            pairs_received=c.pairs_received,
            labels_received=c.labels_received,
            quality_published=c.quality_published,
            unmatched=self.matcher.unmatched,
            malformed=c.malformed,
            failed=c.failed,
            last_infer_ms=self._last_infer_ms,
            iou=ious,
            miou=miou,
            quality_n=len(self.quality.per_pair),
            quality_window=self.quality.window,
        )


# --------------------------------------------------------------------------
# Command line.


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", type=Path, required=True, help="model file from 'luvd train'")
    add_common_arguments(p, name_default="the camera's")
    p.add_argument("--camera", default=None, help="the camera whose live stream to follow (default: the rig's first)")
    p.add_argument(
        "--threshold",
        type=float,
        default=DEFAULT_THRESHOLD,
        help=f"probability above which a pixel is in a mask (default {DEFAULT_THRESHOLD:g}, where"
        " a seg model's per-class cuts, chosen on its validation split, already sit)",
    )
    p.add_argument("--no-quality", action="store_true", help="do not predict on pairs nor compare with their labels")


def add_command(sub: Subcommands) -> None:
    """Register ``luvd infer``."""
    p = sub.add_parser("infer", help="run a trained model on a camera's live frames, and score it against fresh labels")
    add_arguments(p)
    p.set_defaults(run=run)


def settings_from(args: argparse.Namespace, cfg: RigConfig) -> InferSettings:
    camera = args.camera or next(iter(cfg.cameras), None)
    if camera is None:
        raise InferError(f"rig {cfg.rig!r} has no camera")
    return InferSettings(
        name=args.name or camera,
        camera=camera,
        threshold=args.threshold,
        status_period_s=status_period(args, cfg),
        quality=not args.no_quality,
    )


async def run(args: argparse.Namespace) -> int:
    """``luvd infer``: serve until SIGTERM or SIGINT."""
    cfg = load_rig(args.config)
    settings = settings_from(args, cfg)
    try:
        predictor = await asyncio.to_thread(Predictor.load, args.model)
    except ImportError as exc:
        raise InferError(
            f"luvd infer needs torch: install the 'train' extra (pip install 'luvd[train]') ({exc})"
        ) from None
    await run_until_signalled(InferWorker(cfg, settings, predictor).run)
    return 0
