"""The frames calibration works on: a sweep, and its PNG files in and out.

A sweep is checked once, when it is made, so the analysis can trust its
shapes; saved as ``std.png`` and ``uv_<exposure>.png`` it can be
calibrated again offline.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import CalibrationError

__all__ = ["Sweep", "load_sweep", "load_sweep_dir", "save_sweep", "write_png"]


@dataclass(frozen=True, slots=True)
class Sweep:
    """A std frame and UV frames of the same still scene, one per exposure.

    ``exposures`` are in the camera driver's units (``uv_exposures`` of the
    rig file); ``None`` where unknown (a single saved UV frame).
    """

    std: np.ndarray
    uv: tuple[np.ndarray, ...]
    exposures: tuple[float | None, ...]
    source: str = "sweep"

    def __post_init__(self) -> None:
        if not self.uv:
            raise CalibrationError(f"{self.source}: no UV frames; give at least one")
        if len(self.exposures) != len(self.uv):
            raise CalibrationError(
                f"{self.source}: {len(self.uv)} UV frames but {len(self.exposures)} exposures; give one per frame"
            )
        if len(self.uv) > 1 and None in self.exposures:
            raise CalibrationError(f"{self.source}: a sweep of several UV frames needs every frame's exposure")
        for what, image in (("std frame", self.std), *((f"UV frame {i}", u) for i, u in enumerate(self.uv))):
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise CalibrationError(
                    f"{self.source}: {what} must be an 8-bit BGR colour image, got shape {image.shape} {image.dtype}"
                )
            if image.shape != self.std.shape:
                raise CalibrationError(
                    f"{self.source}: {what} is {_size(image)} but the std frame is {_size(self.std)}; "
                    "every frame must come from the same camera at the same resolution"
                )


def _size(image: np.ndarray) -> str:
    return f"{image.shape[1]}x{image.shape[0]}"


def _read_png(path: Path) -> np.ndarray:
    """An image file as 8-bit BGR, or a message that says what is wrong with it."""
    if not path.is_file():
        raise CalibrationError(f"{path}: no such file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read it: {exc.strerror}") from None
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise CalibrationError(f"{path}: not an image OpenCV can decode (expected a PNG)")
    return image


_EXPOSURE_IN_NAME = re.compile(r"(\d+(?:\.\d+)?)(?!.*\d)")


def _exposure_from_name(path: Path) -> float | None:
    """``uv_80.png`` -> 80: the last number in the file's stem."""
    m = _EXPOSURE_IN_NAME.search(path.stem)
    return float(m.group(1)) if m else None


def load_sweep(std: Path, uv: Sequence[Path], exposures: Sequence[float] | None = None) -> Sweep:
    """A sweep from files: ``std`` and one PNG per UV exposure.

    Exposures come from ``exposures`` (one per UV file, in order) or else
    from the last number in each UV file's name (``uv_80.png``).
    """
    if not uv:
        raise CalibrationError("no UV images: give --uv FILE (once per exposure) or --dir DIR")
    if exposures:
        if len(exposures) != len(uv):
            raise CalibrationError(f"{len(uv)} --uv files but {len(exposures)} --exposure values; give one per file")
        exp: list[float | None] = [float(e) for e in exposures]
    else:
        exp = [_exposure_from_name(p) for p in uv]
        if len(uv) > 1 and any(e is None for e in exp):
            missing = ", ".join(str(p) for p, e in zip(uv, exp) if e is None)
            raise CalibrationError(
                f"no exposure in the name of {missing}; name UV files uv_<exposure>.png or pass --exposure once per file"
            )
    return Sweep(_read_png(std), tuple(_read_png(p) for p in uv), tuple(exp), source=str(std.parent))


def load_sweep_dir(directory: Path) -> Sweep:
    """A sweep saved as ``DIR/std.png`` and ``DIR/uv_<exposure>.png`` (what ``--save`` writes)."""
    if not directory.is_dir():
        raise CalibrationError(f"{directory}: no such directory")
    uv = sorted(directory.glob("uv_*.png"), key=lambda p: -(_exposure_from_name(p) or 0.0))
    if not uv:
        raise CalibrationError(f"{directory}: no uv_<exposure>.png files")
    return load_sweep(directory / "std.png", uv)


def save_sweep(sweep: Sweep, directory: Path) -> list[Path]:
    """Write a sweep as ``std.png`` and ``uv_<exposure>.png``, to calibrate again offline."""
    directory.mkdir(parents=True, exist_ok=True)
    out = [directory / "std.png"]
    write_png(out[0], sweep.std)
    for i, (image, e) in enumerate(zip(sweep.uv, sweep.exposures)):
        path = directory / f"uv_{e:g}.png" if e is not None else directory / f"uv_frame{i}.png"
        write_png(path, image)
        out.append(path)
    return out


def write_png(path: Path, image: np.ndarray) -> None:
    """Encode ``image`` as PNG and write it to ``path``, or a message that says why not."""
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise CalibrationError(f"{path}: could not encode the image as PNG")
    try:
        path.write_bytes(data.tobytes())
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot write it: {exc.strerror}") from None
