"""Pairs: round trips, one encoding per shot, lenient about unknown fields and strict about known ones."""

from __future__ import annotations

from typing import Any

import msgpack
import msgspec
import numpy as np
import pytest

from luvd.protocol import (
    PairMessage,
    ProtocolError,
)
from tests.protocol.helpers import assert_pairs_equal, make_live, make_pair, make_shot, pack


@pytest.mark.parametrize("enc", ["raw", "png"])
def test_pair_round_trip(enc: str) -> None:
    pair = make_pair()
    data = pair.encode(enc)
    back = PairMessage.decode(data)
    assert_pairs_equal(pair, back)
    assert back.key == "luv/lab/pair/arm-1/42"
    assert msgpack.unpackb(data)["cameras"]["cam0"]["std"]["enc"] == enc


def test_pair_with_a_different_image_does_not_compare_equal() -> None:
    pair = make_pair()
    other = PairMessage.decode(pair.encode())
    other.cameras["cam0"].uv[1] = other.cameras["cam0"].uv[1] + 1
    with pytest.raises(AssertionError):
        assert_pairs_equal(pair, other)


def test_coalesced_pairs_encode_each_shot_once(monkeypatch: pytest.MonkeyPatch) -> None:
    from luvd.protocol import images as image_module

    calls: list[str] = []
    real = image_module.encode_image

    def counting(array: np.ndarray, enc: str) -> dict[str, Any]:
        calls.append(enc)
        return real(array, enc)

    monkeypatch.setattr(image_module, "encode_image", counting)
    pair = make_pair()
    twin = PairMessage(
        **{
            **{
                k: getattr(pair, k)
                for k in ("pair_id", "seq", "rig", "request_id", "t_request", "t_published", "lights", "cameras")
            },
            "robot": "arm-2",
        }
    )
    images = sum(1 + len(shot.uv) + (shot.uv_fused is not None) for shot in pair.cameras.values())
    first = pair.encode("png")
    twin.encode("png")
    assert calls == ["png"] * images
    pair.encode("raw")
    assert calls.count("raw") == images
    assert pair.encode("png") == first


def test_messages_with_images_compare_by_identity() -> None:
    pair = make_pair()
    assert pair == pair and pair != make_pair()  # noqa: PLR0124 - reflexivity is what is tested
    assert pair != msgspec.structs.replace(pair)  # same fields, another message
    assert make_shot() != make_shot()
    assert make_live() != make_live()  # a field-wise == would raise on the arrays


def test_pair_decoder_ignores_unknown_fields_but_not_unknown_v() -> None:
    pair = make_pair()
    wire = pair.to_map()
    wire["future"] = [1, 2]
    wire["cameras"]["cam0"]["exposure_unit"] = "us"
    wire["cameras"]["cam0"]["verify"]["hue"] = 0.1
    wire["lights"]["uv"]["watts"] = 30
    assert_pairs_equal(pair, PairMessage.decode(pack(wire)))
    wire["v"] = 2
    with pytest.raises(ProtocolError, match="v=2"):
        PairMessage.decode(pack(wire))


def test_pair_optional_fields_may_be_absent() -> None:
    wire = make_pair().to_map()
    del (
        wire["meta"],
        wire["coalesced_with"],
        wire["cameras"]["cam0"]["uv_fused"],
        wire["cameras"]["cam0"]["white_balance_k"],
    )
    back = PairMessage.decode(pack(wire))
    assert back.meta == {} and back.coalesced_with == [] and back.cameras["cam0"].uv_fused is None


def mutate_pair(change: Any) -> bytes:
    wire = make_pair().to_map()
    change(wire)
    return pack(wire)


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (lambda w: w.pop("pair_id"), "pair_id"),
        (lambda w: w.update(seq=-1), "seq"),
        (lambda w: w.update(rig="a/b"), "rig"),
        (lambda w: w.update(cameras={}), "cameras"),
        (lambda w: w["cameras"].update({"c*": w["cameras"]["cam0"]}), "camera"),
        (lambda w: w["lights"]["uv"].update(role="infrared"), "role"),
        (lambda w: w["cameras"]["cam0"]["t_uv"].pop(), "t_uv"),
        (lambda w: w["cameras"]["cam0"]["uv"].clear(), "uv"),
        (lambda w: w["cameras"]["cam0"]["verify"].pop("motion"), "motion"),
        (lambda w: w["cameras"]["cam0"].update(t_std="now"), "t_std"),
        (lambda w: w["cameras"]["cam0"]["std"].update(shape=[1, 1, 3]), "std"),
        (lambda w: w.update(meta={"t": msgpack.ExtType(1, b"")}), "meta"),
    ],
)
def test_bad_pairs_raise_protocol_error(change: Any, fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        PairMessage.decode(mutate_pair(change))
