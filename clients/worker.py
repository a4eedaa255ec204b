"""The skeleton every bus worker shares: the labeller, the storage writer and live inference.

A worker reaches the rig's bus (and redials it), sets up its subscriptions
and its liveliness token, runs its tasks until it is told to stop or one of
them dies, drains what it holds, and publishes a last status on the way
out. What differs is what it subscribes to, what its tasks do and how it
drains: those are the three hooks, :meth:`Worker.start`,
:meth:`Worker.finish` and :meth:`Worker.status`. A status goes out every
``status_period_s`` from the moment the bus is reached, so a worker that
waits (for a disk, a model, its peers) says so.

The command line's shared part is here too: ``--config``, ``--name`` and
``--status-period`` mean the same for every worker.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import re
import socket
import time
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar, Generic, Protocol, TypeVar

import zenoh

from luvd import __version__, protocol
from luvd.bus import Bus, client_config, reaching
from luvd.config import RigConfig, ZenohConfig
from luvd.errors import LuvdError
from luvd.runtime.tasks import cancel_all, unless_stopped, until_stopped


class Settings(Protocol):
    """What the skeleton reads of a worker's settings (frozen dataclasses, so read-only)."""

    @property
    def name(self) -> str: ...

    @property
    def status_period_s(self) -> float: ...


class Status(Protocol):
    def encode(self) -> bytes: ...


S = TypeVar("S", bound=Settings)


class Worker(ABC, Generic[S]):
    """One worker of one rig; :meth:`run` serves until ``stop`` is set."""

    #: The worker kind in key expressions (``luv/<rig>/@worker/<kind>/<name>``).
    kind: ClassVar[str]
    #: What a task that died, or a bad setting, is raised as.
    error: ClassVar[type[LuvdError]]
    #: The state its status reports until it is stopping.
    initial_state: ClassVar[str] = "running"

    def __init__(self, cfg: RigConfig, settings: S, zenoh_cfg: ZenohConfig | None = None) -> None:
        self.cfg = cfg
        self.rig = cfg.rig
        self.settings = settings
        self.name = settings.name
        self.zenoh_cfg = zenoh_cfg or client_config(cfg.zenoh)
        self.state = self.initial_state
        self._t0 = time.monotonic()

    async def run(self, stop: asyncio.Event) -> None:
        """Serve until ``stop`` is set, then :meth:`finish` and publish the last status."""
        self._t0 = time.monotonic()
        async with contextlib.AsyncExitStack() as stack:
            bus = await unless_stopped(stop, stack.enter_async_context(reaching(self.zenoh_cfg)))
            if bus is None:
                return  # stopped while the daemon or router was still unreachable
            reporter = asyncio.create_task(self._report(bus), name="status")
            stack.push_async_callback(cancel_all, [reporter])
            tasks = await self.start(bus, stack, stop)
            if tasks is None:
                return  # stopped while starting
            stack.push_async_callback(cancel_all, tasks)
            await until_stopped(stop, [*tasks, reporter], error=self.error, what=self.kind)
            self.state = "stopping"
            await self.finish(tasks)
            with contextlib.suppress(zenoh.ZError):
                await self.publish_status(bus)

    @abstractmethod
    async def start(
        self, bus: Bus, stack: contextlib.AsyncExitStack, stop: asyncio.Event
    ) -> list[asyncio.Task[Any]] | None:
        """Subscribe, declare the token (:meth:`declare_token`) and start the tasks to run; ``None`` if stopped."""

    @abstractmethod
    async def finish(self, tasks: list[asyncio.Task[Any]]) -> None:
        """Stop taking work and drain what is held; the tasks are cancelled afterwards in any case."""

    @abstractmethod
    def status(self) -> Status:
        """The worker's report now."""

    def tick(self) -> None:
        """Housekeeping before each status (expiry, takeover); nothing by default."""

    def published(self, status: Any) -> None:
        """Called with each status once it is out; nothing by default."""

    def declare_token(self, bus: Bus) -> None:
        """The liveliness token that tells the others this worker is here."""
        bus.liveliness_token(protocol.worker_token_key(self.rig, self.kind, self.name))

    def uptime_s(self) -> float:
        return time.monotonic() - self._t0

    def status_head(self, state: str | None = None) -> dict[str, Any]:
        """The fields every worker's status starts with (see :class:`~luvd.protocol.WorkerStatus`)."""
        return {
            "rig": self.rig,
            "worker": self.name,
            "version": __version__,
            "state": self.state if state is None else state,
            "t": time.time(),
            "uptime_s": self.uptime_s(),
        }

    async def publish_status(self, bus: Bus) -> None:
        status = self.status()
        await bus.put_control(protocol.worker_status_key(self.rig, self.kind, self.name), status.encode())
        self.published(status)

    async def _report(self, bus: Bus) -> None:
        while True:
            self.tick()
            await self.publish_status(bus)
            await asyncio.sleep(self.settings.status_period_s)  # the publication period


# --------------------------------------------------------------------------
# Command line.


def default_name(fallback: str) -> str:
    """``<host>-<pid>``, made a valid name: unique enough on a lab network."""
    raw = f"{socket.gethostname()}-{os.getpid()}"
    name = re.sub(r"[^A-Za-z0-9_-]+", "-", raw).strip("-")
    return name[-64:] or f"{fallback}-{os.getpid()}"


def add_common_arguments(p: argparse.ArgumentParser, *, name_default: str) -> None:
    """``--config``, ``--name`` and ``--status-period``, as every worker takes them."""
    p.add_argument("--config", type=Path, help="rig TOML file (default: the embedded simulated rig)")
    p.add_argument("--name", default=None, help=f"this worker's name, [A-Za-z0-9_-]{{1,64}} (default: {name_default})")
    p.add_argument(
        "--status-period",
        type=float,
        default=None,
        help="seconds between status messages (default: the rig's publish.status_period_s)",
    )


def status_period(args: argparse.Namespace, cfg: RigConfig) -> float:
    """``--status-period``, or the rig's ``publish.status_period_s``."""
    return float(args.status_period) if args.status_period is not None else cfg.publish.status_period_s
