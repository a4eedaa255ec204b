"""A sweep captured from a running daemon: a pair's UV exposures are the sweep.

The only part of calibration that needs a live rig; the bus and the robot
client are imported when a capture is asked for, not before.
"""

from __future__ import annotations

import asyncio
import time
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ... import protocol
from ...config import RigConfig
from .errors import CalibrationError
from .sweep import Sweep

if TYPE_CHECKING:
    from ...bus import Inbox, Message

__all__ = ["capture_sweep"]


async def capture_sweep(
    cfg: RigConfig, *, camera: str | None = None, robot: str = "calibrate", timeout: float = 10.0, pairs: int = 1
) -> Sweep:
    """A sweep from a running daemon: its UV exposures are the sweep.

    With ``pairs`` > 1 the pairs are stacked, so statistics pool over them
    (move the scene between them, if a robot can, to see more paint).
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
    return _stack([s.std for s in got], [s.uv for s in got], [s.uv_exposures for s in got], f"rig {cfg.rig!r} camera {cam!r}")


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


def _stack(stds: list[np.ndarray], uvs: list[list[np.ndarray]], exposures: list[list[float]], source: str) -> Sweep:
    if any(list(e) != list(exposures[0]) for e in exposures):
        raise CalibrationError(f"{source}: the pairs have different UV exposures; calibrate them separately")
    std = cv2.vconcat(stds) if len(stds) > 1 else stds[0]
    uv = tuple(cv2.vconcat([u[i] for u in uvs]) if len(uvs) > 1 else uvs[0][i] for i in range(len(uvs[0])))
    return Sweep(std, uv, tuple(float(e) for e in exposures[0]), source=source)
