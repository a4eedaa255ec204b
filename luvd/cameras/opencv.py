"""A camera driver on OpenCV's ``VideoCapture``: V4L2 cameras, and recordings standing in for them.

``config.device`` picks the source:

* ``"0"`` (an index) or ``"/dev/video0"`` / ``"/dev/v4l/by-id/..."``: a live camera,
  opened with ``CAP_V4L2`` on Linux (``CAP_ANY`` elsewhere).
* a pattern containing ``%`` (``"frames/%04d.png"``): an image sequence, ``CAP_IMAGES``.
  OpenCV only finds sequences whose first file is numbered 0 or 1, and stops at
  the first gap in the numbering.
* anything with ``://``: a network stream, ``CAP_ANY``; treated as live.
* anything else: a video file, ``CAP_ANY`` (FFmpeg in the wheels we ship).

Why a reader thread: V4L2 queues several buffers, so a frame read on demand
right after a light toggle can be one exposed before it. The thread drains the
device continuously and keeps only the newest frame, so the frame at hand is
at most one period old, and :meth:`OpenCVCamera.next_frame` never hands out
the same frame twice.

Timestamps are ``time.monotonic()``. ``t_end`` is when ``read()`` returned.
OpenCV does not report when an exposure started, so ``t_start`` is an estimate
that errs early (an early ``t_start`` makes :meth:`Camera.grab` skip a frame it
could have used; a late one would let it accept a frame that predates a light
toggle, which is the error that matters):

* by default ``t_start = t_end - period``;
* on V4L2, ``CAP_PROP_POS_MSEC`` is the kernel's buffer timestamp, which for
  UVC cameras is ``CLOCK_MONOTONIC`` (the clock behind ``time.monotonic()``)
  taken when the frame began to arrive. It is used, as ``buffer - period``,
  only when it is plausibly on that clock (not after ``t_end``, at most a few
  seconds before it); drivers that stamp with another clock fall back to the
  default. Unlike the read time, it does not move later when the reader
  thread is delayed, which is exactly the case where the default would be
  wrong in the dangerous direction.

``period`` is the longer of the configured frame period and the one the
device reports, for the same reason.

Recordings (files and image sequences) are a stand-in for a live camera: they
are paced at ``config.fps`` (a frame is released no sooner than its slot, and
playback never bursts to catch up), their frames are stamped as if they had
just arrived (``t_end`` = release time), and by default they loop so a daemon
replaying one keeps getting frames.

A V4L2 read on a camera that stopped sending blocks for OpenCV's select
timeout (10 s unless ``OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT`` says otherwise, read
once per process). This driver does not set that variable, since it is process
wide; the daemon may. Until such a read returns, :meth:`OpenCVCamera.close`
cannot release the device: it waits a bounded time and leaves the release to
the thread.
"""

from __future__ import annotations

import asyncio
import glob
import logging
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np

from luvd.cameras.base import Camera, Frame
from luvd.config import RigConfig
from luvd.config.cameras import CameraConfig
from luvd.errors import CameraUnavailable

log = logging.getLogger(__name__)

#: V4L2's ``V4L2_EXPOSURE_MANUAL``; 3 would be aperture-priority auto exposure.
V4L2_MANUAL_EXPOSURE = 1.0

#: A buffer timestamp further than this before ``t_end`` is taken to be on another clock.
_MAX_BUFFER_AGE = 10.0
#: Slack for the millisecond rounding of ``CAP_PROP_POS_MSEC``.
_BUFFER_CLOCK_SLACK = 0.002

_SEQUENCE_FIELD = re.compile(r"%0?\d*d")


class SourceKind(Enum):
    DEVICE = "camera"
    STREAM = "stream"
    FILE = "video file"
    SEQUENCE = "image sequence"

    @property
    def is_recording(self) -> bool:
        """Recordings cannot take camera settings, are paced by us, and may loop."""
        return self in (SourceKind.FILE, SourceKind.SEQUENCE)


@dataclass(frozen=True, slots=True)
class Source:
    """What ``config.device`` names and how OpenCV should open it."""

    kind: SourceKind
    target: int | str
    api: int
    device: str

    def describe(self) -> str:
        return f"{self.kind.value} {self.device!r}"


