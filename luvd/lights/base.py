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

    def __init__(self, name: str, role: Role, where: str) -> None:
        self.name = name
        self.role = role
        #: Where the lamp is, for messages a person acts on (a plug's host:port).
        self.where = where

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

    @property
    @abstractmethod
    def reachable(self) -> bool:
        """Whether the last call to the plug succeeded."""

    @property
    @abstractmethod
    def wanted(self) -> bool | None:
        """The state luvd last asked for (None before the first ask), restored after the plug comes back."""

    @abstractmethod
    async def probe_deadman(self) -> bool:
        """Whether the plug takes countdown rules, clearing any stale one (a dead daemon's) on the way."""

    async def misconfigured(self) -> tuple[str, str] | None:
        """``(key, reason)`` when the plug answers, but not as its config says (a protocol, port or account that
        is wrong); ``None`` when it behaves or cannot be told from a plug that is down."""
        return None

    @abstractmethod
    async def ensure(self) -> bool:
        """Read the relay back, re-send :attr:`wanted` if the plug lost it, and return the relay state."""
