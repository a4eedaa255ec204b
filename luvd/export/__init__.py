"""Exports of a luvd dataset for trainers that do not read it directly.

``luvd export coco DIR`` writes COCO instances JSON (RLE masks through
pycocotools, keypoints for keypoint classes); ``luvd export masks DIR``
writes one PNG folder per class. Both split by pair (``--split``,
``--seed``; see :mod:`luvd.dataset.split`), so the cameras of one scene
never land in different splits.
"""

from luvd.export.coco import coco_export
from luvd.export.command import add_command
from luvd.export.masks import masks_export
from luvd.export.splits import ExportError

__all__ = ["ExportError", "add_command", "coco_export", "masks_export"]
