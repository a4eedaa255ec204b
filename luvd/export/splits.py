"""The split names and fractions both exports share."""

from __future__ import annotations

from collections.abc import Sequence

from luvd.dataset.reader import Dataset
from luvd.dataset.split import split
from luvd.errors import LuvdError

SPLIT_NAMES = ("train", "val", "test")


class ExportError(LuvdError):
    """An export that cannot be written as asked."""


def parse_fractions(text: str) -> tuple[float, ...]:
    """``"0.8,0.1,0.1"`` -> fractions for train, val and test."""
    try:
        fractions = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise ExportError(f"--split {text!r}: give up to three fractions, e.g. 0.8,0.1,0.1") from None
    if not 1 <= len(fractions) <= 3 or any(f < 0 for f in fractions) or sum(fractions) <= 0:
        raise ExportError(f"--split {text!r}: give one to three non-negative fractions, e.g. 0.8,0.1,0.1")
    return fractions


def named_splits(ds: Dataset, fractions: Sequence[float], seed: int) -> dict[str, Dataset]:
    """``{"train": ..., "val": ..., "test": ...}`` by pair, labelled pairs only, empty splits dropped."""
    labelled = ds.filter(labelled=True)
    return {name: part for name, part in zip(SPLIT_NAMES, split(labelled, fractions, seed)) if len(part)}
