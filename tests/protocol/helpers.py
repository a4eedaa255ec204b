"""Builders and strategies the protocol tests share."""

from __future__ import annotations

import os
from typing import Any

import msgpack
import numpy as np
from hypothesis import strategies as st

from luvd.protocol import (
    CameraLabels,
    CameraShot,
    CameraStatus,
    CaptureReply,
    ClassLabels,
    InferStatus,
    LabellerStatus,
    LabelMessage,
    LightStatus,
    LiveFrame,
    PairMessage,
    PredClass,
    PredMessage,
    PredQuality,
    QueueStatus,
    Status,
)

BAD_NAMES = [
    "a/b",
    "*",
    "**",
    "$*",
    "a$*",
    "",
    "x" * 65,
    "robot$",
    "a b",
    " a",
    "rôbot",
    "ロボ",
    "a\n",
    "a.b",
    "a:b",
    "@daemon",
]


def pack(obj: object) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


scalars = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=False)
    | st.text(max_size=20)
    | st.binary(max_size=20)
)

msgpack_values = st.recursive(
    scalars,
    lambda children: (
        st.lists(children, max_size=4)
        | st.dictionaries(st.text(max_size=8) | st.binary(max_size=4), children, max_size=4)
    ),
    max_leaves=12,
)

rng = np.random.default_rng(1)


def random_image(shape: tuple[int, ...], dtype: Any = np.uint8) -> np.ndarray:
    return rng.integers(0, np.iinfo(dtype).max, size=shape, endpoint=True, dtype=dtype)


def make_reply(**changes: Any) -> CaptureReply:
    fields: dict[str, Any] = {
        "request_id": "arm-1:000123",
        "robot": "arm-1",
        "pair_id": "0123456789abcdef0123456789abcdef",
        "seq": 42,
        "key": "luv/lab/pair/arm-1/42",
        "cameras": ["cam0", "cam1"],
        "timings": {"queued_ms": 1.5, "std_ms": 120.0, "uv_ms": 300.25, "cycle_ms": 450.0, "total_ms": 452.0},
        "attempts": 2,
        "coalesced": 3,
    }
    fields.update(changes)
    return CaptureReply(**fields)


def make_shot(fused: bool = True, n_uv: int = 3) -> CameraShot:
    return CameraShot(
        std=random_image((24, 32, 3)),
        t_std=1_700_000_000.125,
        std_exposure=100.0,
        std_gain=20.0,
        uv=[random_image((24, 32, 3)) for _ in range(n_uv)],
        uv_exposures=[100.0, 60.0, 20.0][:n_uv],
        uv_gain=20.0,
        t_uv=[1_700_000_000.5 + i * 0.1 for i in range(n_uv)],
        white_balance_k=4600 if fused else None,
        uv_fused=random_image((24, 32), np.uint16) if fused else None,
        verify={"white_ratio": 0.97, "uv_ratio": 0.21, "motion": 0.8},
    )


def make_pair() -> PairMessage:
    return PairMessage(
        pair_id="0123456789abcdef0123456789abcdef",
        seq=42,
        rig="lab",
        robot="arm-1",
        request_id="arm-1:000123",
        meta={"task": "towel", "pose": [0.1, 0.2]},
        t_request=1_700_000_000.0,
        t_published=1_700_000_001.0,
        coalesced_with=["arm-2"],
        lights={"uv": {"role": "uv"}, "white": {"role": "white"}},
        cameras={"cam0": make_shot(fused=True), "cam1": make_shot(fused=False, n_uv=1)},
    )


def assert_pairs_equal(a: PairMessage, b: PairMessage) -> None:
    for name in (
        "v",
        "pair_id",
        "seq",
        "rig",
        "robot",
        "request_id",
        "meta",
        "t_request",
        "t_published",
        "coalesced_with",
        "lights",
    ):
        assert getattr(a, name) == getattr(b, name), name
    assert a.cameras.keys() == b.cameras.keys()
    for cam in a.cameras:
        x, y = a.cameras[cam], b.cameras[cam]
        assert np.array_equal(x.std, y.std) and x.std.dtype == y.std.dtype
        assert len(x.uv) == len(y.uv) and all(np.array_equal(p, q) for p, q in zip(x.uv, y.uv))
        assert (x.uv_fused is None) == (y.uv_fused is None)
        if x.uv_fused is not None:
            assert np.array_equal(x.uv_fused, y.uv_fused) and x.uv_fused.dtype == y.uv_fused.dtype
        for name in (
            "t_std",
            "std_exposure",
            "std_gain",
            "uv_exposures",
            "uv_gain",
            "t_uv",
            "white_balance_k",
            "verify",
        ):
            assert getattr(x, name) == getattr(y, name), name


