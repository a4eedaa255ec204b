"""Images on the wire, raw or PNG, each checked against its declared shape before a pixel is read.

The one module of the protocol that uses OpenCV, which it imports only to
make or open a PNG: a robot's client does neither, and runs without OpenCV.
"""

from __future__ import annotations

import math
import zlib
from typing import Annotated, Any, Final, Literal

import msgspec
import numpy as np

from luvd.protocol.codec import MAX_IMAGE_SIDE, ProtocolError, Wire, convert, show

#: Checked before a PNG is decompressed, so that a small message cannot make a client allocate gigabytes.
MAX_IMAGE_BYTES: Final = 1 << 28
IMAGE_ENCODINGS: Final = ("raw", "png")
IMAGE_DTYPES: Final = ("uint8", "uint16")
_DTYPES: Final[dict[str, np.dtype[Any]]] = {
    "uint8": np.dtype("u1"),
    "uint16": np.dtype("<u2"),
}  # little-endian on the wire, whatever the host
_CHANNELS: Final = (1, 3, 4)
_PNG_COLOUR_TYPES: Final = {1: 0, 3: 2, 4: 6}  # grey, RGB, RGBA
#: Every PNG file ends with this chunk: length 0, type IEND, and its (fixed) CRC.
_PNG_IEND: Final = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def _cv2() -> Any:
    import cv2  # here, not at the top: see the module docstring

    return cv2


class EncodedImage(msgspec.Struct, frozen=True):
    """A PNG kept as it came off the wire, its header checked, its pixels not.

    For subscribers that only move images (``PairMessage.decode(pixels=False)``):
    a storage writer writes the bytes as they are, and decompressing six
    720p PNGs would cost it more than writing them.
    """

    data: bytes
    shape: tuple[int, ...]
    dtype: str  # "uint8" or "uint16"

    def decode(self) -> np.ndarray:
        return _pixels(self.data, self.shape, self.dtype, "image")


#: An image in a shot: an array, or (decoded with ``pixels=False``) a PNG not yet decompressed.
Image = np.ndarray | EncodedImage


def pixels(image: Image) -> np.ndarray:
    """An image's pixels: a kept PNG (:class:`EncodedImage`) is decoded, an array is itself."""
    return image.decode() if isinstance(image, EncodedImage) else image


class WireImage(Wire, kw_only=True):
    """One image map as it travels; :func:`image_from_wire` judges its content."""

    enc: Literal["raw", "png"]
    shape: list[int]
    dtype: Literal["uint8", "uint16"]
    data: bytes

    def build(self, path: str, context: dict[str, Any]) -> Image:
        return image_from_wire(self, path, **context)


def check_array(array: object, what: str = "image", *, encoded: bool = False) -> None:
    """An array the wire can carry; ``encoded``: an :class:`EncodedImage` passes too (checked when decoded)."""
    if encoded and isinstance(array, EncodedImage):
        return
    if not isinstance(array, np.ndarray):
        raise ProtocolError(f"{what} must be a numpy array, got {type(array).__name__}")
    if array.dtype.kind != "u" or array.dtype.itemsize not in (1, 2):
        raise ProtocolError(f"{what} must be uint8 or uint16, got {array.dtype}")
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] not in _CHANNELS):
        raise ProtocolError(f"{what} must be H x W or H x W x C with C in {_CHANNELS}, got shape {array.shape}")
    if min(array.shape[:2]) < 1 or max(array.shape[:2]) > MAX_IMAGE_SIDE:
        raise ProtocolError(f"{what} sides must be 1 to {MAX_IMAGE_SIDE} pixels, got shape {array.shape}")


def encode_png(array: np.ndarray, what: str = "an image") -> bytes:
    """Lossless, with OpenCV's default parameters (its fastest); colour stays BGR in memory, RGB in the file."""
    ok, buf = _cv2().imencode(".png", np.ascontiguousarray(array))
    if not ok:
        raise ProtocolError(f"OpenCV could not PNG-encode {what} of shape {array.shape}")
    return buf.tobytes()  # type: ignore[no-any-return]