def parse_source(device: str, *, platform: str = sys.platform) -> Source:
    """Classify ``config.device``; the backend is chosen here so OpenCV never guesses.

    ``CAP_ANY`` on a camera path can end up in a backend that cannot set
    exposure, and on a pattern it may read a single file; naming the backend
    makes the behaviour the same on every rig.
    """
    text = device.strip()
    linux = platform.startswith("linux")
    live_api = cv2.CAP_V4L2 if linux else cv2.CAP_ANY
    if not text:
        raise CameraUnavailable("no device configured (camera 'device' is empty)")
    if "://" in text:
        return Source(SourceKind.STREAM, text, cv2.CAP_ANY, text)
    if text.isdigit():
        return Source(SourceKind.DEVICE, int(text), live_api, text)
    if text.startswith("/dev/"):
        return Source(SourceKind.DEVICE, text, live_api, text)
    if "%" in text:
        return Source(SourceKind.SEQUENCE, text, cv2.CAP_IMAGES, text)
    return Source(SourceKind.FILE, text, cv2.CAP_ANY, text)


def on_monotonic_clock(t_end: float, buffer_time: float | None) -> bool:
    """Whether a V4L2 buffer timestamp can be on ``time.monotonic()``'s clock.

    Drivers may stamp with the wall clock (about 1.7e9 s), with zero, or with
    a per-stream count; only a time shortly before the read fits.
    """
    if buffer_time is None or buffer_time <= 0:
        return False
    return -_BUFFER_CLOCK_SLACK <= t_end - buffer_time <= _MAX_BUFFER_AGE


def exposure_start(t_end: float, period: float, buffer_time: float | None = None) -> float:
    """Estimate when a frame's exposure began; see the module docstring for why it errs early.

    ``buffer_time`` is the V4L2 buffer timestamp in seconds, if the backend has one.
    """
    if buffer_time is not None and on_monotonic_clock(t_end, buffer_time):
        return min(buffer_time, t_end) - period
    return t_end - period


def to_bgr(image: np.ndarray) -> np.ndarray:
    """Make any image OpenCV decodes into H x W x 3 uint8 BGR, the one format frames carry.

    Image sequences come back as stored (grey, 16-bit, with alpha), and grey
    V4L2 formats may arrive single-channel when conversion is off.
    """
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise ValueError(f"unsupported pixel type {image.dtype}")
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    elif image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"unsupported image shape {image.shape}")
    return np.ascontiguousarray(image)


