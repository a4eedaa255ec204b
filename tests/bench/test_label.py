"""``luvd bench label``: which classes its targets are timed with."""

from __future__ import annotations

import math

import cv2

from luvd.bench.label import TARGET_CLASSES, bench_hdr, target_config
from luvd.config import load_rig


def test_the_targets_are_timed_on_the_issues_three_classes_and_every_class_beside() -> None:
    rig = load_rig(None)  # the simulated rig: the three, and the towel painted all over
    assert set(TARGET_CLASSES) < set(rig.labels.classes)
    three = target_config(rig)
    assert list(three.labels.classes) == list(TARGET_CLASSES)
    assert three.labels.classes["cable"] == rig.labels.classes["cable"]
    # A rig without those classes is timed as it is.
    other = rig.model_copy(
        update={"labels": rig.labels.model_copy(update={"classes": {"cable": rig.labels.classes["cable"]}})}
    )
    assert target_config(other) is other


def test_bench_hdr_times_both_methods_and_restores_opencv_threads():
    """How much faster ``best`` is lives in the bench's figures; here only
    that it measures both methods and leaves OpenCV as it found it."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        t = bench_hdr(320, 180, repeats=2)
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)
    assert set(t) == {"hdr_best_ms", "hdr_mertens_ms"}
    assert all(math.isfinite(v) and v > 0 for v in t.values())
