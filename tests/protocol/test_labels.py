"""Labels: masks kept exact and checked by header, and the reasons a bad label gets."""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from luvd.protocol import (
    CameraLabels,
    ClassLabels,
    LabellerStatus,
    LabelMessage,
    ProtocolError,
    encode_image,
)
from tests.protocol.helpers import assert_labels_equal, examples, make_label, make_mask, msgpack_values, pack


def test_label_round_trip_keeps_masks_exact() -> None:
    label = make_label()
    back = LabelMessage.decode(label.encode())
    assert_labels_equal(label, back)
    assert back.key == "luv/lab/label/arm-1/42"
    assert np.array_equal(back.cameras["cam0"].classes["cable"].mask(), make_mask())
    assert not back.cameras["cam1"].classes["cable"].mask().any()
    wire = msgpack.unpackb(label.encode())
    mask = wire["cameras"]["cam0"]["classes"]["cable"]["mask"]
    assert (mask["enc"], mask["shape"], mask["dtype"]) == ("png", [24, 32], "uint8")
    assert mask["data"].startswith(b"\x89PNG\r\n\x1a\n")
    assert wire["cameras"]["cam0"]["classes"]["towel_corner"]["keypoints"] == [[8.5, 5.5], [25.0, 17.0]]
    assert wire["cameras"]["cam1"]["classes"]["cable"]["bbox"] is None


def test_label_decoder_ignores_unknown_fields_but_not_unknown_v() -> None:
    wire = make_label().to_map()
    wire["gpu"] = "none"
    wire["cameras"]["cam0"]["exposures_used"] = [0, 1]
    wire["cameras"]["cam0"]["classes"]["cable"]["length_px"] = 120.5
    assert_labels_equal(make_label(), LabelMessage.decode(pack(wire)))
    with pytest.raises(ProtocolError, match="v=2"):
        LabelMessage.decode(pack(wire | {"v": 2}))


def mutate_label(change: Any) -> bytes:
    wire = make_label().to_map()
    change(wire)
    return pack(wire)


def cable(w: dict[str, Any]) -> dict[str, Any]:
    return w["cameras"]["cam0"]["classes"]["cable"]


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda w: w.pop("pair_id"), "pair_id"),
        (lambda w: w.update(seq=True), "seq"),
        (lambda w: w.update(worker="w/1"), "worker"),
        (lambda w: w.update(hdr="median"), "hdr"),
        (lambda w: w.update(threshold_hash=""), "threshold_hash"),
        (lambda w: w.update(label_ms="fast"), "label_ms"),
        (lambda w: w.update(cameras={}), "cameras"),
        (lambda w: w["cameras"].update({"c*": w["cameras"]["cam0"]}), "camera"),
        (lambda w: w["cameras"]["cam0"]["classes"].update({"a b": cable(w)}), "class"),
        (lambda w: w["cameras"]["cam0"].update(shape=[24]), "shape"),
        (lambda w: w["cameras"]["cam0"].update(shape=[12, 32]), "mask on a"),
        (lambda w: cable(w).update(kind="polygon"), "kind"),
        (lambda w: cable(w)["mask"].update(enc="raw"), "png"),
        (lambda w: cable(w)["mask"].update(dtype="uint16"), "uint8"),
        (lambda w: cable(w)["mask"].update(shape=[24, 31]), "PNG is 24 x 32"),
        (lambda w: cable(w)["mask"].update(data=b"\x89PNG junk"), "not a PNG"),
        (lambda w: cable(w)["mask"].update(data="png"), "bin"),
        (
            lambda w: cable(w)["mask"].update(data=encode_image(np.zeros((24, 32, 3), np.uint8), "png")["data"]),
            "greyscale",
        ),
        (lambda w: cable(w).update(area=-1), "area"),
        (lambda w: cable(w).update(area=24 * 32 + 1), "area"),
        (lambda w: cable(w).update(area=1.0), "area"),
        (lambda w: cable(w).update(bbox=None), "bbox"),
        (lambda w: cable(w).update(bbox=[4, 3, 27]), "bbox"),
        (lambda w: cable(w).update(bbox=[30, 3, 27, 17]), "within"),
        (lambda w: cable(w).update(bbox=[4, 3, 0, 17]), "within"),
        (lambda w: cable(w).update(keypoints=[[1.0, 2.0]]), "empty for a class of kind 'mask'"),
        (lambda w: w["cameras"]["cam0"]["classes"]["towel_corner"].update(keypoints=[[1.0]]), "keypoints"),
        (lambda w: w["cameras"]["cam0"]["classes"]["towel_corner"].update(keypoints=[[99.0, 1.0]]), "keypoints"),
        (lambda w: cable(w).update(contrast=float("nan")), "contrast"),
        (lambda w: cable(w).update(saturated=1.5), "saturated"),
        (lambda w: cable(w).update(count_ok=1), "count_ok"),
        (lambda w: cable(w).pop("keypoints"), "keypoints"),
    ],
)
def test_bad_labels_raise_protocol_error(change: Any, fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        LabelMessage.decode(mutate_label(change))


def test_label_area_zero_needs_no_box_and_a_box_needs_area() -> None:
    with pytest.raises(ProtocolError, match="nil when 'area' is 0"):
        ClassLabels.from_mask(make_mask(), kind="mask", area=0, bbox=(4, 3, 27, 17))


def test_a_mask_with_other_values_is_refused_when_decompressed() -> None:
    grey = make_mask()
    grey[0, 0] = 128
    labels = ClassLabels.from_mask(grey, kind="mask", area=116, bbox=(0, 0, 31, 20))
    back = LabelMessage.decode(
        make_label(cameras={"cam0": CameraLabels(shape=(24, 32), classes={"c": labels})}).encode()
    )
    with pytest.raises(ProtocolError, match="only 0 and 255"):
        back.cameras["cam0"].classes["c"].mask()


def test_from_mask_refuses_what_is_not_a_mask() -> None:
    for bad in [np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint16), [[0, 255]]]:
        with pytest.raises(ProtocolError, match="2-D uint8"):
            ClassLabels.from_mask(bad, kind="mask", area=0, bbox=None)  # type: ignore[arg-type]


@settings(max_examples=examples(200), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.binary(max_size=200)
    | msgpack_values.map(pack)
    | msgpack_values.map(lambda v: pack({"v": 1, "cameras": {"c": v}}))
)
def test_label_decoders_raise_only_protocol_error(data: bytes) -> None:
    for decoder in (LabelMessage.decode, LabellerStatus.decode):
        try:
            decoder(data)
        except ProtocolError:
            pass
