"""Pair folders: a lab's own std/UV pairs as plain PNG files, for the offline tools.

A pair folder holds, for each pair ``NAME`` (any file-name-safe string):

- ``NAME_std.png``: the std image, white lamps on;
- either ``NAME_uv.png`` (one UV exposure) or ``NAME_uv_<exposure>.png``
  (one per exposure, the exposure a plain number such as ``80`` or
  ``12.5``; the longest is the reference the HDR fusion scales to);
- optionally ``NAME_gt.png``, ground truth as one uint8 class id per pixel
  (0 is background), and ``NAME_kp.json``, true keypoints as
  ``{"class": [[x, y], ...]}`` with pixel centres at integer coordinates.

Every other file is ignored. A number in ``NAME`` is never an exposure:
``0007_uv.png`` is pair ``0007`` with one exposure, and only a trailing
``_uv_<number>`` names one. ``luvd calibrate --dir``, ``luvd label --dir``
and ``luvd eval-labels --dir`` read this layout; ``luvd label --dir``
writes ``OUT/NAME_<class>.png`` and ``OUT/NAME_labels.json``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from luvd.errors import LuvdError

__all__ = ["PairFiles", "PairFolderError", "read_image", "read_keypoints", "scan", "write_png"]

_STD = re.compile(r"^(?P<name>.+)_std\.png$")
_UV_ONE = re.compile(r"^(?P<name>.+)_uv\.png$")
_UV_EXP = re.compile(r"^(?P<name>.+)_uv_(?P<exposure>\d+(?:\.\d+)?)\.png$")


class PairFolderError(LuvdError):
    """A pair folder, or a file in it, that cannot be used as it is; the message says why."""


@dataclass(frozen=True, slots=True)
class PairFiles:
    """One pair's files: its std image and its UV images, longest exposure first."""

    name: str
    std: Path
    uv: tuple[Path, ...]
    #: One per UV image; None for a single ``NAME_uv.png`` of unknown exposure.
    exposures: tuple[float | None, ...]

    def gt(self) -> Path:
        return self.std.with_name(f"{self.name}_gt.png")

    def kp(self) -> Path:
        return self.std.with_name(f"{self.name}_kp.json")

    def read(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """The std image and the UV images, as 8-bit BGR, checked for matching sizes."""
        std = read_image(self.std)
        uvs = [read_image(p) for p in self.uv]
        for path, image in zip(self.uv, uvs):
            if image.shape != std.shape:
                raise PairFolderError(
                    f"{path}: {image.shape[1]}x{image.shape[0]} but {self.std.name} is {std.shape[1]}x{std.shape[0]}; "
                    "a pair's images must come from one camera at one resolution"
                )
        return std, uvs


def scan(directory: Path) -> list[PairFiles]:
    """Every pair in ``directory``, sorted by name; an error names what is incomplete or ambiguous."""
    if not directory.is_dir():
        raise PairFolderError(f"{directory}: no such directory")
    std: dict[str, Path] = {}
    single: dict[str, Path] = {}
    multi: dict[str, list[tuple[float, Path]]] = {}
    for path in sorted(directory.iterdir()):
        if not path.is_file():
            continue
        name = path.name
        if m := _STD.match(name):
            std[m["name"]] = path
        elif m := _UV_EXP.match(name):
            multi.setdefault(m["name"], []).append((float(m["exposure"]), path))
        elif m := _UV_ONE.match(name):
            single[m["name"]] = path
    problems = []
    for name in sorted(set(single) & set(multi)):
        problems.append(f"pair {name!r} has both {name}_uv.png and {name}_uv_<exposure>.png files; keep one kind")
    for name in sorted((set(single) | set(multi)) - set(std)):
        problems.append(f"pair {name!r} has UV images but no {name}_std.png")
    for name in sorted(set(std) - set(single) - set(multi)):
        problems.append(f"pair {name!r} has {name}_std.png but no {name}_uv.png or {name}_uv_<exposure>.png")
    for name, shots in multi.items():
        seen = [e for e, _ in shots]
        if len(set(seen)) != len(seen):
            problems.append(f"pair {name!r} names one exposure twice ({', '.join(p.name for _, p in shots)})")
    if problems:
        raise PairFolderError(f"{directory}: " + "; ".join(problems))
    pairs = []
    for name in sorted(std):
        if name in single:
            pairs.append(PairFiles(name, std[name], (single[name],), (None,)))
        else:
            shots = sorted(multi[name], key=lambda s: -s[0])
            pairs.append(PairFiles(name, std[name], tuple(p for _, p in shots), tuple(e for e, _ in shots)))
    if not pairs:
        raise PairFolderError(
            f"{directory}: no pairs; expected NAME_std.png with NAME_uv.png or NAME_uv_<exposure>.png"
        )
    return pairs


def read_image(path: Path) -> np.ndarray:
    """An image file as 8-bit BGR, or a message that says what is wrong with it."""
    if not path.is_file():
        raise PairFolderError(f"{path}: no such file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise PairFolderError(f"{path}: cannot read it: {exc.strerror}") from None
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise PairFolderError(f"{path}: not an image OpenCV can decode (expected a PNG)")
    return image


def read_ids(path: Path) -> np.ndarray:
    """A ground-truth id map: one uint8 class id per pixel."""
    if not path.is_file():
        raise PairFolderError(f"{path}: no such file")
    image = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise PairFolderError(f"{path}: not an image OpenCV can decode (expected a PNG)")
    if image.ndim != 2 or image.dtype != np.uint8:
        raise PairFolderError(
            f"{path}: ground truth must be a single-channel 8-bit PNG of class ids, got {image.shape} {image.dtype}"
        )
    return image


def read_keypoints(path: Path) -> dict[str, np.ndarray]:
    """``{"class": [[x, y], ...]}`` from a keypoint file, as N x 2 float arrays."""
    try:
        body = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise PairFolderError(f"{path}: cannot read it: {exc.strerror}") from None
    except ValueError as exc:
        raise PairFolderError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(body, dict):
        raise PairFolderError(f'{path}: expected {{"class": [[x, y], ...]}}')
    out = {}
    for cls, points in body.items():
        try:
            arr = np.asarray(points, np.float64).reshape(-1, 2)
        except (TypeError, ValueError):
            raise PairFolderError(f"{path}: keypoints of {cls!r} must be a list of [x, y] pairs") from None
        out[str(cls)] = arr
    return out


def write_png(path: Path, image: np.ndarray, *, bilevel: bool = False) -> None:
    """Encode ``image`` as PNG and write it, or a message that says why not."""
    params = [cv2.IMWRITE_PNG_BILEVEL, 1] if bilevel else []
    ok, data = cv2.imencode(".png", image, params)
    if not ok:
        raise PairFolderError(f"{path}: could not encode the image as PNG")
    try:
        path.write_bytes(data.tobytes())
    except OSError as exc:
        raise PairFolderError(f"{path}: cannot write it: {exc.strerror}") from None
