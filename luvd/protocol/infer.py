"""Live inference (inference workers -> viewers, dashboards, storage): predictions, their quality, the worker's status."""

from __future__ import annotations

from typing import Annotated, Final, Literal, Self, get_args

import msgspec

from .codec import (
    ADDED,
    CameraName,
    Checked,
    ClassName,
    Codec,
    Count,
    Fraction,
    Message,
    NonEmpty,
    NonNegative,
    Point,
    Positive,
    ProtocolError,
    RigName,
    Seq,
    Shape2,
    WorkerName,
    worded,
)
from .images import WireImage
from .labels import MaskPart
from .names import pred_key, pred_quality_key
from .pairs import PairHeader
from .workers import WorkerStatus

#: The worker kind of live inference workers, in their token and status keys.
INFER_KIND: Final = "infer"
InferState = Literal["running", "stopping"]
INFER_STATES: Final = get_args(InferState)
#: What a model predicts: one mask per class, or one keypoint heatmap per class.
PredTask = Literal["seg", "keypoints"]
PRED_TASKS: Final = get_args(PredTask)
#: The most keypoints one class of one prediction may carry: a heatmap of
#: noise has thousands of peaks, and nobody downstream wants them.
MAX_PRED_KEYPOINTS: Final = 256
#: ``model`` names the model for humans; ``model_hash`` tells two models apart.
ModelName = Annotated[str, msgspec.Meta(min_length=1, max_length=256)]
ModelHash = Annotated[str, worded("{field} must be 16 lowercase hex digits, {got}", pattern=r"\A[0-9a-f]{16}\Z")]


class _PredClassWire(Checked, frozen=True, kw_only=True):
    mask: WireImage
    area: int
    score: float
    keypoints: Annotated[list[Point], msgspec.Meta(max_length=MAX_PRED_KEYPOINTS)]


class PredClass(MaskPart, frozen=True, kw_only=True, eq=False):
    """One class's prediction on one frame (see :class:`~luvd.protocol.labels.MaskPart`).

    The mask is the probability thresholded at the message's ``threshold``,
    so a viewer overlays it as it does a label's. ``score``, the highest
    probability anywhere in the frame, is a confidence that needs no mask
    decoding. ``keypoints`` are heatmap peaks, strongest first.
    """

    _Wire = _PredClassWire

    score: Fraction
    keypoints: Annotated[tuple[Point, ...], msgspec.Meta(max_length=MAX_PRED_KEYPOINTS)] = ()


class PredMessage(Message, frozen=True, kw_only=True, eq=False):
    """A model's prediction on one live frame, at :func:`~luvd.protocol.pred_key` ``(rig, camera)``.

    ``seq`` and ``t`` are the source :class:`~luvd.protocol.LiveFrame`'s, so
    a viewer lays the masks over the very frame they came from, and
    ``t_pred - t`` is the latency from exposure to prediction. ``skipped``
    counts this camera's frames since the previous prediction that were
    never predicted: the worker always takes the newest frame, and says how
    many it passed over. ``infer_ms`` is the network alone; ``total_ms``
    adds decoding the frame and encoding the masks. Every class of the
    model has an entry.
    """

    rig: RigName
    camera: CameraName
    seq: Seq
    t: NonNegative
    t_pred: NonNegative
    worker: WorkerName
    model: ModelName
    model_hash: ModelHash
    task: PredTask
    threshold: Fraction
    shape: Shape2
    classes: Annotated[dict[ClassName, PredClass], msgspec.Meta(min_length=1)]
    infer_ms: NonNegative
    total_ms: NonNegative
    skipped: Annotated[Count, ADDED] = 0

    def _check(self) -> None:
        for name, pred in self.classes.items():
            if pred.shape != self.shape:
                raise ProtocolError(f"class {name!r} has a {pred.shape} mask on a {self.shape} frame")
            if pred.keypoints and self.task != "keypoints":
                raise ProtocolError(f"class {name!r} has keypoints, but task {self.task!r} predicts none")

    @property
    def key(self) -> str:
        return pred_key(self.rig, self.camera)

    @property
    def latency_ms(self) -> float:
        """From the frame's exposure to this prediction (clocks of two hosts, if two)."""
        return (self.t_pred - self.t) * 1e3

    @classmethod
    def decode(cls, data: bytes) -> Self:
        return _PRED.decode(data)  # type: ignore[return-value]


class PredQuality(PairHeader, frozen=True, kw_only=True):
    """How well the deployed model agrees with the fresh UV labels of one pair.

    Published by an inference worker at :func:`~luvd.protocol.pred_quality_key`
    once it has both a pair and its :class:`~luvd.protocol.LabelMessage`
    (same ``pair_id``): it predicts on each camera's std image and compares
    the thresholded masks with the label's. ``cameras`` maps camera -> class
    -> IoU, for the classes both the model and the labels have; an IoU is
    ``None`` when neither mask has a pixel (nothing to agree on). ``miou``
    is the mean of the defined IoUs, ``None`` if there is none.
    ``threshold_hash`` is the label's, so a change of colour rules is told
    from a change of model.
    """

    worker: WorkerName
    model: ModelName
    model_hash: ModelHash
    threshold: Fraction
    threshold_hash: NonEmpty
    t: NonNegative
    infer_ms: NonNegative
    cameras: Annotated[dict[CameraName, dict[ClassName, Fraction | None]], msgspec.Meta(min_length=1)]
    miou: Fraction | None = None

    @property
    def key(self) -> str:
        return pred_quality_key(self.rig, self.robot, self.seq)

    @classmethod
    def decode(cls, data: bytes) -> Self:
        return _QUALITY.decode(data)  # type: ignore[return-value]


class InferStatus(WorkerStatus, frozen=True, kw_only=True):
    """An inference worker's periodic report, at :func:`~luvd.protocol.worker_status_key` with kind ``infer``.

    Counters run since the worker started. ``frames_received`` live frames
    reached it; each was predicted (``frames_predicted``), passed over for a
    newer one (``frames_skipped``: the ring held one frame, and a newer one
    took its place), ``malformed`` or ``failed``. ``unmatched`` counts pairs
    and labels that left the worker's small matching window without their
    partner (no labeller runs, or a label came very late). ``iou`` is the
    mean IoU per class over the last ``quality_n`` quality measurements (at
    most ``quality_window``), and ``miou`` their mean: the deployed model's
    running agreement with the UV labels.
    """

    state: InferState
    camera: CameraName
    model: ModelName
    model_hash: ModelHash
    task: PredTask
    threshold: Fraction
    frames_received: Count = 0
    frames_predicted: Count = 0
    frames_skipped: Count = 0
    pairs_received: Count = 0
    labels_received: Count = 0
    quality_published: Count = 0
    unmatched: Count = 0
    malformed: Count = 0
    failed: Count = 0
    quality_n: Count = 0
    last_infer_ms: NonNegative | None = None
    iou: dict[ClassName, Fraction | None] = {}
    miou: Fraction | None = None
    quality_window: Positive = 1

    @classmethod
    def decode(cls, data: bytes) -> Self:
        return _INFER.decode(data)  # type: ignore[return-value]


_PRED: Final = Codec(PredMessage, "prediction", "pred")
_QUALITY: Final = Codec(PredQuality, "prediction quality", "pred_quality")
_INFER: Final = Codec(InferStatus, "infer status", "infer_status")