def make_live(**changes: Any) -> LiveFrame:
    fields: dict[str, Any] = {
        "rig": "lab",
        "camera": "cam0",
        "seq": 9,
        "t": 1_700_000_000.5,
        "exposure": 100.0,
        "gain": 20.0,
        "image": random_image((24, 32, 3)),
    }
    fields.update(changes)
    return LiveFrame(**fields)


def make_status(**changes: Any) -> Status:
    fields: dict[str, Any] = {
        "rig": "lab",
        "version": "0.1.0",
        "state": "capturing",
        "t": 1_700_000_000.0,
        "uptime_s": 12.5,
        "queue": QueueStatus(length=3, per_robot={"arm-1": 2, "arm-2": 1}),
        "lights": {
            "uv": LightStatus(role="uv", on=True, reachable=True, deadman=True),
            "white": LightStatus(role="white", on=None, reachable=False, deadman=None),
        },
        "cameras": {"cam0": CameraStatus(ok=True, warnings=["white balance is not settable"])},
        "uv_on": True,
        "pairs_published": 17,
        "errors": {"SCENE_MOVED": 2},
        "last_cycle_ms": 450.5,
        "pairs_per_robot": {"arm-1": 12, "arm-2": 5},
        "verification_failures": {"SCENE_MOVED": 3, "LIGHTING_NOT_VERIFIED": 1},
    }
    fields.update(changes)
    return Status(**fields)


def make_mask(shape: tuple[int, int] = (24, 32)) -> np.ndarray:
    mask = np.zeros(shape, np.uint8)
    mask[3:9, 4:14] = 255
    mask[15:20, 20:31] = 255
    return mask


def make_class(kind: str = "mask", empty: bool = False) -> ClassLabels:
    mask = np.zeros((24, 32), np.uint8) if empty else make_mask()
    return ClassLabels.from_mask(
        mask,
        kind=kind,
        area=0 if empty else 60 + 55,
        bbox=None if empty else (4, 3, 27, 17),
        keypoints=((8.5, 5.5), (25.0, 17.0)) if kind == "keypoints" and not empty else (),
        contrast=1.0 if empty else 4.25,
        saturated=0.0 if empty else 0.125,
        count_ok=None if kind == "mask" else (not empty),
    )


def make_label(**changes: Any) -> LabelMessage:
    fields: dict[str, Any] = {
        "pair_id": "0123456789abcdef0123456789abcdef",
        "seq": 42,
        "rig": "lab",
        "robot": "arm-1",
        "worker": "gpu-box_1",
        "labeller_version": "0.1.0",
        "threshold_hash": "e445a034a9ead41e",
        "hdr": "best",
        "t_labelled": 1_700_000_002.5,
        "label_ms": 7.25,
        "cameras": {
            "cam0": CameraLabels(
                shape=(24, 32),
                classes={"cable": make_class(), "towel_corner": make_class("keypoints")},
                fuse_ms=1.5,
                label_ms=2.5,
            ),
            "cam1": CameraLabels(shape=(24, 32), classes={"cable": make_class(empty=True)}, fuse_ms=0.0, label_ms=1.0),
        },
    }
    fields.update(changes)
    return LabelMessage(**fields)


def assert_labels_equal(a: LabelMessage, b: LabelMessage) -> None:
    for name in (
        "v",
        "pair_id",
        "seq",
        "rig",
        "robot",
        "worker",
        "labeller_version",
        "threshold_hash",
        "hdr",
        "t_labelled",
        "label_ms",
    ):
        assert getattr(a, name) == getattr(b, name), name
    assert a.cameras.keys() == b.cameras.keys()
    for cam in a.cameras:
        x, y = a.cameras[cam], b.cameras[cam]
        assert (x.shape, x.fuse_ms, x.label_ms) == (y.shape, y.fuse_ms, y.label_ms)
        assert x.classes.keys() == y.classes.keys()
        for name in x.classes:
            p, q = x.classes[name], y.classes[name]
            for f in ("kind", "shape", "mask_png", "area", "bbox", "keypoints", "contrast", "saturated", "count_ok"):
                assert getattr(p, f) == getattr(q, f), f"{cam}.{name}.{f}"
            assert np.array_equal(p.mask(), q.mask())


