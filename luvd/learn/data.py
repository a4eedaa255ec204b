"""Training samples from a luvd dataset: std image in, per-class targets out.

A sample is one camera's white-lit image of one labelled pair. The target
has one channel per class: the class's mask (0/1) for ``seg``, or a
Gaussian heatmap of the class's keypoints for ``keypoints``
(:func:`luvd.learn.heatmaps.render`). Keypoint classes carry a mask too
(the towel-corner dots), so ``seg`` learns every class and ``keypoints``
only the keypoint classes.

Training samples are crops at the camera's native resolution (scaled by a
random factor near 1), so a model sees objects at the size they have in a
full frame and :meth:`luvd.learn.model.Model.predict` runs on whole frames
as they come, with no resize to get wrong. Augmentation follows the paper
(rotation, scale and translation, horizontal flip, brightness) as one
OpenCV affine warp applied to the image, to every mask (nearest-neighbour,
so masks stay 0/1) and to the keypoints as points before their heatmaps
are drawn, so targets cannot drift from the image. Every random draw comes
from a generator seeded by ``(seed, epoch, index)``: a sample is the same
whichever worker makes it and whenever, which is what makes a resumed run
continue exactly as an uninterrupted one.

Validation samples are the full image, untouched, padded by the caller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch

from luvd.dataset import Dataset, Item, NotADatasetError, open_dataset
from luvd.errors import LuvdError
from luvd.learn import heatmaps, recipe
from luvd.learn.model import TASKS, Task, to_input

Kind = Literal["mask", "keypoints"]


class TrainingDataError(LuvdError):
    """The dataset cannot be trained on as asked; the message names what and the fix."""


class DatasetNotFoundError(TrainingDataError):
    """No dataset at the path given."""


class NoLabelledPairsError(TrainingDataError):
    """The dataset (or the chosen camera) has no labelled pair to learn from."""


class UnknownTaskError(TrainingDataError):
    """A task other than ``seg`` or ``keypoints``."""


class ClassMissingError(TrainingDataError):
    """A class asked for (or needed by the task) is not labelled where it must be."""


class CameraMissingError(TrainingDataError):
    """The camera asked for is not in the labelled pairs."""


@dataclass(frozen=True, slots=True)
class ClassSpec:
    """One output channel: the class's name and label kind (``mask`` or ``keypoints``)."""

    name: str
    kind: Kind


@dataclass(frozen=True, slots=True)
class DatasetSummary:
    """What training needs to know of a dataset before reading any image (labels.json only)."""

    root: Path
    pairs: int
    labelled: int
    camera: str
    classes: tuple[ClassSpec, ...]
    threshold_hashes: tuple[str, ...]
    labeller_versions: tuple[str, ...]


def open_labelled(root: Path | str) -> tuple[Dataset, int]:
    """The labelled pairs of ``root``, and how many pairs it holds in all.

    Turns "no such directory" and "not a dataset" into errors that say how
    to make one, and an unlabelled dataset into one that says how to label it.
    """
    path = Path(root)
    if not path.exists():
        raise DatasetNotFoundError(
            f"{path}: no such dataset directory; record one with 'luvd store --out {path}' (or 'luvd demo --out {path}')"
        )
    try:
        ds = open_dataset(path)
    except NotADatasetError as exc:
        raise DatasetNotFoundError(f"{exc} (a dataset is what 'luvd store' writes)") from None
    labelled = ds.filter(labelled=True)
    if not len(labelled):
        raise NoLabelledPairsError(
            f"{path}: none of its {len(ds)} pairs is labelled; run the labeller ('luvd label') while 'luvd store' records,"
            " then train on the result"
        )
    return labelled, len(ds)


