"""Labels from light: colour thresholds on UV images, HDR fusion, calibration."""

from luvd.labelling.threshold import ClassLabel, Labeller, LabelSet

__all__ = ["ClassLabel", "LabelSet", "Labeller"]
