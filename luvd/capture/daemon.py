"""The daemon: lifecycle, wiring and the capture loop.

Its parts: :mod:`.intake` turns queries into tickets and answers them,
:mod:`.attempts` serves a batch of tickets with verified cycles,
:mod:`.outlets` publishes pairs and live frames, and :mod:`.status` reports.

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
import time
from collections import Counter
from typing import Any

from luvd import __version__, protocol
from luvd.bus import Bus
from luvd.bus.identity import expiry_warnings
from luvd.capture.attempts import Attempts
from luvd.capture.calibration import Calibration
from luvd.capture.drivers import make_camera, make_lights
from luvd.capture.feed import CameraFeed
from luvd.capture.intake import Intake
from luvd.capture.lighting import LightController
from luvd.capture.outlets import Outlets, PairOutlet, bulk_executor
from luvd.capture.scheduler import Scheduler
from luvd.capture.sequencer import Cycle, Sequencer
from luvd.capture.status import daemon_status, watch_lights
from luvd.config import RigConfig
from luvd.errors import (
    ConfigError,
    LightsUnavailable,
    LuvdError,
    ShuttingDown,
)
from luvd.lights.base import Light
from luvd.runtime.notify import Notifier
from luvd.runtime.tasks import unless_stopped

log = logging.getLogger(__name__)

#: How long a stopping daemon waits to publish pairs it has already answered.
PAIRS_DRAIN_S = 5.0
#: How often the daemon looks at its certificates' expiry again.
EXPIRY_CHECK_S = 3600.0


class ServiceTaskDied(LuvdError):
    """One of the daemon's forever-running tasks ended."""


