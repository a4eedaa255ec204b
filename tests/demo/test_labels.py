"""The demo's label scoring: each pair is scored against the scene its camera really showed."""

from __future__ import annotations

import numpy as np

from luvd import protocol
from luvd.demo.labels import SceneLog


def shot(t_std: float, exposure: float) -> protocol.CameraShot:
    image = np.zeros((4, 4, 3), np.uint8)
    return protocol.CameraShot(
        std=image,
        t_std=t_std,
        std_exposure=exposure,
        std_gain=20.0,
        uv=[image],
        uv_exposures=[50.0],
        uv_gain=20.0,
        t_uv=[t_std + 0.1],
        verify={"white_ratio": 1.0, "uv_ratio": 1.0, "motion": 0.0},
    )


def test_a_move_during_the_first_half_of_the_std_exposure_is_the_scene_of_the_pair() -> None:
    # The simulated camera takes the scene set by the middle of each exposure
    # (luvd.sim.camera): at 30 fps and 60 % of a frame, 10 ms after it starts.
    log = SceneLog(initial_seed=1, clock_offset=1000.0)
    log.record(5.000, 2)
    log.record(5.006, 3)  # 6 ms into the frame below
    log.record(6.000, 4)
    frame = shot(t_std=1005.0, exposure=60.0)  # wall time: monotonic 5.000
    assert log.seed_at(5.0) == 2  # the frame's start alone would name the scene before
    assert log.seed_of(frame, fps=30.0) == 3
    assert log.seed_of(shot(t_std=1005.0, exposure=10.0), fps=30.0) == 2  # mid-exposure at 1.7 ms: still scene 2
    assert log.seed_of(shot(t_std=1004.0, exposure=60.0), fps=30.0) == 1  # before any move: the initial scene


def test_the_clock_offset_is_taken_when_the_log_starts() -> None:
    import time

    before = time.time() - time.monotonic()
    log = SceneLog(initial_seed=0)
    after = time.time() - time.monotonic()
    assert min(before, after) - 1e-3 <= log.clock_offset <= max(before, after) + 1e-3
