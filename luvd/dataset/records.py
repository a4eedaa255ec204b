"""What one pair and one set of labels become on disk: file names and bytes.

This is the only module that knows both the wire messages and the files, so
the sidecar JSON schemas (docs/dataset.md) are defined here. Images are
lossless PNG only: a PNG the message already carries is written as it came
(labels' masks always; a pair's images when they came PNG-encoded, or were
PNG-encoded in this process), anything else is encoded once with OpenCV's
default, fastest settings, as the wire does.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any, Final

import cv2
import numpy as np

from luvd import protocol
from luvd.dataset import layout
from luvd.dataset.digest import hex_digest

SIDECAR_VERSION: Final = 1

#: Applies a function to every item, like the builtin ``map`` or ``Executor.map``.
Mapper = Callable[[Callable[[np.ndarray], bytes], Iterable[np.ndarray]], Iterator[bytes]]


@dataclass(frozen=True, slots=True)
class Draft(layout.Placed):
    """A record before it is committed: where it goes and every file's bytes.

    The JSON sidecar is last in ``files`` so that it is the last to be
    renamed into place.
    """

    files: dict[str, bytes]
    #: The digest algorithm and each file's digest (hex): filled by :meth:`hashed`, else computed at commit.
    algorithm: str = ""
    digests: dict[str, str] = field(default_factory=dict)

    def hashed(self, algorithm: str) -> Draft:
        """This draft with every file's digest, computed before the commit needs it."""
        digests = {name: hex_digest(algorithm, data) for name, data in self.files.items()}
        return replace(self, algorithm=algorithm, digests=digests)


def pair_draft(pair: protocol.PairMessage, *, mapper: Mapper = map) -> Draft:
    """The files of a pair: per camera its std PNG and one PNG per UV exposure, then pair.json.

    PNG compression is the costly part of storing raw images (about 25 ms
    per 720p image here), and OpenCV's encoder releases the GIL, so a
    ``mapper`` such as a thread pool's ``map`` spreads a pair's raw images
    over cores. Images that came PNG-encoded never go through it.
    """
    directory = layout.pair_dir(pair.robot, pair.seq, pair.pair_id)
    files: dict[str, bytes] = {}
    images: dict[str, Any] = {}
    pngs = _pair_pngs(pair, mapper)
    for camera, shot in pair.cameras.items():
        std_png, uv_pngs = pngs[camera]
        files[layout.std_name(camera)] = std_png
        uv_names = [layout.uv_name(camera, i) for i in range(len(uv_pngs))]
        files.update(zip(uv_names, uv_pngs))
        images[camera] = {
            "std": _image_entry(layout.std_name(camera), shot.std),
            "uv": [_image_entry(name, image) for name, image in zip(uv_names, shot.uv)],
        }
    files[layout.PAIR_JSON] = _dump(_pair_sidecar(pair, images))
    return Draft(
        layout.KIND_PAIR, pair.pair_id, pair.seq, pair.robot, pair.rig, float(pair.t_published), directory, files
    )


def labels_draft(labels: protocol.LabelMessage) -> Draft:
    """The files of a pair's labels: every mask PNG as it came, then labels.json."""
    directory = layout.pair_dir(labels.robot, labels.seq, labels.pair_id)
    files: dict[str, bytes] = {}
    cameras: dict[str, Any] = {}
    for camera, cam in labels.cameras.items():
        classes: dict[str, Any] = {}
        for cls, lab in cam.classes.items():
            name = layout.mask_name(camera, cls)
            files[name] = lab.mask_png
            classes[cls] = _class_entry(name, lab)
        cameras[camera] = {
            "shape": list(cam.shape),
            "fuse_ms": float(cam.fuse_ms),
            "label_ms": float(cam.label_ms),
            "classes": classes,
        }
    files[layout.LABELS_JSON] = _dump(_labels_sidecar(labels, cameras))
    return Draft(
        layout.KIND_LABELS,
        labels.pair_id,
        labels.seq,
        labels.robot,
        labels.rig,
        float(labels.t_labelled),
        directory,
        files,
    )


