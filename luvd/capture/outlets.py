"""Where the daemon's images leave it: verified pairs, and the live stream between captures.

Encoding copies megabytes, so it runs on one low-priority thread
(:func:`bulk_executor`), never on the event loop and never ahead of the
replies robots are waiting for.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Executor, ThreadPoolExecutor
from typing import Any

import zenoh

from luvd import protocol
from luvd.bus import Bus, RetainingPublisher
from luvd.capture.photometry import Look
from luvd.capture.scheduler import Ticket
from luvd.capture.sequencer import Cycle, Sequencer
from luvd.config import PublishConfig, RigConfig

log = logging.getLogger(__name__)

#: Nice value for the thread that encodes pairs and live frames.
BULK_NICE = 10
#: Robots whose pair counts the status carries at most: the busiest.
STATUS_ROBOTS = 256


def bulk_executor() -> ThreadPoolExecutor:
    """One low-priority thread for encoding pairs and live frames.

    Encoding a pair copies megabytes in one go, and it starts the moment the
    robot's reply goes out. On a small lab PC that copy would take the core
    the reply (and the robot reading it) needs next; at a lower CPU priority
    it waits those few hundred microseconds instead. Linux sets nice values
    per thread; elsewhere the thread keeps the normal priority.
    """

    def lower_priority() -> None:
        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), BULK_NICE)

    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="luvd-bulk", initializer=lower_priority)


class PairOutlet:
    """Where pairs leave the daemon: each through its own advanced publisher, the newest retained.

    The retention window (``publish.retention_pairs`` pairs, at most
    ``publish.retention_mib``) is what lets a storage writer that restarts,
    or lost pairs on the way, still get them: it asks the caches for their
    history on start and fetches single missing ``seq``s later (see
    docs/protocol.md, "Retention and recovery"). Pairs go out with
    congestion control BLOCK, as before. Tests that play the daemon publish
    through this class too, so that they exercise what the daemon does.
    """

    def __init__(self, bus: Bus, cfg: PublishConfig, *, seq_start: int) -> None:
        self.seq_start = seq_start
        self._pub: RetainingPublisher = bus.retaining_publisher(
            limit=cfg.retention_pairs, max_bytes=cfg.retention_mib << 20, congestion=zenoh.CongestionControl.BLOCK
        )

    async def publish(self, pair: protocol.PairMessage, data: bytes) -> None:
        """Publish ``pair``, already encoded as ``data``, on its key (off the event loop)."""
        await asyncio.to_thread(self._pub.put, pair.key, data, pair.seq)

    def status(self) -> protocol.RetentionStatus:
        held = self._pub.retained()
        return protocol.RetentionStatus(
            pairs=held.count,
            bytes=held.bytes,
            limit_pairs=held.limit,
            limit_bytes=held.max_bytes,
            seq_start=self.seq_start,
            first_seq=held.first_seq,
            last_seq=held.last_seq,
            evicted=held.evicted,
        )


class Outlets:
    """The pairs of delivered cycles, and white-lit frames for the live stream, published."""

    def __init__(
        self,
        cfg: RigConfig,
        bus: Bus,
        outlet: PairOutlet,
        bulk: Executor,
        sequencer: Sequencer,
        *,
        capturing: Callable[[], bool],
        unix: Callable[[float], float],
    ) -> None:
        self.cfg = cfg
        self.rig = cfg.rig
        self.bus = bus
        self.outlet = outlet
        self.sequencer = sequencer
        self.capturing = capturing
        self.unix = unix
        self._bulk = bulk
        #: Delivered cycles waiting to be published, with their tickets.
        self.queue: asyncio.Queue[tuple[list[Ticket], Cycle]] = asyncio.Queue(maxsize=16)
        self.published = 0
        self.pairs_per_robot: Counter[str] = Counter()
        self._live_last: dict[str, float] = {}
        self._live_seq: dict[str, int] = {}
        self._live_pending: dict[str, Look] = {}
        self._live_event = asyncio.Event()

    async def put(self, tickets: list[Ticket], cycle: Cycle) -> None:
        try:
            self.queue.put_nowait((tickets, cycle))
        except asyncio.QueueFull:
            await self.queue.put((tickets, cycle))

    async def drain(self, timeout: float) -> None:
        """Wait up to ``timeout`` for every queued pair to be out."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.queue.join(), timeout)

    async def publish_pairs(self) -> None:
        """Every delivered cycle's pairs, one per robot, in the order the replies went out."""
        while True:
            tickets, cycle = await self.queue.get()
            loop = asyncio.get_running_loop()
            cameras = await loop.run_in_executor(self._bulk, self.encode_shots, cycle)
            robots = [t.robot for t in tickets]
            for ticket in tickets:
                reply = ticket.outcome
                message = protocol.PairMessage(
                    pair_id=reply.pair_id,
                    seq=reply.seq,
                    rig=self.rig,
                    robot=ticket.robot,
                    request_id=ticket.request.request_id,
                    meta=ticket.request.meta,
                    t_request=self.unix(ticket.t_arrival),
                    t_published=time.time(),
                    coalesced_with=[r for r in robots if r != ticket.robot],
                    lights={name: {"role": cfg.role} for name, cfg in self.cfg.lights.items()},
                    cameras=cameras,
                )
                data = await loop.run_in_executor(self._bulk, message.encode, self.cfg.publish.encoding)
                await self.outlet.publish(message, data)
                self.published += 1
                self.pairs_per_robot[ticket.robot] += 1
                if len(self.pairs_per_robot) > 4 * STATUS_ROBOTS:  # robots named afresh per run: forget the idlest
                    self.pairs_per_robot = Counter(dict(self.pairs_per_robot.most_common(STATUS_ROBOTS)))
            self.queue.task_done()  # a stopping daemon waits for this (see drain)

    def encode_shots(self, cycle: Cycle) -> dict[str, Any]:
        """Images of a cycle in wire form, once for every robot that shares it."""
        out: dict[str, Any] = {}
        for name, shot in cycle.shots.items():
            cam = self.cfg.cameras[name]
            out[name] = protocol.CameraShot(
                std=shot.std.frame.image,
                t_std=self.unix(shot.std.t_start),
                std_exposure=shot.std_settings[0],
                std_gain=shot.std_settings[1],
                uv=[lk.frame.image for lk in shot.uv],
                uv_exposures=[e for e, _ in shot.exposures],
                uv_gain=cam.uv_gain,
                t_uv=[self.unix(lk.t_start) for lk in shot.uv],
                white_balance_k=cam.white_balance_k,
                uv_fused=None,
                verify={"white_ratio": shot.white_ratio, "uv_ratio": shot.uv_ratio, "motion": shot.motion},
            )
        return out

    def on_frame(self, name: str, item: Look) -> None:
        """A camera's new frame (on the event loop): kept for the live stream if it is a white-lit one, at most ``live_fps``."""
        if self.capturing():
            return
        fps = self.cfg.publish.live_fps
        if fps <= 0 or item.t_start - self._live_last.get(name, 0.0) < 1.0 / fps:
            return
        if not self.sequencer.is_white_frame(name, item):
            return
        self._live_last[name] = item.t_start
        self._live_pending[name] = item
        self._live_event.set()

    async def publish_live(self) -> None:
        enc = self.cfg.publish.encoding
        while True:
            await self._live_event.wait()
            self._live_event.clear()
            pending, self._live_pending = self._live_pending, {}
            for name, item in pending.items():
                # Checked again here: a capture may have started since the frame came in.
                if self.capturing() or not self.sequencer.is_white_frame(name, item):
                    continue
                cam = self.cfg.cameras[name]
                seq = self._live_seq.get(name, 0) + 1
                self._live_seq[name] = seq
                frame = protocol.LiveFrame(
                    rig=self.rig,
                    camera=name,
                    seq=seq,
                    t=self.unix(item.t_start),
                    exposure=cam.std_exposure,
                    gain=cam.std_gain,
                    image=item.frame.image,
                )
                data = await asyncio.get_running_loop().run_in_executor(self._bulk, frame.encode, enc)
                await self.bus.put(protocol.live_key(self.rig, name), data)
