"""What the daemon publishes, and how."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Section


class PublishConfig(Section):
    """Image encoding and stream rates.

    ``raw`` suits one host (Zenoh moves it through shared memory); ``png`` is
    lossless and several times smaller for links between hosts. JPEG is not
    offered: its chroma subsampling shifts hue and erases thin masks.
    """

    encoding: Literal["raw", "png"] = "raw"
    live_fps: float = Field(default=10.0, ge=0, le=120)
    status_period_s: float = Field(default=1.0, gt=0, le=60)
    max_meta_bytes: int = Field(default=4096, ge=0, le=65536)
