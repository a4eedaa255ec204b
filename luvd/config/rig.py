"""The whole rig file."""

from __future__ import annotations

import warnings
from typing import Any

from pydantic import Field, model_validator

from luvd.config.base import MovedKey, Name, Section, invalid
from luvd.config.bus import ZenohConfig
from luvd.config.cameras import CameraConfig
from luvd.config.capture import CaptureConfig
from luvd.config.labels import LabelConfig
from luvd.config.lights import LightConfig
from luvd.config.publish import PublishConfig
from luvd.config.sim import SimConfig


class RigConfig(Section):
    """One workspace under one set of lights, shared by several robots."""

    rig: Name
    zenoh: ZenohConfig = Field(default_factory=ZenohConfig)
    lights: dict[Name, LightConfig]
    cameras: dict[Name, CameraConfig]
    capture: CaptureConfig = Field(default_factory=CaptureConfig)
    publish: PublishConfig = Field(default_factory=PublishConfig)
    labels: LabelConfig = Field(default_factory=LabelConfig)
    sim: SimConfig = Field(default_factory=SimConfig)

    @model_validator(mode="before")
    @classmethod
    def _moved_keys(cls, data: Any) -> Any:
        """``cameras.<name>.sim.exposure_delay_frames`` is read as ``cameras.<name>.exposure_delay_frames``.

        The delay describes every sensor, not only the simulated one, and the
        daemon once read it from the ``sim`` table for OpenCV cameras too.
        Both keys at once must agree.
        """
        cameras = data.get("cameras") if isinstance(data, dict) else None
        if not isinstance(cameras, dict):
            return data
        moved = {}
        for name, cam in cameras.items():
            sim = cam.get("sim") if isinstance(cam, dict) else None
            if not isinstance(sim, dict) or "exposure_delay_frames" not in sim:
                moved[name] = cam
                continue
            old_key, new_key = f"cameras.{name}.sim.exposure_delay_frames", f"cameras.{name}.exposure_delay_frames"
            old = sim["exposure_delay_frames"]
            if "exposure_delay_frames" in cam and cam["exposure_delay_frames"] != old:
                raise invalid(
                    old_key, f"is {old!r} but {new_key} is {cam['exposure_delay_frames']!r}; keep only {new_key}"
                )
            warnings.warn(MovedKey(old_key, new_key), stacklevel=2)
            rest = {k: v for k, v in sim.items() if k != "exposure_delay_frames"}
            moved[name] = {**cam, "exposure_delay_frames": old, "sim": rest}
        return {**data, "cameras": moved}

    @model_validator(mode="after")
    def _rig_is_complete(self) -> RigConfig:
        roles = {light.role for light in self.lights.values()}
        missing = {"uv", "white"} - roles
        if missing:
            raise invalid(
                "lights",
                f"needs at least one plug with role {' and '.join(repr(r) for r in sorted(missing))}",
            )
        if not self.cameras:
            raise invalid("cameras", 'needs at least one camera, e.g. [cameras.cam0] with driver = "sim"')
        seen: dict[tuple[str, int], dict[int | str | None, str]] = {}
        for name, light in self.lights.items():
            outlets = seen.setdefault((light.host, light.port), {})
            if light.outlet in outlets:
                where = f"{light.host}:{light.port}"
                where = where if light.outlet is None else f"outlet {light.outlet!r} of {where}"
                raise invalid(f"lights.{name}.port", f"{where} is already used by light {outlets[light.outlet]!r}")
            if outlets and (light.outlet is None or None in outlets):
                other = next(iter(outlets.values()))
                raise invalid(
                    f"lights.{name}.outlet",
                    f"{light.host}:{light.port} is shared with light {other!r}: lights on one strip each name "
                    "their outlet (index from 0, or the socket's name)",
                )
            outlets[light.outlet] = name
        if self.capture.default_deadline_ms > self.capture.max_deadline_ms:
            raise invalid("capture.default_deadline_ms", "must not exceed capture.max_deadline_ms")
        return self

    def lights_with_role(self, role: str) -> dict[str, LightConfig]:
        return {name: light for name, light in self.lights.items() if light.role == role}
