"""The lamp driver interface."""

from __future__ import annotations

from abc import abstractmethod
from typing import Literal

from luvd.runtime.resource import AsyncResource

Role = Literal["uv", "white"]


class Light(AsyncResource):
    """A switchable lamp (in practice a smart plug). Use it as an async context manager.

    Every method raises :class:`luvd.errors.LightsUnavailable` when the plug
    cannot be reached in time; none of them blocks longer than the driver's
    timeout.
    """

    def __init__(self, name: str, role: Role) -> None:
        self.name = name
        self.role = role

    @abstractmethod
    async def open(self) -> None:
        """Connect. A plug that is down does not fail this: it is retried on use."""

    @abstractmethod
    async def close(self) -> None:
        """Disconnect. Safe to call twice."""

    @abstractmethod
    async def set(self, on: bool, *, deadman_s: float | None = None) -> None:
        """Switch the relay and confirm it.

        With ``deadman_s`` (UV only) the plug is also told to switch itself off
        after that many seconds, so a dead daemon cannot leave UV on.
        """

    @abstractmethod
    async def state(self) -> bool:
        """Read the relay state back from the plug."""

    @property
    @abstractmethod
    def supports_deadman(self) -> bool | None:
        """Whether the plug accepted a countdown rule; None until tried."""
