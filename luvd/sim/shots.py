"""A simulated scene as the daemon would publish it: one verified camera shot, for benches that play the daemon."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..protocol import CameraShot
from .scene import Scene, render

#: How the benches light a scene: the sim's nominal ambient leak and read noise, gain 1.
_LOOK = {"ambient": 0.02, "gain": 1.0, "noise": 2.0}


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
    uv = [render(scene, white=0.0, uv=1.0, exposure=e / 100.0, rng=rng, **_LOOK) for e in uv_exposures]
    return CameraShot(
        std=std, t_std=t, std_exposure=float(std_exposure), std_gain=float(std_gain),
        uv=uv, uv_exposures=[float(e) for e in uv_exposures], uv_gain=float(uv_gain),
        t_uv=[t + (i + 1) / 10 for i in range(len(uv))],
        verify={"white_ratio": 1.0, "uv_ratio": 0.2, "motion": 0.0},
    )
