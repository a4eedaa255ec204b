"""Small synthetic pairs and labels for the dataset tests (the pattern of tests/protocol/helpers.py)."""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from luvd import protocol

W, H = 64, 48
T0 = 1_700_000_000.0


def pair_id(robot: str, seq: int) -> str:
    return hashlib.md5(f"{robot}/{seq}".encode()).hexdigest()


def image(seed: int, shape: tuple[int, ...] = (H, W, 3), dtype: Any = np.uint8) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, np.iinfo(dtype).max, size=shape, dtype=dtype, endpoint=True)


def make_shot(seed: int, n_uv: int = 2) -> protocol.CameraShot:
    return protocol.CameraShot(
        std=image(seed),
        t_std=T0 + seed,
        std_exposure=100.0,
        std_gain=2.0,
        uv=[image(seed * 10 + i + 1) for i in range(n_uv)],
        uv_exposures=[100.0, 30.0][:n_uv],
        uv_gain=4.0,
        t_uv=[T0 + seed + 0.1 * (i + 1) for i in range(n_uv)],
        white_balance_k=4600,
        verify={"white_ratio": 0.97, "uv_ratio": 0.21, "motion": 0.001},
    )


def make_pair(robot: str = "arm-1", seq: int = 0, cameras: tuple[str, ...] = ("cam0", "cam1")) -> protocol.PairMessage:
    return protocol.PairMessage(
        pair_id=pair_id(robot, seq),
        seq=seq,
        rig="lab",
        robot=robot,
        request_id=f"{robot}:{seq}",
        meta={"episode": seq // 10, "task": "towel", "blob": b"\x00\x01", "pose": [0.1, 0.2]},
        t_request=T0 + seq,
        t_published=T0 + seq + 0.5,
        coalesced_with=["arm-9"],
        lights={"uv": {"role": "uv"}, "white": {"role": "white"}},
        cameras={cam: make_shot(seq * 7 + i + 1, n_uv=2 if i == 0 else 1) for i, cam in enumerate(cameras)},
    )


def make_mask(seed: int) -> np.ndarray:
    mask = np.zeros((H, W), np.uint8)
    x, y = 4 + seed % 20, 3 + seed % 10
    mask[y : y + 10, x : x + 20] = 255
    return mask


def make_labels(pair: protocol.PairMessage, cameras: tuple[str, ...] | None = None) -> protocol.LabelMessage:
    cams = {}
    for i, cam in enumerate(cameras or tuple(pair.cameras)):
        m = make_mask(pair.seq + i)
        ys, xs = np.nonzero(m)
        box = (int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1))
        cable = protocol.ClassLabels.from_mask(
            m, kind="mask", area=int(m.sum() // 255), bbox=box, contrast=3.5, saturated=0.0
        )
        corner = protocol.ClassLabels.from_mask(
            m,
            kind="keypoints",
            area=int(m.sum() // 255),
            bbox=box,
            keypoints=((box[0] + box[2] / 2, box[1] + box[3] / 2),),
            contrast=2.0,
            count_ok=True,
        )
        empty = protocol.ClassLabels.from_mask(np.zeros((H, W), np.uint8), kind="mask", area=0, bbox=None)
        cams[cam] = protocol.CameraLabels(
            shape=(H, W), classes={"cable": cable, "corner": corner, "tape": empty}, fuse_ms=1.0, label_ms=2.0
        )
    return protocol.LabelMessage(
        pair_id=pair.pair_id,
        seq=pair.seq,
        rig=pair.rig,
        robot=pair.robot,
        worker="w1",
        labeller_version="0.1.0",
        threshold_hash="abc123",
        hdr="best",
        t_labelled=pair.t_published + 1.0,
        label_ms=5.0,
        cameras=cams,
    )
