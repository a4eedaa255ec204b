"""Train/val/test splits by pair, deterministic for a seed.

A pair's split depends on nothing but its id and the seed: SHA-256 of
``"<seed>:<pair_id>"`` gives it a point in [0, 1) and the fractions cut that
interval. So a split is the same on every machine and run, pairs appended
later never move an existing pair to another split, and the cameras of one
pair (one scene) always stay together. The sizes follow the fractions
statistically, not exactly (a few pairs either way on small datasets).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence

from luvd.dataset.errors import DatasetError
from luvd.dataset.reader import Dataset

_SCALE = float(1 << 64)


def split_point(pair_id: str, seed: int) -> float:
    """Where a pair falls in [0, 1) for ``seed``."""
    digest = hashlib.sha256(f"{seed}:{pair_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / _SCALE


def assign(pair_id: str, fractions: Sequence[float], seed: int = 0) -> int:
    """The index of the split (into ``fractions``) that ``pair_id`` belongs to."""
    total = _check(fractions)
    point, edge = split_point(pair_id, seed) * total, 0.0
    for i, fraction in enumerate(fractions):
        edge += fraction
        if point < edge:
            return i
    return max(i for i, f in enumerate(fractions) if f > 0)  # rounding at the very top


def split(ds: Dataset, fractions: Sequence[float] = (0.8, 0.1, 0.1), seed: int = 0) -> tuple[Dataset, ...]:
    """One view of ``ds`` per fraction (e.g. train, val, test), each in ``ds``'s order.

    Fractions need not sum to 1: they are weights. Every pair is in exactly
    one split.
    """
    _check(fractions)
    buckets: list[list[str]] = [[] for _ in fractions]
    for pair_id in ds.pair_ids:
        buckets[assign(pair_id, fractions, seed)].append(pair_id)
    return tuple(ds.subset(ids) for ids in buckets)


def _check(fractions: Sequence[float]) -> float:
    if not fractions or any(not math.isfinite(f) or f < 0 for f in fractions) or sum(fractions) <= 0:
        raise DatasetError(f"split fractions must be non-negative numbers with a positive sum, got {tuple(fractions)}")
    return float(sum(fractions))