def make_worker_status(**changes: Any) -> LabellerStatus:
    fields: dict[str, Any] = {
        "rig": "lab",
        "worker": "w1",
        "version": "0.1.0",
        "state": "behind",
        "t": 1_700_000_000.0,
        "uptime_s": 3.5,
        "peers": ["w1", "w2"],
        "received": 20,
        "owned": 11,
        "taken_over": 2,
        "labelled": 8,
        "skipped": 1,
        "failed": 1,
        "behind": 1,
        "expired": 0,
        "dropped": {"behind": 1, "overflow": 3},
        "queued": 0,
        "queue_limit": 4,
        "window": 9,
        "last_label_ms": 6.5,
    }
    fields.update(changes)
    return LabellerStatus(**fields)


def make_pred(**changes: Any) -> PredMessage:
    fields: dict[str, Any] = {
        "rig": "lab",
        "camera": "cam0",
        "seq": 17,
        "t": 1_700_000_000.25,
        "t_pred": 1_700_000_000.3,
        "worker": "cam0",
        "model": "cable-v3",
        "model_hash": "0123456789abcdef",
        "task": "keypoints",
        "threshold": 0.5,
        "shape": (24, 32),
        "classes": {
            "cable": PredClass.from_mask(make_mask(), score=0.97),
            "corner": PredClass.from_mask(
                np.zeros((24, 32), np.uint8), score=0.25, keypoints=((8.5, 5.5), (31.0, 0.0))
            ),
        },
        "infer_ms": 34.5,
        "total_ms": 41.0,
        "skipped": 3,
    }
    fields.update(changes)
    return PredMessage(**fields)


def assert_preds_equal(a: PredMessage, b: PredMessage) -> None:
    for name in (
        "v",
        "rig",
        "camera",
        "seq",
        "t",
        "t_pred",
        "worker",
        "model",
        "model_hash",
        "task",
        "threshold",
        "shape",
        "infer_ms",
        "total_ms",
        "skipped",
    ):
        assert getattr(a, name) == getattr(b, name), name
    assert a.classes.keys() == b.classes.keys()
    for name in a.classes:
        p, q = a.classes[name], b.classes[name]
        assert (p.shape, p.mask_png, p.area, p.score, p.keypoints) == (
            q.shape,
            q.mask_png,
            q.area,
            q.score,
            q.keypoints,
        )
        assert np.array_equal(p.mask(), q.mask())


def make_quality(**changes: Any) -> PredQuality:
    fields: dict[str, Any] = {
        "pair_id": "0123456789abcdef0123456789abcdef",
        "seq": 42,
        "rig": "lab",
        "robot": "arm-1",
        "worker": "cam0",
        "model": "cable-v3",
        "model_hash": "0123456789abcdef",
        "threshold": 0.5,
        "threshold_hash": "e445a034a9ead41e",
        "t": 1_700_000_003.0,
        "infer_ms": 70.5,
        "cameras": {"cam0": {"cable": 0.8125, "towel": None}, "cam1": {"cable": 0.5}},
        "miou": 0.65625,
    }
    fields.update(changes)
    return PredQuality(**fields)


def make_infer_status(**changes: Any) -> InferStatus:
    fields: dict[str, Any] = {
        "rig": "lab",
        "worker": "cam0",
        "version": "0.1.0",
        "state": "running",
        "t": 1_700_000_000.0,
        "uptime_s": 12.5,
        "camera": "cam0",
        "model": "cable-v3",
        "model_hash": "0123456789abcdef",
        "task": "seg",
        "threshold": 0.5,
        "frames_received": 120,
        "frames_predicted": 100,
        "frames_skipped": 18,
        "pairs_received": 4,
        "labels_received": 4,
        "quality_published": 3,
        "unmatched": 1,
        "malformed": 1,
        "failed": 1,
        "last_infer_ms": 35.5,
        "iou": {"cable": 0.75, "towel": None},
        "miou": 0.75,
        "quality_n": 3,
        "quality_window": 100,
    }
    fields.update(changes)
    return InferStatus(**fields)


def examples(default: int) -> int:
    """``max_examples`` for a decoder fuzz: ``LUVD_FUZZ_EXAMPLES`` in the environment raises it for a long run."""
    return int(os.environ.get("LUVD_FUZZ_EXAMPLES") or default)
