"""Keypoint heatmaps: targets peak where the points are, and peaks come back within a fraction of a pixel."""

from __future__ import annotations

import numpy as np
import pytest

from luvd.learn.heatmaps import peaks, render


def test_a_rendered_heatmap_peaks_at_one_on_each_point() -> None:
    hm = render([(10.0, 20.0), (40.0, 5.0)], (32, 64), sigma=2.0)
    assert hm.shape == (32, 64) and hm.dtype == np.float32
    assert hm[20, 10] == pytest.approx(1.0) and hm[5, 40] == pytest.approx(1.0)
    assert hm[0, 63] == 0.0
    assert not render([(-50.0, -50.0)], (8, 8)).any()  # a point pushed off the image leaves no trace


def test_peaks_find_every_point_strongest_first_with_sub_pixel_error() -> None:
    points = [(12.3, 7.6), (40.0, 22.0), (55.5, 3.2)]
    hm = render(points, (32, 64), sigma=2.0)
    found = peaks(hm, threshold=0.5, min_distance=3)
    assert len(found) == 3
    for x, y in points:
        assert min(np.hypot(x - fx, y - fy) for fx, fy in found) < 0.5
    assert peaks(hm * 0.4, threshold=0.5) == []
    weaker = np.maximum(render(points[:1], (32, 64)) * 0.8, render(points[1:2], (32, 64)))
    first, second = peaks(weaker, threshold=0.5)
    assert np.hypot(first[0] - 40.0, first[1] - 22.0) < 0.5 and np.hypot(second[0] - 12.3, second[1] - 7.6) < 0.5
