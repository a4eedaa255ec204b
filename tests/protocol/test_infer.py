"""Live inference: predictions, their quality and the worker's status."""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from luvd.protocol import (
    InferStatus,
    PredMessage,
    PredQuality,
    ProtocolError,
    encode_image,
)
from tests.protocol.helpers import (
    assert_preds_equal,
    examples,
    make_infer_status,
    make_mask,
    make_pred,
    make_quality,
    msgpack_values,
    pack,
)


def test_pred_round_trip_keeps_masks_exact() -> None:
    pred = make_pred()
    back = PredMessage.decode(pred.encode())
    assert_preds_equal(pred, back)
    assert back.key == "luv/lab/pred/cam0" and back.latency_ms == pytest.approx(50.0)
    assert back.classes["cable"].area == 115 and np.array_equal(back.classes["cable"].mask(), make_mask())
    wire = msgpack.unpackb(pred.encode())
    mask = wire["classes"]["cable"]["mask"]
    assert (mask["enc"], mask["shape"], mask["dtype"]) == ("png", [24, 32], "uint8")
    assert wire["classes"]["corner"]["keypoints"] == [[8.5, 5.5], [31.0, 0.0]] and wire["t"] == 1_700_000_000.25


def test_pred_decoder_ignores_unknown_fields_but_not_unknown_v() -> None:
    wire = make_pred().to_map()
    wire["gpu"] = "none"
    wire["classes"]["cable"]["logit_mean"] = 1.5
    del wire["skipped"]  # optional: 0 when absent
    assert_preds_equal(make_pred(skipped=0), PredMessage.decode(pack(wire)))
    with pytest.raises(ProtocolError, match="v=2"):
        PredMessage.decode(pack(wire | {"v": 2}))


def mutate_pred(change: Any) -> bytes:
    wire = make_pred().to_map()
    change(wire)
    return pack(wire)


def pcable(w: dict[str, Any]) -> dict[str, Any]:
    return w["classes"]["cable"]


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda w: w.pop("t"), "'pred.t' is missing"),
        (lambda w: w.update(seq=-1), "seq"),
        (lambda w: w.update(seq=1.0), "seq"),
        (lambda w: w.update(camera="c/0"), "camera"),
        (lambda w: w.update(worker="*"), "worker"),
        (lambda w: w.update(model=""), "model"),
        (lambda w: w.update(model_hash="0123"), "model_hash"),
        (lambda w: w.update(task="detect"), "task"),
        (lambda w: w.update(threshold=1.5), "threshold"),
        (lambda w: w.update(t=float("inf")), "'pred.t'"),
        (lambda w: w.update(shape=[24]), "shape"),
        (lambda w: w.update(shape=[12, 32]), "mask on a"),
        (lambda w: w.update(classes={}), "at least one entry"),
        (lambda w: w["classes"].update({"a b": pcable(w)}), "class"),
        (lambda w: w.update(infer_ms=-1.0), "infer_ms"),
        (lambda w: w.update(skipped=-1), "skipped"),
        (lambda w: w.update(task="seg"), "predicts none"),
        (lambda w: pcable(w)["mask"].update(enc="raw"), "png"),
        (lambda w: pcable(w)["mask"].update(dtype="uint16"), "uint8"),
        (lambda w: pcable(w)["mask"].update(shape=[24, 31]), "PNG is 24 x 32"),
        (lambda w: pcable(w)["mask"].update(data=b"\x89PNG junk"), "not a PNG"),
        (
            lambda w: pcable(w)["mask"].update(data=encode_image(np.zeros((24, 32, 3), np.uint8), "png")["data"]),
            "greyscale",
        ),
        (lambda w: pcable(w).update(area=24 * 32 + 1), "area"),
        (lambda w: pcable(w).update(area=True), "area"),
        (lambda w: pcable(w).update(score=1.01), "score"),
        (lambda w: pcable(w).update(score=None), "score"),
        (lambda w: pcable(w).update(keypoints=[[1.0]]), "keypoints"),
        (lambda w: pcable(w).update(keypoints=[[99.0, 1.0]]), "keypoints"),
        (lambda w: pcable(w).update(keypoints=[[1.0, 1.0]] * 257), "at most 256"),
        (lambda w: pcable(w).pop("keypoints"), "keypoints"),
    ],
)
def test_bad_preds_raise_protocol_error(change: Any, fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        PredMessage.decode(mutate_pred(change))


@pytest.mark.parametrize("miou", [0.65625, None])
def test_pred_quality_round_trip(miou: float | None) -> None:
    quality = make_quality(miou=miou)
    assert PredQuality.decode(quality.encode()) == quality
    assert quality.key == "luv/lab/pred/quality/arm-1/42"


def test_pred_quality_ignores_unknown_fields_rejects_bad_ones() -> None:
    wire = make_quality().to_map()
    wire["dice"] = {"cam0": {}}
    assert PredQuality.decode(pack(wire)) == make_quality()
    for change, fragment in [
        ({"v": 9}, "v=9"),
        ({"pair_id": "XYZ"}, "pair_id"),
        ({"seq": True}, "seq"),
        ({"robot": "a/b"}, "robot"),
        ({"model_hash": "G" * 16}, "model_hash"),
        ({"threshold_hash": ""}, "threshold_hash"),
        ({"cameras": {}}, "cameras"),
        ({"cameras": {"c*": {}}}, "camera"),
        ({"cameras": {"cam0": {"cable": 1.5}}}, "cable"),
        ({"cameras": {"cam0": {"cable": "high"}}}, "cable"),
        ({"cameras": {"cam0": {"a b": 0.5}}}, "class"),
        ({"cameras": {"cam0": [0.5]}}, "map"),
        ({"miou": -0.1}, "miou"),
    ]:
        with pytest.raises(ProtocolError, match=fragment):
            PredQuality.decode(pack(wire | change))


@pytest.mark.parametrize(("last", "miou"), [(35.5, 0.75), (None, None)])
def test_infer_status_round_trip(last: float | None, miou: float | None) -> None:
    status = make_infer_status(last_infer_ms=last, miou=miou)
    assert InferStatus.decode(status.encode()) == status


def test_infer_status_ignores_unknown_fields_rejects_bad_ones() -> None:
    wire = make_infer_status().to_map()
    wire["gpu_mem"] = 0
    assert InferStatus.decode(pack(wire)) == make_infer_status()
    for change, fragment in [
        ({"state": "idle"}, "state"),
        ({"v": 9}, "v=9"),
        ({"frames_skipped": -1}, "frames_skipped"),
        ({"malformed": 1.0}, "malformed"),
        ({"quality_window": 0}, "quality_window"),
        ({"camera": "*"}, "camera"),
        ({"task": "detect"}, "task"),
        ({"iou": {"cable": 2.0}}, "cable"),
        ({"iou": [1]}, "iou"),
        ({"miou": "x"}, "miou"),
    ]:
        with pytest.raises(ProtocolError, match=fragment):
            InferStatus.decode(pack(wire | change))


@settings(max_examples=examples(200), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.binary(max_size=200)
    | msgpack_values.map(pack)
    | msgpack_values.map(lambda v: pack({"v": 1, "classes": {"c": v}}))
    | msgpack_values.map(lambda v: pack({"v": 1, "cameras": {"c": v}, "iou": v}))
)
def test_inference_decoders_raise_only_protocol_error(data: bytes) -> None:
    for decoder in (PredMessage.decode, PredQuality.decode, InferStatus.decode):
        try:
            decoder(data)
        except ProtocolError:
            pass
