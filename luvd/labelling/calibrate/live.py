"""A sweep captured from a running daemon: a pair's UV exposures are the sweep.

The only part of calibration that needs a live rig; the bus and the robot
client are imported when a capture is asked for, not before.
"""

from __future__ import annotations

import asyncio
import time
from typing import TYPE_CHECKING

from ... import protocol
from ...config import RigConfig
from .errors import CalibrationError
from .sweep import Sweep

if TYPE_CHECKING:
    from ...bus import Inbox, Message

__all__ = ["capture_sweep"]


async def capture_sweep(
    cfg: RigConfig, *, camera: str | None = None, robot: str = "calibrate", timeout: float = 10.0, pairs: int = 1
) -> list[Sweep]:
    """Sweeps from a running daemon, one per pair: each pair's UV exposures are its sweep.

    Calibration pools the pairs; move the scene between them, if a robot
    can, so they show more paint and more of what is not paint.
    """
    from clients.robot import RigClient

    from ...bus import Bus, client_config

    protocol.validate_name("robot", robot)
    cam = camera or next(iter(cfg.cameras))
    if cam not in cfg.cameras:
        raise CalibrationError(f"no camera {cam!r} in rig {cfg.rig!r}; it has {', '.join(cfg.cameras)}")
    got: list[protocol.CameraShot] = []
    async with Bus(client_config(cfg.zenoh)) as bus:
        client = RigClient(cfg.rig, bus=bus)
        await client.wait_for_daemon(timeout=min(timeout, 10.0))
        # Subscribed before asking: a pair published before its reply is read would be missed.
        inbox = bus.subscribe(protocol.pairs_selector(cfg.rig, robot), capacity=4)
        for n in range(pairs):
            result = await client.capture(robot, meta={"purpose": "calibrate", "n": n}, cameras=[cam], timeout=timeout)
            got.append(await _pair_shot(inbox, result.pair_id, cam, timeout))
    return [
        Sweep(s.std, tuple(s.uv), tuple(float(e) for e in s.uv_exposures), source=f"{cfg.rig}-{cam}-{n}")
        for n, s in enumerate(got)
    ]


async def _pair_shot(inbox: Inbox[Message], pair_id: str, camera: str, timeout: float) -> protocol.CameraShot:
    """The camera's shot from the pair ``pair_id``, skipping any other pair of this robot."""
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise CalibrationError(f"pair {pair_id} was captured but never arrived within {timeout:.0f} s")
        try:
            msg = await asyncio.wait_for(inbox.get(), remaining)
        except TimeoutError:
            continue
        pair = protocol.PairMessage.decode(msg.payload.to_bytes())
        if pair.pair_id == pair_id:
            return pair.cameras[camera]
