"""Live inference (inference workers -> viewers, dashboards, storage): predictions, their quality, the worker's status."""

from __future__ import annotations

from typing import Annotated, Final, Literal, get_args

import msgspec

from luvd.protocol import codec
from luvd.protocol.images import WireImage
from luvd.protocol.labels import MaskPart, MaskWire
from luvd.protocol.names import pred_key, pred_quality_key
from luvd.protocol.pairs import PairHeader
from luvd.protocol.workers import WorkerStatus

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


class _PredClassWire(MaskWire, kw_only=True):
    mask: WireImage
    area: codec.Count
    score: codec.Fraction
    keypoints: Annotated[list[codec.Point], msgspec.Meta(max_length=MAX_PRED_KEYPOINTS)]


class PredClass(MaskPart, frozen=True, kw_only=True, eq=False):
    """One class on one frame: the probability thresholded into a mask (overlaid as a label's is), and its peaks.

    ``score``, the highest probability anywhere in the frame, is a confidence that needs no mask decoding.
    """

    _Wire = _PredClassWire

    score: codec.Fraction
    keypoints: Annotated[tuple[codec.Point, ...], msgspec.Meta(max_length=MAX_PRED_KEYPOINTS)] = ()


class PredMessage(codec.Message, frozen=True, kw_only=True, eq=False):
    """A model's prediction on one live frame, at :func:`~luvd.protocol.pred_key` (see docs/protocol.md, Prediction).

    ``seq`` and ``t`` are the frame's, so a viewer lays the masks over the
    very frame they came from; ``skipped`` counts the frames passed over for
    a newer one since the previous prediction.
    """

    rig: codec.RigName
    camera: codec.CameraName
    seq: codec.Seq
    t: codec.NonNegative
    t_pred: codec.NonNegative
    worker: codec.WorkerName
    model: ModelName
    model_hash: codec.ModelHash
    task: PredTask
    threshold: codec.Fraction
    shape: codec.Shape2
    classes: Annotated[dict[codec.ClassName, PredClass], msgspec.Meta(min_length=1)]
    infer_ms: codec.NonNegative
    total_ms: codec.NonNegative
    skipped: Annotated[codec.Count, codec.ADDED] = 0

    def _check(self) -> None:
        for name, pred in self.classes.items():
            if pred.shape != self.shape:
                raise codec.ProtocolError(f"class {name!r} has a {pred.shape} mask on a {self.shape} frame")
            if pred.keypoints and self.task != "keypoints":
                raise codec.ProtocolError(f"class {name!r} has keypoints, but task {self.task!r} predicts none")

    @property
    def key(self) -> str:
        return pred_key(self.rig, self.camera)

    @property
    def latency_ms(self) -> float:
        """From the frame's exposure to this prediction (clocks of two hosts, if two)."""
        return (self.t_pred - self.t) * 1e3


class PredQuality(PairHeader, frozen=True, kw_only=True):
    """How well the deployed model agrees with the fresh UV labels of one pair (docs/protocol.md, Prediction quality).

    ``cameras`` maps camera -> class -> IoU, ``None`` where neither mask has
    a pixel (nothing to agree on); ``threshold_hash`` is the label's, so a
    change of colour rules is told from a change of model.
    """

    worker: codec.WorkerName
    model: ModelName
    model_hash: codec.ModelHash
    threshold: codec.Fraction
    threshold_hash: codec.NonEmpty
    t: codec.NonNegative
    infer_ms: codec.NonNegative
    cameras: Annotated[dict[codec.CameraName, dict[codec.ClassName, codec.Fraction | None]], msgspec.Meta(min_length=1)]
    miou: codec.Fraction | None = None

    @property
    def key(self) -> str:
        return pred_quality_key(self.rig, self.robot, self.seq)


class InferStatus(WorkerStatus, frozen=True, kw_only=True):
    """An inference worker's periodic report; counters run since it started (docs/protocol.md, Inference status).

    ``iou`` is the mean IoU per class over the last ``quality_n`` quality
    measurements: the deployed model's running agreement with the UV labels.
    """

    state: InferState
    camera: codec.CameraName
    model: ModelName
    model_hash: codec.ModelHash
    task: PredTask
    threshold: codec.Fraction
    frames_received: codec.Count = 0
    frames_predicted: codec.Count = 0
    frames_skipped: codec.Count = 0
    pairs_received: codec.Count = 0
    labels_received: codec.Count = 0
    quality_published: codec.Count = 0
    unmatched: codec.Count = 0
    malformed: codec.Count = 0
    failed: codec.Count = 0
    quality_n: codec.Count = 0
    last_infer_ms: codec.NonNegative | None = None
    iou: dict[codec.ClassName, codec.Fraction | None] = {}
    miou: codec.Fraction | None = None
    quality_window: codec.Positive = 1


_PRED: Final = codec.Codec(PredMessage, "prediction", "pred")
_QUALITY: Final = codec.Codec(PredQuality, "prediction quality", "pred_quality")
_INFER: Final = codec.Codec(InferStatus, "infer status", "infer_status")
