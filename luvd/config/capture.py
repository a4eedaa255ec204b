"""How a capture cycle runs, is verified and is scheduled."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from luvd.config.base import Section


class VerifyConfig(Section):
    """Thresholds that decide whether a pair may be published.

    Brightness is compared per unit of exposure x gain against what the
    start-up calibration measured, so the thresholds are ratios, not levels.
    """

    #: A std frame must be at least this fraction of calibrated white brightness.
    white_min_ratio: float = Field(default=0.5, gt=0, le=1)
    #: A UV frame must be at most this fraction of calibrated white brightness ...
    uv_max_white_ratio: float = Field(default=0.45, gt=0, le=1)
    #: ... and at least this multiple of the calibrated dark level.
    uv_min_dark_ratio: float = Field(default=1.8, ge=1)
    #: Two frames of one lighting count as "settled" within this relative change.
    settle_tolerance: float = Field(default=0.06, gt=0, le=0.5)
    #: Mean absolute difference (8-bit levels, after exposure normalisation)
    #: above which the scene is said to have moved.
    motion_threshold: float = Field(default=8.0, gt=0)
    #: Fraction of the image that may exceed ``motion_threshold`` before the
    #: scene counts as moved (sensor noise and flicker stay below it).
    motion_fraction: float = Field(default=0.004, gt=0, le=1)
    #: A UV frame at each exposure must match the calibrated exposure ratio
    #: within this relative error, or it is taken to be stale.
    exposure_tolerance: float = Field(default=0.12, gt=0, le=1)


class CaptureConfig(Section):
    """Capture cycle, UV safety and the request queue."""

    #: Hard bound on continuous UV-on time, enforced by the daemon and, where
    #: the plug allows, by a countdown rule on the plug itself.
    max_uv_s: float = Field(default=5.0, gt=0, le=600)
    #: Upper bound on closed-loop settling for one lighting or exposure.
    settle_timeout_s: float = Field(default=1.0, gt=0, le=30)
    #: ``white_first`` ends every cycle back on white with a closing frame that
    #: must match the std frame, so any move in between is caught.
    #: ``alternate`` keeps UV on for a queued follow-up request and captures it
    #: UV-first, saving one toggle per back-to-back pair, but cannot see a move
    #: while both lamps are dark during a switch-over.
    ordering: Literal["alternate", "white_first"] = "white_first"
    #: Attempts per request when verification fails, within its deadline.
    max_attempts: int = Field(default=3, ge=1, le=10)
    #: Requests from different robots that arrive within the coalescing
    #: window share one light cycle.
    coalesce: bool = True
    coalesce_window_ms: float = Field(default=20.0, ge=0, le=2000)
    queue_limit: int = Field(default=32, ge=1, le=10000)
    per_robot_limit: int = Field(default=8, ge=1, le=10000)
    default_deadline_ms: int = Field(default=10000, ge=1, le=3_600_000)
    max_deadline_ms: int = Field(default=120000, ge=1, le=3_600_000)
    verify: VerifyConfig = Field(default_factory=VerifyConfig)
