"""The skeleton the workers share, driven by a minimal worker over a real Zenoh bus on loopback."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from luvd_clients.worker import Worker, add_common_arguments, default_name, status_period

from luvd import protocol
from luvd.bus import Bus
from luvd.config import RigConfig, load_rig
from luvd.errors import LuvdError
from luvd.sim.harness import sim_rig_config


@dataclass(frozen=True)
class _Settings:
    name: str
    status_period_s: float = 0.05


class _Status:
    def __init__(self, state: str, n: int) -> None:
        self.state, self.n = state, n

    def encode(self) -> bytes:
        return f"{self.state}:{self.n}".encode()


class _Boom(LuvdError):
    pass


class _Echo(Worker[_Settings]):
    """Counts its ticks; its one task ends on demand; it records what finish() saw."""

    kind = "labeller"
    error = _Boom

    def __init__(self, cfg: RigConfig, settings: _Settings, fail: bool = False) -> None:
        super().__init__(cfg, settings)
        self.fail, self.ticks, self.finished, self.published_states = fail, 0, False, []

    async def start(self, bus: Bus, stack: contextlib.AsyncExitStack, stop: asyncio.Event) -> list[asyncio.Task[Any]]:
        self.declare_token(bus)

        async def work() -> None:
            if self.fail:
                return  # a forever-task that ends has crashed, quietly or not
            await asyncio.Event().wait()

        return [asyncio.create_task(work())]

    async def finish(self, tasks: list[asyncio.Task[Any]]) -> None:
        self.finished = True

    def status(self) -> _Status:
        return _Status(self.state, self.ticks)

    def tick(self) -> None:
        self.ticks += 1

    def published(self, status: Any) -> None:
        self.published_states.append(status.state)


@pytest.fixture
def cfg(tmp_path: Path) -> RigConfig:
    return sim_rig_config(world_dir=tmp_path)


async def test_a_worker_reports_holds_its_token_and_says_stopping_last(cfg: RigConfig) -> None:
    worker = _Echo(cfg, _Settings("w1"))
    stop = asyncio.Event()
    async with Bus(cfg.zenoh) as bus:  # the daemon's end: the worker dials it
        statuses = bus.subscribe(protocol.worker_status_key(cfg.rig, "labeller", "w1"), capacity=64)
        tokens = bus.liveliness_subscriber(protocol.worker_tokens_selector(cfg.rig, "labeller"))
        task = asyncio.create_task(worker.run(stop))
        first = await asyncio.wait_for(statuses.get(), 10)
        assert first.payload.to_bytes().startswith(b"running:")
        token = await asyncio.wait_for(tokens.get(), 10)
        assert token.key_expr == protocol.worker_token_key(cfg.rig, "labeller", "w1")
        stop.set()
        await asyncio.wait_for(task, 10)
    assert worker.finished and worker.ticks >= 1
    assert worker.published_states[-1] == "stopping"


async def test_a_task_that_ends_stops_the_worker_with_its_error(cfg: RigConfig) -> None:
    worker = _Echo(cfg, _Settings("w2"), fail=True)
    async with Bus(cfg.zenoh):
        with pytest.raises(_Boom, match="labeller task .* ended"):
            await asyncio.wait_for(worker.run(asyncio.Event()), 10)
    assert not worker.finished  # a crash is not a drain


def test_the_shared_flags_and_the_status_period_default(cfg: RigConfig) -> None:
    p = argparse.ArgumentParser()
    add_common_arguments(p, name_default="host-pid")
    args = p.parse_args(["--name", "w", "--status-period", "0.5"])
    assert (args.name, status_period(args, cfg)) == ("w", 0.5)
    args = p.parse_args([])
    assert args.config is None and status_period(args, cfg) == load_rig(None).publish.status_period_s
    assert protocol.validate_name("worker", default_name("labeller"))
