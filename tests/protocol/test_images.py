"""Images: raw and PNG round trips, every check before pixels are touched, PNGs kept compressed."""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from luvd.protocol import (
    EncodedImage,
    PairMessage,
    ProtocolError,
    decode_image,
    encode_image,
)
from tests.protocol.helpers import assert_pairs_equal, make_pair, pack, random_image


@pytest.mark.parametrize("enc", ["raw", "png"])
@pytest.mark.parametrize(
    ("shape", "dtype"),
    [
        ((36, 64, 3), np.uint8),
        ((36, 64), np.uint8),
        ((36, 64, 1), np.uint8),
        ((36, 64, 4), np.uint8),
        ((36, 64, 3), np.uint16),
        ((36, 64), np.uint16),
    ],
)
def test_image_round_trip_is_exact(enc: str, shape: tuple[int, ...], dtype: Any) -> None:
    image = random_image(shape, dtype)
    wire = encode_image(image, enc)
    assert wire["enc"] == enc and wire["shape"] == list(shape) and wire["dtype"] == np.dtype(dtype).name
    assert type(wire["data"]) is bytes
    back = decode_image(msgpack.unpackb(pack(wire)))
    assert back.shape == image.shape and back.dtype == image.dtype
    assert np.array_equal(back, image)


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(["raw", "png"]),
    st.sampled_from([np.uint8, np.uint16]),
    st.tuples(st.integers(1, 17), st.integers(1, 17), st.sampled_from([None, 1, 3, 4])),
    st.data(),
)
def test_any_image_round_trips_exactly(
    enc: str, dtype: Any, dims: tuple[int, int, int | None], data: st.DataObject
) -> None:
    shape = dims[:2] if dims[2] is None else dims
    image = data.draw(arrays(dtype, shape))
    back = decode_image(msgpack.unpackb(pack(encode_image(image, enc))))
    assert back.shape == image.shape and back.dtype == image.dtype and np.array_equal(back, image)


def test_png_is_a_real_png_and_raw_is_little_endian_c_order() -> None:
    image = np.zeros((2, 3), dtype=np.uint16)
    image[0, 1] = 0x0102
    raw = encode_image(image, "raw")["data"]
    assert raw[2:4] == b"\x02\x01" and len(raw) == 12
    assert encode_image(random_image((4, 4, 3)), "png")["data"].startswith(b"\x89PNG\r\n\x1a\n")


def test_non_contiguous_arrays_encode() -> None:
    image = random_image((20, 30, 3))[::2, ::-1]
    for enc in ("raw", "png"):
        assert np.array_equal(decode_image(encode_image(image, enc)), image)


@pytest.mark.parametrize("enc", ["jpeg", "jpg", "RAW", ""])
def test_no_lossy_or_unknown_encodings(enc: str) -> None:
    with pytest.raises(ValueError):
        encode_image(random_image((4, 4, 3)), enc)


@pytest.mark.parametrize(
    "array",
    [
        np.zeros((4, 4), np.float32),
        np.zeros((4, 4), np.int16),
        np.zeros((4, 4, 2), np.uint8),
        np.zeros((4,), np.uint8),
        np.zeros((0, 4, 3), np.uint8),
        np.zeros((2, 2, 2, 2), np.uint8),
    ],
)
def test_encode_image_rejects_unsupported_arrays(array: np.ndarray) -> None:
    with pytest.raises(ProtocolError):
        encode_image(array, "raw")


def test_raw_decode_is_a_read_only_view() -> None:
    back = decode_image(encode_image(random_image((4, 5, 3)), "raw"))
    assert not back.flags.writeable


def image_map(**changes: Any) -> dict[str, Any]:
    wire = encode_image(random_image((6, 8, 3)), "raw")
    wire.update(changes)
    return wire


def png_map(image: np.ndarray, **changes: Any) -> dict[str, Any]:
    wire = encode_image(image, "png")
    wire.update(changes)
    return wire