def _resolve(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


def _wake(fut: asyncio.Future[None]) -> None:
    """Wake an ``await`` on another thread's loop; a loop that has gone away has no one to wake."""
    try:
        fut.get_loop().call_soon_threadsafe(_resolve, fut)
    except RuntimeError:
        pass


def _open_capture(source: Source) -> cv2.VideoCapture | None:
    cap = cv2.VideoCapture(source.target, source.api)
    if cap.isOpened():
        return cap
    cap.release()
    return None


def _why_unopenable(source: Source) -> str:
    """The most useful explanation of a failed open, for the operator reading the log."""
    where = source.describe()
    if source.kind is SourceKind.SEQUENCE:
        pieces = _SEQUENCE_FIELD.split(source.device)
        matches = glob.glob("*".join(glob.escape(piece) for piece in pieces)) if len(pieces) > 1 else []
        if matches:
            return (
                f"{where}: OpenCV could not open it although {len(matches)} file(s) look like it; "
                "its image-sequence reader needs the first file numbered 0 or 1 and stops at a gap"
            )
        return f"{where}: no files match the pattern"
    if source.kind is SourceKind.FILE:
        return f"{where}: OpenCV could not open it (not a video it can decode?)"
    return f"{where}: OpenCV could not open it (unplugged, in use by another process, or no permission?)"


class _Reader:
    """One open ``VideoCapture`` and the thread that drains it.

    A fresh reader per :meth:`OpenCVCamera.open` means a thread that outlives
    its close (stuck in a V4L2 read) can never touch the next open's state.
    The thread owns the capture and releases it when it exits, because
    releasing it under a read in progress would crash OpenCV.
    """

    def __init__(
        self,
        *,
        camera: str,
        source: Source,
        cap: cv2.VideoCapture,
        period: float,
        loop: bool,
        max_read_failures: int,
        first_index: int,
        on_first_frame: Callable[[int, int], None],
    ) -> None:
        self.source = source
        self._camera = camera
        self._cap: cv2.VideoCapture | None = cap
        self._period = period
        self._loop = loop
        self._max_read_failures = max_read_failures
        self._next_index = first_index
        self._on_first_frame = on_first_frame
        self._recording = source.kind.is_recording
        # CAP_IMAGES counts its files on open; stopping at the count spares a
        # failing read (and OpenCV's warning about the missing file) per loop.
        self._frame_count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if source.kind is SourceKind.SEQUENCE else 0
        self._use_buffer_time = cap.getBackendName() == "V4L2"
        self._buffer_clock_noted = False

        # VideoCapture is not safe against a concurrent read. Setters take the
        # turnstile before the io lock, and the reader passes the turnstile
        # before each read, so a setter gets the device after at most one read
        # instead of losing every race to a thread that re-locks immediately.
        self._io_lock = threading.Lock()
        self._turnstile = threading.Lock()
        self._stop = threading.Event()

        self._state_lock = threading.Lock()
        self._latest: Frame | None = None
        self._failure: str | None = None
        self._waiters: set[asyncio.Future[None]] = set()

        self._thread = threading.Thread(target=self._run, name=f"luvd-opencv-{camera}", daemon=True)

    # -- seen from the event loop -------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    @property
    def failure(self) -> str | None:
        """Why this reader stopped delivering frames, or None while it still does."""
        with self._state_lock:
            return self._failure

    @property
    def next_index(self) -> int:
        """The index the next frame would get, so a reopened camera carries on from it."""
        return self._next_index

    def take_or_wait(self, after_index: int, fut: asyncio.Future[None]) -> Frame | None:
        """The newest frame if it is newer than ``after_index``; else register ``fut`` to be woken.

        A newer frame is handed out even after a failure: it is a real frame,
        and a recording's last one would otherwise be lost to its own end.
        """
        with self._state_lock:
            if self._latest is not None and self._latest.index > after_index:
                return self._latest
            if self._failure is not None:
                raise CameraUnavailable(self._failure)
            self._waiters.add(fut)
            return None

    def discard_waiter(self, fut: asyncio.Future[None]) -> None:
        with self._state_lock:
            self._waiters.discard(fut)

    def request_stop(self) -> None:
        """Ask the thread to stop; never blocks, so it is safe from the loop and from callbacks."""
        self._stop.set()
        self._fail(f"camera {self._camera!r} was closed")

    def join(self, timeout: float) -> bool:
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning(
                "camera %r: reader thread still blocked in read() after %.1f s; it will release %s when the read returns",
                self._camera,
                timeout,
                self.source.describe(),
            )
            return False
        return True

    # -- seen from worker threads ---------------------------------------------------

    def set_properties(self, props: Sequence[tuple[int, str, float]], lock_timeout: float) -> tuple[list[str], float]:
        """Send ``(prop, name, value)`` in order; return the names refused and when the last was sent."""
        if not self._turnstile.acquire(timeout=lock_timeout):
            raise CameraUnavailable(f"camera {self._camera!r}: device busy for {lock_timeout:.1f} s, settings not sent")
        try:
            if not self._io_lock.acquire(timeout=lock_timeout):
                raise CameraUnavailable(
                    f"camera {self._camera!r}: a read has blocked for {lock_timeout:.1f} s, settings not sent"
                )
            try:
                cap = self._cap
                if cap is None or self._stop.is_set():
                    raise CameraUnavailable(self.failure or f"camera {self._camera!r} is not open")
                refused = [name for prop, name, value in props if not cap.set(prop, value)]
                return refused, time.monotonic()
            finally:
                self._io_lock.release()
        finally:
            self._turnstile.release()

    # -- the reader thread ----------------------------------------------------------

    def _fail(self, reason: str) -> None:
        """Record the first reason frames stopped and wake every waiter to see it."""
        with self._state_lock:
            if self._failure is None:
                self._failure = reason
            waiters, self._waiters = self._waiters, set()
        for fut in waiters:
            _wake(fut)

    def _publish(self, frame: Frame) -> None:
        with self._state_lock:
            self._latest = frame
            waiters, self._waiters = self._waiters, set()
        for fut in waiters:
            _wake(fut)

    def _run(self) -> None:
        reason = f"camera {self._camera!r}: reader stopped"
        logged = False
        try:
            reason = self._read_until_done()
        except Exception as exc:
            reason = f"camera {self._camera!r}: reader failed on {self.source.describe()}: {exc}"
            log.exception("%s", reason)
            logged = True
        finally:
            with self._io_lock:
                cap, self._cap = self._cap, None
            if cap is not None:
                cap.release()
            if not logged and not self._stop.is_set():
                log.warning("%s", reason)
            self._fail(reason)

    def _read(self) -> tuple[bool, np.ndarray | None, float, float | None] | None:
        with self._turnstile:
            pass
        with self._io_lock:
            cap = self._cap
            if cap is None or self._stop.is_set():
                return None
            ok, image = cap.read()
            t_read = time.monotonic()
            buffer_time = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0 if ok and self._use_buffer_time else None
        return ok, image, t_read, buffer_time

    def _reopen(self) -> bool:
        """Start a recording over by opening it afresh, which works for every container and CAP_IMAGES."""
        fresh = _open_capture(self.source)
        with self._io_lock:
            old, self._cap = self._cap, fresh
        if old is not None:
            old.release()
        if fresh is not None and self.source.kind is SourceKind.SEQUENCE:
            self._frame_count = int(fresh.get(cv2.CAP_PROP_FRAME_COUNT))
        return fresh is not None

    def _read_until_done(self) -> str:
        """Read until closed or failed; return why it stopped."""
        where = self.source.describe()
        name = self._camera
        failures = 0
        first = True
        since_start = 0  # frames since the recording (re)started
        due = time.monotonic()
        while not self._stop.is_set():
            at_known_end = self._recording and 0 < self._frame_count <= since_start
            if at_known_end:
                ok, image, t_read, buffer_time = False, None, 0.0, None
            else:
                got = self._read()
                if got is None:
                    break
                ok, image, t_read, buffer_time = got

            if not ok or image is None:
                if self._recording:
                    if since_start == 0:
                        return f"camera {name!r}: {where} gave no frame (deleted, empty or unreadable)"
                    if not self._loop:
                        return f"camera {name!r}: {where} ended after {since_start} frames (loop=False)"
                    if not self._reopen():
                        return f"camera {name!r}: could not reopen {where} to loop it: {_why_unopenable(self.source)}"
                    since_start = 0
                    continue
                failures += 1
                if failures >= self._max_read_failures:
                    return f"camera {name!r}: {failures} reads in a row failed on {where}"
                # Pace the retries of a failing device; the event makes close prompt.
                self._stop.wait(min(self._period, 0.1))
                continue

            failures = 0
            since_start += 1
            image = to_bgr(image)
            if self._recording:
                delay = due - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    break
                t_end = time.monotonic()
                # Keep the cadence, but re-anchor when a whole slot behind so
                # playback never bursts to catch up.
                due = due + self._period if due + self._period > t_end else t_end + self._period
                t_start = t_end - self._period
            else:
                t_end = t_read
                t_start = exposure_start(t_end, self._period, buffer_time)
                self._note_buffer_clock(t_end, buffer_time)

            if first:
                first = False
                height, width = image.shape[:2]
                self._on_first_frame(width, height)
            index = self._next_index
            self._next_index += 1
            self._publish(Frame(image=image, t_start=t_start, t_end=t_end, index=index))
        return f"camera {name!r} was closed"

    def _note_buffer_clock(self, t_end: float, buffer_time: float | None) -> None:
        """Say once which timestamp this V4L2 device gets, so a puzzling t_start can be explained."""
        if buffer_time is None or self._buffer_clock_noted:
            return
        self._buffer_clock_noted = True
        if not on_monotonic_clock(t_end, buffer_time):
            log.info(
                "camera %r: V4L2 buffer timestamps are not on the monotonic clock; exposure start is estimated from read time",
                self._camera,
            )
        else:
            log.info("camera %r: exposure start is taken from the V4L2 buffer timestamps", self._camera)


def _stop_orphan(task: asyncio.Future[_Reader]) -> None:
    """Stop a reader whose open() was cancelled after OpenCV had already opened the device."""
    if task.cancelled() or task.exception() is not None:
        return
    task.result().request_stop()


class OpenCVCamera(Camera):
    """A camera read through ``cv2.VideoCapture``; see the module docstring for sources and timing."""

    @classmethod
    def for_rig(cls, name: str, rig: RigConfig) -> OpenCVCamera:
        """Camera ``name`` of ``rig``: the ``opencv`` entry of the ``luvd.cameras`` driver table."""
        return cls(name, rig.cameras[name])

    def __init__(
        self,
        name: str,
        config: CameraConfig,
        *,
        loop: bool = True,
        max_read_failures: int = 5,
        join_timeout: float = 2.0,
    ) -> None:
        """``loop`` restarts recordings at their end (live sources ignore it).

        ``max_read_failures`` consecutive failed reads mark a live camera dead;
        one failure is not enough because MJPEG cameras drop the odd corrupt
        frame. ``join_timeout`` bounds how long :meth:`close` waits for the
        reader thread.
        """
        super().__init__(name, config.fps)
        if max_read_failures < 1:
            raise ValueError("max_read_failures must be at least 1")
        self.config = config
        self.loop = loop
        self._max_read_failures = max_read_failures
        self._join_timeout = join_timeout
        self._reader: _Reader | None = None
        self._lifecycle = asyncio.Lock()
        self._last_index = -1
        self._next_index = 0
        self._warned: set[str] = set()
        self._warn_lock = threading.Lock()

    @property
    def is_open(self) -> bool:
        """Open and still delivering frames (a dead camera needs close() and open())."""
        return self._reader is not None and self._reader.failure is None

    # -- lifecycle --------------------------------------------------------------------

    async def open(self) -> None:
        async with self._lifecycle:
            if self._reader is not None:
                if self._reader.failure is None:
                    return
                await self._close_locked()
            # Opening can block for seconds (V4L2 negotiation, network streams).
            task = asyncio.ensure_future(asyncio.to_thread(self._open_blocking))
            try:
                reader = await asyncio.shield(task)
            except asyncio.CancelledError:
                task.add_done_callback(_stop_orphan)
                raise
            self._reader = reader

    async def close(self) -> None:
        async with self._lifecycle:
            await self._close_locked()

    async def _close_locked(self) -> None:
        reader, self._reader = self._reader, None
        if reader is None:
            return
        reader.request_stop()
        self._next_index = max(self._next_index, reader.next_index)
        await asyncio.to_thread(reader.join, self._join_timeout)

    def _open_blocking(self) -> _Reader:
        source = parse_source(self.config.device)
        where = source.describe()
        if source.kind is SourceKind.FILE and not os.path.isfile(source.device):
            raise CameraUnavailable(f"camera {self.name!r}: {where}: no such file")
        if source.kind is SourceKind.DEVICE and isinstance(source.target, str) and not os.path.exists(source.target):
            raise CameraUnavailable(f"camera {self.name!r}: {where}: no such device")
        cap = _open_capture(source)
        if cap is None:
            raise CameraUnavailable(f"camera {self.name!r}: {_why_unopenable(source)}")
        try:
            period = self._configure(cap, source)
            reader = _Reader(
                camera=self.name,
                source=source,
                cap=cap,
                period=period,
                loop=self.loop,
                max_read_failures=self._max_read_failures,
                # Indices keep rising across reopen, so "newer than the last
                # one returned" stays meaningful for the daemon's consumers.
                first_index=max(self._next_index, self._last_index + 1),
                on_first_frame=self._check_frame_size,
            )
        except BaseException:
            cap.release()
            raise
        reader.start()
        log.info("camera %r: opened %s with %s", self.name, where, cap.getBackendName())
        return reader

    def _configure(self, cap: cv2.VideoCapture, source: Source) -> float:
        """Ask a live camera for the configured mode; return the period to stamp frames with."""
        period = self.frame_period
        if source.kind is not SourceKind.DEVICE:
            if source.kind is SourceKind.FILE:
                native = cap.get(cv2.CAP_PROP_FPS)
                if native > 0 and abs(native - self.fps) > 0.01 * self.fps:
                    log.info(
                        "camera %r: %s was recorded at %.3g fps; replaying at %.3g",
                        self.name,
                        source.describe(),
                        native,
                        self.fps,
                    )
            return period
        cfg = self.config
        # Width then height: V4L2 restarts the stream once both are set.
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
        cap.set(cv2.CAP_PROP_FPS, cfg.fps)
        actual_fps = cap.get(cv2.CAP_PROP_FPS)
        if actual_fps > 0:
            if abs(actual_fps - cfg.fps) > 0.01 * cfg.fps:
                self._warn_once(
                    "fps",
                    None,
                    f"camera {self.name!r}: asked {source.describe()} for {cfg.fps:g} fps, it runs at {actual_fps:g}",
                )
            period = max(period, 1.0 / actual_fps)
        return period

    def _check_frame_size(self, width: int, height: int) -> None:
        cfg = self.config
        if (width, height) != (cfg.width, cfg.height):
            self._warn_once(
                "size",
                None,
                f"camera {self.name!r}: frames are {width}x{height}, the config asks for {cfg.width}x{cfg.height}; "
                "they are passed on at their own size",
            )

    # -- frames -----------------------------------------------------------------------

    async def next_frame(self, timeout: float) -> Frame:
        reader = self._reader
        if reader is None:
            raise CameraUnavailable(f"camera {self.name!r} is not open")
        loop = asyncio.get_running_loop()
        deadline = time.monotonic() + timeout
        while True:
            fut: asyncio.Future[None] = loop.create_future()
            frame = reader.take_or_wait(self._last_index, fut)
            if frame is not None:
                self._last_index = frame.index
                return frame
            try:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                try:
                    async with asyncio.timeout(remaining):
                        await fut
                except TimeoutError:
                    break
            finally:
                reader.discard_waiter(fut)
        raise CameraUnavailable(f"camera {self.name!r}: no frame within {timeout:.2f} s")

    # -- settings -----------------------------------------------------------------------

    async def set_exposure(self, exposure: float, gain: float) -> float:
        reader = self._require_reader()
        if reader.source.kind.is_recording:
            self._warn_once(
                "exposure",
                "manual_exposure",
                f"camera {self.name!r}: {reader.source.describe()} is a recording; exposure and gain cannot be set "
                "and frames keep the exposure they were recorded with",
            )
            return time.monotonic()
        props = (
            (cv2.CAP_PROP_AUTO_EXPOSURE, "manual exposure mode", V4L2_MANUAL_EXPOSURE),
            (cv2.CAP_PROP_EXPOSURE, f"exposure {exposure:g}", float(exposure)),
            (cv2.CAP_PROP_GAIN, f"gain {gain:g}", float(gain)),
        )
        refused, sent = await asyncio.to_thread(reader.set_properties, props, self._lock_timeout)
        if refused:
            self._warn_once(
                "exposure",
                "manual_exposure",
                f"camera {self.name!r}: {reader.source.describe()} refused {', '.join(refused)}; "
                "exposure may still be under the camera's control",
            )
        return sent

    async def set_white_balance(self, kelvin: int | None) -> None:
        if kelvin is None:
            return
        reader = self._require_reader()
        if reader.source.kind.is_recording:
            self._warn_once(
                "white_balance",
                "white_balance",
                f"camera {self.name!r}: {reader.source.describe()} is a recording; white balance cannot be set "
                "and frames keep the colour they were recorded with",
            )
            return
        props = (
            (cv2.CAP_PROP_AUTO_WB, "manual white balance mode", 0.0),
            (cv2.CAP_PROP_WB_TEMPERATURE, f"white balance {kelvin} K", float(kelvin)),
        )
        refused, _ = await asyncio.to_thread(reader.set_properties, props, self._lock_timeout)
        if refused:
            self._warn_once(
                "white_balance",
                "white_balance",
                f"camera {self.name!r}: {reader.source.describe()} refused {', '.join(refused)}; "
                "colour thresholds may drift with the camera's auto white balance",
            )

    @property
    def _lock_timeout(self) -> float:
        # Long enough for one slow read to finish, short enough to notice a stalled one.
        return max(2.0, 3.0 * self.frame_period)

    def _require_reader(self) -> _Reader:
        reader = self._reader
        if reader is None:
            raise CameraUnavailable(f"camera {self.name!r} is not open")
        failure = reader.failure
        if failure is not None:
            raise CameraUnavailable(failure)
        return reader

    def _warn_once(self, key: str, flag: str | None, message: str) -> None:
        """Record a limitation in ``info`` and the log once, not on every capture that meets it."""
        with self._warn_lock:
            if key in self._warned:
                return
            self._warned.add(key)
            if flag is not None:
                setattr(self.info, flag, False)
            self.info.warnings.append(message)
        log.warning("%s", message)
