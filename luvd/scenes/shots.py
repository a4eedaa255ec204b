"""A simulated scene shot as a rig's camera would: its std frame and its UV exposures.

The simulated camera (:mod:`luvd.sim.camera`) integrates the lamps over
each exposure; a settled capture is white light alone for the std frame
and UV alone for each UV frame, which is what these give without a clock.
Exposures are the driver's units: percent of the frame period, gain 20 = 1x.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from luvd.config import CameraConfig
from luvd.protocol import CameraShot, Image
from luvd.scenes import Scene, render

__all__ = ["EXPOSURE_FULL", "GAIN_NOMINAL", "camera_frames", "painted_shot"]

#: Driver units of the simulated camera: exposure in percent of the frame period, gain 20 is 1x.
EXPOSURE_FULL = 100.0
GAIN_NOMINAL = 20.0
#: How the benches light a scene: the sim's nominal ambient leak and read noise, gain 1.
_LOOK: dict[str, Any] = {"ambient": 0.02, "gain": 1.0, "noise": 2.0}


def _factor(exposure: float) -> float:
    return min(max(float(exposure), 0.0), EXPOSURE_FULL) / EXPOSURE_FULL


def camera_frames(
    scene: Scene, camera: CameraConfig, rng: np.random.Generator, *, uv_exposures: Sequence[float] | None = None
) -> tuple[np.ndarray, list[np.ndarray]]:
    """The std frame and one UV frame per exposure (the camera's own unless given), with its room light and noise."""
    look: dict[str, Any] = {"ambient": camera.sim.ambient, "noise": camera.sim.noise, "rng": rng}
    std = render(
        scene, white=1.0, uv=0.0, exposure=_factor(camera.std_exposure), gain=camera.std_gain / GAIN_NOMINAL, **look
    )
    exposures = camera.uv_exposures if uv_exposures is None else uv_exposures
    uv = [
        render(scene, white=0.0, uv=1.0, exposure=_factor(e), gain=camera.uv_gain / GAIN_NOMINAL, **look)
        for e in exposures
    ]
    return std, uv


def painted_shot(
    scene: Scene,
    *,
    std_exposure: float,
    std_gain: float,
    uv_exposures: Sequence[float],
    uv_gain: float,
    rng: np.random.Generator,
    t: float,
) -> CameraShot:
    """The std frame under white light and one UV frame per exposure (percent of the frame period), taken at ``t``."""
    std = render(scene, white=1.0, uv=0.0, exposure=1.0, rng=rng, **_LOOK)
    uv: list[Image] = [render(scene, white=0.0, uv=1.0, exposure=e / 100.0, rng=rng, **_LOOK) for e in uv_exposures]
    return CameraShot(
        std=std,
        t_std=t,
        std_exposure=float(std_exposure),
        std_gain=float(std_gain),
        uv=uv,
        uv_exposures=[float(e) for e in uv_exposures],
        uv_gain=float(uv_gain),
        t_uv=[t + (i + 1) / 10 for i in range(len(uv))],
        verify={"white_ratio": 1.0, "uv_ratio": 0.2, "motion": 0.0},
    )
