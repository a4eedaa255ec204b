"""The robot client library (luvd_clients.robot) and ``luvd capture``, against a real daemon.

The daemon is real and so is every failure it reports: a plug that ignores
commands or refuses connections, an unplugged camera, a scene that moves
during the cycle, a full queue, a deadline, a shutdown. Each error code must
come out of both clients as its own exception class from ``luvd.errors``.

The async client shares the test's event loop with the daemon (task mode);
the blocking client runs in a worker thread so the loop keeps serving.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
import pytest_asyncio
from luvd_clients.robot import CaptureResult, RigClient, SyncRigClient

from luvd import protocol
from luvd.bus import Bus, client_config
from luvd.config import ZenohConfig
from luvd.errors import (
    ERROR_CLASSES,
    CameraUnavailable,
    CaptureError,
    DeadlineExceeded,
    InvalidRequest,
    LightingNotVerified,
    LightsUnavailable,
    QueueFull,
    RigUnreachable,
    SceneMoved,
    ShuttingDown,
)
from luvd.sim.harness import SimRig, free_port
from luvd.sim.world import camera_fault_file, move_scene
from tests.support import subscription, wait_status

pytestmark = pytest.mark.asyncio(loop_scope="module")

HANG = 15.0
CAM = "cam0"
REPO = Path(__file__).resolve().parents[2]


# -- helpers -----------------------------------------------------------------


def assert_code(exc: BaseException, cls: type[CaptureError]) -> None:
    """The exception is the class the wire code maps to, and nothing looser."""
    assert type(exc) is cls, f"expected {cls.__name__}, got {type(exc).__name__}: {exc}"
    assert ERROR_CLASSES[cls.code] is cls
    assert str(exc), "an error reply must carry a human message"


@contextlib.asynccontextmanager
async def client_for(rig: SimRig) -> AsyncIterator[RigClient]:
    async with RigClient(rig.cfg.rig, client_config(rig.cfg.zenoh)) as client:
        await client.wait_for_daemon(timeout=HANG)
        yield client


@contextlib.asynccontextmanager
async def healthy_again(rig: SimRig) -> AsyncIterator[None]:
    """Run a fault, then wait until the daemon reports itself idle and healthy again."""
    async with Bus(client_config(rig.cfg.zenoh)) as bus:
        statuses = bus.subscribe(protocol.status_key(rig.cfg.rig), capacity=16)
        try:
            yield
        finally:
            for plug in rig.plugs.values():
                plug.set_fault(None)
            camera_fault_file(rig.world_dir, CAM).unlink(missing_ok=True)
            t = time.time()
            await wait_status(
                statuses,
                lambda s: (
                    s.state == "idle"
                    and all(c.ok for c in s.cameras.values())
                    and all(light.reachable for light in s.lights.values())
                ),
                "the rig idle and healthy after the fault",
                after=t,
            )


async def run_cli(*args: str, timeout: float = 60.0) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd",
        *args,
        cwd=REPO,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        out, err = await asyncio.wait_for(proc.communicate(), timeout)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        pytest.fail(f"luvd {' '.join(args)} hung for {timeout} s")
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


# -- a healthy rig -------------------------------------------------------------


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def rig() -> AsyncIterator[SimRig]:
    async with SimRig(daemon="task") as r:
        yield r


async def test_async_client_captures(rig: SimRig) -> None:
    async with (
        client_for(rig) as client,
        subscription(client.bus, protocol.pairs_selector(rig.cfg.rig, "async-bot")) as pairs,
    ):
        result = await client.capture("async-bot", meta={"step": 1}, cameras=[CAM], request_id="async-bot:0001")
        key, data = await asyncio.wait_for(pairs.get(), HANG)
    assert isinstance(result, CaptureResult)
    assert result.reply.request_id == "async-bot:0001"
    assert result.key == protocol.pair_key(rig.cfg.rig, "async-bot", result.seq)
    assert result.round_trip_ms > 0 and result.timings["cycle_ms"] > 0
    pair = protocol.PairMessage.decode(data)
    assert (key, pair.pair_id, pair.request_id, pair.meta) == (
        result.key,
        result.pair_id,
        "async-bot:0001",
        {"step": 1},
    )


async def test_sync_client_captures(rig: SimRig) -> None:
    def capture() -> tuple[CaptureResult, CaptureResult]:
        with SyncRigClient(rig.cfg.rig, client_config(rig.cfg.zenoh)) as client:
            return client.capture("sync-bot", meta={"step": 1}), client.capture("sync-bot", timeout=10.0)

    first, second = await asyncio.to_thread(capture)
    assert first.reply.robot == second.reply.robot == "sync-bot"
    assert first.seq < second.seq and first.pair_id != second.pair_id
    assert first.key == protocol.pair_key(rig.cfg.rig, "sync-bot", first.seq)


async def test_sync_client_needs_its_context(rig: SimRig) -> None:
    client = SyncRigClient(rig.cfg.rig, client_config(rig.cfg.zenoh))
    with pytest.raises(RuntimeError, match="context manager"):
        client.capture("nobody")


async def test_invalid_request_from_the_daemon(rig: SimRig) -> None:
    async with client_for(rig) as client:
        with pytest.raises(InvalidRequest) as unknown_camera:
            await client.capture("cam-bot", cameras=["nope"])
        with pytest.raises(InvalidRequest) as big_meta:
            await client.capture("cam-bot", meta={"blob": "x" * (rig.cfg.publish.max_meta_bytes + 1)})
    assert_code(unknown_camera.value, InvalidRequest)
    assert "'nope'" in str(unknown_camera.value)
    assert "meta" in str(big_meta.value) and str(rig.cfg.publish.max_meta_bytes) in str(big_meta.value)


async def test_bad_robot_name_is_refused_before_sending(rig: SimRig) -> None:
    async with client_for(rig) as client:
        for name in ("a/b", "*", "r" * 65, ""):
            with pytest.raises(InvalidRequest, match="robot name"):
                await client.capture(name)

    def sync() -> None:
        with SyncRigClient(rig.cfg.rig, client_config(rig.cfg.zenoh)) as client:
            client.capture("a/b")

    with pytest.raises(InvalidRequest, match="'a/b'"):
        await asyncio.to_thread(sync)


async def test_deadline_exceeded_and_invalid_both_clients(rig: SimRig) -> None:
    async with client_for(rig) as client:
        with pytest.raises(DeadlineExceeded) as info:
            await client.capture("late-bot", timeout=0.001)
    assert_code(info.value, DeadlineExceeded)

    def sync() -> list[BaseException | None]:
        errors: list[BaseException | None] = []
        with SyncRigClient(rig.cfg.rig, client_config(rig.cfg.zenoh)) as client:
            for kwargs in ({"timeout": 0.001}, {"cameras": ["nope"]}):
                try:
                    client.capture("late-bot", **kwargs)  # type: ignore[arg-type]
                    errors.append(None)
                except CaptureError as exc:
                    errors.append(exc)
        return errors

    late, unknown_camera = await asyncio.to_thread(sync)
    assert late is not None and unknown_camera is not None
    assert_code(late, DeadlineExceeded)
    assert_code(unknown_camera, InvalidRequest)


# -- a rig that misbehaves on demand -------------------------------------------


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def faulty() -> AsyncIterator[SimRig]:
    """One attempt per request and a queue of one: each fault shows on the first try."""
    async with SimRig(daemon="task", capture={"max_attempts": 1, "queue_limit": 1, "per_robot_limit": 1}) as r:
        yield r


async def fidget(rig: SimRig) -> None:
    """A robot that does not hold still: a new arrangement every 100 ms.

    A capture compares its first and last UV frames at the same exposure,
    at least five frames (167 ms at 30 fps) apart, so one move always falls
    between them; the seeds never repeat, so the two never match by chance.
    """
    for seed in itertools.count(1000):
        move_scene(rig.world_dir, seed, t=time.monotonic())
        await asyncio.sleep(0.1)  # the robot's pace, not a wait for the daemon


async def test_scene_moved(faulty: SimRig) -> None:
    async with client_for(faulty) as client:
        mover = asyncio.create_task(fidget(faulty))
        try:
            with pytest.raises(SceneMoved) as info:
                await client.capture("wobbly")
        finally:
            mover.cancel()
    assert_code(info.value, SceneMoved)
    assert "changed" in str(info.value)
    async with client_for(faulty) as client:  # held still, the same robot gets its pair
        assert (await client.capture("wobbly")).reply.robot == "wobbly"


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def narrow() -> AsyncIterator[SimRig]:
    """A queue of one, with the usual retries: the queue's limits alone decide who is turned away.

    (With one attempt per request, as on ``faulty``, a rare false
    verification failure of the pair in service would fail a test about
    something else; the sequencer's tests judge verification.)
    """
    async with SimRig(daemon="task", capture={"queue_limit": 1, "per_robot_limit": 1}) as r:
        yield r


async def test_queue_full(narrow: SimRig) -> None:
    async with client_for(narrow) as client:
        results = await asyncio.gather(
            *(client.capture(f"q{i}", timeout=20.0) for i in range(4)), return_exceptions=True
        )
    assert isinstance(results[0], CaptureResult), results[0]
    full = [r for r in results if isinstance(r, QueueFull)]
    assert len(full) >= 2, results
    for exc in full:
        assert_code(exc, QueueFull)
        assert "queue_limit" in str(exc)
    assert all(isinstance(r, (QueueFull, CaptureResult)) for r in results), results


async def test_lighting_not_verified_when_uv_plug_ignores_commands(faulty: SimRig) -> None:
    async with healthy_again(faulty), client_for(faulty) as client:
        faulty.plug("uv").set_fault("ignore")  # says "ok", leaves the relay off
        with pytest.raises(LightingNotVerified) as info:
            await client.capture("dark-bot")
    assert_code(info.value, LightingNotVerified)


async def test_lights_unavailable_when_white_plug_refuses(faulty: SimRig) -> None:
    async with healthy_again(faulty), client_for(faulty) as client:
        faulty.plug("white").set_fault("refuse")
        with pytest.raises(LightsUnavailable) as info:
            await client.capture("blind-bot")
    assert_code(info.value, LightsUnavailable)
    assert "white" in str(info.value)


async def test_camera_unavailable_when_unplugged(faulty: SimRig) -> None:
    async with healthy_again(faulty), Bus(client_config(faulty.cfg.zenoh)) as bus:
        statuses = bus.subscribe(protocol.status_key(faulty.cfg.rig), capacity=16)
        camera_fault_file(faulty.world_dir, CAM).touch()
        await wait_status(statuses, lambda s: not s.cameras[CAM].ok, "the camera down", after=time.time())
        with pytest.raises(CameraUnavailable) as info:
            await RigClient(faulty.cfg.rig, bus=bus).capture("cam-bot")
    assert_code(info.value, CameraUnavailable)
    assert CAM in str(info.value)


# -- no daemon, and shutdown ---------------------------------------------------


@pytest.mark.parametrize("timeout_ms", [None, -1])
async def test_no_daemon_is_unreachable_not_a_hang(timeout_ms: int | None) -> None:
    """Also when the config says "wait forever": a robot is never left waiting in silence."""
    cfg = client_config(ZenohConfig(listen=[f"tcp/127.0.0.1:{free_port()}"]))
    if timeout_ms is not None:
        cfg = cfg.model_copy(update={"connect_timeout_ms": timeout_ms})
    with pytest.raises(RigUnreachable, match="is the luvd daemon"):
        await asyncio.wait_for(RigClient("nowhere", cfg).__aenter__(), HANG)

    def sync() -> None:
        with SyncRigClient("nowhere", cfg):
            pass

    with pytest.raises(RigUnreachable, match="is the luvd daemon"):
        await asyncio.wait_for(asyncio.to_thread(sync), HANG)


async def test_a_daemon_that_answers_nothing_is_unreachable_not_a_hang() -> None:
    # Something listens (a bare Zenoh peer), but no daemon serves the rig.
    daemon = ZenohConfig(listen=[f"tcp/127.0.0.1:{free_port()}"])
    async with Bus(daemon), RigClient("nowhere", client_config(daemon)) as client:
        with pytest.raises(RigUnreachable, match="no luvd daemon"):
            await asyncio.wait_for(client.capture("lonely", timeout=0.2), HANG)
        with pytest.raises(RigUnreachable):
            await asyncio.wait_for(client.wait_for_daemon(timeout=0.5), HANG)


async def test_shutting_down_both_clients() -> None:
    # One request per cycle and a fast status, so the test sees what is queued.
    async with SimRig(daemon="task", capture={"coalesce": False}, publish={"status_period_s": 0.1}) as rig:
        cfg = client_config(rig.cfg.zenoh)
        async with client_for(rig) as client:
            statuses = client.bus.subscribe(protocol.status_key(rig.cfg.rig), capacity=16)

            def sync() -> BaseException | CaptureResult:
                with SyncRigClient(rig.cfg.rig, cfg) as sync_client:
                    try:
                        return sync_client.capture("sync-bot", timeout=30.0)
                    except CaptureError as exc:
                        return exc

            tasks = [asyncio.create_task(client.capture(f"bot{i % 3}", timeout=30.0)) for i in range(6)]
            sync_task = asyncio.create_task(asyncio.to_thread(sync))
            await wait_status(
                statuses, lambda s: "sync-bot" in s.queue.per_robot, "the sync robot queued", after=time.time()
            )
            queued = sum(not t.done() for t in tasks)
            await rig.stop_daemon()
            results = await asyncio.gather(*tasks, return_exceptions=True)
            sync_result = await asyncio.wait_for(sync_task, HANG)
            after = await asyncio.gather(client.capture("bot0", timeout=0.5), return_exceptions=True)
    assert queued >= 3
    assert_code(sync_result, ShuttingDown)
    stopped = [r for r in results if isinstance(r, ShuttingDown)]
    assert len(stopped) >= 3, results
    for r in results:
        if not isinstance(r, CaptureResult):
            assert_code(r, ShuttingDown)
    # Once it is gone, nobody answers at all.
    assert isinstance(after[0], RigUnreachable), after


# -- the command line, against a daemon in its own process ---------------------


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def served() -> AsyncIterator[SimRig]:
    async with SimRig(daemon="process") as r:
        yield r


async def test_cli_capture_prints_json(served: SimRig) -> None:
    async with (
        Bus(client_config(served.cfg.zenoh)) as bus,
        subscription(bus, protocol.pairs_selector(served.cfg.rig, "cli-bot")) as pairs,
    ):
        await RigClient(served.cfg.rig, bus=bus).wait_for_daemon(timeout=HANG)
        code, out, err = await run_cli(
            "capture", "--config", str(served.config_path), "--robot", "cli-bot", "--meta", "episode=4", "--json"
        )
        assert code == 0, err
        reply = json.loads(out)
        key, data = await asyncio.wait_for(pairs.get(), HANG)
    assert reply["ok"] is True and reply["robot"] == "cli-bot"
    assert reply["key"] == protocol.pair_key(served.cfg.rig, "cli-bot", reply["seq"])
    assert reply["cameras"] == [CAM] and reply["round_trip_ms"] > 0
    # The JSON is a complete, valid reply (construction checks every field).
    protocol.CaptureReply(**{k: v for k, v in reply.items() if k not in ("ok", "round_trip_ms")})
    pair = protocol.PairMessage.decode(data)
    assert (key, pair.pair_id, pair.meta) == (reply["key"], reply["pair_id"], {"episode": 4})


async def test_cli_bad_robot_name_fails_clearly(served: SimRig) -> None:
    code, out, err = await run_cli("capture", "--config", str(served.config_path), "--robot", "a/b", "--json")
    assert code != 0
    assert out == ""
    assert "INVALID_REQUEST" in err and "invalid robot name 'a/b'" in err, err
    assert "Traceback" not in err
