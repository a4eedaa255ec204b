"""The bench's fixed definitions: the hardware it runs on, its floor, and its reply floor's responder."""

from __future__ import annotations

import asyncio
import contextlib

import pytest

from luvd import protocol
from luvd.bench import cycle
from luvd.bench.cycle import BENCH_SIM, bench_rig, floor_s
from luvd.bus import Bus, client_config
from luvd.config import ZenohConfig
from luvd.sim.harness import free_port


def test_bench_rig_pins_the_issue_settings() -> None:
    cfg = bench_rig()
    cam = cfg.cameras["cam0"]
    assert cam.fps == 30.0
    assert cam.exposure_delay_frames == 2
    assert cam.sim.buffer_frames == 4
    assert cam.sim.motion_during_capture == 0.0
    assert tuple(cfg.sim.relay_latency_ms) == (40.0, 80.0)
    assert cfg.sim.led_ramp_ms == 10.0
    assert cam.uv_exposures == BENCH_SIM["uv_exposures"] and len(cam.uv_exposures) == 5


def test_floor_counts_relay_latency_and_two_frames_per_exposure() -> None:
    total, how = floor_s(bench_rig())
    # 60 ms mean relay latency + 6 exposures x (1 frame to take effect + 1 to expose) at 30 fps.
    assert total == pytest.approx(0.060 + 12 / 30.0)
    assert "6 exposures" in how and "60 ms" in how


async def test_the_reply_floor_times_real_round_trips_to_a_responder_that_answers_like_a_daemon(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(cycle, "ROBOT_MOVE_S", 0.01)
    started: list[object] = []
    spawn = cycle.asyncio.create_subprocess_exec

    async def recording(*args: object, **kwargs: object) -> object:
        proc = await spawn(*args, **kwargs)  # type: ignore[arg-type]
        started.append(proc)
        return proc

    monkeypatch.setattr(cycle.asyncio, "create_subprocess_exec", recording)
    figures = await cycle.measure_reply_floor(bench_rig(), 5)
    # RigClient.capture decoded five CaptureReply answers (it raises on anything
    # else), each timed from send to answer.
    assert 0 < figures["reply_floor_ms_p50"] <= figures["reply_floor_ms_p95"] < 10_000
    assert len(started) == 1 and started[0].returncode is not None  # the responder is stopped afterwards


async def test_the_responder_answers_a_malformed_request_with_its_error_and_keeps_answering() -> None:
    side = ZenohConfig(listen=[f"tcp/127.0.0.1:{free_port()}"])
    responder = asyncio.create_task(cycle.respond(side, "bench"))
    try:
        async with Bus(client_config(side)) as bus:
            for _ in range(200):  # until the responder's session is up
                replies = await bus.get(
                    protocol.capture_key("bench"), b"\xc1garbage", timeout=5.0, first=lambda r: True
                )
                if replies:
                    break
                await asyncio.sleep(0.05)
            assert replies and replies[0].err is not None
            error = protocol.decode_reply(replies[0].err.payload.to_bytes())
            assert isinstance(error, protocol.ErrorReply) and error.code == "INVALID_REQUEST"
            good = protocol.CaptureRequest(robot="arm", request_id="r1").encode()
            ok = await bus.get(protocol.capture_key("bench"), good, timeout=5.0, first=lambda r: True)
            assert ok and ok[0].ok is not None
            assert protocol.decode_reply(ok[0].ok.payload.to_bytes()).request_id == "r1"
    finally:
        responder.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await responder
