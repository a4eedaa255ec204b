"""What the daemon publishes, and how."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from luvd.config.base import Section


class PublishConfig(Section):
    """Image encoding, stream rates and the retention window.

    ``raw`` suits one host (Zenoh moves it through shared memory); ``png`` is
    lossless and several times smaller for links between hosts. JPEG is not
    offered: its chroma subsampling shifts hue and erases thin masks.

    The retention window is what makes a storage writer's restart lossless:
    the daemon keeps its newest pairs (``retention_pairs``, at most
    ``retention_mib`` of encoded messages, whichever bound is hit first) in
    Zenoh advanced-publisher caches, and each labeller its newest
    ``retention_labels`` label messages; a subscriber that (re)starts asks
    for them. It costs the daemon about ``retention_mib`` of RAM once full.
    """

    encoding: Literal["raw", "png"] = "raw"
    live_fps: float = Field(default=10.0, ge=0, le=120)
    status_period_s: float = Field(default=1.0, gt=0, le=60)
    max_meta_bytes: int = Field(default=4096, ge=0, le=65536)
    retention_pairs: int = Field(default=512, ge=1, le=100000)
    retention_mib: int = Field(default=1024, ge=1, le=1048576)
    retention_labels: int = Field(default=1024, ge=1, le=100000)
