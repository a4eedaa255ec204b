"""The camera driver interface.

The sequencer never trusts a frame because of when it was *read*: drivers
queue frames (V4L2 keeps several buffers), so a frame read right after a
light toggle can predate it. Every frame therefore carries the time its
exposure started, and :meth:`Camera.grab` skips anything older than asked.
"""

from __future__ import annotations

import time
from abc import abstractmethod
from dataclasses import dataclass, field

import numpy as np

from luvd.errors import CameraUnavailable
from luvd.runtime.resource import AsyncResource


@dataclass(frozen=True, slots=True)
class Frame:
    """One image and when it was taken.

    ``t_start`` and ``t_end`` are ``time.monotonic()`` seconds: the start of
    the exposure and the moment the driver had the whole frame. Drivers that
    cannot know the exposure start estimate it from the frame period.
    """

    image: np.ndarray  # H x W x 3, uint8, BGR
    t_start: float
    t_end: float
    index: int


@dataclass
class CameraInfo:
    """What a driver could and could not set, for status and start-up logs."""

    manual_exposure: bool = True
    white_balance: bool = True
    warnings: list[str] = field(default_factory=list)


class Camera(AsyncResource):
    """An open camera. Use it as an async context manager."""

    def __init__(self, name: str, fps: float) -> None:
        self.name = name
        self.fps = fps
        self.info = CameraInfo()

    @property
    def frame_period(self) -> float:
        return 1.0 / self.fps

    @abstractmethod
    async def open(self) -> None:
        """Open the device; raise :class:`CameraUnavailable` if it cannot be."""

    @abstractmethod
    async def close(self) -> None:
        """Release the device. Safe to call twice."""

    @abstractmethod
    async def set_exposure(self, exposure: float, gain: float) -> float:
        """Ask for a new exposure and gain; return the monotonic time it was sent.

        The setting takes effect some frames later; callers detect that from
        the frames themselves, never by sleeping.
        """

    @abstractmethod
    async def set_white_balance(self, kelvin: int | None) -> None:
        """Fix the white balance (None: leave it), so colour thresholds hold."""

    @abstractmethod
    async def next_frame(self, timeout: float) -> Frame:
        """The next frame the driver has, possibly an old buffered one.

        Raise :class:`CameraUnavailable` if none arrives within ``timeout``.
        """

    async def grab(self, *, after: float, timeout: float) -> Frame:
        """The first frame whose exposure started at or after ``after``."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise CameraUnavailable(f"camera {self.name!r}: no frame newer than the request within {timeout:.2f} s")
            frame = await self.next_frame(remaining)
            if frame.t_start >= after:
                return frame