class Daemon:
    """One rig's daemon. ``await Daemon(cfg).run(stop)`` serves until ``stop`` is set."""

    def __init__(self, cfg: RigConfig, *, notifier: Notifier | None = None) -> None:
        self.cfg = cfg
        self.rig = cfg.rig
        self.notifier = notifier or Notifier()
        self.scheduler = Scheduler(cfg.capture)
        self.intake = Intake(cfg, self.scheduler)
        self.state: protocol.StatusState = "starting"
        self.capturing = False
        self.started = time.monotonic()
        self.ready = asyncio.Event()
        self._clock_offset = time.time() - time.monotonic()
        self._seq = int(time.time() * 1000)
        self._bus: Bus | None = None
        self._outlets: Outlets | None = None
        self._attempts: Attempts | None = None
        self._lights: list[Light] = []
        self._controller: LightController | None = None
        self._feeds: dict[str, CameraFeed] = {}
        self._sequencer: Sequencer | None = None
        self._tasks: list[asyncio.Task[Any]] = []
        self._warnings: list[str] = []
        self._warnings_checked: float | None = None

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
            await self._refuse_misconfigured_uv()
            await self._probe_deadman()

            for name in self.cfg.cameras:
                feed = CameraFeed(
                    make_camera(self.cfg, name), delay_frames=self.cfg.cameras[name].exposure_delay_frames
                )
                self._feeds[name] = await stack.enter_async_context(feed)
                wb = self.cfg.cameras[name].white_balance_k
                if feed.ok and wb is not None:
                    await feed.set_white_balance(wb)

            self._sequencer = Sequencer(controller, self._feeds, self.cfg.cameras, self.cfg.capture)
            bus = await unless_stopped(stop, stack.enter_async_context(Bus(self.cfg.zenoh)))
            if bus is None:
                log.info("stopped before the bus was reached; UV off")
                return
            self._bus = bus
            stack.push_async_callback(self._publish_final_status)
            stack.callback(self.scheduler.close)
            bulk = stack.enter_context(bulk_executor())
            outlet = PairOutlet(self._bus, self.cfg.publish, seq_start=self._seq + 1)
            outlets = Outlets(
                self.cfg,
                self._bus,
                outlet,
                bulk,
                self._sequencer,
                capturing=lambda: self.capturing,
                unix=self._unix,
            )
            self._outlets = outlets
            for name, feed in self._feeds.items():
                feed.listen(functools.partial(outlets.on_frame, name))
            self._attempts = Attempts(
                self.cfg, self._sequencer, self._feeds, outlets, seq=self._seq, keep_uv=self._follow_up_under_uv
            )

            queries = self._bus.queryable(protocol.capture_selector(self.rig))
            self._tasks = [
                asyncio.create_task(self.intake.serve(queries), name="queries"),
                asyncio.create_task(self._capture_loop(), name="capture-loop"),
                asyncio.create_task(outlets.publish_pairs(), name="pairs"),
                asyncio.create_task(outlets.publish_live(), name="live"),
                asyncio.create_task(self._publish_status(), name="status"),
                asyncio.create_task(watch_lights(self._lights, lambda: self.capturing), name="lights"),
            ]
            stack.push_async_callback(self._cancel_tasks)
            self._bus.liveliness_token(protocol.daemon_token_key(self.rig))
            log.info("luvd %s serving rig %r on %s", __version__, self.rig, protocol.capture_selector(self.rig))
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
        if pairs and not pairs[0].done() and self._outlets is not None:
            await self._outlets.drain(PAIRS_DRAIN_S)
        for task in pairs:
            task.cancel()
        await asyncio.gather(*pairs, return_exceptions=True)

    async def _uv_off_on_exit(self) -> None:
        assert self._controller is not None
        await self._controller.safe()

    async def _refuse_misconfigured_uv(self) -> None:
        """A UV plug that answers, but not as the rig file says, stops the start: degraded, it could never switch.

        A plug that is merely down does not: the daemon serves degraded and retries it.
        """
        assert self._controller is not None
        issues = [
            (f"lights.{light.name}.{key}", reason)
            for light in self._controller.uv_lights
            if not light.reachable and (wrong := await light.misconfigured()) is not None
            for key, reason in [wrong]
        ]
        if issues:
            raise ConfigError(f"rig {self.cfg.rig!r}", issues)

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
            assert self._attempts is not None
            try:
                await self._attempts.serve(batch, degraded=degraded)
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

    async def _publish_status(self) -> None:
        while True:
            self._check_expiry()
            await self._put_status()
            await asyncio.sleep(self.cfg.publish.status_period_s)  # the publication period

    async def _put_status(self) -> None:
        """One status now; the counts of rejection bursts whose period is over go to the log with it."""
        assert self._bus is not None
        self.intake.flush_logs()
        await self._bus.put_control(protocol.status_key(self.rig), self.status().encode())

    def _check_expiry(self) -> None:
        """Warn, in the log and in every status, while the CA or the daemon's own certificate nears its end."""
        now = time.monotonic()
        if self._warnings_checked is not None and now - self._warnings_checked < EXPIRY_CHECK_S:
            return
        self._warnings_checked = now
        self._warnings = expiry_warnings(self.cfg.zenoh.tls)
        for warning in self._warnings:
            log.warning("%s", warning)

    async def _publish_final_status(self) -> None:
        """One last status, ``stopping``, once nothing else runs: watchers learn the rig went away on purpose."""
        self.state = "stopping"
        try:
            await self._put_status()
        except Exception as exc:  # noqa: BLE001 - stopping anyway; the reason is worth a line
            log.warning("could not publish the final status: %s", exc)

    @property
    def calibration(self) -> dict[str, Calibration]:
        """What each camera saw under each lighting at the last start-up calibration."""
        return dict(self._sequencer.calibration) if self._sequencer is not None else {}

    def status(self) -> protocol.Status:
        return daemon_status(
            rig=self.rig,
            state=self.state,
            uptime_s=time.monotonic() - self.started,
            scheduler=self.scheduler,
            lights=self._lights,
            feeds=self._feeds,
            controller=self._controller,
            errors=self.intake.errors,
            attempts=self._attempts,
            outlets=self._outlets,
            warnings=self._warnings,
        )

    @property
    def errors(self) -> Counter[str]:
        """Error replies sent, by wire code."""
        return self.intake.errors

    @property
    def verification_failures(self) -> Counter[str]:
        """Every failed attempt, retried or not."""
        return self._attempts.verification_failures if self._attempts is not None else Counter()

    @property
    def pairs_per_robot(self) -> Counter[str]:
        return self._outlets.pairs_per_robot if self._outlets is not None else Counter()

    @property
    def last_cycle(self) -> Cycle | None:
        return self._attempts.last_cycle if self._attempts is not None else None

    def _unix(self, t_mono: float) -> float:
        return t_mono + self._clock_offset
