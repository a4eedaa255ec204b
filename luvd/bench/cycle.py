"""``luvd bench cycle``: how close a light cycle gets to the physics.

All figures come from one run on the simulated rig, so they share the
machine's load; compare the ratios, not the absolute seconds.

- ``cycle_s``: luvd's cycle time, median over sequential captures.
- ``floor_s``: the physical floor for the same settings (printed with how it
  was computed): the relay latency, plus for every exposure the frames it
  needs to take effect and one frame to expose the image.
- ``original_s``: the original LUV code's sleep schedule for the same
  exposures, driven through the same simulated plugs and camera.
- ``overhead_ms_p50``: what a robot waits beyond the cycle itself.
  Beside it, ``reply_floor_ms_p50``: the same client and the same pauses
  against a bare responder process that decodes each request and answers
  at once from its event loop. That is the bus and the two processes' own
  hops, with no rig behind them; on a VM, waking an idle CPU for each hop
  dominates it. ``overhead_over_floor`` is the overhead as a multiple of
  that floor: what is left above 1 is the daemon's own share.
- ``coalesced_speedup``: pairs per second for 4 robots with coalescing over
  the same without it.
- ``unverified_published``: published pairs whose frames the lamps' real
  history does not back up, or that no verified reply announced.
"""

from __future__ import annotations

import asyncio
import statistics
import sys
import time
import uuid
from pathlib import Path
from typing import Any, Final

from rich.console import Console

from luvd import protocol
from luvd.bench.report import report
from luvd.bus import Bus, client_config
from luvd.capture.drivers import make_camera, make_lights
from luvd.config import RigConfig, ZenohConfig, load_rig
from luvd.demo.run import PairWatcher
from luvd.errors import CaptureError
from luvd.metrics import percentile
from luvd.programs import program_attr
from luvd.runtime.tasks import terminate
from luvd.sim.harness import PlugProtocol, SimRig, free_port

#: The figures its report prints, besides the targets.
FIGURES: Final = (
    "cycle_s",
    "floor_s",
    "cycle_s_smart",
    "smart_over_iot",
    "original_s",
    "overhead_ms_p50",
    "reply_floor_ms_p50",
    "coalesced_speedup",
    "unverified_published",
)

#: The simulated hardware the bench's targets were set on.
BENCH_SIM: dict[str, Any] = {
    "fps": 30.0,
    "exposure_delay_frames": 2,
    "buffer_frames": 4,
    "relay_latency_ms": (40.0, 80.0),
    "led_ramp_ms": 10.0,
    "std_exposure": 100.0,
    "std_gain": 20.0,
    "uv_exposures": [100.0, 80.0, 60.0, 40.0, 20.0],
    "uv_gain": 20.0,
}

#: The original LUV code's schedule: std exposure 100 / gain 20 then
#: 0.7 s; per UV exposure 0.3 s before and 0.2 s after the grab.
ORIGINAL_STD_WAIT_S = 0.7
ORIGINAL_UV_WAIT_S = (0.3, 0.2)


def bench_rig() -> RigConfig:
    """The embedded sim rig pinned to the bench's hardware settings."""
    base = load_rig()
    data = base.model_dump(mode="json", exclude_none=True)
    for cam in data["cameras"].values():
        cam.update(
            fps=BENCH_SIM["fps"],
            std_exposure=BENCH_SIM["std_exposure"],
            std_gain=BENCH_SIM["std_gain"],
            uv_exposures=BENCH_SIM["uv_exposures"],
            uv_gain=BENCH_SIM["uv_gain"],
            exposure_delay_frames=BENCH_SIM["exposure_delay_frames"],
        )
        cam["sim"].update(
            buffer_frames=BENCH_SIM["buffer_frames"],
            motion_during_capture=0.0,
        )
    data["sim"].update(relay_latency_ms=list(BENCH_SIM["relay_latency_ms"]), led_ramp_ms=BENCH_SIM["led_ramp_ms"])
    return RigConfig.model_validate(data)


def floor_s(cfg: RigConfig) -> tuple[float, str]:
    """The physical floor of one white -> UV cycle, and how it was computed."""
    cam = next(iter(cfg.cameras.values()))
    period = 1.0 / cam.fps
    lo, hi = cfg.sim.relay_latency_ms
    relay = (lo + hi) / 2000.0
    exposures = 1 + len(cam.uv_exposures)
    take_effect = cam.exposure_delay_frames - 1
    frames = exposures * (take_effect + 1)
    total = relay + frames * period
    how = (
        f"relay latency {relay * 1e3:.0f} ms (mean of {lo:.0f}-{hi:.0f} ms) + {exposures} exposures "
        f"(1 std + {len(cam.uv_exposures)} UV) x ({take_effect} frame to take effect + 1 frame per image) "
        f"x {period * 1e3:.1f} ms = {total * 1e3:.0f} ms"
    )
    return total, how


