"""``luvd export coco DIR``: COCO instances JSON, one file per split.

- One COCO image per pair and camera; ``file_name`` is the std PNG's path
  relative to the dataset, so the export needs no copy of the images.
- One annotation per image and class: the class's mask as compressed RLE
  (pycocotools), with its area and box. Masks are what LUV labels are; how a
  mask splits into object instances is the trainer's business.
- Keypoint classes also carry their blob centroids as COCO keypoints
  (``[x, y, 2, ...]``); their category lists as many keypoints as the
  config's ``expected_count`` (or the most any image has), and images with
  fewer pad with ``[0, 0, 0]`` (COCO's "not labelled").
- Categories come from the label config when one is given (its order fixes
  the ids), otherwise from the classes found in the dataset.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pycocotools import mask as rle

from luvd.config import LabelConfig
from luvd.dataset import layout
from luvd.dataset.reader import Dataset, Item
from luvd.export.splits import ExportError, named_splits


def coco_export(
    ds: Dataset,
    out: Path,
    *,
    labels: LabelConfig | None = None,
    fractions: Sequence[float] = (0.8, 0.1, 0.1),
    seed: int = 0,
) -> dict[str, Path]:
    """Write ``instances_<split>.json`` for every non-empty split; returns them by split name."""
    out.mkdir(parents=True, exist_ok=True)
    categories = _categories(ds, labels)
    written = {}
    for name, part in named_splits(ds, fractions, seed).items():
        path = out / f"instances_{name}.json"
        document = _document(part, categories)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(document))
        tmp.replace(path)  # a reader never sees half a file
        written[name] = path
    if not written:
        raise ExportError(f"{ds.root}: no labelled pairs to export")
    return written


def _categories(ds: Dataset, labels: LabelConfig | None) -> list[dict[str, Any]]:
    kinds: dict[str, str] = {}
    fixed: dict[str, int] = {}
    if labels is not None:
        kinds = {name: cls.kind for name, cls in labels.classes.items()}
        fixed = {name: cls.expected_count for name, cls in labels.classes.items() if cls.expected_count}
    counts = dict(fixed)
    for item in ds.filter(labelled=True):
        for camera in item.cameras:
            for cls in item.classes(camera):
                entry = item.class_labels(camera, cls)
                kinds.setdefault(cls, entry.get("kind", "mask"))
                if kinds[cls] == "keypoints" and cls not in fixed:
                    counts[cls] = max(counts.get(cls, 0), len(entry.get("keypoints", [])))
    out = []
    for i, (name, kind) in enumerate(kinds.items(), start=1):
        category: dict[str, Any] = {"id": i, "name": name, "supercategory": "luv"}
        if kind == "keypoints":
            category["keypoints"] = [f"{name}_{k + 1}" for k in range(counts.get(name, 0))]
            category["skeleton"] = []
        out.append(category)
    return out


def _document(part: Dataset, categories: list[dict[str, Any]]) -> dict[str, Any]:
    by_name = {c["name"]: c for c in categories}
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    for item in part:
        for camera in item.cameras:
            image_id = len(images) + 1
            h, w = _shape(item, camera)
            images.append(
                {
                    "id": image_id,
                    "file_name": layout.join(item.record.dir, layout.std_name(camera)),
                    "width": w,
                    "height": h,
                    "pair_id": item.pair_id,
                    "robot": item.robot,
                    "seq": item.seq,
                    "camera": camera,
                }
            )
            for cls in item.classes(camera):
                category = by_name.get(cls)
                if category is None:
                    continue  # a class the given config no longer has
                annotations.append(_annotation(item, camera, cls, category, image_id, len(annotations) + 1))
    return {
        "info": {"description": f"luvd dataset {part.root}", "version": "1"},
        "images": images,
        "annotations": annotations,
        "categories": categories,
    }


def _annotation(
    item: Item, camera: str, cls: str, category: dict[str, Any], image_id: int, ann_id: int
) -> dict[str, Any]:
    mask = np.asfortranarray((item.mask(camera, cls) > 0).astype(np.uint8))
    encoded = rle.encode(mask)
    ann: dict[str, Any] = {
        "id": ann_id,
        "image_id": image_id,
        "category_id": category["id"],
        "segmentation": {"size": list(encoded["size"]), "counts": encoded["counts"].decode("ascii")},
        "area": float(rle.area(encoded)),
        "bbox": [float(v) for v in rle.toBbox(encoded)],
        "iscrowd": 0,
    }
    if "keypoints" in category:
        points = item.keypoints(camera, cls)[: len(category["keypoints"])]
        flat = [v for x, y in points for v in (round(x, 2), round(y, 2), 2)]
        flat += [0, 0, 0] * (len(category["keypoints"]) - len(points))
        ann["keypoints"] = flat
        ann["num_keypoints"] = len(points)
    return ann


def _shape(item: Item, camera: str) -> tuple[int, int]:
    """The camera's image size, from ``pair.json`` (no image is decoded)."""
    shape = item.meta["images"][camera]["std"]["shape"]
    return int(shape[0]), int(shape[1])
