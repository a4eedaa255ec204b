"""How masks are compared, in one place: labels against ground truth, predictions against labels.

:func:`iou` is ``None`` when both masks are empty: there was nothing to find
and nothing was found, so the image says nothing about the class. A caller
that averages skips it (:func:`mean`); a caller that scores a scene whose
truth is known to be empty decides itself what that is worth, and says so.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np


def iou(pred: np.ndarray, truth: np.ndarray) -> float | None:
    """Intersection over union of two masks (any non-zero pixel is in); ``None`` when both are empty."""
    p, t = pred.astype(bool, copy=False), truth.astype(bool, copy=False)
    union = int(np.count_nonzero(p | t))
    if union == 0:
        return None
    return int(np.count_nonzero(p & t)) / union


def mean(values: Iterable[float | None]) -> float | None:
    """The mean of the defined values; ``None`` if none is."""
    defined = [v for v in values if v is not None]
    return sum(defined) / len(defined) if defined else None


def percentile(values: Sequence[float], q: float) -> float | None:
    """The ``q``-th percentile by nearest rank (a value that occurred), to 4 decimals; ``None`` if empty.

    Nearest rank, not interpolation: a latency figure should be one a
    request really saw.
    """
    if not values:
        return None
    ordered = sorted(values)
    k = min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))
    return round(ordered[k], 4)
