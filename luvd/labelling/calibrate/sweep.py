"""The frames calibration works on: one sweep per pair, and their PNG files in and out.

A sweep is checked once, when it is made, so the analysis can trust its
shapes. Pairs are read from and saved as a pair folder
(:mod:`luvd.dataset.pairfolder`), so a saved set can be calibrated again
offline; a folder of the older single-sweep layout (``std.png`` and
``uv_<exposure>.png``) still reads as one pair.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from luvd.dataset.pairfolder import PairFolderError, read_image, scan
from luvd.dataset.pairfolder import write_png as pairfolder_write_png
from luvd.labelling.calibrate.errors import CalibrationError

__all__ = ["Sweep", "load_pairs", "load_sweep", "save_sweeps", "write_png"]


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
    try:
        return read_image(path)
    except PairFolderError as exc:
        raise CalibrationError(str(exc)) from None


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


def load_pairs(directory: Path) -> list[Sweep]:
    """Every pair of a pair folder as a sweep, or the one sweep of an older ``std.png`` + ``uv_*.png`` folder."""
    if not directory.is_dir():
        raise CalibrationError(f"{directory}: no such directory")
    if (directory / "std.png").is_file():
        uv = sorted(directory.glob("uv_*.png"), key=lambda p: -(_exposure_from_name(p) or 0.0))
        if not uv:
            raise CalibrationError(f"{directory}: std.png but no uv_<exposure>.png files")
        return [load_sweep(directory / "std.png", uv)]
    try:
        pairs = scan(directory)
        sweeps = []
        for pf in pairs:
            std, uvs = pf.read()
            sweeps.append(Sweep(std, tuple(uvs), pf.exposures, source=pf.name))
    except PairFolderError as exc:
        raise CalibrationError(str(exc)) from None
    return sweeps


def save_sweeps(sweeps: list[Sweep], directory: Path) -> list[Path]:
    """Write the sweeps as a pair folder (``pairN_std.png``, ``pairN_uv_<exposure>.png``), to calibrate again offline."""
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for n, sweep in enumerate(sweeps):
        name = f"pair{n}"
        out.append(directory / f"{name}_std.png")
        write_png(out[-1], sweep.std)
        for image, e in zip(sweep.uv, sweep.exposures):
            path = directory / (f"{name}_uv_{e:g}.png" if e is not None and len(sweep.uv) > 1 else f"{name}_uv.png")
            write_png(path, image)
            out.append(path)
    return out


def write_png(path: Path, image: np.ndarray) -> None:
    """Encode ``image`` as PNG and write it to ``path``, or a message that says why not."""
    try:
        pairfolder_write_png(path, image)
    except PairFolderError as exc:
        raise CalibrationError(str(exc)) from None
