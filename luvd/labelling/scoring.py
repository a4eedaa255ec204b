"""Scoring labels against ground truth: mask IoU and keypoints matched one to one.

Shared by ``luvd eval-labels`` on simulated scenes and on a lab's pair folder.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["MATCH_PX", "KeypointMatch", "match_keypoints"]

#: A predicted keypoint this far from every true one is extra (and the true one missing).
MATCH_PX = 20.0


@dataclass(frozen=True, slots=True)
class KeypointMatch:
    """Predicted keypoints against true ones, matched one to one."""

    distances: tuple[float, ...]  # px, one per matched pair
    missing: int  # true keypoints with no prediction within the match radius
    extra: int  # predictions with no true keypoint within it


def match_keypoints(
    pred: Sequence[Sequence[float]] | np.ndarray,
    truth: Sequence[Sequence[float]] | np.ndarray,
    max_px: float = MATCH_PX,
) -> KeypointMatch:
    """Match predictions to truths minimising the total distance.

    Exhaustive over assignments while that is small (4 corners against a
    handful of predictions: at most a few thousand), greedy nearest pairs
    beyond; pairs farther apart than ``max_px`` are split into one missing
    and one extra, so one stray blob cannot hide behind an average.
    """
    p = np.asarray(pred, np.float64).reshape(-1, 2)
    t = np.asarray(truth, np.float64).reshape(-1, 2)
    if len(p) == 0 or len(t) == 0:
        return KeypointMatch((), len(t), len(p))
    d = np.hypot(p[:, None, 0] - t[None, :, 0], p[:, None, 1] - t[None, :, 1])
    pairs = _assign(d)
    kept = [d[i, j] for i, j in pairs if d[i, j] <= max_px]
    return KeypointMatch(tuple(float(x) for x in kept), len(t) - len(kept), len(p) - len(kept))


def _assign(d: np.ndarray) -> list[tuple[int, int]]:
    n_p, n_t = d.shape
    transpose = n_p < n_t  # permute over the larger side
    m = d.T if transpose else d
    big, small = m.shape
    if math.perm(big, small) <= 50_000:
        cols = np.arange(small)
        best = min(itertools.permutations(range(big), small), key=lambda rows: float(m[list(rows), cols].sum()))
        pairs = list(zip(best, range(small)))
    else:
        pairs = _greedy(m)
    return [(j, i) for i, j in pairs] if transpose else pairs


def _greedy(m: np.ndarray) -> list[tuple[int, int]]:
    order = np.dstack(np.unravel_index(np.argsort(m, axis=None), m.shape))[0]
    used_r: set[int] = set()
    used_c: set[int] = set()
    out = []
    for r, c in order:
        if r not in used_r and c not in used_c:
            used_r.add(int(r))
            used_c.add(int(c))
            out.append((int(r), int(c)))
    return out