@pytest.mark.parametrize(
    ("wire", "fragment"),
    [
        (image_map(shape=[6, 8]), "needs 48"),
        (image_map(shape=[6, 8, 1]), "needs 48"),
        (image_map(shape=[6, 8, 4]), "needs 192"),
        (image_map(dtype="uint16"), "needs 288"),
        (image_map(data=image_map()["data"][:-1]), "143 bytes"),
        (image_map(enc="jpeg"), "enc"),
        (image_map(dtype="float32"), "dtype"),
        (image_map(dtype="int8"), "dtype"),
        (image_map(shape=[6, 8, 2]), "shape"),
        (image_map(shape=[6, 8, 3, 1]), "shape"),
        (image_map(shape=[0, 8, 3]), "shape"),
        (image_map(shape=[6]), "shape"),
        (image_map(shape=[6, True, 3]), "shape"),
        (image_map(shape="6x8"), "shape"),
        (image_map(shape=[16384, 16384, 4], dtype="uint16"), "limit"),
        (image_map(data="not bytes"), "data"),
        ({"enc": "raw", "shape": [1, 1]}, "dtype"),
        (png_map(random_image((6, 8, 3)), shape=[8, 6, 3]), "PNG is 6 x 8"),
        (png_map(random_image((6, 8, 3)), shape=[6, 8]), "PNG decodes"),
        (png_map(random_image((6, 8, 3)), shape=[6, 8, 3], dtype="uint16"), "PNG decodes"),
        (png_map(random_image((6, 8), np.uint16), dtype="uint8"), "PNG decodes"),
        (image_map(enc="png"), "not a PNG"),
        (
            png_map(
                random_image((6, 8, 3)),
                data=b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00\x00\x08\x00\x00\x00\x06garbage",
            ),
            "decoded",
        ),
    ],
)
def test_decode_image_rejects_mismatches(wire: dict[str, Any], fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        decode_image(wire)


def png_still_compressed(wire: dict[str, Any]) -> EncodedImage:
    """What ``pixels=False`` makes of one wire image (through a pair, the public way in)."""
    pair = make_pair()
    body = pair.to_map("png")
    body["cameras"]["cam1"]["std"] = wire
    image = PairMessage.decode(msgpack.packb(body), pixels=False).cameras["cam1"].std
    assert isinstance(image, EncodedImage)
    return image


def chunk_offset(data: bytes, kind: bytes) -> int:
    at = 8
    while data[at + 4 : at + 8] != kind:
        at += 12 + int.from_bytes(data[at : at + 4], "big")
    return at


def corrupt_header(data: bytes) -> bytes:
    """The interlace byte flipped: the header still parses, but its CRC no longer holds."""
    return data[:28] + bytes([data[28] ^ 1]) + data[29:]


@pytest.mark.parametrize(
    ("shape", "dtype"), [((6, 8, 3), np.uint8), ((6, 8), np.uint8), ((6, 8, 1), np.uint16), ((6, 8, 4), np.uint8)]
)
def test_a_png_kept_compressed_is_the_same_file_and_decodes_to_the_same_pixels(
    shape: tuple[int, ...], dtype: Any
) -> None:
    array = random_image(shape, dtype)
    wire = encode_image(array, "png")
    image = png_still_compressed(wire)
    assert image.data == wire["data"] and image.shape == shape and image.dtype == np.dtype(dtype).name
    assert np.array_equal(image.decode(), array)
    # Out again: as the same PNG, or as raw pixels.
    assert encode_image(image, "png")["data"] == wire["data"]
    assert decode_image(encode_image(image, "raw")).tobytes() == array.tobytes()


@pytest.mark.parametrize(
    ("wire", "fragment"),
    [
        (png_map(random_image((6, 8, 3)), shape=[8, 6, 3]), "PNG is 6 x 8"),
        (png_map(random_image((6, 8, 3)), shape=[6, 8]), "colour type 2"),
        (png_map(random_image((6, 8, 3)), dtype="uint16"), "bit depth 8"),
        (png_map(random_image((6, 8), np.uint16), dtype="uint8"), "bit depth 16"),
        (image_map(enc="png"), "not a PNG"),
    ],
)
def test_a_png_kept_compressed_is_still_checked_against_its_header(wire: dict[str, Any], fragment: str) -> None:
    with pytest.raises(ProtocolError, match=fragment):
        png_still_compressed(wire)


def test_a_png_kept_compressed_must_be_whole_and_have_an_intact_header() -> None:
    data = encode_image(random_image((6, 8, 3)), "png")["data"]
    with pytest.raises(ProtocolError, match="header fails its CRC"):
        png_still_compressed(png_map(random_image((6, 8, 3)), data=corrupt_header(data)))
    for cut in (chunk_offset(data, b"IEND"), len(data) - 1):
        with pytest.raises(ProtocolError, match="truncated"):
            png_still_compressed(png_map(random_image((6, 8, 3)), data=data[:cut]))


def test_pixels_false_leaves_raw_images_as_arrays() -> None:
    pair = make_pair()
    back = PairMessage.decode(pair.encode("raw"), pixels=False)
    assert_pairs_equal(pair, back)
    assert all(isinstance(shot.std, np.ndarray) for shot in back.cameras.values())
