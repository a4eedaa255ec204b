"""``luvd bench label``: which classes its targets are timed with."""

from __future__ import annotations

from luvd.bench.label import TARGET_CLASSES, target_config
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
