"""The OpenCV driver against real OpenCV, on recordings the tests write themselves.

Every frame a test writes is filled with a level that encodes its position
in the recording (:func:`level`), so a test can tell from the pixels which
frame it got. The levels are 20 apart, far more than MJPEG's error on a flat
image.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import statistics
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from luvd.cameras.base import Frame
from luvd.cameras.opencv import OpenCVCamera, SourceKind, exposure_start, parse_source
from luvd.config.cameras import CameraConfig
from luvd.errors import CameraUnavailable

WIDTH, HEIGHT = 64, 48
#: (fourcc, suffix) in order of preference; MJPG in AVI is what the task asks for.
CODECS = [("MJPG", ".avi"), ("FFV1", ".avi"), ("mp4v", ".mp4"), ("XVID", ".avi")]


def level(position: int) -> int:
    return 10 + 20 * position


def position(frame: Frame) -> int:
    """Which recorded frame this is, read from its pixels."""
    return round((float(frame.image.mean()) - 10) / 20)


def config(device: Path | str, fps: float = 20.0) -> CameraConfig:
    return CameraConfig(driver="opencv", device=str(device), width=WIDTH, height=HEIGHT, fps=fps)


def write_video(directory: Path, frames: int) -> Path:
    """A short video whose frame k has level(k); the first codec this OpenCV build round-trips."""
    assert level(frames - 1) <= 250
    tried = []
    for fourcc, suffix in CODECS:
        path = directory / f"clip_{fourcc}{suffix}"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 20.0, (WIDTH, HEIGHT))
        if writer.isOpened():
            for k in range(frames):
                writer.write(np.full((HEIGHT, WIDTH, 3), level(k), np.uint8))
        writer.release()
        cap = cv2.VideoCapture(str(path), cv2.CAP_ANY)
        read = []
        while cap.isOpened():
            ok, image = cap.read()
            if not ok:
                break
            read.append(round((float(image.mean()) - 10) / 20))
        cap.release()
        if read == list(range(frames)):
            return path
        tried.append(f"{fourcc}{suffix}: read back {read}")
    pytest.fail("no codec round-trips in this OpenCV build: " + "; ".join(tried))


def write_sequence(directory: Path, frames: int, *, first: int = 0) -> str:
    """Grey PNGs numbered from ``first``; grey on purpose, since frames must come out BGR."""
    directory.mkdir(exist_ok=True)
    for k in range(frames):
        assert cv2.imwrite(str(directory / f"{first + k:04d}.png"), np.full((HEIGHT, WIDTH), level(k), np.uint8))
    return str(directory / "%04d.png")


def camera_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("luvd-opencv")]


async def frames_until(camera: OpenCVCamera, count: int, timeout: float = 2.0) -> list[Frame]:
    return [await camera.next_frame(timeout) for _ in range(count)]


# -- recordings as cameras ------------------------------------------------------------


async def test_video_frames_come_in_order_paced_at_fps_then_end(tmp_path: Path) -> None:
    fps = 20.0
    period = 1.0 / fps
    path = write_video(tmp_path, 8)
    frames: list[Frame] = []
    async with OpenCVCamera("cam", config(path, fps), loop=False) as camera:
        with pytest.raises(CameraUnavailable, match="ended"):
            while True:
                frames.append(await camera.next_frame(2.0))

    assert len(frames) >= 5, "most frames of a slow replay should be seen"
    for frame in frames:
        assert frame.image.shape == (HEIGHT, WIDTH, 3) and frame.image.dtype == np.uint8
        # The running index of a first open is the frame's place in the file.
        assert position(frame) == frame.index
        assert frame.t_start == pytest.approx(frame.t_end - period)
    pairs = list(itertools.pairwise(frames))
    assert all(b.index > a.index and b.t_end > a.t_end for a, b in pairs)
    spacing = [(b.t_end - a.t_end) / (b.index - a.index) for a, b in pairs]
    assert 0.5 * period <= statistics.median(spacing) <= 2.0 * period
    # A 64x48 file decodes in microseconds: only pacing keeps it to fps.
    overall = (frames[-1].t_end - frames[0].t_end) / (frames[-1].index - frames[0].index)
    assert overall >= 0.8 * period


async def test_video_loops_back_to_the_start(tmp_path: Path) -> None:
    frames_in_file = 4
    path = write_video(tmp_path, frames_in_file)
    async with OpenCVCamera("cam", config(path, fps=50.0)) as camera:
        frames = []
        while not frames or frames[-1].index < 3 * frames_in_file:
            frames.append(await camera.next_frame(2.0))
    assert [position(f) for f in frames] == [f.index % frames_in_file for f in frames]
    assert sum(position(f) == 0 for f in frames) >= 3, "the start should come round again"


async def test_image_sequence_of_grey_pngs_gives_bgr_frames_and_loops(tmp_path: Path) -> None:
    pattern = write_sequence(tmp_path / "seq", 5)
    async with OpenCVCamera("cam", config(pattern, fps=50.0)) as camera:
        frames = await frames_until(camera, 8)
    for frame in frames:
        assert frame.image.shape == (HEIGHT, WIDTH, 3) and frame.image.dtype == np.uint8
        # PNG is lossless, so the level is exact in every channel.
        assert (frame.image == level(frame.index % 5)).all()
    assert [f.index for f in frames] == sorted({f.index for f in frames})
    assert max(f.index for f in frames) >= 5, "the sequence should have looped"


async def test_grab_never_returns_a_frame_that_started_before_the_request(tmp_path: Path) -> None:
    fps = 25.0
    pattern = write_sequence(tmp_path / "seq", 5)
    async with OpenCVCamera("cam", config(pattern, fps)) as camera:
        for _ in range(5):
            at_hand = await camera.next_frame(2.0)
            after = time.monotonic()
            frame = await camera.grab(after=after, timeout=2.0)
            waited = time.monotonic() - after
            assert frame.t_start >= after
            assert frame.index > at_hand.index
            assert (frame.image == level(frame.index % 5)).all()
            # Checked on the wall clock, not the driver's stamps: a frame whose
            # exposure began after the request cannot be whole in under a
            # period. A t_start stamped late would let the next frame through.
            assert waited >= 1.0 / fps - 1e-3


# -- failures ---------------------------------------------------------------------------


async def test_missing_video_file_is_unavailable_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "no such clip.avi"
    camera = OpenCVCamera("cam", config(path))
    with pytest.raises(CameraUnavailable) as err:
        await camera.open()
    assert str(path) in str(err.value)
    assert camera_threads() == []


async def test_empty_image_sequence_is_unavailable_naming_it(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    pattern = str(tmp_path / "empty" / "%04d.png")
    with pytest.raises(CameraUnavailable) as err:
        await OpenCVCamera("cam", config(pattern)).open()
    assert pattern in str(err.value) and "no files" in str(err.value)


async def test_sequence_not_numbered_from_zero_or_one_says_why(tmp_path: Path) -> None:
    pattern = write_sequence(tmp_path / "late", 3, first=7)
    with pytest.raises(CameraUnavailable) as err:
        await OpenCVCamera("cam", config(pattern)).open()
    assert pattern in str(err.value) and "numbered 0 or 1" in str(err.value)


async def test_missing_v4l2_device_is_unavailable_naming_it() -> None:
    device = "/dev/video-luvd-test-missing"
    with pytest.raises(CameraUnavailable) as err:
        await OpenCVCamera("cam", config(device)).open()
    assert device in str(err.value)


@pytest.mark.skipif(
    not sys.platform.startswith("linux") or Path("/dev/video63").exists(), reason="needs Linux without /dev/video63"
)
async def test_unopenable_device_index_is_unavailable_naming_it() -> None:
    with pytest.raises(CameraUnavailable) as err:
        await OpenCVCamera("cam", config("63")).open()
    assert "'63'" in str(err.value)


@pytest.mark.parametrize("loop", [False, True])
async def test_sequence_whose_files_vanish_fails_next_frame_promptly(tmp_path: Path, loop: bool) -> None:
    directory = tmp_path / "seq"
    pattern = write_sequence(directory, 3)
    camera = OpenCVCamera("cam", config(pattern, fps=10.0), loop=loop)
    await camera.open()
    try:
        await camera.next_frame(2.0)
        for file in directory.iterdir():
            file.unlink()
        started = time.monotonic()
        with pytest.raises(CameraUnavailable) as err:
            while True:  # a frame already decoded may still come first
                await camera.next_frame(5.0)
        assert time.monotonic() - started < 1.0, "a dead source must not wait out the timeout"
        assert pattern in str(err.value)
        assert not camera.is_open

        # The daemon reopens dead cameras once the source is back.
        write_sequence(directory, 3)
        await camera.open()
        assert camera.is_open
        await camera.next_frame(2.0)
    finally:
        await camera.close()
    assert camera_threads() == []


async def test_pending_next_frame_fails_promptly_on_close(tmp_path: Path) -> None:
    pattern = write_sequence(tmp_path / "seq", 3)
    camera = OpenCVCamera("cam", config(pattern, fps=1.0))
    await camera.open()
    await camera.next_frame(2.0)
    waiting = asyncio.create_task(camera.next_frame(5.0))
    await asyncio.sleep(0)  # one scheduling step, so the task is parked on its future
    assert not waiting.done()
    started = time.monotonic()
    await camera.close()
    with pytest.raises(CameraUnavailable, match="closed"):
        await waiting
    assert time.monotonic() - started < 0.5, "the next frame was a second away"


# -- settings ---------------------------------------------------------------------------


async def test_settings_on_a_recording_are_refused_once_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = write_video(tmp_path, 4)
    caplog.set_level(logging.WARNING, logger="luvd.cameras.opencv")
    async with OpenCVCamera("cam", config(path)) as camera:
        assert camera.info.manual_exposure and camera.info.white_balance
        before = time.monotonic()
        sent = await camera.set_exposure(100.0, 20.0)
        assert before <= sent <= time.monotonic()
        await camera.set_exposure(50.0, 10.0)
        await camera.set_white_balance(None)
        assert camera.info.white_balance and len(camera.info.warnings) == 1
        await camera.set_white_balance(4600)
        await camera.set_white_balance(5000)

        assert not camera.info.manual_exposure
        assert not camera.info.white_balance
        assert len(camera.info.warnings) == 2
        exposure_note, wb_note = camera.info.warnings
        assert "exposure" in exposure_note and str(path) in exposure_note
        assert "white balance" in wb_note and str(path) in wb_note
        logged = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
        assert logged == camera.info.warnings
        # Refusing a setting does not stop the frames.
        await camera.next_frame(2.0)


async def test_settings_on_a_closed_camera_are_unavailable(tmp_path: Path) -> None:
    camera = OpenCVCamera("cam", config(write_video(tmp_path, 2)))
    with pytest.raises(CameraUnavailable, match="not open"):
        await camera.set_exposure(100.0, 20.0)
    with pytest.raises(CameraUnavailable, match="not open"):
        await camera.next_frame(0.1)


# -- lifecycle --------------------------------------------------------------------------


async def test_close_is_idempotent_and_open_works_again(tmp_path: Path) -> None:
    camera = OpenCVCamera("cam", config(write_video(tmp_path, 4), fps=10.0))
    await camera.open()
    first = await camera.next_frame(2.0)
    await camera.close()
    await camera.close()
    with pytest.raises(CameraUnavailable):
        await camera.next_frame(0.1)
    await camera.open()
    again = await camera.next_frame(2.0)
    assert again.index > first.index, "indices keep rising across a reopen"
    # The reopened file starts over and its first frame is handed out, not
    # withheld as "older" than the last frame of the previous open.
    assert position(first) == position(again) == 0
    await camera.close()
    await camera.close()


async def test_close_leaves_no_threads_behind(tmp_path: Path) -> None:
    before = set(threading.enumerate())
    camera = OpenCVCamera("cam", config(write_sequence(tmp_path / "seq", 3)))
    await camera.open()
    await camera.next_frame(2.0)
    assert len(camera_threads()) == 1
    await camera.close()
    # asyncio's own executor threads (asyncio.to_thread) belong to the loop, not the camera.
    left = [t for t in set(threading.enumerate()) - before if not t.name.startswith("asyncio_")]
    assert left == []


# -- pieces without a device ------------------------------------------------------------


def test_exposure_start_uses_only_plausible_monotonic_buffer_times() -> None:
    t_end, period = 1000.0, 0.05
    assert exposure_start(t_end, period) == pytest.approx(t_end - period)
    # A V4L2 buffer stamped on the monotonic clock: earlier than the read, so earlier start.
    assert exposure_start(t_end, period, t_end - 0.2) == pytest.approx(t_end - 0.2 - period)
    # Other clocks fall back to the read time: wall clock, zero, the future, ages ago.
    for other in (1.7e9, 0.0, t_end + 1.0, t_end - 500.0):
        assert exposure_start(t_end, period, other) == pytest.approx(t_end - period)


def test_source_kinds_and_backends() -> None:
    def parsed(device: str, platform: str = "linux") -> tuple[SourceKind, int | str, int]:
        source = parse_source(device, platform=platform)
        return source.kind, source.target, source.api

    assert parsed("0") == (SourceKind.DEVICE, 0, cv2.CAP_V4L2)
    assert parsed("/dev/video2") == (SourceKind.DEVICE, "/dev/video2", cv2.CAP_V4L2)
    assert parsed("/dev/video2", platform="darwin") == (SourceKind.DEVICE, "/dev/video2", cv2.CAP_ANY)
    assert parsed("frames/%04d.png") == (SourceKind.SEQUENCE, "frames/%04d.png", cv2.CAP_IMAGES)
    assert parsed("clip.avi") == (SourceKind.FILE, "clip.avi", cv2.CAP_ANY)
    assert parsed("rtsp://rig/cam%201")[0] is SourceKind.STREAM
    with pytest.raises(CameraUnavailable, match="no device"):
        parse_source("  ")
