"""Typed rig configuration, one module per area (as Frigate does it).

Every model forbids unknown keys, and every failure becomes a
:class:`luvd.errors.ConfigError` naming the file, the key and a fix.
"""

from luvd.config.base import NAME_PATTERN, Name
from luvd.config.bus import TlsConfig, ZenohConfig
from luvd.config.cameras import CameraConfig, SimCameraConfig
from luvd.config.capture import CaptureConfig, VerifyConfig
from luvd.config.labels import Cleanup, HsvRange, LabelClass, LabelConfig, LeakModel
from luvd.config.lights import LightConfig
from luvd.config.load import EMBEDDED_SIM, load_model, load_rig, validate
from luvd.config.publish import PublishConfig
from luvd.config.rig import RigConfig
from luvd.config.sim import SimConfig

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