def task_classes(all_classes: Sequence[ClassSpec], task: str, wanted: Sequence[str] | None = None) -> list[ClassSpec]:
    """The classes a ``task`` model learns: the mask classes for ``seg``, the keypoint classes for ``keypoints``.

    A keypoint class's labels carry masks too (a dot per point), but a few
    pixels each: a segmentation model that learns them as masks spends its
    Dice term on blobs it cannot score on, so ``seg`` takes them only by
    name (or when the dataset has no mask class). ``wanted`` narrows the
    list to those names (in that order); a name the dataset lacks, or a
    mask class for a keypoint model, is an error.
    """
    if task not in TASKS:
        raise UnknownTaskError(f"unknown task {task!r}; use --task seg (masks) or --task keypoints (heatmaps)")
    names = {c.name: c for c in all_classes}
    if wanted:
        missing = [n for n in wanted if n not in names]
        if missing:
            raise ClassMissingError(
                f"class {missing[0]!r} is not labelled in this dataset; it has {', '.join(names) or 'no class'}"
            )
        chosen = [names[n] for n in wanted]
    else:
        chosen = list(all_classes)
        if task == "seg":
            chosen = [c for c in chosen if c.kind == "mask"] or chosen
    if task == "keypoints":
        bad = [c.name for c in chosen if c.kind != "keypoints"]
        if wanted and bad:
            raise ClassMissingError(
                f"class {bad[0]!r} is a mask class; a keypoints model needs keypoint classes (or use --task seg)"
            )
        chosen = [c for c in chosen if c.kind == "keypoints"]
        if not chosen:
            raise ClassMissingError(
                f"no keypoint class among {', '.join(names)}; label one with kind 'keypoints' or use --task seg"
            )
    return chosen


def summarize(ds: Dataset, *, pairs: int | None = None, camera: str | None = None) -> DatasetSummary:
    """Classes, kinds, threshold hashes and labeller versions of the labelled pairs, for one camera.

    Reads only each pair's ``labels.json``. A class counts if every
    labelled pair has it on ``camera``: training on a class some pairs
    never labelled would teach the network that those pairs show none.
    ``camera`` defaults to the first camera of the first labelled pair.
    """
    items = list(ds)
    if not items:
        raise NoLabelledPairsError(f"{ds.root}: no labelled pair to summarise")
    cam = camera or items[0].cameras[0]
    order: dict[str, Kind] = {}
    counts: dict[str, int] = {}
    hashes: set[str] = set()
    versions: set[str] = set()
    have_camera = 0
    for item in items:
        labels = item.meta["labels"] or {}
        hashes.add(str(labels.get("threshold_hash", "")))
        versions.add(str(labels.get("labeller_version", "")))
        cams = labels.get("cameras", {})
        if cam not in cams:
            continue
        have_camera += 1
        for name, entry in cams[cam]["classes"].items():
            order.setdefault(name, entry["kind"])
            counts[name] = counts.get(name, 0) + 1
    if not have_camera:
        known = sorted({c for item in items for c in item.cameras})
        raise CameraMissingError(
            f"{ds.root}: no labelled pair has camera {cam!r}; use --camera with one of {', '.join(known)}"
        )
    if have_camera < len(items):
        raise CameraMissingError(
            f"{ds.root}: only {have_camera} of {len(items)} labelled pairs have labels on camera {cam!r};"
            " choose a camera every pair has with --camera"
        )
    classes = tuple(ClassSpec(n, k) for n, k in order.items() if counts[n] == have_camera)
    if not classes:
        raise ClassMissingError(
            f"{ds.root}: no class is labelled on every pair of camera {cam!r}; relabel with one label config"
        )
    return DatasetSummary(
        root=ds.root,
        pairs=len(items) if pairs is None else pairs,
        labelled=len(items),
        camera=cam,
        classes=classes,
        threshold_hashes=tuple(sorted(hashes - {""})),
        labeller_versions=tuple(sorted(versions - {""})),
    )


# --------------------------------------------------------------------------
# Augmentation.


