"""``luvd export masks DIR``: per-class PNG folders, the layout segmentation trainers expect.

For every split::

    OUT/<split>/images/<robot>-<seq>-<camera>.png       the std image
    OUT/<split>/masks/<class>/<robot>-<seq>-<camera>.png  0/255 mask, same name

Images are hard-linked from the dataset where the filesystem allows (no
copy, and the dataset's files are never modified: they are written once and
renamed into place), copied otherwise. Every class folder has a file for
every image, empty masks included, so a trainer never has to guess.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from luvd.dataset import layout
from luvd.dataset.reader import Dataset
from luvd.export.splits import ExportError, named_splits


def masks_export(
    ds: Dataset, out: Path, *, fractions: Sequence[float] = (0.8, 0.1, 0.1), seed: int = 0
) -> dict[str, int]:
    """Write the folders; returns the number of images per split."""
    splits = named_splits(ds, fractions, seed)
    if not splits:
        raise ExportError(f"{ds.root}: no labelled pairs to export")
    classes = sorted({c for item in ds.filter(labelled=True) for cam in item.cameras for c in item.classes(cam)})
    counts = {}
    for name, part in splits.items():
        images = out / name / "images"
        images.mkdir(parents=True, exist_ok=True)
        for cls in classes:
            (out / name / "masks" / cls).mkdir(parents=True, exist_ok=True)
        n = 0
        for item in part:
            for camera in item.cameras:
                stem = f"{item.robot}-{item.seq}-{camera}.png"
                _link_or_copy(item.directory / layout.std_name(camera), images / stem)
                have = set(item.classes(camera))
                shape = tuple(item.meta["images"][camera]["std"]["shape"][:2])
                for cls in classes:
                    mask = item.mask(camera, cls) if cls in have else np.zeros(shape, np.uint8)
                    _write(out / name / "masks" / cls / stem, mask)
                n += 1
        counts[name] = n
    return counts


def _link_or_copy(src: Path, dst: Path) -> None:
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _write(path: Path, image: np.ndarray) -> None:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise ExportError(f"{path}: could not encode the mask")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data.tobytes())
    tmp.replace(path)