#: How long the bench robot takes to rearrange its scene between captures.
ROBOT_MOVE_S = 0.25


async def measure_luvd(cfg: RigConfig, pairs: int, protocol: PlugProtocol = "iot") -> dict[str, Any]:
    """One robot that moves its scene between captures, and one that does not.

    The moving robot finds the rig idle and settled, which is the situation
    the floor describes, so its cycles are the ones compared with the floor;
    its round trips give the reply overhead. The back-to-back robot shows
    what waiting for the lights to come back from UV costs on top.
    ``protocol`` is the plugs' family: the same rig on SMART plugs costs
    KLAP's HTTP round trips instead of IOT's TCP frames.
    """
    RigClient = program_attr("robot", "RigClient")

    rig_cm = SimRig(cfg, daemon="process", plugs="process", protocol=protocol)
    async with rig_cm as rig, Bus(client_config(rig.cfg.zenoh)) as bus:
        watcher = PairWatcher(rig)
        watch = asyncio.create_task(watcher.run(bus))
        cycles, overheads, back_to_back, ids = [], [], [], set()
        async with RigClient(rig.cfg.rig, client_config(rig.cfg.zenoh)) as client:
            await client.wait_for_daemon()
            ids.add((await client.capture("bench", timeout=10.0)).pair_id)  # warm-up
            for _ in range(pairs):
                await asyncio.sleep(ROBOT_MOVE_S)  # the robot moving its objects
                result = await client.capture("bench", timeout=10.0)
                cycles.append(result.timings["cycle_ms"] / 1e3)
                overheads.append(result.round_trip_ms - result.timings["cycle_ms"])
                ids.add(result.pair_id)
            for _ in range(pairs):
                result = await client.capture("bench", timeout=10.0)
                back_to_back.append(result.timings["cycle_ms"] / 1e3)
                ids.add(result.pair_id)
        await _drain(watcher, 2 * pairs + 1)
        watch.cancel()
    unverified = sum(1 for p in watcher.pairs.values() if p.robot == "bench" and p.pair_id not in ids)
    return {
        "cycle_s": statistics.median(cycles),
        "cycle_s_p95": percentile(cycles, 95),
        "cycle_s_back_to_back": statistics.median(back_to_back),
        "overhead_ms_p50": statistics.median(overheads),
        "overhead_ms_p95": percentile(overheads, 95),
        "unverified": unverified + len(watcher.audit_failures),
        "unverified_details": watcher.audit_failures,
        "audited": watcher.audit.checked,
    }


async def respond(cfg: ZenohConfig, rig: str) -> None:
    """The reply floor's far end: answer every capture request at once, as a daemon with no rig would.

    Same path as the daemon's up to the rig: the queryable's inbox, a strict
    decode on the event loop, the reply from the loop. Runs until killed.
    """
    async with Bus(cfg) as bus:
        queries = bus.queryable(protocol.capture_selector(rig))
        bus.liveliness_token(protocol.daemon_token_key(rig))  # what RigClient.wait_for_daemon looks for
        print("ready", flush=True)
        async for query in queries:
            try:
                request = protocol.decode_capture_request(
                    query.payload.to_bytes() if query.payload is not None else b"",
                    max_meta_bytes=1 << 16,
                    max_deadline_ms=60_000,
                )
            except CaptureError as exc:  # the robot gets its error at once, not a timeout
                query.reply_err(protocol.ErrorReply.from_exception(exc, None).encode())
                query.drop()
                continue
            zero = dict.fromkeys(protocol.TIMING_KEYS, 0.0)
            reply = protocol.CaptureReply(
                request_id=request.request_id,
                robot=request.robot,
                pair_id=uuid.uuid4().hex,
                seq=1,
                key=protocol.pair_key(rig, request.robot, 1),
                cameras=["cam0"],
                timings=zero,
                attempts=1,
                coalesced=1,
            )
            try:
                query.reply(query.key_expr, reply.encode())
            finally:
                query.drop()


