"""Helpers shared by the integration tests."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import sys
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from luvd_clients.robot import RigClient

from luvd import __version__, protocol
from luvd.bus import Bus, Inbox, client_config
from luvd.sim.harness import DaemonMode, SimRig
from luvd.sim.plug import SimPlug
from luvd.sim.relay import SimulatedPlug
from luvd.sim.world import LampReader

#: Bound for waits that should end at once; only there so a broken daemon fails instead of hanging.
HANG_S = 15.0


@contextlib.asynccontextmanager
async def subscription(bus: Bus, key: str) -> AsyncIterator[asyncio.Queue[tuple[str, bytes]]]:
    """``(key, payload)`` of every sample on ``key``, copied out on arrival.

    Large payloads arrive in Zenoh shared memory, and with the daemon in this
    process a sample held for a while can be overwritten by later messages
    (zenoh 1.10). Copying in the callback keeps what was received, so the
    checks judge the daemon and not that. (``Bus.subscribe`` copies too; this
    keeps the tests independent of the code under test.)
    """
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue[tuple[str, bytes]] = asyncio.Queue()

    def on_sample(sample: zenoh.Sample) -> None:
        item = (str(sample.key_expr), sample.payload.to_bytes())
        with contextlib.suppress(RuntimeError):  # the loop is gone: the test is over
            loop.call_soon_threadsafe(queue.put_nowait, item)

    sub = bus.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample))
    try:
        yield queue
    finally:
        await asyncio.to_thread(sub.undeclare)


async def wait_status(
    inbox: Inbox[zenoh.Sample],
    predicate: Callable[[protocol.Status], bool],
    what: str,
    *,
    after: float,
    timeout: float = HANG_S,
) -> protocol.Status:
    """The first status built after unix time ``after`` that satisfies ``predicate``."""
    deadline = time.monotonic() + timeout
    last: protocol.Status | None = None
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            pytest.fail(f"no status with {what} within {timeout} s; last: {last}")
        try:
            sample = await asyncio.wait_for(inbox.get(), remaining)
        except TimeoutError:
            continue
        status = protocol.Status.decode(sample.payload.to_bytes())
        if status.t <= after:
            continue
        last = status
        if predicate(status):
            return status


# -- small well-formed messages, as workers get them --------------------------------

#: The size of :func:`pair_message` images: small, so tests stay fast.
H, W = 48, 64


def pair_message(rig: str, seq: int, robot: str = "arm-1") -> protocol.PairMessage:
    """A one-camera pair of random images, its ``pair_id`` made from ``seq``."""
    rng = np.random.default_rng(seq)
    shot = protocol.CameraShot(
        std=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        t_std=1.0,
        std_exposure=100.0,
        std_gain=1.0,
        uv=[rng.integers(0, 256, (H, W, 3), dtype=np.uint8)],
        uv_exposures=[1.0],
        uv_gain=1.0,
        t_uv=[1.1],
        verify={"white_ratio": 1.0, "uv_ratio": 0.2, "motion": 0.0},
    )
    return protocol.PairMessage(
        pair_id=f"{seq:032x}",
        seq=seq,
        rig=rig,
        robot=robot,
        request_id=f"{robot}:{seq}",
        t_request=time.time(),
        t_published=time.time(),
        lights={"uv": {"role": "uv"}},
        cameras={"cam0": shot},
    )


def cable_mask() -> np.ndarray:
    mask = np.zeros((H, W), np.uint8)
    mask[10:20, 20:30] = 255  # 100 pixels
    return mask


def label_message(rig: str, seq: int, robot: str = "arm-1", pair_id: str | None = None) -> protocol.LabelMessage:
    """The labels of :func:`pair_message` ``(rig, seq, robot)``: a 100-pixel cable and no towel."""
    cable = protocol.ClassLabels.from_mask(cable_mask(), kind="mask", area=100, bbox=(20, 10, 10, 10))
    towel = protocol.ClassLabels.from_mask(np.zeros((H, W), np.uint8), kind="mask", area=0, bbox=None)
    return protocol.LabelMessage(
        pair_id=pair_id or f"{seq:032x}",
        seq=seq,
        rig=rig,
        robot=robot,
        worker="w1",
        labeller_version=__version__,
        threshold_hash="0" * 16,
        hdr="best",
        t_labelled=time.time(),
        label_ms=1.0,
        cameras={"cam0": protocol.CameraLabels(shape=(H, W), classes={"cable": cable, "towel": towel})},
    )


def on_intervals(plug: SimPlug) -> list[tuple[float, float]]:
    """When the plug's lamp was on, from the world file it writes (the last span open-ended)."""
    out: list[tuple[float, float]] = []
    start: float | None = None
    for tr in LampReader(plug.lamp_path).state().transitions:
        if tr.on and start is None:
            start = tr.t
        elif not tr.on and start is not None:
            out.append((start, tr.t))
            start = None
    if start is not None:
        out.append((start, math.inf))
    return out


async def wait_until(predicate: Callable[[], bool], what: str, timeout: float = 2.0, interval: float = 0.005) -> float:
    """Bounded poll, for state that nothing announces (a relay, a lamp file): when it held; fails at the deadline."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"not true within {timeout} s: {what}")
        await asyncio.sleep(interval)
    return time.monotonic()


async def run_kasa_cli(port: int, *args: str) -> tuple[int, str]:
    """python-kasa's own command line tool against a plug on loopback: ``(exit code, output)``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("KASA_")}
    kasa_cli = Path(sys.executable).parent / "kasa"
    proc = await asyncio.create_subprocess_exec(
        str(kasa_cli),
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        *args,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT,
        env=env,
    )
    try:
        async with asyncio.timeout(15):
            out, _ = await proc.communicate()
    except TimeoutError:
        proc.kill()
        await proc.wait()
        raise
    return proc.returncode or 0, out.decode(errors="replace")


@dataclass
class Rig:
    """A simulated rig with its daemon, a bus of the test's own and a robot on it."""

    sim: SimRig
    bus: Bus
    robot: RigClient

    @property
    def uv(self) -> SimulatedPlug:
        return self.sim.plug("uv")

    def pairs(self) -> Inbox[Any]:
        """Every pair the daemon publishes from now on, for every robot."""
        return self.bus.subscribe(protocol.pairs_selector(self.sim.cfg.rig), capacity=32)

    async def status(
        self, pred: Callable[[protocol.Status], bool], what: str, timeout: float = 10.0
    ) -> protocol.Status:
        """The first status message that satisfies ``pred``."""
        inbox = self.bus.subscribe(protocol.status_key(self.sim.cfg.rig), capacity=4)
        return await wait_status(inbox, pred, what, after=0.0, timeout=timeout)


@contextlib.asynccontextmanager
async def sim_rig(daemon: DaemonMode = "task", **overrides: Any) -> AsyncIterator[Rig]:
    """A :class:`Rig` whose daemon reports often: waiting for "idle" costs less."""
    overrides["publish"] = {"status_period_s": 0.25, **overrides.get("publish", {})}
    async with SimRig(daemon=daemon, **overrides) as sim, Bus(client_config(sim.cfg.zenoh)) as bus:
        yield Rig(sim, bus, RigClient(sim.cfg.rig, bus=bus))