def encode_image(array: Image, enc: str) -> dict[str, Any]:
    """The wire map of one image: ``{enc, shape, dtype, data}``.

    ``raw`` is the C-order samples (what shared memory moves fastest);
    ``png`` is lossless and smaller across hosts. There is no JPEG: its hue
    shifts and chroma subsampling damage thin UV masks. An unknown ``enc`` is
    a caller's bug (``ValueError``), an array the wire cannot carry a
    :class:`ProtocolError`; an :class:`EncodedImage` goes as the PNG it is.
    """
    if enc not in IMAGE_ENCODINGS:
        raise ValueError(
            f"image encoding must be one of {IMAGE_ENCODINGS}, got {enc!r} (JPEG is never used: it is lossy)"
        )
    if isinstance(array, EncodedImage):
        if enc == "png":
            return {"enc": enc, "shape": list(array.shape), "dtype": array.dtype, "data": array.data}
        array = array.decode()
    check_array(array)
    name = "uint8" if array.dtype.itemsize == 1 else "uint16"
    data = np.ascontiguousarray(array, dtype=_DTYPES[name]).tobytes() if enc == "raw" else encode_png(array)
    return {"enc": enc, "shape": list(array.shape), "dtype": name, "data": data}


def decode_image(obj: dict[str, Any]) -> np.ndarray:
    """The array in one wire image map: a ``raw`` image is a read-only view of the message bytes (copy to write)."""
    image = image_from_wire(convert(obj, WireImage, "image"), "image")
    assert isinstance(image, np.ndarray)
    return image


def image_from_wire(wire: WireImage, where: str, *, pixels: bool = True) -> Image:
    """One wire image, its PNG header checked against ``shape`` first; with ``pixels=False`` a PNG stays an :class:`EncodedImage`."""
    shape, dtype, data = tuple(wire.shape), _DTYPES[wire.dtype], wire.data
    if (
        len(shape) not in (2, 3)
        or shape[2:] not in ((), *((c,) for c in _CHANNELS))
        or not all(1 <= side <= MAX_IMAGE_SIDE for side in shape[:2])
    ):
        raise ProtocolError(
            f"field {where + '.shape'!r} must be [h, w] or [h, w, c] with sides 1 to {MAX_IMAGE_SIDE}"
            f" and c in {_CHANNELS}, got {show(wire.shape)}"
        )
    if (nbytes := math.prod(shape) * dtype.itemsize) > MAX_IMAGE_BYTES:
        raise ProtocolError(f"{where} would be {nbytes} bytes decoded; the limit is {MAX_IMAGE_BYTES}")
    if wire.enc == "raw":
        if len(data) != nbytes:
            raise ProtocolError(
                f"{where}: raw data is {len(data)} bytes but shape {list(shape)} of {wire.dtype} needs {nbytes}"
            )
        return np.frombuffer(data, dtype=dtype).reshape(shape)
    if (size := _png_size(data, f"{where}: data")) != shape[:2]:
        raise ProtocolError(f"{where}: PNG is {size[0]} x {size[1]} but shape says {list(shape)}")
    if pixels:
        return _pixels(data, shape, wire.dtype, where)
    # In constant time, as a storage writer catching up needs: the header and the end of the file. The
    # transport checks a message whole, and the writer's digests let `luvd dataset info` check the rest.
    depth, colour = data[24], data[25]
    if depth != (8 if wire.dtype == "uint8" else 16) or colour != _PNG_COLOUR_TYPES[shape[2] if shape[2:] else 1]:
        raise ProtocolError(
            f"{where}: PNG has bit depth {depth} and colour type {colour}, but the message says {list(shape)} {wire.dtype}"
        )
    if len(data) < 33 + len(_PNG_IEND) or zlib.crc32(data[12:29]) != int.from_bytes(data[29:33], "big"):
        raise ProtocolError(f"{where}: PNG header fails its CRC")
    if not data.endswith(_PNG_IEND):
        raise ProtocolError(f"{where}: PNG data is truncated (it does not end with an IEND chunk)")
    return EncodedImage(data, shape, wire.dtype)