@dataclass(frozen=True, slots=True)
class Augment:
    """The paper's augmentations, as ranges; :data:`NO_AUGMENT` switches them all off.

    ``scale`` is drawn log-uniformly (zooming in and out equally likely),
    ``translate`` is a fraction of the crop size, ``brightness`` a gain
    ``1 +/- brightness`` with an offset of up to ``brightness * 64`` levels.
    ``focus`` is the fraction of crops centred on a labelled pixel or point
    (the rest fall anywhere): a needle or a towel corner covers a fraction
    of a percent of a frame, and uniform crops of a 640x360 frame mostly
    miss it, which teaches a keypoint model to predict nothing at all.
    ``exact`` is the fraction of crops cut on the source's pixel grid: no
    rotation, no scale, a whole-pixel shift (flip and brightness still
    apply). Any other warp resamples, and bilinear resampling at a
    sub-pixel offset spreads a 1-pixel needle over 2 pixels at half its
    contrast; a model that only ever saw such crops meets sharper needles
    in real frames than it learnt on, and draws them too thick.
    ``paint_cast`` puts half the crops' labelled objects under random
    colour casts of up to that fraction per channel (:func:`cast_objects`),
    against a model that spots the paint's faint tint instead of the object.
    """

    rotate_deg: float = 20.0
    scale: tuple[float, float] = (0.75, 1.33)
    translate: float = 0.1
    flip: float = 0.5
    brightness: float = 0.2
    focus: float = recipe.FOCUS
    exact: float = 0.5
    paint_cast: float = 0.06

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


NO_AUGMENT = Augment(
    rotate_deg=0.0, scale=(1.0, 1.0), translate=0.0, flip=0.0, brightness=0.0, focus=0.0, exact=0.0, paint_cast=0.0
)


#: Classes covering more of a frame than this share get no focused crops (when a smaller class is present).
FOCUS_MAX_SHARE = 0.05