async def measure_reply_floor(cfg: RigConfig, pairs: int) -> dict[str, Any]:
    """Round trips of the bench's robot to :func:`respond` in a process of its own, paced as in :func:`measure_luvd`."""
    RigClient = program_attr("robot", "RigClient")

    daemon_side = cfg.zenoh.model_copy(update={"listen": [f"tcp/127.0.0.1:{free_port()}"], "connect": []})
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd.bench.cycle",
        daemon_side.model_dump_json(),
        cfg.rig,
        stdout=asyncio.subprocess.PIPE,
    )
    try:
        assert proc.stdout is not None
        if await asyncio.wait_for(proc.stdout.readline(), 30.0) != b"ready\n":
            raise RuntimeError("the bench's responder process did not start")
        async with RigClient(cfg.rig, client_config(daemon_side)) as client:
            await client.wait_for_daemon()
            await client.capture("bench", timeout=10.0)  # warm-up
            trips = []
            for _ in range(pairs):
                await asyncio.sleep(ROBOT_MOVE_S)  # the same pause as the measured robot's
                trips.append((await client.capture("bench", timeout=10.0)).round_trip_ms)
    finally:
        await terminate(proc)
    return {"reply_floor_ms_p50": statistics.median(trips), "reply_floor_ms_p95": percentile(trips, 95)}


async def measure_original(cfg: RigConfig, cycles: int) -> float:
    """The original sleep schedule through the same simulated plugs and camera."""
    async with SimRig(cfg, daemon="none", plugs="process") as rig:
        name = next(iter(rig.cfg.cameras))
        cam_cfg = rig.cfg.cameras[name]
        lights = {lamp.name: lamp for lamp in make_lights(rig.cfg)}
        uv = [lamp for lamp in lights.values() if lamp.role == "uv"]
        white = [lamp for lamp in lights.values() if lamp.role == "white"]
        camera = make_camera(rig.cfg, name)
        times = []
        async with camera:
            for light in lights.values():
                await light.open()
            try:
                await asyncio.gather(*(lamp.set(True) for lamp in white))
                for _ in range(cycles):
                    t0 = time.monotonic()
                    await camera.set_exposure(cam_cfg.std_exposure, cam_cfg.std_gain)
                    await asyncio.sleep(ORIGINAL_STD_WAIT_S)  # the schedule being measured
                    await camera.next_frame(1.0)
                    await asyncio.gather(*(lamp.set(True) for lamp in uv), *(lamp.set(False) for lamp in white))
                    for exposure in cam_cfg.uv_exposures:
                        await camera.set_exposure(exposure, cam_cfg.uv_gain)
                        await asyncio.sleep(ORIGINAL_UV_WAIT_S[0])
                        await camera.next_frame(1.0)
                        await asyncio.sleep(ORIGINAL_UV_WAIT_S[1])
                    await asyncio.gather(*(lamp.set(False) for lamp in uv), *(lamp.set(True) for lamp in white))
                    times.append(time.monotonic() - t0)
            finally:
                await asyncio.gather(*(lamp.set(False) for lamp in uv), return_exceptions=True)
                for light in lights.values():
                    await light.close()
    return statistics.median(times)


async def measure_throughput(cfg: RigConfig, *, robots: int, pairs: int, coalesce: bool) -> dict[str, Any]:
    """Pairs per second for several robots capturing back to back."""
    RigClient = program_attr("robot", "RigClient")

    async with (
        SimRig(cfg, daemon="process", plugs="process", capture={"coalesce": coalesce}) as rig,
        Bus(client_config(rig.cfg.zenoh)) as bus,
    ):
        watcher = PairWatcher(rig)
        watch = asyncio.create_task(watcher.run(bus))
        ids: set[str] = set()
        changes0 = (await rig.status()).light_changes
        clients = [RigClient(rig.cfg.rig, client_config(rig.cfg.zenoh)) for _ in range(robots)]
        for c in clients:
            await c.__aenter__()
        try:
            await clients[0].wait_for_daemon()

            async def loop(i: int) -> None:
                for _ in range(pairs):
                    result = await clients[i].capture(f"robot{i}", timeout=30.0)
                    ids.add(result.pair_id)

            t0 = time.monotonic()
            await asyncio.gather(*(loop(i) for i in range(robots)))
            elapsed = time.monotonic() - t0
        finally:
            for c in clients:
                await c.__aexit__(None, None, None)
        await _drain(watcher, robots * pairs)
        watch.cancel()
        changes = (await rig.status()).light_changes - changes0
    unverified = sum(1 for pid in watcher.pairs if pid not in ids) + len(watcher.audit_failures)
    return {
        "pairs_per_s": robots * pairs / elapsed,
        "elapsed_s": elapsed,
        "light_changes_per_pair": changes / (robots * pairs),
        "unverified": unverified,
        "unverified_details": watcher.audit_failures,
    }


