"""Tiny real datasets for the learning tests, written with the real DatasetWriter.

Each pair's std image is a noisy grey table with a green bar (class
``cable``, a mask class) and a few blue dots (class ``corner``, a keypoint
class whose mask is the dots and whose keypoints are their centres): easy
enough that a small U-Net learns it in seconds, real enough that every file
goes through the writer, the index and the reader.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np

from luvd import protocol
from luvd.dataset import DatasetWriter

T0 = 1_700_000_000.0
THRESHOLD_HASH = "feedc0ffee"


def scene(seed: int, w: int = 64, h: int = 64) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[float, float]]]:
    """``(std BGR, cable mask, corner mask, corner points)`` of one synthetic scene."""
    rng = np.random.default_rng(seed)
    image = rng.integers(60, 110, size=(h, w, 3), dtype=np.uint8)
    cable = np.zeros((h, w), np.uint8)
    bw, bh = int(rng.integers(w // 4, w // 2)), int(rng.integers(4, 9))
    if rng.random() < 0.5:
        bw, bh = bh, bw
    x, y = int(rng.integers(0, w - bw)), int(rng.integers(0, h - bh))
    cable[y : y + bh, x : x + bw] = 255
    image[cable > 0] = (50, 190, 60)
    corner = np.zeros((h, w), np.uint8)
    points: list[tuple[float, float]] = []
    for _ in range(int(rng.integers(2, 4))):
        cx, cy = int(rng.integers(4, w - 4)), int(rng.integers(4, h - 4))
        if cable[cy, cx] or any(abs(cx - px) < 8 and abs(cy - py) < 8 for px, py in points):
            continue
        cv2.circle(corner, (cx, cy), 2, 255, -1)
        points.append((float(cx), float(cy)))
    image[corner > 0] = (230, 120, 40)
    return image, cable, corner, points


def _labels(mask: np.ndarray, kind: str, points: list[tuple[float, float]] = ()) -> protocol.ClassLabels:
    area = int(np.count_nonzero(mask))
    bbox = None
    if area:
        x, y, bw, bh = cv2.boundingRect(mask)
        bbox = (int(x), int(y), int(bw), int(bh))
    return protocol.ClassLabels.from_mask(
        mask,
        kind=kind,
        area=area,
        bbox=bbox,
        keypoints=tuple(points) if kind == "keypoints" else (),
        contrast=3.0,
    )


def write_dataset(
    root: Path, n: int, *, w: int = 64, h: int = 64, labelled: int | None = None, camera: str = "cam0"
) -> Path:
    """A dataset of ``n`` pairs (the first ``labelled`` of them labelled, default all) at ``root``."""
    with DatasetWriter(root) as writer:
        for seq in range(n):
            std, cable, corner, points = scene(seq, w, h)
            pid = hashlib.md5(f"learn/{seq}".encode()).hexdigest()
            shot = protocol.CameraShot(
                std=std,
                t_std=T0 + seq,
                std_exposure=100.0,
                std_gain=1.0,
                uv=[std[..., ::-1].copy()],
                uv_exposures=[100.0],
                uv_gain=1.0,
                t_uv=[T0 + seq + 0.1],
                verify={"white_ratio": 1.0, "uv_ratio": 0.2, "motion": 0.0},
            )
            pair = protocol.PairMessage(
                pair_id=pid,
                seq=seq,
                rig="lab",
                robot="arm-1",
                request_id=f"arm-1:{seq}",
                meta={},
                t_request=T0 + seq,
                t_published=T0 + seq + 0.5,
                coalesced_with=[],
                lights={"uv": {"role": "uv"}, "white": {"role": "white"}},
                cameras={camera: shot},
            )
            writer.add_pair(pair)
            if labelled is not None and seq >= labelled:
                continue
            classes = {"cable": _labels(cable, "mask"), "corner": _labels(corner, "keypoints", points)}
            writer.add_labels(
                protocol.LabelMessage(
                    pair_id=pid,
                    seq=seq,
                    rig="lab",
                    robot="arm-1",
                    worker="w1",
                    labeller_version="0.1.0",
                    threshold_hash=THRESHOLD_HASH,
                    hdr="first",
                    t_labelled=T0 + seq + 1.0,
                    label_ms=1.0,
                    cameras={camera: protocol.CameraLabels(shape=(h, w), classes=classes)},
                )
            )
    return root
