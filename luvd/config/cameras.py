"""Cameras and their exposure settings for each lighting."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from luvd.config.base import Section, invalid

#: A simulated paint: a named colour, or an OpenCV hue.
PaintColour = Literal["red", "orange", "yellow", "green", "blue", "pink"] | Annotated[float, Field(ge=0, le=180)]


class SimCameraConfig(Section):
    """Physics of the simulated camera; defaults match the benchmark rig."""

    #: Frames the driver queues before it drops new ones, as V4L2 does.
    buffer_frames: int = Field(default=4, ge=1, le=32)
    #: Sensor noise, standard deviation in 8-bit levels at gain 1.
    noise: float = Field(default=2.0, ge=0, le=50)
    #: Light that leaks in from the room while every lamp is off (fraction of white).
    ambient: float = Field(default=0.02, ge=0, le=1)
    task: Literal["towel", "cables", "needles", "mixed"] = "mixed"
    seed: int = 0
    #: Which parts are painted, and with what: class (towel, towel_corner,
    #: cable, needle) to a colour (red, orange, yellow, green, blue, pink) or
    #: an OpenCV hue. Unset: towel yellow, its corners pink, cables green,
    #: needles red. A part whose class is left out is there, unpainted.
    paints: dict[Literal["towel", "towel_corner", "cable", "needle"], PaintColour] | None = None
    #: Paint the scene (False gives the unpainted variants used for test sets).
    painted: bool = True
    #: Chance that the scene moves while a capture is in progress.
    motion_during_capture: float = Field(default=0.0, ge=0, le=1)


class CameraConfig(Section):
    """One camera. Exposure units are the driver's own."""

    driver: Literal["sim", "opencv"]
    #: opencv: a device index ("0"), a V4L2 path, a video file or an image
    #: sequence pattern ("frames/%04d.png"). Unused by the sim driver.
    device: str = ""
    width: int = Field(default=640, ge=16, le=8192)
    height: int = Field(default=360, ge=16, le=8192)
    fps: float = Field(default=30.0, gt=0, le=240)
    std_exposure: float = Field(default=100.0, gt=0)
    std_gain: float = Field(default=20.0, ge=0)
    uv_exposures: list[float] = Field(
        default_factory=lambda: [100.0, 80.0, 60.0, 40.0, 20.0], min_length=1, max_length=16
    )
    uv_gain: float = Field(default=20.0, ge=0)
    #: Fixed white balance in kelvin; None leaves the camera's setting alone.
    white_balance_k: int | None = Field(default=4600, ge=1000, le=15000)
    #: A new exposure applies from this many frames after the one in progress
    #: (the sensor's pipeline). The daemon waits this long before it trusts a
    #: frame to have the new exposure, whatever the driver.
    exposure_delay_frames: int = Field(default=2, ge=1, le=10)
    sim: SimCameraConfig = Field(default_factory=SimCameraConfig)

    @model_validator(mode="after")
    def _opencv_has_device(self) -> CameraConfig:
        if self.driver == "opencv" and not self.device.strip():
            raise invalid("device", 'the opencv driver needs a device, e.g. "/dev/video0", "0" or "frames/%04d.png"')
        return self
