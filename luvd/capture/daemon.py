"""The daemon: lifecycle, wiring and the capture loop.

Resources are entered in one ``AsyncExitStack`` so they leave in reverse
order on any exit path, and the UV safe state is pushed onto that stack
right after the plugs, so it runs before the plugs are closed: clean stop,
SIGTERM, an exception anywhere, all end with UV off. What a crash cannot
run, the plug's own countdown rule covers, and start-up switches UV off
and clears stale rules before anything else.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import os
import threading
import time
import uuid
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import zenoh

from luvd import __version__, protocol
from luvd.bus import Bus, RetainingPublisher
from luvd.capture.calibration import Calibration
from luvd.capture.drivers import make_camera, make_lights
from luvd.capture.feed import CameraFeed
from luvd.capture.lighting import LightController
from luvd.capture.photometry import Look
from luvd.capture.scheduler import Scheduler, Ticket
from luvd.capture.sequencer import Cycle, Sequencer
from luvd.config import PublishConfig, RigConfig
from luvd.errors import (
    CameraUnavailable,
    CaptureError,
    DeadlineExceeded,
    InvalidRequest,
    LightingNotVerified,
    LightsUnavailable,
    LuvdError,
    SceneMoved,
    ShuttingDown,
)
from luvd.lights.base import Light
from luvd.runtime.notify import Notifier

log = logging.getLogger(__name__)

#: Verification failures worth another attempt within the deadline.
RETRYABLE = (LightingNotVerified, SceneMoved, LightsUnavailable, CameraUnavailable)
#: Robots whose pair counts the status carries at most: the busiest.
STATUS_ROBOTS = 256
#: How long a stopping daemon waits to publish pairs it has already answered.
PAIRS_DRAIN_S = 5.0
#: Nice value for the thread that encodes pairs and live frames.
BULK_NICE = 10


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


class ServiceTaskDied(LuvdError):
    """One of the daemon's forever-running tasks ended."""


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


@dataclass
class Counters:
    pairs: int = 0
    cycles: int = 0
    coalesced: int = 0
    unverified_published: int = 0