def sample_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    """The generator of one sample's draws: a function of ``(seed, epoch, index)`` alone."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, int(epoch), int(index)])


def draw_affine(
    rng: np.random.Generator,
    src_shape: tuple[int, int],
    size: int,
    aug: Augment,
    centre: tuple[float, float] | None = None,
) -> np.ndarray:
    """A 2x3 matrix mapping source pixels to a ``size x size`` crop (``cv2.warpAffine`` convention).

    The crop's centre is ``centre`` (a pixel ``(x, y)``) when given, else
    uniform over the positions that keep a native-scale crop inside the
    image (the image's centre if it is smaller); then rotation, scale and
    flip about the crop's centre, and a shift. An ``aug.exact`` draw keeps
    the flip and a whole-pixel shift only, so every crop pixel is a source
    pixel.
    """
    h, w = src_shape
    half = size / 2.0
    if centre is not None:
        cx, cy = centre[0] + 0.5, centre[1] + 0.5
    else:
        cx = rng.uniform(half, w - half) if w > size else w / 2.0
        cy = rng.uniform(half, h - half) if h > size else h / 2.0
    lo, hi = aug.scale
    scale = math.exp(rng.uniform(math.log(lo), math.log(hi))) if hi > lo else lo
    angle = math.radians(rng.uniform(-aug.rotate_deg, aug.rotate_deg)) if aug.rotate_deg else 0.0
    flip = -1.0 if rng.random() < aug.flip else 1.0
    tx, ty = (rng.uniform(-aug.translate, aug.translate, 2) * size) if aug.translate else (0.0, 0.0)
    exact = aug.exact > 0 and rng.random() < aug.exact
    if exact:
        scale, angle = 1.0, 0.0
    c, s = math.cos(angle) * scale, math.sin(angle) * scale
    # dst = R(angle) * S(scale) * F(flip) * (src - centre) + (crop centre + shift)
    linear = np.array([[c * flip, -s], [s * flip, c]])
    offset = np.array([half - 0.5 + tx, half - 0.5 + ty]) - linear @ np.array([cx - 0.5, cy - 0.5])
    if exact:
        offset = np.round(offset)  # a whole-pixel shift: no resampling
    # (pixel centres are at integer coordinates; the -0.5 terms keep the crop's centre between pixels)
    return np.hstack([linear, offset[:, None]]).astype(np.float64)


def warp_points(points: Sequence[tuple[float, float]], matrix: np.ndarray) -> list[tuple[float, float]]:
    """Points through a 2x3 affine matrix, as ``(x, y)``."""
    if not len(points):
        return []
    p = np.asarray(points, np.float64).reshape(-1, 2)
    q = p @ matrix[:, :2].T + matrix[:, 2]
    return [(float(x), float(y)) for x, y in q]


def adjust_brightness(image: np.ndarray, rng: np.random.Generator, amount: float) -> np.ndarray:
    """Gain and offset, saturating at 0 and 255: lighting changes between rigs and days."""
    if amount <= 0:
        return image
    gain = 1.0 + rng.uniform(-amount, amount)
    offset = rng.uniform(-amount, amount) * 64.0
    return cv2.convertScaleAbs(image, alpha=gain, beta=offset)


def cast_objects(image: np.ndarray, targets: np.ndarray, rng: np.random.Generator, amount: float) -> np.ndarray:
    """Each labelled object's pixels under a colour cast of its own: per-channel gains in ``1 +/- amount``.

    Dried LUV paint pulls an object's colour a few percent toward the
    paint's under white light. A model can learn that cue instead of the
    object, and then misses the unpainted objects it is deployed on
    (:mod:`luvd.learn.testset` scores exactly those). Random casts of the
    same size over the labelled pixels make the cue unreliable.
    """
    gains = 1.0 + rng.uniform(-amount, amount, (len(targets), 3)).astype(np.float32)
    factor = np.ones(image.shape, np.float32)
    for target, gain in zip(targets, gains):
        factor += target[..., None] * (gain - 1.0)
    return cv2.convertScaleAbs(image.astype(np.float32) * factor)


# --------------------------------------------------------------------------
# The torch Dataset.


class LuvSamples(torch.utils.data.Dataset):
    """``(image, target)`` tensors from labelled pairs: ``3 x S x S`` input, ``C x S x S`` float target.

    ``train=True`` gives augmented ``size`` crops (call :meth:`set_epoch`
    before each epoch so the draws change); ``train=False`` the full,
    unaugmented image (sizes may differ between pairs, so batch 1, or pad).
    ``repeats`` crops of each pair make one epoch (each its own draws), so
    a small dataset still gives a useful number of steps per epoch.
    The image is :func:`luvd.learn.model.to_input`'s form (RGB in
    [-0.5, 0.5]).

    Decoding a pair's PNGs costs about as much as its augmentation, every
    epoch, so up to ``cache_mb`` of decoded images and labels stay in
    memory (500 simulated 640x360 pairs with three classes take ~550 MB).
    The cache is per process: a DataLoader worker starts with an empty one
    and fills its own.
    """

    def __init__(
        self,
        ds: Dataset,
        *,
        camera: str,
        task: Task,
        classes: Sequence[ClassSpec],
        size: int = 256,
        train: bool = True,
        seed: int = 0,
        augment: Augment = Augment(),
        sigma: float = heatmaps.DEFAULT_SIGMA,
        repeats: int = 1,
        cache_mb: float = 0.0,
    ) -> None:
        if task not in TASKS:
            raise UnknownTaskError(f"unknown task {task!r}; use seg or keypoints")
        if size < 16:
            raise ValueError(f"size must be at least 16 pixels, got {size}")
        self.ds = ds
        self.camera = camera
        self.task: Task = task
        self.classes = list(classes)
        self.size = int(size)
        self.train = train
        self.seed = int(seed)
        self.augment = augment if train else NO_AUGMENT
        self.sigma = float(sigma)
        self.repeats = max(1, int(repeats))
        self.epoch = 0
        self.cache_bytes = max(0, int(cache_mb * 2**20))
        self._cache: dict[int, tuple[np.ndarray, list[Any]]] = {}
        self._cached = 0

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_cache"], state["_cached"] = {}, 0  # workers fill their own
        return state

    def set_epoch(self, epoch: int) -> None:
        """Pick the augmentation draws of ``epoch`` (before the loader's iterator is made)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.ds) * self.repeats

    def arrays(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """The sample as numpy: BGR ``uint8`` image ``H x W x 3`` and float32 target ``C x H x W``."""
        image, labels = self._source(index % len(self.ds))
        if not self.train:
            return image, self._targets(labels, image.shape[:2], None)
        rng = sample_rng(self.seed, self.epoch, index)
        centre = self._focus(labels, rng) if rng.random() < self.augment.focus else None
        matrix = draw_affine(rng, image.shape[:2], self.size, self.augment, centre=centre)
        out = cv2.warpAffine(
            image, matrix, (self.size, self.size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
        )
        out = adjust_brightness(out, rng, self.augment.brightness)
        targets = self._targets(labels, (self.size, self.size), matrix)
        if self.task == "seg" and self.augment.paint_cast > 0 and rng.random() < 0.5:
            out = cast_objects(out, targets, rng, self.augment.paint_cast)
        return out, targets

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        image, target = self.arrays(index)
        return to_input(image)[0].contiguous(), torch.from_numpy(target)

    def _source(self, i: int) -> tuple[np.ndarray, list[Any]]:
        """Pair ``i``'s BGR ``uint8`` image and labels, decoded (read-only: they may be the cache's)."""
        hit = self._cache.get(i)
        if hit is not None:
            return hit
        item = self.ds[i]
        image = item.std(self.camera)
        if image.ndim == 2 or image.shape[-1] == 1:
            image = cv2.cvtColor(image.reshape(image.shape[:2]), cv2.COLOR_GRAY2BGR)
        if image.dtype != np.uint8:
            image = (image >> 8).astype(np.uint8) if image.dtype == np.uint16 else image.astype(np.uint8)
        labels = self._labels(item)
        arrays = [image] + [a for a in labels if isinstance(a, np.ndarray)]
        for a in arrays:
            a.setflags(write=False)
        size = sum(a.nbytes for a in arrays)
        if self._cached + size <= self.cache_bytes:
            self._cache[i] = (image, labels)
            self._cached += size
        return image, labels

    def _labels(self, item: Item) -> list[Any]:
        """Per class, as labelled: the keypoints (``keypoints`` task) or the 0/255 mask (``seg``)."""
        if self.task == "keypoints":
            return [item.keypoints(self.camera, c.name) for c in self.classes]
        return [item.mask(self.camera, c.name) for c in self.classes]

    def _focus(self, labels: list[Any], rng: np.random.Generator) -> tuple[float, float] | None:
        """A labelled point, or a pixel of a non-empty mask (class first, then pixel), to centre a crop on.

        Masks covering more than :data:`FOCUS_MAX_SHARE` of the frame are
        skipped while a smaller class is present.
        """
        if self.task == "keypoints":
            points = [p for pts in labels for p in pts]
            return points[int(rng.integers(len(points)))] if points else None
        present = [(m, n) for m in labels if (n := cv2.countNonZero(m))]
        if not present:
            return None
        # A class covering much of the frame (a towel) is in almost every crop
        # anyway: focused crops go to the small ones, which uniform crops miss.
        chosen = [m for m, n in present if n <= FOCUS_MAX_SHARE * m.size] or [m for m, _ in present]
        mask = chosen[int(rng.integers(len(chosen)))]
        flat = np.flatnonzero(mask)
        y, x = divmod(int(flat[rng.integers(len(flat))]), mask.shape[1])
        return float(x), float(y)

    def _targets(self, labels: list[Any], shape: tuple[int, int], matrix: np.ndarray | None) -> np.ndarray:
        h, w = shape
        out = np.zeros((len(self.classes), h, w), np.float32)
        for i, label in enumerate(labels):
            if self.task == "keypoints":
                points = label
                if matrix is not None:
                    points = warp_points(points, matrix)
                out[i] = heatmaps.render(points, (h, w), self.sigma)
            else:
                if matrix is None:
                    out[i] = label > 127
                else:
                    # Resampled as the image is, so a target pixel holds the share of it the
                    # object covers: nearest-neighbour would move a thin needle's edge by up
                    # to half a pixel from where the blurred image puts it.
                    warped = cv2.warpAffine(
                        label, matrix, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
                    )
                    np.multiply(warped, 1.0 / 255.0, out=out[i], casting="unsafe")
        return out

    def keypoints(self, index: int) -> list[list[tuple[float, float]]]:
        """The ground-truth points per class of a validation sample (full image, as labelled)."""
        item = self.ds[index % len(self.ds)]
        return [item.keypoints(self.camera, c.name) for c in self.classes]
