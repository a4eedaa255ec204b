"""The lazy reader: ``for item in open_dataset(DIR): item.std("cam0")``.

Opening reads the index (and stats the files it names, unless told not to);
nothing else is touched until an item is asked for an image, which is then
read and decoded on the spot, every time. That keeps a torch ``Dataset``
built on this cheap to pickle into DataLoader workers and bounded in
memory, whatever the dataset's size.

Only what the index names exists: files of a commit cut short are invisible,
and a record whose files are missing or short is left out and listed in
:attr:`Dataset.problems` (``luvd dataset info`` says more).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, overload

import cv2
import numpy as np

from luvd.dataset import layout
from luvd.dataset.errors import CorruptFileError, DatasetError, NotADatasetError
from luvd.dataset.index import IndexScan, Record, read_index
from luvd.dataset.verify import Problem, check_sizes


class Item:
    """One pair of the dataset, with its labels when it has them.

    Attributes come from the index; :attr:`meta` and the images are read
    from disk when asked for. Colour images are BGR (OpenCV order), as on
    the wire; masks are ``uint8`` 0/255.
    """

    __slots__ = ("_labels", "_meta", "labels_record", "record", "root")

    def __init__(self, root: Path, record: Record, labels: Record | None) -> None:
        self.root = root
        self.record = record
        self.labels_record = labels
        self._meta: dict[str, Any] | None = None
        self._labels: dict[str, Any] | None = None

    def __repr__(self) -> str:
        return f"Item({self.robot}/{self.seq}, {self.pair_id}, labelled={self.labelled})"

    @property
    def pair_id(self) -> str:
        return self.record.pair_id

    @property
    def seq(self) -> int:
        return self.record.seq

    @property
    def robot(self) -> str:
        return self.record.robot

    @property
    def rig(self) -> str:
        return self.record.rig

    @property
    def t(self) -> float:
        """When the pair was published, unix seconds."""
        return self.record.t

    @property
    def labelled(self) -> bool:
        return self.labels_record is not None

    @property
    def directory(self) -> Path:
        return self.root / self.record.dir

    @property
    def cameras(self) -> list[str]:
        """The pair's cameras, from the index alone (no file is read)."""
        suffix = ".std.png"
        return [e.name[: -len(suffix)] for e in self.record.files if e.name.endswith(suffix)]

    def classes(self, camera: str) -> list[str]:
        """The classes labelled on ``camera`` (empty when the pair is unlabelled)."""
        if self.labels_record is None:
            return []
        prefix = f"{camera}.mask."
        names = (e.name for e in self.labels_record.files)
        return [n[len(prefix) : -len(".png")] for n in names if n.startswith(prefix)]

    @property
    def meta(self) -> dict[str, Any]:
        """``pair.json`` (see docs/dataset.md), with ``labels.json`` under ``"labels"`` (``None`` if unlabelled).

        The request's own metadata is ``item.meta["meta"]``.
        """
        if self._meta is None:
            meta = self._read_json(self.record, layout.PAIR_JSON)
            meta["labels"] = self._label_meta()
            self._meta = meta
        return self._meta

    def std(self, camera: str) -> np.ndarray:
        """The white-lit image of ``camera``."""
        return self._image(self._image_info(camera)["std"])

    def uv(self, camera: str) -> list[np.ndarray]:
        """The UV images of ``camera``, one per exposure, in the order of ``uv_exposures``."""
        return [self._image(info) for info in self._image_info(camera)["uv"]]

    def mask(self, camera: str, cls: str) -> np.ndarray:
        """The mask of class ``cls`` on ``camera``: ``uint8``, 0 or 255, the camera's ``(h, w)``."""
        return self._read_png(self._label_file(camera, cls))

    def keypoints(self, camera: str, cls: str) -> list[tuple[float, float]]:
        """``(x, y)`` blob centroids of a keypoint class, in pixels (empty for a mask class)."""
        entry = self._class_entry(camera, cls)
        return [(float(x), float(y)) for x, y in entry["keypoints"]]

    def class_labels(self, camera: str, cls: str) -> dict[str, Any]:
        """Everything ``labels.json`` says of one class on one camera (area, bbox, contrast, ...)."""
        return self._class_entry(camera, cls)

    # ------------------------------------------------------------ internals

    def _label_meta(self) -> dict[str, Any] | None:
        if self.labels_record is None:
            return None
        if self._labels is None:
            self._labels = self._read_json(self.labels_record, layout.LABELS_JSON)
        return self._labels

    def _image_info(self, camera: str) -> dict[str, Any]:
        images = self.meta["images"]
        if camera not in images:
            raise KeyError(f"pair {self.pair_id} has no camera {camera!r}; it has {', '.join(images)}")
        return images[camera]

    def _class_entry(self, camera: str, cls: str) -> dict[str, Any]:
        labels = self._label_meta()
        if labels is None:
            raise KeyError(f"pair {self.pair_id} is not labelled (check item.labelled first)")
        cameras = labels["cameras"]
        if camera not in cameras or cls not in cameras[camera]["classes"]:
            raise KeyError(f"pair {self.pair_id} has no labels of class {cls!r} on camera {camera!r}")
        return cameras[camera]["classes"][cls]

    def _label_file(self, camera: str, cls: str) -> Path:
        name = layout.mask_name(camera, cls)
        if self.labels_record is None or self.labels_record.file(name) is None:
            self._class_entry(camera, cls)  # raises the precise KeyError
            raise KeyError(f"pair {self.pair_id}: {name} is not in the index")
        return self.root / self.labels_record.dir / name

    def _image(self, info: dict[str, Any]) -> np.ndarray:
        image = self._read_png(self.directory / info["file"])
        shape = tuple(info["shape"])
        if image.shape != shape and image.size == np.prod(shape):
            image = image.reshape(shape)  # H x W x 1 is stored as a greyscale PNG
        if image.shape != shape or str(image.dtype) != info["dtype"]:
            raise CorruptFileError(
                self.directory / info["file"],
                f"decodes to {image.shape} {image.dtype}, pair.json says {shape} {info['dtype']}",
            )
        return image

    def _read_png(self, path: Path) -> np.ndarray:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise CorruptFileError(path, "missing, or not a PNG that decodes")
        return image

    def _read_json(self, record: Record, name: str) -> dict[str, Any]:
        path = self.root / record.dir / name
        try:
            return json.loads(path.read_bytes())
        except (OSError, ValueError) as exc:
            raise CorruptFileError(path, f"unreadable ({exc})") from None