def _png_size(data: bytes, where: str) -> tuple[int, int]:
    """``(height, width)`` from a PNG's header, nothing decompressed."""
    if len(data) < 24 or not data.startswith(b"\x89PNG\r\n\x1a\n") or data[12:16] != b"IHDR":
        raise ProtocolError(f"{where} is not a PNG file")
    return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")


def _pixels(data: bytes, shape: tuple[int, ...], dtype_name: str, where: str) -> np.ndarray:
    cv2 = _cv2()
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ProtocolError(f"{where}: PNG data could not be decoded")
    if image.ndim == 2 and shape[2:] == (1,):
        image = image.reshape(shape)
    if image.shape != shape or image.dtype != _DTYPES[dtype_name]:
        raise ProtocolError(
            f"{where}: PNG decodes to shape {list(image.shape)} {image.dtype}, but the message says {list(shape)} {dtype_name}"
        )
    return image  # type: ignore[no-any-return]


#: An image field: an :data:`Image` in Python, a :class:`WireImage` map on the wire; :data:`ArrayField` holds pixels always.
ImageField = Annotated[Image, msgspec.Meta(extra={"wire": WireImage})]
ArrayField = Annotated[np.ndarray, msgspec.Meta(extra={"wire": WireImage})]


# --------------------------------------------------------------------------
# Masks: the 0/255 8-bit grey PNGs of labels and predictions.


def mask_png(mask: np.ndarray) -> tuple[tuple[int, int], bytes]:
    """``(shape, png)`` of a 0/255 ``uint8`` mask."""
    if not isinstance(mask, np.ndarray) or mask.dtype != np.uint8 or mask.ndim != 2:
        raise ProtocolError(f"a mask must be a 2-D uint8 array, got {getattr(mask, 'shape', type(mask).__name__)}")
    return (int(mask.shape[0]), int(mask.shape[1])), encode_png(mask, "a mask")


def mask_pixels(png: bytes, shape: tuple[int, int]) -> np.ndarray:
    """The mask, decompressed and checked: ``uint8``, ``shape``, only 0 and 255."""
    image = _pixels(png, shape, "uint8", "mask")
    if np.count_nonzero(image) != np.count_nonzero(image == 255):
        raise ProtocolError("a mask holds only 0 and 255, this one holds other values")
    return image


def check_mask_png(data: bytes, shape: tuple[int, int], where: str) -> None:
    """A mask PNG of ``shape``, judged by its header alone: receivers that route or store labels never inflate one."""
    if (size := _png_size(data, where)) != shape:
        raise ProtocolError(f"{where}: PNG is {size[0]} x {size[1]} but the label is {shape[0]} x {shape[1]}")
    if data[24] != 8 or data[25] != 0:
        raise ProtocolError(f"{where}: a mask is an 8-bit greyscale PNG (bit depth {data[24]}, colour type {data[25]})")


def mask_from_wire(wire: WireImage, where: str) -> tuple[tuple[int, int], bytes]:
    """``(shape, png)`` of a mask map: always PNG, always 8-bit grey, its header matching its shape."""
    if wire.enc != "png" or wire.dtype != "uint8":
        key, value = ("enc", "'png' (masks are always PNG)") if wire.enc != "png" else ("dtype", "'uint8'")
        raise ProtocolError(f"field {f'{where}.{key}'!r} must be {value}")
    if len(wire.shape) != 2 or not all(1 <= n <= MAX_IMAGE_SIDE for n in wire.shape):
        raise ProtocolError(
            f"field {where + '.shape'!r} must be [h, w] with sides 1 to {MAX_IMAGE_SIDE}, got {show(wire.shape)}"
        )
    check_mask_png(wire.data, (wire.shape[0], wire.shape[1]), f"field {where + '.data'!r}")
    return (wire.shape[0], wire.shape[1]), wire.data