async def _drain(watcher: PairWatcher, expected: int, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while len(watcher.pairs) < expected and time.monotonic() < deadline:
        await asyncio.sleep(0.05)  # waiting for the last pairs to arrive, bounded


async def run_cycle_bench(*, pairs: int, as_json: bool, out: Path) -> int:
    console = Console(stderr=True)
    cfg = bench_rig()
    floor, how = floor_s(cfg)
    console.print(f"[bold]floor[/bold]: {how}")
    console.print(f"luvd: {pairs} sequential captures ...")
    luvd = await measure_luvd(cfg, pairs)
    console.print(f"  cycle {luvd['cycle_s'] * 1e3:.0f} ms, overhead p50 {luvd['overhead_ms_p50']:.2f} ms")
    console.print(f"luvd on SMART plugs (KLAP v2 over HTTP): {pairs} sequential captures ...")
    smart = await measure_luvd(cfg, pairs, "smart")
    console.print(f"  cycle {smart['cycle_s'] * 1e3:.0f} ms, overhead p50 {smart['overhead_ms_p50']:.2f} ms")
    console.print(f"reply floor: {pairs} round trips to a bare responder ...")
    reply_floor = await measure_reply_floor(cfg, pairs)
    console.print(f"  p50 {reply_floor['reply_floor_ms_p50']:.2f} ms")
    console.print("original schedule: 3 cycles ...")
    original = await measure_original(cfg, 3)
    console.print(f"  {original:.2f} s per pair")
    robots, each = 4, max(4, pairs // 4)
    console.print(f"throughput: {robots} robots x {each} pairs, coalescing on and off ...")
    with_c = await measure_throughput(cfg, robots=robots, pairs=each, coalesce=True)
    without = await measure_throughput(cfg, robots=robots, pairs=each, coalesce=False)
    result = {
        "cycle_s": round(luvd["cycle_s"], 4),
        "cycle_s_p95": luvd["cycle_s_p95"],
        "cycle_s_back_to_back": round(luvd["cycle_s_back_to_back"], 4),
        # The same captures on SMART plugs, in the same run: what KLAP over HTTP costs against IOT's TCP.
        "cycle_s_smart": round(smart["cycle_s"], 4),
        "cycle_s_back_to_back_smart": round(smart["cycle_s_back_to_back"], 4),
        "overhead_ms_p50_smart": round(smart["overhead_ms_p50"], 3),
        "smart_over_iot": round(smart["cycle_s"] / luvd["cycle_s"], 3),
        "floor_s": round(floor, 4),
        "floor_computation": how,
        "cycle_over_floor": round(luvd["cycle_s"] / floor, 3),
        "original_s": round(original, 4),
        "original_over_cycle": round(original / luvd["cycle_s"], 2),
        "overhead_ms_p50": round(luvd["overhead_ms_p50"], 3),
        "overhead_ms_p95": luvd["overhead_ms_p95"],
        "reply_floor_ms_p50": round(reply_floor["reply_floor_ms_p50"], 3),
        "reply_floor_ms_p95": reply_floor["reply_floor_ms_p95"],
        "overhead_over_floor": round(luvd["overhead_ms_p50"] / reply_floor["reply_floor_ms_p50"], 2),
        "coalesced_speedup": round(with_c["pairs_per_s"] / without["pairs_per_s"], 2),
        "pairs_per_s": {"coalesced": round(with_c["pairs_per_s"], 3), "serial": round(without["pairs_per_s"], 3)},
        "light_changes_per_pair": {
            "coalesced": round(with_c["light_changes_per_pair"], 2),
            "serial": round(without["light_changes_per_pair"], 2),
        },
        "unverified_published": sum(m["unverified"] for m in (luvd, smart, with_c, without)),
        "unverified_details": [d for m in (luvd, smart, with_c, without) for d in m["unverified_details"]],
        "pairs_audited": luvd["audited"] + smart["audited"],
        "settings": {k: list(v) if isinstance(v, tuple) else v for k, v in BENCH_SIM.items()},
        "pairs": pairs,
    }
    result["targets"] = {
        "cycle_s <= 1.15 x floor_s": result["cycle_s"] <= 1.15 * result["floor_s"],
        "original_s / cycle_s >= 3": result["original_over_cycle"] >= 3,
        "overhead_ms_p50 <= 3": result["overhead_ms_p50"] <= 3,
        "unverified_published == 0": result["unverified_published"] == 0,
    }
    return report(result, out=out, as_json=as_json, figures=FIGURES, console=console)


if __name__ == "__main__":
    asyncio.run(respond(ZenohConfig.model_validate_json(sys.argv[1]), sys.argv[2]))