@dataclass(frozen=True, slots=True)
class _Catalog:
    """What the index holds, shared by a dataset and its filtered views."""

    root: Path
    pairs: dict[str, Record]
    labels: dict[str, Record]
    problems: tuple[Problem, ...]
    scan: IndexScan


def _catalog(root: Path, check_files: bool) -> _Catalog:
    if not (root / layout.MARKER).is_file() and not (root / layout.INDEX).is_file():
        raise NotADatasetError(f"{root}: no {layout.MARKER} or {layout.INDEX}; is this a luvd dataset directory?")
    scan = read_index(root)
    problems: list[Problem] = []
    kinds: list[dict[str, Record]] = []
    for kind in (layout.KIND_PAIR, layout.KIND_LABELS):
        chosen: dict[str, Record] = {}
        for pair_id, record in scan.latest(kind).items():
            bad = check_sizes(root, record) if check_files else []
            problems.extend(bad)
            if not bad:
                chosen[pair_id] = record
        kinds.append(chosen)
    return _Catalog(root, kinds[0], kinds[1], tuple(problems), scan)


class Dataset(Sequence[Item]):
    """The pairs of one dataset directory, in index order (the order they were committed).

    ``robots`` keeps only those robots' pairs, ``labelled`` only labelled
    (``True``) or unlabelled (``False``) pairs. ``check_files`` (default)
    stats every file the index names and leaves out records whose files are
    missing or short, listing them in :attr:`problems`. Items are built on
    access; a dataset is cheap to pickle.
    """

    def __init__(
        self,
        root: Path | str,
        *,
        robots: Iterable[str] | None = None,
        labelled: bool | None = None,
        check_files: bool = True,
    ) -> None:
        self._cat = _catalog(Path(root), check_files)
        self._ids = self._select(list(self._cat.pairs), robots, labelled)

    @classmethod
    def _view(cls, catalog: _Catalog, ids: list[str]) -> Dataset:
        view = cls.__new__(cls)
        view._cat, view._ids = catalog, ids
        return view

    def _select(self, ids: list[str], robots: Iterable[str] | None, labelled: bool | None) -> list[str]:
        keep = None if robots is None else frozenset(robots)
        return [
            pid
            for pid in ids
            if (keep is None or self._cat.pairs[pid].robot in keep)
            and (labelled is None or (pid in self._cat.labels) == labelled)
        ]

    @property
    def root(self) -> Path:
        return self._cat.root

    @property
    def problems(self) -> tuple[Problem, ...]:
        """Files of records left out because they are missing or short (empty with ``check_files=False``)."""
        return self._cat.problems

    @property
    def pair_ids(self) -> list[str]:
        return list(self._ids)

    @property
    def robots(self) -> list[str]:
        """The robots of this dataset's pairs, in order of first appearance."""
        return list(dict.fromkeys(self._cat.pairs[pid].robot for pid in self._ids))

    def filter(self, *, robots: Iterable[str] | None = None, labelled: bool | None = None) -> Dataset:
        """A view with only the matching pairs (same order)."""
        return self._view(self._cat, self._select(self._ids, robots, labelled))

    def subset(self, pair_ids: Iterable[str]) -> Dataset:
        """A view with only these pairs, in this dataset's order; unknown ids are an error."""
        wanted = set(pair_ids)
        unknown = wanted.difference(self._ids)
        if unknown:
            raise DatasetError(f"{self.root}: no pair {min(unknown)!r} in this dataset ({len(unknown)} unknown)")
        return self._view(self._cat, [pid for pid in self._ids if pid in wanted])

    def get(self, pair_id: str) -> Item:
        """The item of one pair id (``KeyError`` if it is not in this dataset)."""
        if pair_id not in self._cat.pairs or pair_id not in self._ids:
            raise KeyError(pair_id)
        return self._item(pair_id)

    def _item(self, pair_id: str) -> Item:
        return Item(self._cat.root, self._cat.pairs[pair_id], self._cat.labels.get(pair_id))

    def __len__(self) -> int:
        return len(self._ids)

    @overload
    def __getitem__(self, index: int) -> Item: ...

    @overload
    def __getitem__(self, index: slice) -> Dataset: ...

    def __getitem__(self, index: int | slice) -> Item | Dataset:
        if isinstance(index, slice):
            return self._view(self._cat, self._ids[index])
        return self._item(self._ids[index])

    def __iter__(self) -> Iterator[Item]:
        for pair_id in self._ids:
            yield self._item(pair_id)

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, {len(self)} pairs)"


def open_dataset(root: Path | str, **options: Any) -> Dataset:
    """``Dataset(root, **options)``: the pairs of a dataset directory, read lazily."""
    return Dataset(root, **options)