def _pair_pngs(pair: protocol.PairMessage, mapper: Mapper) -> dict[str, tuple[bytes, list[bytes]]]:
    """Every camera's std and UV PNG files, reusing PNG bytes wherever the pair has them.

    ``CameraShot`` caches its wire form per encoding, so a shot that was
    already PNG-encoded for publishing (a writer in the daemon's process)
    costs no second compression; a pair decoded with ``pixels=False`` from a
    PNG-encoded message holds :class:`~luvd.protocol.EncodedImage` instead
    of arrays. Only raw arrays are compressed, all of the pair's at once.
    """
    out: dict[str, tuple[bytes, list[bytes]]] = {}
    todo: list[tuple[str, list[protocol.Image]]] = []
    for camera, shot in pair.cameras.items():
        wire = getattr(shot, "_wire", {}).get("png")
        if wire is not None:
            out[camera] = (wire["std"]["data"], [image["data"] for image in wire["uv"]])
        else:
            todo.append((camera, [shot.std, *shot.uv]))
    arrays = [image for _, images in todo for image in images if not isinstance(image, protocol.EncodedImage)]
    compressed = iter(list(mapper(encode_png, arrays)) if arrays else [])
    for camera, images in todo:
        files = [image.data if isinstance(image, protocol.EncodedImage) else next(compressed) for image in images]
        out[camera] = (files[0], files[1:])
    return {camera: out[camera] for camera in pair.cameras}


def encode_png(image: np.ndarray) -> bytes:
    """Lossless PNG, OpenCV's defaults (colour stays BGR in memory, RGB in the file)."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise protocol.ProtocolError(f"OpenCV could not PNG-encode an image of shape {image.shape}")
    return buf.tobytes()


def _image_entry(name: str, image: protocol.Image) -> dict[str, Any]:
    return {"file": name, "shape": list(image.shape), "dtype": str(image.dtype)}


def _pair_sidecar(pair: protocol.PairMessage, images: dict[str, Any]) -> dict[str, Any]:
    shots = pair.cameras
    return {
        "format": "luvd-pair",
        "v": SIDECAR_VERSION,
        "pair_id": pair.pair_id,
        "seq": pair.seq,
        "rig": pair.rig,
        "robot": pair.robot,
        "request_id": pair.request_id,
        "coalesced_with": list(pair.coalesced_with),
        "meta": to_json_value(pair.meta),
        "lights": {name: {"role": light["role"]} for name, light in pair.lights.items()},
        "cameras": list(shots),
        "timings": {
            "t_request": float(pair.t_request),
            "t_published": float(pair.t_published),
            "t_std": {cam: float(s.t_std) for cam, s in shots.items()},
            "t_uv": {cam: [float(t) for t in s.t_uv] for cam, s in shots.items()},
        },
        "exposures": {
            cam: {
                "std_exposure": float(s.std_exposure),
                "std_gain": float(s.std_gain),
                "uv_exposures": [float(x) for x in s.uv_exposures],
                "uv_gain": float(s.uv_gain),
                "white_balance_k": s.white_balance_k,
            }
            for cam, s in shots.items()
        },
        "verify": {cam: {key: float(s.verify[key]) for key in protocol.VERIFY_KEYS} for cam, s in shots.items()},
        "images": images,
    }


def _class_entry(name: str, lab: protocol.ClassLabels) -> dict[str, Any]:
    return {
        "kind": lab.kind,
        "file": name,
        "area": lab.area,
        "bbox": None if lab.bbox is None else list(lab.bbox),
        "keypoints": [[float(x), float(y)] for x, y in lab.keypoints],
        "contrast": float(lab.contrast),
        "saturated": float(lab.saturated),
        "count_ok": lab.count_ok,
    }


def _labels_sidecar(labels: protocol.LabelMessage, cameras: dict[str, Any]) -> dict[str, Any]:
    return {
        "format": "luvd-labels",
        "v": SIDECAR_VERSION,
        "pair_id": labels.pair_id,
        "seq": labels.seq,
        "rig": labels.rig,
        "robot": labels.robot,
        "worker": labels.worker,
        "labeller_version": labels.labeller_version,
        "threshold_hash": labels.threshold_hash,
        "hdr": labels.hdr,
        "t_labelled": float(labels.t_labelled),
        "label_ms": float(labels.label_ms),
        "cameras": cameras,
    }


def to_json_value(value: Any) -> Any:
    """A request's ``meta`` as strict JSON.

    ``meta`` is msgpack data: it may hold ``bin`` (written as
    ``{"$base64": "..."}``) and non-finite floats (written as
    ``{"$float": "nan" | "inf" | "-inf"}``), which JSON cannot carry.
    """
    if isinstance(value, dict):
        return {key: to_json_value(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json_value(item) for item in value]
    if isinstance(value, (bytes, bytearray, memoryview)):
        return {"$base64": base64.b64encode(bytes(value)).decode("ascii")}
    if isinstance(value, float) and not math.isfinite(value):
        return {"$float": repr(value)}
    return value


def _dump(obj: dict[str, Any]) -> bytes:
    return (json.dumps(obj, indent=1, allow_nan=False) + "\n").encode()
