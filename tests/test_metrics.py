"""One IoU for every comparison of masks, and one mean that skips what says nothing."""

from __future__ import annotations

import numpy as np
import pytest

from luvd.metrics import iou, mean, percentile


def test_iou_of_overlapping_masks_of_any_dtype() -> None:
    a = np.zeros((4, 4), bool)
    b = a.copy()
    a[0, :2] = True
    assert iou(a, b) == 0.0
    b[0, 1:3] = True
    assert iou(a, b) == pytest.approx(1 / 3)
    assert iou(a.astype(np.uint8) * 255, b) == pytest.approx(1 / 3)
    assert iou(b, b) == 1.0


def test_iou_of_two_empty_masks_is_undefined_not_perfect() -> None:
    empty = np.zeros((4, 4), np.uint8)
    assert iou(empty, empty) is None


def test_the_mean_skips_undefined_values() -> None:
    assert mean([0.5, None, 1.0]) == pytest.approx(0.75)
    assert mean([None, None]) is None
    assert mean([]) is None


def test_a_percentile_is_a_value_that_occurred() -> None:
    values = [5.0, 1.0, 3.0, 2.0, 4.0]
    assert (percentile(values, 0), percentile(values, 50), percentile(values, 100)) == (1.0, 3.0, 5.0)
    assert percentile([1.0, 2.0], 50) in (1.0, 2.0)
    assert percentile([], 95) is None
