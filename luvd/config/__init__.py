"""Typed rig configuration, one module per area (as Frigate does it).

Every model forbids unknown keys, and every failure becomes a
:class:`luvd.errors.ConfigError` naming the file, the key and a fix.
"""

from .base import NAME_PATTERN, Name
from .bus import TlsConfig, ZenohConfig
from .cameras import CameraConfig, SimCameraConfig
from .capture import CaptureConfig, VerifyConfig
from .labels import Cleanup, HsvRange, LabelClass, LabelConfig, LeakModel
from .lights import LightConfig
from .load import EMBEDDED_SIM, load_model, load_rig, validate
from .publish import PublishConfig
from .rig import RigConfig
from .sim import SimConfig

__all__ = [
    "EMBEDDED_SIM",
    "NAME_PATTERN",
    "CameraConfig",
    "CaptureConfig",
    "Cleanup",
    "HsvRange",
    "LabelClass",
    "LabelConfig",
    "LeakModel",
    "LightConfig",
    "Name",
    "PublishConfig",
    "RigConfig",
    "SimCameraConfig",
    "SimConfig",
    "TlsConfig",
    "VerifyConfig",
    "ZenohConfig",
    "load_model",
    "load_rig",
    "validate",
]
