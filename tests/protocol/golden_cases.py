"""The messages whose wire bytes are pinned in ``golden/v1.json``.

Each case builds one message through the public constructors only, so the
same builders produced the fixtures (with the protocol module as it was
before the msgspec port) and rebuild them in :mod:`test_golden`. Images are
small and seeded: PNG bytes depend only on OpenCV's default parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from luvd import protocol
from luvd.errors import ERROR_CLASSES, WIRE_CODES

PAIR_ID = "0123456789abcdef0123456789abcdef"


def image(shape: tuple[int, ...], dtype: Any = np.uint8, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, np.iinfo(dtype).max, size=shape, endpoint=True, dtype=dtype)


def mask(shape: tuple[int, int] = (12, 16)) -> np.ndarray:
    out = np.zeros(shape, np.uint8)
    out[2:5, 3:9] = 255
    out[7:10, 10:15] = 255
    return out


# ---------------------------------------------------------------- requests and replies


def requests() -> dict[str, protocol.CaptureRequest]:
    meta = {
        "task": "towel",
        "pose": [0.1, -0.2, 1e300],
        "episode": 17,
        "neg": -(2**63),
        "big": 2**64 - 1,
        "blob": b"\x00\xff" * 20,
        "nested": {"a": None, "b": True, "c": [], "d": {}, "long": "x" * 40},
        "unicode": "ロボット ✓",
    }
    return {
        "request-minimal": protocol.CaptureRequest(robot="arm-1", request_id="r1"),
        "request-full": protocol.CaptureRequest(
            robot="arm-1", request_id="arm-1:000123", cameras=["cam0", "cam1"], meta=meta, deadline_ms=5000
        ),
        "request-cameras-only": protocol.CaptureRequest(robot="a", request_id="a.b:c-d_e", cameras=["c"]),
        "request-meta-only": protocol.CaptureRequest(robot="R_2", request_id="x", meta={"k": 1.5}),
        "request-deadline-only": protocol.CaptureRequest(robot="r", request_id="y", deadline_ms=3_600_000),
        "request-long-id-64-cameras": protocol.CaptureRequest(
            robot="r" * 64, request_id="i" * 128, cameras=[f"c{i}" for i in range(64)], deadline_ms=1
        ),
        "request-big-meta": protocol.CaptureRequest(
            robot="arm", request_id="big", meta={f"k{i}": "v" * 300 for i in range(20)}
        ),
    }


TIMINGS = {"queued_ms": 1.5, "std_ms": 120.0, "uv_ms": 300.25, "cycle_ms": 450.0, "total_ms": 452.0}


def replies() -> dict[str, Any]:
    common: dict[str, Any] = {
        "request_id": "arm-1:000123",
        "robot": "arm-1",
        "pair_id": PAIR_ID,
        "seq": 42,
        "key": "luv/lab/pair/arm-1/42",
        "cameras": ["cam0", "cam1"],
    }
    out: dict[str, Any] = {
        "reply-ok": protocol.CaptureReply(**common, timings=TIMINGS, attempts=2, coalesced=3),
        "reply-ok-defaults": protocol.CaptureReply(**common, timings=TIMINGS),
        "reply-ok-int-and-numpy-timings": protocol.CaptureReply(
            **{**common, "seq": 0, "key": "luv/lab/pair/arm-1/0", "cameras": ["c"]},
            timings={
                "queued_ms": 0,
                "std_ms": np.float32(1.5),
                "uv_ms": np.float64(2.25),
                "cycle_ms": np.int64(7),
                "total_ms": 9,
            },
        ),
        "reply-ok-big-seq": protocol.CaptureReply(
            **{**common, "seq": 2**64 - 1, "key": f"luv/lab/pair/arm-1/{2**64 - 1}"}, timings=TIMINGS
        ),
    }
    for code in sorted(WIRE_CODES):
        out[f"reply-error-{code}"] = protocol.ErrorReply.from_exception(ERROR_CLASSES[code](f"because {code}"), "r1")
    out["reply-error-no-request-id"] = protocol.ErrorReply(request_id=None, code="INVALID_REQUEST", message="bad")
    out["reply-error-long-message"] = protocol.ErrorReply(request_id="r", code="SCENE_MOVED", message="m" * 300)
    return out


# ---------------------------------------------------------------- pairs and live frames


def shot(*, fused: bool, n_uv: int, shape: tuple[int, ...] = (6, 8, 3), dtype: Any = np.uint8) -> Any:
    return protocol.CameraShot(
        std=image(shape, dtype, 1),
        t_std=1_700_000_000.125,
        std_exposure=100.0,
        std_gain=20,
        uv=[image(shape, dtype, 10 + i) for i in range(n_uv)],
        uv_exposures=[100.0, 60, np.float32(20.0)][:n_uv],
        uv_gain=np.float32(2.5),
        t_uv=[1_700_000_000.5 + i * 0.1 for i in range(n_uv)],
        white_balance_k=4600 if fused else None,
        uv_fused=image(shape[:2], np.uint16, 5) if fused else None,
        verify={"white_ratio": 0.97, "uv_ratio": np.float64(0.21), "motion": 0},
    )


def pairs() -> dict[str, Callable[[], Any]]:
    """Builders, not messages: a shot caches its wire form, and each case must encode afresh."""

    def pair(**changes: Any) -> protocol.PairMessage:
        fields: dict[str, Any] = {
            "pair_id": PAIR_ID,
            "seq": 42,
            "rig": "lab",
            "robot": "arm-1",
            "request_id": "arm-1:000123",
            "meta": {"task": "towel", "pose": [0.1, 0.2], "blob": b"\x01"},
            "t_request": 1_700_000_000.0,
            "t_published": np.float64(1_700_000_001.5),
            "coalesced_with": ["arm-2", "arm-3"],
            "lights": {"uv": {"role": "uv"}, "white": {"role": "white"}},
            "cameras": {"cam0": shot(fused=True, n_uv=3), "cam1": shot(fused=False, n_uv=1)},
        }
        fields.update(changes)
        return protocol.PairMessage(**fields)

    return {
        "pair-full": pair,
        "pair-minimal": lambda: protocol.PairMessage(
            pair_id=PAIR_ID,
            seq=0,
            rig="r",
            robot="b",
            request_id="q",
            t_request=1,
            t_published=2,
            lights={"l": {"role": "white"}},
            cameras={"c": shot(fused=False, n_uv=1)},
        ),
        "pair-grey-and-16-bit": lambda: pair(
            cameras={
                "grey": shot(fused=False, n_uv=2, shape=(6, 8)),
                "one": shot(fused=True, n_uv=1, shape=(6, 8, 1)),
                "rgba": shot(fused=False, n_uv=1, shape=(6, 8, 4)),
                "deep": shot(fused=True, n_uv=2, shape=(6, 8, 3), dtype=np.uint16),
                "deep-grey": shot(fused=False, n_uv=1, shape=(5, 7), dtype=np.uint16),
            }
        ),
    }


def live_frames() -> dict[str, Callable[[], Any]]:
    def live(**changes: Any) -> protocol.LiveFrame:
        fields: dict[str, Any] = {
            "rig": "lab",
            "camera": "cam0",
            "seq": 9,
            "t": 1_700_000_000.5,
            "exposure": 100.0,
            "gain": 20,
            "image": image((6, 8, 3)),
        }
        fields.update(changes)
        return protocol.LiveFrame(**fields)

    return {
        "live-colour": live,
        "live-grey-16-bit": lambda: live(image=image((5, 7), np.uint16), seq=2**64 - 1, exposure=np.float32(3)),
        "live-rgba": lambda: live(image=image((4, 4, 4)), seq=0),
    }


# ---------------------------------------------------------------- status


def statuses() -> dict[str, protocol.Status]:
    def status(**changes: Any) -> protocol.Status:
        fields: dict[str, Any] = {
            "rig": "lab",
            "version": "0.1.0",
            "state": "capturing",
            "t": 1_700_000_000.0,
            "uptime_s": 12.5,
            "queue": protocol.QueueStatus(length=3, per_robot={"arm-1": 2, "arm-2": 1}),
            "lights": {
                "uv": protocol.LightStatus(role="uv", on=True, reachable=True, deadman=True),
                "white": protocol.LightStatus(role="white", on=None, reachable=False, deadman=None),
                "spare": protocol.LightStatus(role="white", on=False, reachable=True),
            },
            "cameras": {
                "cam0": protocol.CameraStatus(ok=True, warnings=["white balance is not settable"]),
                "cam1": protocol.CameraStatus(ok=False),
            },
            "uv_on": True,
            "pairs_published": 17,
            "errors": {"SCENE_MOVED": 2, "QUEUE_FULL": 0},
            "last_cycle_ms": 450.5,
            "light_changes": 4,
            "retention": protocol.RetentionStatus(
                pairs=3, bytes=1 << 40, limit_pairs=64, limit_bytes=1 << 41, seq_start=5, first_seq=6, last_seq=8
            ),
            "pairs_per_robot": {"arm-1": 12, "arm-2": 5},
            "verification_failures": {"SCENE_MOVED": 3, "LIGHTING_NOT_VERIFIED": 1},
        }
        fields.update(changes)
        return protocol.Status(**fields)

    out = {f"status-{state}": status(state=state) for state in protocol.STATUS_STATES}
    out["status-minimal"] = protocol.Status(
        rig="r",
        version="v",
        state="idle",
        t=1,
        uptime_s=0,
        queue=protocol.QueueStatus(length=0),
        lights={},
        cameras={},
        uv_on=False,
        pairs_published=0,
    )
    out["status-retention-empty"] = status(
        retention=protocol.RetentionStatus(pairs=0, bytes=0, limit_pairs=1, limit_bytes=1, seq_start=0, evicted=7),
        last_cycle_ms=np.float32(12.5),
    )
    return out


# ---------------------------------------------------------------- labels and worker statuses


def class_labels(kind: str = "mask", empty: bool = False) -> Any:
    return protocol.ClassLabels.from_mask(
        np.zeros((12, 16), np.uint8) if empty else mask(),
        kind=kind,
        area=0 if empty else 33,
        bbox=None if empty else (3, 2, 12, 8),
        keypoints=((5.5, 3.0), (12, 8.25)) if kind == "keypoints" and not empty else (),
        contrast=1 if empty else 4.25,
        saturated=np.float32(0.125),
        count_ok=None if kind == "mask" else not empty,
    )


def labels() -> dict[str, Any]:
    def label(**changes: Any) -> protocol.LabelMessage:
        fields: dict[str, Any] = {
            "pair_id": PAIR_ID,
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
                "cam0": protocol.CameraLabels(
                    shape=(12, 16),
                    classes={"cable": class_labels(), "towel_corner": class_labels("keypoints")},
                    fuse_ms=1.5,
                    label_ms=2,
                ),
                "cam1": protocol.CameraLabels(
                    shape=(12, 16), classes={"cable": class_labels(empty=True), "x": class_labels("keypoints", True)}
                ),
                "cam2": protocol.CameraLabels(shape=(12, 16), classes={}),
            },
        }
        fields.update(changes)
        return protocol.LabelMessage(**fields)

    return {f"label-{hdr}": label(hdr=hdr) for hdr in protocol.HDR_METHODS}


def worker_statuses() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for state in protocol.LABELLER_STATES:
        out[f"labeller-status-{state}"] = protocol.LabellerStatus(
            rig="lab",
            worker="w1",
            version="0.1.0",
            state=state,
            t=1_700_000_000.0,
            uptime_s=3,
            peers=["w1", "w2"],
            received=20,
            owned=11,
            taken_over=2,
            labelled=8,
            skipped=1,
            failed=1,
            behind=1,
            expired=3,
            recovered=4,
            dropped={"behind": 1, "overflow": 3},
            queued=5,
            queue_limit=4,
            window=9,
            last_label_ms=6.5,
        )
    out["labeller-status-minimal"] = protocol.LabellerStatus(
        rig="r", worker="w", version="v", state="running", t=0.5, uptime_s=0.0, peers=[]
    )
    for state, disk in zip(protocol.STORE_STATES, protocol.DISK_STATES, strict=True):
        out[f"store-status-{state}-{disk}"] = protocol.StoreStatus(
            rig="lab",
            worker="s1",
            version="0.1.0",
            state=state,
            t=1_700_000_000.0,
            uptime_s=9.5,
            out="/data/lab",
            disk=disk,
            last_error=None if disk == "ok" else f"disk is {disk}",
            received_pairs=10,
            received_labels=9,
            written_pairs=8,
            written_labels=7,
            duplicates=1,
            failed=2,
            queued=3,
            queue_limit=16,
            deferred=4,
            recovered=5,
            gaps=6,
            gap_ranges=[(1, 2), (5, 5)],
            pairs_stored=100,
        )
    out["store-status-minimal"] = protocol.StoreStatus(
        rig="r", worker="w", version="v", state="starting", t=1, uptime_s=2, out="o"
    )
    return out


# ---------------------------------------------------------------- inference


def predictions() -> dict[str, Any]:
    def pred(**changes: Any) -> protocol.PredMessage:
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
            "shape": (12, 16),
            "classes": {
                "cable": protocol.PredClass.from_mask(mask(), score=0.97),
                "corner": protocol.PredClass.from_mask(
                    np.zeros((12, 16), np.uint8), score=np.float32(0.25), keypoints=((8.5, 5.5), (16, 0))
                ),
            },
            "infer_ms": 34.5,
            "total_ms": 41,
            "skipped": 3,
        }
        fields.update(changes)
        return protocol.PredMessage(**fields)

    quality: dict[str, Any] = {
        "pair_id": PAIR_ID,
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
        "cameras": {"cam0": {"cable": 0.8125, "towel": None}, "cam1": {"cable": 1}, "cam2": {}},
        "miou": 0.65625,
    }
    infer: dict[str, Any] = {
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
    return {
        "pred-keypoints": pred(),
        "pred-seg": pred(
            task="seg",
            skipped=0,
            classes={"cable": protocol.PredClass.from_mask(mask(), score=1, area=33)},
        ),
        "pred-quality": protocol.PredQuality(**quality),
        "pred-quality-no-miou": protocol.PredQuality(**{**quality, "miou": None, "cameras": {"c": {"x": None}}}),
        "infer-status-running": protocol.InferStatus(**infer),
        "infer-status-stopping": protocol.InferStatus(
            **{**infer, "state": "stopping", "last_infer_ms": None, "miou": None, "iou": {}, "threshold": 1}
        ),
        "infer-status-minimal": protocol.InferStatus(
            rig="r",
            worker="w",
            version="v",
            state="running",
            t=1,
            uptime_s=2,
            camera="c",
            model="m",
            model_hash="fedcba9876543210",
            task="keypoints",
            threshold=0,
        ),
    }


# ---------------------------------------------------------------- all cases

#: The class whose ``decode`` reads each family back, and the encodings its ``encode`` takes.
DECODERS: dict[str, tuple[Callable[[bytes], Any], tuple[str, ...]]] = {
    "request": (lambda data: protocol.CaptureRequest.decode(data), ()),
    "reply": (lambda data: protocol.decode_reply(data), ()),
    "pair": (lambda data: protocol.PairMessage.decode(data), ("raw", "png")),
    "live": (lambda data: protocol.LiveFrame.decode(data), ("raw", "png")),
    "status": (lambda data: protocol.Status.decode(data), ()),
    "label": (lambda data: protocol.LabelMessage.decode(data), ()),
    "labeller-status": (lambda data: protocol.LabellerStatus.decode(data), ()),
    "store-status": (lambda data: protocol.StoreStatus.decode(data), ()),
    "pred": (lambda data: protocol.PredMessage.decode(data), ()),
    "pred-quality": (lambda data: protocol.PredQuality.decode(data), ()),
    "infer-status": (lambda data: protocol.InferStatus.decode(data), ()),
}


def family(case: str) -> str:
    """The longest :data:`DECODERS` key that starts ``case``."""
    return max((name for name in DECODERS if case == name or case.startswith(name + "-")), key=len)


def builders() -> dict[str, Callable[[], Any]]:
    """Every case: a name (its family first) and a function that builds the message afresh."""
    out: dict[str, Callable[[], Any]] = {}
    for group in (requests, replies, statuses, labels, worker_statuses, predictions):
        for name in group():
            out[name] = lambda group=group, name=name: group()[name]
    out.update(pairs())
    out.update(live_frames())
    return out


def encodings(case: str) -> dict[str, bytes]:
    """``{suffix: bytes}`` for one case: one encoding, or one per image encoding for pairs and frames."""
    message = builders()[case]
    encs = DECODERS[family(case)][1]
    if not encs:
        return {case: message().encode()}
    return {f"{case}/{enc}": message().encode(enc) for enc in encs}