class Daemon:
    """One rig's daemon. ``await Daemon(cfg).run(stop)`` serves until ``stop`` is set."""

    def __init__(self, cfg: RigConfig, *, notifier: Notifier | None = None) -> None:
        self.cfg = cfg
        self.rig = cfg.rig
        self.notifier = notifier or Notifier()
        self.scheduler = Scheduler(cfg.capture)
        self.counters = Counters()
        self.errors: Counter[str] = Counter()
        # Every failed attempt, retried or not: errors only sees the last one.
        self.verification_failures: Counter[str] = Counter()
        self.pairs_per_robot: Counter[str] = Counter()
        self.state = "starting"
        self.capturing = False
        self.last_cycle: Cycle | None = None
        self.started = time.monotonic()
        self.ready = asyncio.Event()
        self._clock_offset = time.time() - time.monotonic()
        self._seq = int(time.time() * 1000)
        self._bus: Bus | None = None
        self._outlet: PairOutlet | None = None
        self._lights: list[Light] = []
        self._controller: LightController | None = None
        self._feeds: dict[str, CameraFeed] = {}
        self._sequencer: Sequencer | None = None
        self._live_last: dict[str, float] = {}
        self._live_seq: dict[str, int] = {}
        self._live_pending: dict[str, Look] = {}
        self._live_event = asyncio.Event()
        self._pairs_out: asyncio.Queue[tuple[list[Ticket], Cycle]] = asyncio.Queue(maxsize=16)
        self._tasks: list[asyncio.Task[Any]] = []
        self._bulk: ThreadPoolExecutor | None = None

    # ----------------------------------------------------------- lifecycle
    async def run(self, stop: asyncio.Event) -> None:
        async with contextlib.AsyncExitStack() as stack:
            self._lights = make_lights(self.cfg)
            for light in self._lights:
                await stack.enter_async_context(light)
            controller = LightController(
                [lamp for lamp in self._lights if lamp.role == "uv"],
                [lamp for lamp in self._lights if lamp.role == "white"],
                max_uv_s=self.cfg.capture.max_uv_s,
            )
            self._controller = controller
            stack.push_async_callback(self._uv_off_on_exit)
            await controller.safe()  # UV off before anything else, even after a crash
            await self._probe_deadman()

            for name in self.cfg.cameras:
                feed = CameraFeed(
                    make_camera(self.cfg, name), delay_frames=self.cfg.cameras[name].exposure_delay_frames
                )
                self._feeds[name] = await stack.enter_async_context(feed)
                wb = self.cfg.cameras[name].white_balance_k
                if feed.ok and wb is not None:
                    await feed.set_white_balance(wb)
                feed.listen(functools.partial(self._on_frame, name))

            self._sequencer = Sequencer(controller, self._feeds, self.cfg.cameras, self.cfg.capture)
            self._bus = await stack.enter_async_context(Bus(self.cfg.zenoh))
            self._outlet = PairOutlet(self._bus, self.cfg.publish, seq_start=self._seq + 1)
            stack.callback(self.scheduler.close)
            self._bulk = stack.enter_context(bulk_executor())

            queries = self._bus.queryable(protocol.capture_key(self.rig))
            self._tasks = [
                asyncio.create_task(self._serve_queries(queries), name="queries"),
                asyncio.create_task(self._capture_loop(), name="capture-loop"),
                asyncio.create_task(self._publish_pairs(), name="pairs"),
                asyncio.create_task(self._publish_live(), name="live"),
                asyncio.create_task(self._publish_status(), name="status"),
                asyncio.create_task(self._watch_lights(), name="lights"),
            ]
            stack.push_async_callback(self._cancel_tasks)
            self._bus.liveliness_token(protocol.daemon_token_key(self.rig))
            log.info("luvd %s serving rig %r on %s", __version__, self.rig, protocol.capture_key(self.rig))
            stopper = asyncio.create_task(stop.wait())
            crashed = asyncio.create_task(self._first_crash())
            done, _ = await asyncio.wait({stopper, crashed}, return_when=asyncio.FIRST_COMPLETED)
            stopper.cancel()
            crashed.cancel()
            self.state = "stopping"
            self.notifier.stopping()
            stack.callback(self.notifier.close)
            self.scheduler.close()
            log.info("stopping: queued requests answered SHUTTING_DOWN, UV off")
            if crashed in done and crashed.exception() is not None:
                raise crashed.exception()  # type: ignore[misc]

    async def _first_crash(self) -> None:
        """Raise as soon as any service task ends while the daemon should be serving.

        Every service task runs forever, so one that ends at all (an
        exception, or a stray cancellation) leaves a daemon that answers but
        no longer captures; better to stop, with UV off, and let systemd
        restart it.
        """
        while not self._tasks:
            await asyncio.sleep(0)
        done, _ = await asyncio.wait(self._tasks, return_when=asyncio.FIRST_COMPLETED)
        task = done.pop()
        if task.cancelled():
            raise ServiceTaskDied(f"service task {task.get_name()!r} was cancelled")
        exc = task.exception()
        if exc is not None:
            log.error("task %s failed", task.get_name(), exc_info=exc)
            raise exc
        raise ServiceTaskDied(f"service task {task.get_name()!r} ended")

    async def _cancel_tasks(self) -> None:
        # Pairs whose robots already hold a success reply still go out: stop
        # everything else first, then let the publisher drain its queue.
        pairs = [t for t in self._tasks if t.get_name() == "pairs"]
        others = [t for t in self._tasks if t not in pairs]
        for task in others:
            task.cancel()
        await asyncio.gather(*others, return_exceptions=True)
        if pairs and not pairs[0].done():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._pairs_out.join(), PAIRS_DRAIN_S)
        for task in pairs:
            task.cancel()
        await asyncio.gather(*pairs, return_exceptions=True)

    async def _uv_off_on_exit(self) -> None:
        assert self._controller is not None
        await self._controller.safe()

    async def _probe_deadman(self) -> None:
        assert self._controller is not None
        for light in self._controller.uv_lights:
            try:
                if not await light.probe_deadman():
                    log.warning(
                        "UV plug %r refuses countdown rules: if luvd dies with UV on, nothing "
                        "switches it off before max_uv_s; use a plug that supports count_down",
                        light.name,
                    )
            except LightsUnavailable as exc:
                log.warning("%s (dead-man countdown not checked yet)", exc)

    # ------------------------------------------------------------ requests
    async def _serve_queries(self, queries: Any) -> None:
        async for query in queries:
            t_arrival = time.monotonic()
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                request = protocol.decode_capture_request(
                    payload,
                    max_meta_bytes=self.cfg.publish.max_meta_bytes,
                    max_deadline_ms=self.cfg.capture.max_deadline_ms,
                )
                unknown = [c for c in (request.cameras or []) if c not in self.cfg.cameras]
                if unknown:
                    raise InvalidRequest(
                        f"unknown camera(s) {', '.join(map(repr, unknown))}; this rig has {', '.join(self.cfg.cameras)}"
                    )
                # The ticket answers the query itself when it finishes.
                self.scheduler.submit(request, t_arrival=t_arrival, on_done=functools.partial(self._answer, query))
            except CaptureError as exc:
                self._reply_error(query, exc, _request_id_of(payload))
                continue

    def _answer(self, query: zenoh.Query, ticket: Ticket) -> None:
        """Send the robot its answer the moment its ticket is finished."""
        exc = ticket.future.exception()
        if exc is not None:
            assert isinstance(exc, CaptureError)
            self._reply_error(query, exc, ticket.request.request_id)
            return
        try:
            query.reply(protocol.capture_key(self.rig), ticket.future.result().encode())
        except zenoh.ZError as err:
            log.warning("could not answer request %s: %s", ticket.request.request_id, err)
        finally:
            query.drop()

    def _reply_error(self, query: zenoh.Query, exc: CaptureError, request_id: str | None) -> None:
        self.errors[exc.code] += 1
        if not isinstance(exc, InvalidRequest):
            log.info("request %s: %s: %s", request_id, exc.code, exc)
        else:
            log.warning("rejected request %s: %s", request_id, exc)
        try:
            query.reply_err(protocol.ErrorReply.from_exception(exc, request_id).encode())
        except (zenoh.ZError, ValueError) as err:
            log.warning("could not answer request %s: %s", request_id, err)
        finally:
            query.drop()

    # --------------------------------------------------------- capture loop
    async def _capture_loop(self) -> None:
        assert self._sequencer is not None and self._controller is not None
        await self._bring_up()
        while True:
            self.notifier.watchdog()
            batch = await self.scheduler.next_batch(timeout=self.notifier.ping_interval)
            if self.scheduler.closed:
                return
            if not batch:
                if self.state == "degraded":
                    await self._bring_up(once=True)
                continue
            if self.state == "degraded":
                # Work is waiting: try to recover first, so that a rig that is
                # fine again serves it instead of refusing it unseen.
                await self._bring_up(once=True)
            degraded = self.state == "degraded"
            self.capturing = True
            self.state = "capturing"
            try:
                await self._serve_batch(batch, degraded=degraded)
            except asyncio.CancelledError:
                for ticket in batch:
                    ticket.fail(ShuttingDown("the daemon is shutting down"))
                raise
            finally:
                self.capturing = False
            if not (self._controller.state == "uv" and self._follow_up_under_uv()):
                try:
                    await self._sequencer.to_idle()
                    self.state = "idle"
                except LuvdError as exc:
                    log.warning("could not return to idle lighting: %s", exc)
                    await self._controller.safe()
                    self.state = "degraded"

    def _follow_up_under_uv(self) -> bool:
        """Whether the next cycle should find UV on: alternate ordering, work queued, UV time left."""
        return self.cfg.capture.ordering == "alternate" and bool(self.scheduler.pending()) and self._uv_time_for_next()

    def _uv_time_for_next(self) -> bool:
        """Whether UV may stay on for one more UV-first cycle within max_uv_s."""
        assert self._controller is not None
        last = self.last_cycle
        need = 1.0 if last is None else 2.0 * (last.t_end - last.t_start)
        return self._controller.uv_budget_left() > need

    async def _bring_up(self, *, once: bool = False) -> None:
        """Calibrate; until that works the daemon answers but cannot capture."""
        assert self._sequencer is not None
        while True:
            self.notifier.watchdog()
            try:
                await self._sequencer.calibrate()
            except (LuvdError, TimeoutError) as exc:
                self.state = "degraded"
                if not self.ready.is_set():
                    # Up, if not whole: it answers every request with a clear error
                    # and keeps trying. Holding READY back would have systemd kill
                    # and restart it every TimeoutStartSec while a plug is down.
                    self.ready.set()
                    self.notifier.ready(f"degraded: {exc}")
                else:
                    self.notifier.status(f"degraded: {exc}")
                log.warning("rig not ready: %s", exc)
                if once:
                    return
                await asyncio.sleep(1.0)  # retry pacing
                continue
            self.state = "idle"
            if not self.ready.is_set():
                self.ready.set()
                self.notifier.ready(f"serving rig {self.rig}")
            else:
                self.notifier.status(f"serving rig {self.rig}")
            return

    async def _serve_batch(self, batch: list[Ticket], *, degraded: bool = False) -> None:
        assert self._sequencer is not None
        cameras = sorted({c for t in batch for c in (t.request.cameras or self.cfg.cameras)})
        t_request = max(t.t_arrival for t in batch)
        last_exc: CaptureError | None = None
        for attempt in range(1, self.cfg.capture.max_attempts + 1):
            live = [t for t in batch if not t.done]
            if not live:
                return
            if degraded or not self._sequencer.calibration:
                last_exc = self._unavailable()
                break
            deadline = max(t.deadline for t in live)
            try:
                cycle = await self._sequencer.capture(
                    cameras, t_request=t_request, deadline=deadline, keep_uv=self._follow_up_under_uv
                )
            except TimeoutError:
                last_exc = None
                break
            except (asyncio.CancelledError, KeyboardInterrupt):
                raise
            except Exception as exc:
                if not isinstance(exc, RETRYABLE):
                    # A bug must cost one pair, not the daemon: nothing was
                    # published, so "not verified" is the honest answer.
                    log.exception("capture cycle failed unexpectedly")
                    last_exc = LightingNotVerified(
                        f"internal error during the cycle ({type(exc).__name__}); nothing was published"
                    )
                    break
                assert isinstance(exc, CaptureError)
                last_exc = exc
                if isinstance(exc, (LightingNotVerified, SceneMoved)):
                    self.verification_failures[exc.code] += 1
                for ticket in live:
                    ticket.last_error = exc
                log.info("attempt %d for %s: %s: %s", attempt, [t.robot for t in live], exc.code, exc)
                if isinstance(exc, (LightsUnavailable, CameraUnavailable)) and attempt > 1:
                    break
                continue
            self.last_cycle = cycle
            self.counters.cycles += 1
            self.counters.coalesced += len(live) - 1
            await self._deliver(live, cycle, attempt)
            return
        for ticket in batch:
            if last_exc is None:
                ticket.fail(DeadlineExceeded("the capture did not finish before the deadline"))
            else:
                ticket.fail(last_exc)

    def _unavailable(self) -> CaptureError:
        if any(not f.ok for f in self._feeds.values()):
            bad = [n for n, f in self._feeds.items() if not f.ok]
            return CameraUnavailable(f"camera(s) {', '.join(bad)} unavailable")
        return LightsUnavailable("the rig's plugs are not answering; see the daemon's status")

    async def _deliver(self, tickets: list[Ticket], cycle: Cycle, attempts: int) -> None:
        now = time.monotonic()
        seqs = []
        for ticket in tickets:
            self._seq += 1
            seq = self._seq
            seqs.append(seq)
            reply = protocol.CaptureReply(
                request_id=ticket.request.request_id,
                robot=ticket.robot,
                pair_id=uuid.uuid4().hex,
                seq=seq,
                key=protocol.pair_key(self.rig, ticket.robot, seq),
                cameras=sorted(cycle.shots),
                timings={
                    "queued_ms": 1e3 * (cycle.t_start - ticket.t_arrival),
                    "std_ms": 1e3 * (cycle.t_std - cycle.t_start),
                    "uv_ms": 1e3 * (cycle.t_uv - cycle.t_start),
                    "cycle_ms": 1e3 * (cycle.t_end - cycle.t_start),
                    "total_ms": 1e3 * (now - ticket.t_arrival),
                },
                attempts=attempts,
                coalesced=len(tickets),
            )
            ticket.outcome = reply
            ticket.resolve(reply)
        try:
            self._pairs_out.put_nowait((tickets, cycle))
        except asyncio.QueueFull:
            await self._pairs_out.put((tickets, cycle))

    # ---------------------------------------------------------- publishing
    async def _publish_pairs(self) -> None:
        assert self._outlet is not None
        while True:
            tickets, cycle = await self._pairs_out.get()
            loop = asyncio.get_running_loop()
            cameras = await loop.run_in_executor(self._bulk, self._encode_shots, cycle)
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
                    t_request=self._unix(ticket.t_arrival),
                    t_published=time.time(),
                    coalesced_with=[r for r in robots if r != ticket.robot],
                    lights={name: {"role": cfg.role} for name, cfg in self.cfg.lights.items()},
                    cameras=cameras,
                )
                data = await loop.run_in_executor(self._bulk, message.encode, self.cfg.publish.encoding)
                await self._outlet.publish(message, data)
                self.counters.pairs += 1
                self.pairs_per_robot[ticket.robot] += 1
                if len(self.pairs_per_robot) > 4 * STATUS_ROBOTS:  # robots named afresh per run: forget the idlest
                    self.pairs_per_robot = Counter(dict(self.pairs_per_robot.most_common(STATUS_ROBOTS)))
            self._pairs_out.task_done()  # a stopping daemon waits for this (see _cancel_tasks)

    def _encode_shots(self, cycle: Cycle) -> dict[str, Any]:
        """Images of a cycle in wire form, once for every robot that shares it."""
        out: dict[str, Any] = {}
        for name, shot in cycle.shots.items():
            cam = self.cfg.cameras[name]
            out[name] = protocol.CameraShot(
                std=shot.std.frame.image,
                t_std=self._unix(shot.std.t_start),
                std_exposure=shot.std_settings[0],
                std_gain=shot.std_settings[1],
                uv=[lk.frame.image for lk in shot.uv],
                uv_exposures=[e for e, _ in shot.exposures],
                uv_gain=cam.uv_gain,
                t_uv=[self._unix(lk.t_start) for lk in shot.uv],
                white_balance_k=cam.white_balance_k,
                uv_fused=None,
                verify={"white_ratio": shot.white_ratio, "uv_ratio": shot.uv_ratio, "motion": shot.motion},
            )
        return out

    def _on_frame(self, name: str, item: Look) -> None:
        if self.capturing or self._sequencer is None:
            return
        fps = self.cfg.publish.live_fps
        if fps <= 0 or item.t_start - self._live_last.get(name, 0.0) < 1.0 / fps:
            return
        if not self._sequencer.is_white_frame(name, item):
            return
        self._live_last[name] = item.t_start
        self._live_pending[name] = item
        self._live_event.set()

    async def _publish_live(self) -> None:
        assert self._bus is not None
        enc = self.cfg.publish.encoding
        while True:
            await self._live_event.wait()
            self._live_event.clear()
            pending, self._live_pending = self._live_pending, {}
            for name, item in pending.items():
                # Checked again here: a capture may have started since the frame came in.
                if self.capturing or self._sequencer is None or not self._sequencer.is_white_frame(name, item):
                    continue
                cam = self.cfg.cameras[name]
                seq = self._live_seq.get(name, 0) + 1
                self._live_seq[name] = seq
                frame = protocol.LiveFrame(
                    rig=self.rig,
                    camera=name,
                    seq=seq,
                    t=self._unix(item.t_start),
                    exposure=cam.std_exposure,
                    gain=cam.std_gain,
                    image=item.frame.image,
                )
                data = await asyncio.get_running_loop().run_in_executor(self._bulk, frame.encode, enc)
                await self._bus.put(protocol.live_key(self.rig, name), data)

    async def _publish_status(self) -> None:
        assert self._bus is not None
        key = protocol.status_key(self.rig)
        while True:
            data = self.status().encode()
            await self._bus.put_control(key, data)
            await asyncio.sleep(self.cfg.publish.status_period_s)  # the publication period

    @property
    def calibration(self) -> dict[str, Calibration]:
        """What each camera saw under each lighting at the last start-up calibration."""
        return dict(self._sequencer.calibration) if self._sequencer is not None else {}

    def status(self) -> protocol.Status:
        controller = self._controller
        return protocol.Status(
            rig=self.rig,
            version=__version__,
            state=self.state,
            t=time.time(),
            uptime_s=time.monotonic() - self.started,
            queue=protocol.QueueStatus(length=len(self.scheduler), per_robot=self.scheduler.per_robot()),
            lights={
                light.name: protocol.LightStatus(
                    role=light.role, on=light.wanted, reachable=light.reachable, deadman=light.supports_deadman
                )
                for light in self._lights
            },
            cameras={
                name: protocol.CameraStatus(ok=feed.ok, warnings=list(feed.camera.info.warnings))
                for name, feed in self._feeds.items()
            },
            uv_on=bool(controller and controller.uv_on_since is not None),
            pairs_published=self.counters.pairs,
            errors=dict(self.errors),
            last_cycle_ms=None if self.last_cycle is None else 1e3 * (self.last_cycle.t_end - self.last_cycle.t_start),
            light_changes=controller.toggles if controller else 0,
            retention=self._outlet.status() if self._outlet is not None else None,
            pairs_per_robot=dict(self.pairs_per_robot.most_common(STATUS_ROBOTS)),
            verification_failures=dict(self.verification_failures),
        )

    async def _watch_lights(self) -> None:
        """Between captures, read every plug back and restore lost states."""
        while True:
            await asyncio.sleep(1.0)  # polling period for plug health
            if self.capturing:
                continue
            for light in self._lights:
                if self.capturing:
                    break
                try:
                    await light.ensure()
                except LightsUnavailable as exc:
                    log.debug("%s", exc)

    def _unix(self, t_mono: float) -> float:
        return t_mono + self._clock_offset


def _request_id_of(payload: bytes) -> str | None:
    """Best-effort request id from a request that failed to decode, for the error reply."""
    try:
        import msgpack

        obj = msgpack.unpackb(payload[:65536], raw=False)
    except Exception:  # noqa: BLE001 - anything undecodable simply has no id
        return None
    rid = obj.get("request_id") if isinstance(obj, dict) else None
    return rid if isinstance(rid, str) and 0 < len(rid) <= 128 else None
