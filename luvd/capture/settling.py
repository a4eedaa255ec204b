"""Reading frames until a command shows: the closed loops every step of a cycle waits with.

Nothing in the capture core sleeps to let things settle. A step sends its
command and then reads frames until their statistics and timestamps show
that it took effect, bounded by a timeout, and a loop that runs out of time
says why:

- a frame counts only if its exposure *started* after the command it
  depends on (buffered frames are skipped by timestamp);
- light or an exposure has settled when two consecutive frames agree in
  brightness, and, after a switch, differ from the light before it.
"""

from __future__ import annotations

import time
from collections.abc import AsyncGenerator, Callable, Sequence
from contextlib import aclosing

from luvd.capture.feed import CameraFeed
from luvd.capture.photometry import Look, ratio
from luvd.config import CameraConfig
from luvd.config.capture import VerifyConfig
from luvd.errors import LightingNotVerified

#: Frames past its deadline that a settling loop still waits for the next
#: frame: a live camera delivers one by then, so a loop that runs out of time
#: reports its own reason (LightingNotVerified), not a camera that is fine.
DEADLINE_FRAMES = 2

Setting = tuple[float, float]


class Settling:
    """The cameras' settings for each lighting, and the loops that wait for them to show."""

    def __init__(self, feeds: dict[str, CameraFeed], cameras: dict[str, CameraConfig], verify: VerifyConfig) -> None:
        self.feeds = feeds
        self.cameras = cameras
        self.verify = verify

    def std(self, name: str) -> Setting:
        cam = self.cameras[name]
        return (cam.std_exposure, cam.std_gain)

    def uv_settings(self, name: str) -> list[Setting]:
        cam = self.cameras[name]
        return [(e, cam.uv_gain) for e in cam.uv_exposures]

    def uv_setting(self, name: str, i: int) -> Setting:
        return self.uv_settings(name)[i]

    def max_exposures(self, names: Sequence[str]) -> int:
        return max(len(self.uv_settings(n)) for n in names)

    async def settle_at(
        self,
        name: str,
        setting: tuple[float, float],
        t_light: float,
        timeout: float,
        *,
        learn: dict[str, int] | None = None,
        unlike: Look | None = None,
    ) -> Look:
        """Set ``setting`` if needed and return the first frame confirmed stable.

        With ``unlike``, frames as bright as it (the light before a switch)
        do not count: the switch has not shown yet.
        """
        feed = self.feeds[name]
        after = t_light
        if feed.settings != setting:
            before = feed.latest
            change = await feed.set_exposure(*setting)
            after = max(after, change.t_effect - feed.period / 2)
            if learn is not None and name not in learn and before is not None:
                measured = await self.learn_delay(feed, before, change.t_sent, timeout)
                if measured is not None:
                    learn[name] = measured
        return await self.settled(feed, after, timeout, unlike=unlike)

    async def learn_delay(self, feed: CameraFeed, before: Look, t_sent: float, timeout: float) -> int | None:
        """Frames between a setting and the first frame that shows it.

        ``None`` when a frame went missing on the way (a busy machine can
        make the driver drop one): then the count would be too high, and the
        next exposure change measures again.
        """
        start = feed.frame_start_at(t_sent)
        item = await feed.next(after=start - feed.period / 2, timeout=timeout)
        deadline = time.monotonic() + timeout
        while abs(ratio(before, item) - 1.0) <= self.verify.settle_tolerance:
            if time.monotonic() > deadline:
                return None
            prev = item
            item = await feed.next(after=item.t_start + feed.period / 2, timeout=timeout)
            if item.frame.index != prev.frame.index + 1:
                return None
        return max(1, round((item.t_start - start) / feed.period))

    async def settled(self, feed: CameraFeed, after: float, timeout: float, *, unlike: Look | None = None) -> Look:
        """The second of the first two agreeing frames at or after ``after``.

        The second, because the first of a pair that agrees within the
        tolerance may still have caught the last per cent of a lamp's ramp.
        With ``unlike``, a pair that also agrees with it does not count.
        """
        tol = self.verify.settle_tolerance
        prev: Look | None = None
        failure = f"camera {feed.name!r}: light or exposure did not settle within {timeout:.2f} s"
        async with aclosing(frames(feed, after, timeout, lambda _: failure)) as looks:
            async for cur in looks:
                settled = prev is not None and abs(ratio(prev, cur) - 1.0) <= tol
                if settled and (unlike is None or abs(ratio(unlike, cur) - 1.0) > tol):
                    return cur
                prev = cur
        raise AssertionError("unreachable: frames() ends by raising")


async def frames(
    feed: CameraFeed, after: float, timeout: float, failure: Callable[[Look], str]
) -> AsyncGenerator[Look, None]:
    """Each new frame starting at or after ``after``, until ``timeout`` has passed.

    Then it raises ``LightingNotVerified(failure(last frame))``: every
    closed-loop wait here ends either with the frame it wanted or with the
    reason it never came. Past the deadline it still waits a couple of frame
    periods for a frame, so that a live camera gets its turn to speak.
    """
    deadline = time.monotonic() + timeout
    item = await feed.next(after=after, timeout=timeout)
    while True:
        yield item
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise LightingNotVerified(failure(item))
        item = await feed.next(after=item.t_start + feed.period / 2, timeout=remaining + DEADLINE_FRAMES * feed.period)
