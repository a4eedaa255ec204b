"""The daemon end to end, on the simulated rig.

Everything here is real except the hardware: the daemon runs as a task in
the test's event loop (``SimRig(daemon="task")``) with its own Zenoh
session, the plugs are the Kasa-protocol simulator on loopback TCP, and the
camera is the simulated one lit by the plugs' lamp files. Requests go out as
real Zenoh gets, from ``RigClient`` or hand-built msgpack.

Nothing waits by sleeping: tests wait for replies, pairs, live frames,
status messages and liveliness events, each with a deadline that only turns
a broken daemon into a failure instead of a hang. Nothing asserts speed.

Rigs: tests that leave the rig as they found it share one per class; tests
that need another config, or stop the daemon, start their own.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import pytest_asyncio
import zenoh
from luvd_clients.robot import CaptureResult, RigClient

from luvd import protocol
from luvd.bus import Bus, client_config
from luvd.bus.certs import Party, issue
from luvd.capture.daemon import Daemon
from luvd.config import RigConfig, ZenohConfig, load_rig
from luvd.errors import DeadlineExceeded, QueueFull, ShuttingDown
from luvd.sim.audit import LIT, LightingAudit
from luvd.sim.harness import SimRig
from luvd.sim.world import LampReader, lamp_file
from tests.support import subscription, wait_status

pytestmark = pytest.mark.asyncio(loop_scope="module")

#: Upper bound on waiting for anything that should come; only there so that
#: a broken daemon fails the test instead of hanging it.
HANG = 15.0
CAM = "cam0"


# -- helpers -----------------------------------------------------------------


@contextlib.asynccontextmanager
async def connect(rig: SimRig) -> AsyncIterator[Bus]:
    """A client session on the rig, once the daemon's token is visible to it."""
    async with Bus(client_config(rig.cfg.zenoh)) as bus:
        await RigClient(rig.cfg.rig, bus=bus).wait_for_daemon(timeout=HANG)
        yield bus


async def receive(queue: asyncio.Queue[tuple[str, bytes]], what: str, timeout: float = HANG) -> tuple[str, bytes]:
    try:
        return await asyncio.wait_for(queue.get(), timeout)
    except TimeoutError:
        pytest.fail(f"no {what} within {timeout} s")


async def pairs_for(
    queue: asyncio.Queue[tuple[str, bytes]], pair_ids: set[str], timeout: float = HANG
) -> dict[str, tuple[str, protocol.PairMessage]]:
    """Wait for the pairs with these ids: ``pair_id -> (key it came on, pair)``."""
    got: dict[str, tuple[str, protocol.PairMessage]] = {}
    deadline = time.monotonic() + timeout
    while not pair_ids <= got.keys():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            pytest.fail(f"pairs {sorted(pair_ids - got.keys())} never arrived (got {sorted(got)})")
        try:
            key, data = await asyncio.wait_for(queue.get(), remaining)
        except TimeoutError:
            continue
        pair = protocol.PairMessage.decode(data)
        got[pair.pair_id] = (key, pair)
    return got


def answer_of(replies: list[zenoh.Reply]) -> protocol.ErrorReply:
    """The one error reply the daemon sent to a raw capture get."""
    assert len(replies) == 1, f"expected exactly one reply, got {len(replies)}"
    reply = replies[0]
    assert reply.ok is None and reply.err is not None, "a bad request got a success reply"
    answer = protocol.decode_reply(reply.err.payload.to_bytes())
    assert isinstance(answer, protocol.ErrorReply)
    return answer


def lamp_readers(cfg: RigConfig, rig: SimRig, role: str) -> list[LampReader]:
    return [
        LampReader(lamp_file(rig.world_dir, light.host, light.port)) for light in cfg.lights_with_role(role).values()
    ]


def frame_times(pair: protocol.PairMessage) -> list[float]:
    shot = pair.cameras[CAM]
    return [shot.t_std, *shot.t_uv]


async def wait_uv_dark(rig: SimRig, timeout: float = 2.0) -> float:
    """The UV lamps' output once it has fallen below 1 %.

    The relay reports "off" at once but its contacts open a relay latency
    later, and the lamp file is the only record of that: a bounded poll.
    """
    deadline = time.monotonic() + timeout
    while (output := rig.uv_lamp_output()) >= 0.01:
        if time.monotonic() > deadline:
            pytest.fail(f"UV lamp still at {output:.2f} {timeout} s after the daemon stopped")
        await asyncio.sleep(0.02)  # the relay's contacts, not our code, decide when
    return output


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


# -- one shared rig for tests that leave it as they found it ------------------


@pytest_asyncio.fixture(loop_scope="module", scope="class")
async def rig() -> AsyncIterator[SimRig]:
    # A coalescing window wider than the default 20 ms, so that two requests
    # sent together still share a cycle on a loaded 2-core test machine.
    async with SimRig(daemon="task", capture={"coalesce_window_ms": 100}) as r:
        yield r


GOOD = {"v": 1, "robot": "arm-bad", "request_id": "bad-1"}

#: name -> (payload builder, words the reason must contain, request id echoed)
MALFORMED: dict[str, tuple[Callable[[RigConfig], bytes | None], list[str], str | None]] = {
    "garbage-bytes": (lambda cfg: b"\xc1\xffnot msgpack at all", ["not valid msgpack"], None),
    "no-payload": (lambda cfg: None, ["msgpack"], None),
    "trailing-bytes": (lambda cfg: pack(GOOD) + b"\x00", ["not valid msgpack"], None),
    "not-a-map": (lambda cfg: pack([1, "robot", 3]), ["must be a msgpack map", "array"], None),
    "robot-int": (lambda cfg: pack({**GOOD, "robot": 7}), ["'robot'", "str", "int 7"], "bad-1"),
    "deadline-bool": (lambda cfg: pack({**GOOD, "deadline_ms": True}), ["'deadline_ms'", "int", "bool"], "bad-1"),
    "deadline-float": (lambda cfg: pack({**GOOD, "deadline_ms": 1500.0}), ["'deadline_ms'", "int", "float"], "bad-1"),
    "version-2": (lambda cfg: pack({**GOOD, "v": 2}), ["version", "v=2"], "bad-1"),
    "version-missing": (lambda cfg: pack({k: v for k, v in GOOD.items() if k != "v"}), ["no field 'v'"], "bad-1"),
    "robot-slash": (lambda cfg: pack({**GOOD, "robot": "a/b"}), ["invalid robot name", "'a/b'"], "bad-1"),
    "robot-star": (lambda cfg: pack({**GOOD, "robot": "*"}), ["invalid robot name", "'*'"], "bad-1"),
    "robot-65-chars": (lambda cfg: pack({**GOOD, "robot": "r" * 65}), ["invalid robot name", "1 to 64"], "bad-1"),
    "unknown-field": (
        lambda cfg: pack({**GOOD, "deadline": 500}),
        ["unknown field 'deadline'", "deadline_ms"],
        "bad-1",
    ),
    "meta-too-big": (
        lambda cfg: pack({**GOOD, "meta": {"blob": b"x" * (cfg.publish.max_meta_bytes + 1)}}),
        ["'meta'", "limit", "bytes"],
        "bad-1",
    ),
    "unknown-camera": (lambda cfg: pack({**GOOD, "cameras": ["nope"]}), ["unknown camera", "'nope'", CAM], "bad-1"),
    # A readable request id is echoed however the rest is wrong; an unreadable or ambiguous one is nil.
    "int-field-name": (lambda cfg: pack({**GOOD, 1: 2}), ["field names must be str", "int 1"], "bad-1"),
    "meta-int-key": (lambda cfg: pack({**GOOD, "meta": {"a": {1: 2}}}), ["'meta.a'", "str keys"], "bad-1"),
    "request-id-twice": (
        lambda cfg: b"\x84" + b"".join(pack(x) for x in ("v", 1, "robot", "r", "request_id", "a", "request_id", "b")),
        ["duplicate map key 'request_id'"],
        None,
    ),
    "request-id-invalid": (lambda cfg: pack({**GOOD, "request_id": "a\nb"}), ["'request_id'", "'a\\nb'"], None),
}


class TestSharedRig:
    """Captures and bad requests that leave the rig idle and healthy."""

    async def test_capture_round_trip(self, rig: SimRig) -> None:
        cam = rig.cfg.cameras[CAM]
        verify = rig.cfg.capture.verify
        meta = {
            "episode": 3,
            "task": "towel",
            "pose": [0.25, -2.5, 3],
            "nested": {"ok": True, "none": None},
            "blob": b"\x00\xff",
        }
        async with connect(rig) as bus, subscription(bus, protocol.pairs_selector(rig.cfg.rig)) as pairs:
            result = await RigClient(rig.cfg.rig, bus=bus).capture("arm-1", meta=meta, timeout=10.0)
            assert isinstance(result, CaptureResult)
            reply = result.reply
            assert reply.robot == "arm-1"
            assert reply.key == protocol.pair_key(rig.cfg.rig, "arm-1", reply.seq) == result.key
            assert reply.cameras == [CAM]
            assert reply.attempts >= 1 and reply.coalesced == 1
            assert set(reply.timings) >= set(protocol.TIMING_KEYS)
            assert all(reply.timings[k] >= 0 for k in protocol.TIMING_KEYS)

            key, pair = (await pairs_for(pairs, {reply.pair_id}))[reply.pair_id]
        assert key == reply.key
        assert (pair.pair_id, pair.seq, pair.robot, pair.request_id) == (
            reply.pair_id,
            reply.seq,
            "arm-1",
            reply.request_id,
        )
        assert pair.rig == rig.cfg.rig
        assert pair.meta == meta
        assert pair.coalesced_with == []
        assert pair.lights == {name: {"role": light.role} for name, light in rig.cfg.lights.items()}
        assert set(pair.cameras) == {CAM}

        shot = pair.cameras[CAM]
        shape = (cam.height, cam.width, 3)
        assert shot.std.shape == shape and shot.std.dtype == np.uint8
        assert len(shot.uv) == len(cam.uv_exposures) == 5
        assert all(image.shape == shape and image.dtype == np.uint8 for image in shot.uv)
        assert shot.uv_exposures == cam.uv_exposures
        assert (shot.std_exposure, shot.std_gain, shot.uv_gain) == (cam.std_exposure, cam.std_gain, cam.uv_gain)
        assert len(shot.t_uv) == 5 and len(set(shot.t_uv)) == 5
        # Every frame was exposed after the request came in, and before publication.
        assert all(pair.t_request <= t <= pair.t_published for t in frame_times(pair))
        # What the sequencer verified, as the pair reports it.
        assert set(shot.verify) == set(protocol.VERIFY_KEYS)
        assert shot.verify["white_ratio"] >= verify.white_min_ratio
        assert 0 < shot.verify["uv_ratio"] <= verify.uv_max_white_ratio
        assert 0 <= shot.verify["motion"] <= verify.motion_fraction
        assert float(shot.std.mean()) > max(float(image.mean()) for image in shot.uv)
        # And what the lamps really did during each exposure.
        audit = LightingAudit(rig.cfg, rig.world_dir).check(pair)
        assert audit.ok, audit.problems

    async def test_two_robots_sent_together_share_one_cycle(self, rig: SimRig) -> None:
        async with connect(rig) as bus, subscription(bus, protocol.pairs_selector(rig.cfg.rig)) as pairs:
            client = RigClient(rig.cfg.rig, bus=bus)
            # Both robots have asked lately, so the scheduler expects both and
            # holds the first request for the other within the window.
            warm = await asyncio.gather(client.capture("left"), client.capture("right"))
            left, right = await asyncio.gather(
                client.capture("left", meta={"side": "L"}), client.capture("right", meta={"side": "R"})
            )
            got = await pairs_for(pairs, {r.pair_id for r in (*warm, left, right)})
        assert left.reply.coalesced == right.reply.coalesced == 2
        assert left.seq != right.seq and left.pair_id != right.pair_id
        (key_l, pair_l), (key_r, pair_r) = got[left.pair_id], got[right.pair_id]
        assert key_l == protocol.pair_key(rig.cfg.rig, "left", left.seq)
        assert key_r == protocol.pair_key(rig.cfg.rig, "right", right.seq)
        assert pair_l.coalesced_with == ["right"] and pair_r.coalesced_with == ["left"]
        assert (pair_l.meta, pair_r.meta) == ({"side": "L"}, {"side": "R"})
        # One light cycle: the very same frames in both pairs.
        shot_l, shot_r = pair_l.cameras[CAM], pair_r.cameras[CAM]
        assert frame_times(pair_l) == frame_times(pair_r)
        assert np.array_equal(shot_l.std, shot_r.std)
        assert all(np.array_equal(a, b) for a, b in zip(shot_l.uv, shot_r.uv))
        audit = LightingAudit(rig.cfg, rig.world_dir)
        assert audit.check(pair_l).ok and audit.check(pair_r).ok, audit.failed

    async def test_tiny_deadline_is_exceeded(self, rig: SimRig) -> None:
        async with connect(rig) as bus:
            client = RigClient(rig.cfg.rig, bus=bus)
            with pytest.raises(DeadlineExceeded) as info:
                await client.capture("hasty", timeout=0.001)
        assert info.value.code == "DEADLINE_EXCEEDED"
        assert "deadline" in str(info.value)

    @pytest.mark.parametrize("case", list(MALFORMED))
    async def test_malformed_request_is_invalid(self, rig: SimRig, case: str) -> None:
        build, words, request_id = MALFORMED[case]
        async with connect(rig) as bus:
            replies = await bus.get(protocol.capture_key(rig.cfg.rig), build(rig.cfg), timeout=5.0)
        answer = answer_of(replies)
        assert answer.code == "INVALID_REQUEST"
        for word in words:
            assert word in answer.message, f"{word!r} not in {answer.message!r}"
        assert answer.request_id == request_id

    async def test_a_request_on_another_robots_key_or_a_wildcard_key_is_invalid(self, rig: SimRig) -> None:
        async with connect(rig) as bus:
            body = pack({**GOOD, "robot": "arm1"})
            other = answer_of(await bus.get(protocol.capture_key(rig.cfg.rig, "arm2"), body, timeout=5.0))
            assert other.code == "INVALID_REQUEST" and other.request_id == "bad-1"
            assert "'robot' is 'arm1'" in other.message and "luv/sim/capture/arm1" in other.message
            wild = answer_of(await bus.get(f"luv/{rig.cfg.rig}/capture/*", body, timeout=5.0))
            assert wild.code == "INVALID_REQUEST" and "robot's own key" in wild.message
            # Its own key, and the shared v1 key (kept for rigs without access control), both capture.
            own = await bus.get(protocol.capture_key(rig.cfg.rig, "arm1"), body, timeout=HANG)
            shared = await bus.get(protocol.capture_key(rig.cfg.rig), body, timeout=HANG)
        for replies, key in ((own, "luv/sim/capture/arm1"), (shared, "luv/sim/capture")):
            assert len(replies) == 1 and replies[0].ok is not None, replies
            assert str(replies[0].ok.key_expr) == key
            assert protocol.CaptureReply.decode(replies[0].ok.payload.to_bytes()).robot == "arm1"

    async def test_daemon_keeps_serving_after_malformed_requests(self, rig: SimRig) -> None:
        async with connect(rig) as bus:
            key = protocol.capture_key(rig.cfg.rig)
            burst = await asyncio.gather(
                *(bus.get(key, build(rig.cfg), timeout=5.0) for build, _, _ in MALFORMED.values())
            )
            assert [answer_of(replies).code for replies in burst] == ["INVALID_REQUEST"] * len(MALFORMED)
            result = await RigClient(rig.cfg.rig, bus=bus).capture("after-junk")
        assert result.reply.robot == "after-junk"

    async def test_status_reports_lights_cameras_and_counters(self, rig: SimRig) -> None:
        async with connect(rig) as bus:
            statuses = bus.subscribe(protocol.status_key(rig.cfg.rig), capacity=16)
            before = await wait_status(statuses, lambda s: s.state == "idle", "state idle", after=time.time())
            assert before.rig == rig.cfg.rig
            assert {name: s.role for name, s in before.lights.items()} == {
                name: light.role for name, light in rig.cfg.lights.items()
            }
            assert all(s.reachable for s in before.lights.values())
            assert [s.on for s in before.lights.values() if s.role == "uv"] == [False]  # idle: white only
            assert [s.on for s in before.lights.values() if s.role == "white"] == [True]
            assert before.cameras[CAM].ok and not before.uv_on
            assert before.queue.length == 0

            answer = answer_of(await bus.get(protocol.capture_key(rig.cfg.rig), b"\xc1", timeout=5.0))
            assert answer.code == "INVALID_REQUEST"
            await RigClient(rig.cfg.rig, bus=bus).capture("status-bot")
            t_done = time.time()
            after = await wait_status(
                statuses,
                lambda s: s.pairs_published > before.pairs_published and s.state == "idle",
                "one more pair published, back to idle",
                after=t_done,
            )
        assert after.pairs_published == before.pairs_published + 1
        assert after.errors.get("INVALID_REQUEST", 0) == before.errors.get("INVALID_REQUEST", 0) + 1
        assert after.last_cycle_ms is not None and after.last_cycle_ms > 0
        assert after.uptime_s > before.uptime_s
        assert after.cameras[CAM].ok and all(s.reachable for s in after.lights.values())

    async def test_live_stream_is_white_lit_only(self, rig: SimRig) -> None:
        cam = rig.cfg.cameras[CAM]
        period = 1.0 / cam.fps
        offset = time.time() - time.monotonic()
        uv_lamps, white_lamps = lamp_readers(rig.cfg, rig, "uv"), lamp_readers(rig.cfg, rig, "white")
        async with (
            connect(rig) as bus,
            subscription(bus, protocol.live_key(rig.cfg.rig, CAM)) as live,
            subscription(bus, protocol.pairs_selector(rig.cfg.rig, "live-bot")) as pairs,
        ):
            frames = [protocol.LiveFrame.decode((await receive(live, "idle live frame"))[1]) for _ in range(3)]
            client = RigClient(rig.cfg.rig, bus=bus)
            results = [await client.capture("live-bot"), await client.capture("live-bot")]
            # Two at once: the second waits, so UV stays on and it runs UV-first.
            results += await asyncio.gather(client.capture("live-bot"), client.capture("live-bot"))
            results.append(await client.capture("live-bot"))
            got = await pairs_for(pairs, {r.pair_id for r in results})
            t_last = max(max(frame_times(pair)) for _, pair in got.values())
            while not live.empty():
                frames.append(protocol.LiveFrame.decode(live.get_nowait()[1]))
            # The stream comes back once the rig is idle again.
            while not frames or frames[-1].t <= t_last:
                frames.append(protocol.LiveFrame.decode((await receive(live, "live frame after the captures"))[1]))

        assert [f.seq for f in frames] == sorted({f.seq for f in frames}), "live seq must grow"
        brightest_uv = max(float(image.mean()) for _, pair in got.values() for image in pair.cameras[CAM].uv)
        dimmest_std = min(float(pair.cameras[CAM].std.mean()) for _, pair in got.values())
        for f in frames:
            assert (f.rig, f.camera, f.lighting) == (rig.cfg.rig, CAM, "white")
            assert (f.exposure, f.gain) == (cam.std_exposure, cam.std_gain)
            assert f.image.shape == (cam.height, cam.width, 3)
            level = float(f.image.mean())
            assert level > 2 * brightest_uv and level >= rig.cfg.capture.verify.white_min_ratio * dimmest_std, (
                f"live frame {f.seq} is not white-lit (mean {level:.1f})"
            )
            # Ground truth: what the lamps did while this frame was exposed.
            start = f.t - offset
            end = start + period * min(f.exposure, 100.0) / 100.0
            for lamp in (*uv_lamps, *white_lamps):
                assert lamp.state().transitions and lamp.state().transitions[0].t <= start, "lamp history too short"
            uv = max(lamp.state().mean_output(start, end) for lamp in uv_lamps)
            white = min(lamp.state().mean_output(start, end) for lamp in white_lamps)
            assert uv < 0.01, f"live frame {f.seq} at {f.t:.3f} was exposed with UV at {uv:.3f}"
            assert white > LIT, f"live frame {f.seq}: white only {white:.3f}"
        for _, pair in got.values():
            t_uv = pair.cameras[CAM].t_uv
            lo, hi = min(t_uv), max(t_uv) + period
            inside = [f.seq for f in frames if lo <= f.t < hi]
            assert not inside, f"live frames {inside} fall among the UV frames of pair {pair.seq}"


# -- a rig without coalescing --------------------------------------------------


@pytest_asyncio.fixture(loop_scope="module", scope="class")
async def solo_rig() -> AsyncIterator[SimRig]:
    async with SimRig(daemon="task", capture={"coalesce": False}) as r:
        yield r


class TestWithoutCoalescing:
    async def test_two_robots_get_a_cycle_each(self, solo_rig: SimRig) -> None:
        rig = solo_rig
        async with connect(rig) as bus, subscription(bus, protocol.pairs_selector(rig.cfg.rig)) as pairs:
            client = RigClient(rig.cfg.rig, bus=bus)
            left, right = await asyncio.gather(client.capture("left"), client.capture("right"))
            got = await pairs_for(pairs, {left.pair_id, right.pair_id})
        assert left.reply.coalesced == right.reply.coalesced == 1
        (key_l, pair_l), (key_r, pair_r) = got[left.pair_id], got[right.pair_id]
        assert (key_l, key_r) == (left.key, right.key)
        assert pair_l.coalesced_with == [] and pair_r.coalesced_with == []
        # Two cycles, one after the other: no frame is shared, none interleaves.
        times_l, times_r = frame_times(pair_l), frame_times(pair_r)
        assert max(times_l) < min(times_r) or max(times_r) < min(times_l), (times_l, times_r)
        audit = LightingAudit(rig.cfg, rig.world_dir)
        assert audit.check(pair_l).ok and audit.check(pair_r).ok, audit.failed

    async def test_quiet_robot_is_not_starved_by_a_flood(self, solo_rig: SimRig) -> None:
        rig = solo_rig
        async with connect(rig) as bus:
            client = RigClient(rig.cfg.rig, bus=bus)
            # One session: the daemon receives the flood before the quiet request.
            flood = [asyncio.create_task(client.capture("flood", timeout=30.0)) for _ in range(4)]
            quiet = asyncio.create_task(client.capture("quiet", timeout=30.0))
            flood_results = await asyncio.gather(*flood)
            quiet_result = await quiet
        seqs = [r.seq for r in flood_results]
        assert seqs == sorted(seqs), "one robot's requests are served in order"
        # Round-robin: the quiet robot goes before the flood's later requests.
        assert quiet_result.seq < seqs[2], (quiet_result.seq, seqs)
        assert all(r.reply.coalesced == 1 for r in (*flood_results, quiet_result))


# -- rigs of their own ---------------------------------------------------------


def lamp_history(rig: SimRig, role: str) -> list[tuple[float, bool]]:
    return [(tr.t, tr.on) for tr in LampReader(rig.plug(role).lamp_path).state().transitions]


async def test_white_first_replies_only_once_white_is_back() -> None:
    # A robot moves as soon as it has its reply, so the closing white frame
    # (the one that proves nothing moved) must have been taken before.
    async with SimRig(daemon="task", capture={"ordering": "white_first"}) as rig, connect(rig) as bus:
        client = RigClient(rig.cfg.rig, bus=bus)
        for step in range(3):
            t_sent = time.monotonic()
            await client.capture("closer", meta={"step": step})
            t_reply = time.monotonic()
            uv, white = lamp_history(rig, "uv"), lamp_history(rig, "white")
            uv_on = [t for t, on in uv if on and t > t_sent]
            white_back = [t for t, on in white if on and t > t_sent]
            assert len(uv_on) == 1, uv
            assert len(white_back) == 1 and uv_on[0] < white_back[0] < t_reply, (white, t_reply)
            assert not uv[-1][1]  # and UV is off again


async def test_alternate_ordering_saves_a_uv_switch_per_back_to_back_pair() -> None:
    async def uv_switch_ons(ordering: str) -> int:
        async with SimRig(daemon="task", capture={"ordering": ordering, "coalesce": False}) as rig, connect(rig) as bus:
            client = RigClient(rig.cfg.rig, bus=bus)
            t0 = time.monotonic()
            results = await asyncio.gather(*(client.capture(f"bot{i}", timeout=30.0) for i in range(3)))
            assert len({r.pair_id for r in results}) == 3
            return sum(1 for t, on in lamp_history(rig, "uv") if on and t > t0)

    # Three requests queued together, one cycle each: white-first switches UV
    # on for every cycle; alternate runs the middle one UV-first, then goes
    # back to UV for the third straight from its std frame.
    assert await uv_switch_ons("white_first") == 3
    assert await uv_switch_ons("alternate") == 2


async def test_a_uv_plug_slower_than_the_white_one_publishes_only_fully_lit_frames() -> None:
    # White goes dark ~40 ms after its command, UV lights ~35 ms after that:
    # the frame across the gap holds fading white and darkness, is as dim as a
    # UV frame, and the frame after it is only partly UV-lit. The series must
    # not take that one for its first exposure.
    sim = {"relay_latency_ms": [38.0, 42.0], "uv_relay_latency_ms": [72.0, 80.0]}
    async with SimRig(daemon="task", sim=sim) as rig:
        async with connect(rig) as bus, subscription(bus, protocol.pairs_selector(rig.cfg.rig)) as pairs:
            client = RigClient(rig.cfg.rig, bus=bus)
            results = [await client.capture("slow-uv", timeout=20.0) for _ in range(6)]
            got = await pairs_for(pairs, {r.pair_id for r in results})
        audit = LightingAudit(rig.cfg, rig.world_dir)
        for _, pair in got.values():
            audit.check(pair)
        assert audit.checked == len(results) and not audit.failed, audit.failed


async def test_leds_that_ramp_for_a_frame_publish_only_fully_lit_frames() -> None:
    # With a 30 ms ramp, the frame after the first UV-lit one is still short
    # of full light in most cycles (the first reads as UV-lit with UV on for
    # only part of it), by less than the checks between frames can tell.
    async with SimRig(daemon="task", sim={"led_ramp_ms": 30.0}) as rig:
        async with connect(rig) as bus, subscription(bus, protocol.pairs_selector(rig.cfg.rig)) as pairs:
            client = RigClient(rig.cfg.rig, bus=bus)
            audit = LightingAudit(rig.cfg, rig.world_dir)
            for _ in range(14):
                result = await client.capture("ramp", timeout=20.0)
                got = await pairs_for(pairs, {result.pair_id})
                audit.check(got[result.pair_id][1])
        assert audit.checked == 14 and not audit.failed, audit.failed


async def test_queue_full_answers_the_overflow_at_once() -> None:
    async with SimRig(daemon="task", capture={"queue_limit": 1, "per_robot_limit": 1}) as rig:
        async with connect(rig) as bus:
            client = RigClient(rig.cfg.rig, bus=bus)
            tasks = [asyncio.create_task(client.capture(f"r{i}", timeout=20.0)) for i in range(4)]
            results = await asyncio.gather(*tasks, return_exceptions=True)
            assert isinstance(results[0], CaptureResult), results[0]
            full = [r for r in results if isinstance(r, QueueFull)]
            assert all(isinstance(r, (CaptureResult, QueueFull)) for r in results), results
            # At most one waits behind the one being captured; the rest bounce.
            assert len(full) >= 2, results
            assert all("queue_limit = 1" in str(r) for r in full)
            # The queue drains and takes requests again.
            again = await client.capture("r0")
        assert again.reply.robot == "r0"


async def test_liveliness_token_follows_the_daemon() -> None:
    async with SimRig(daemon="task") as rig:
        key = protocol.daemon_token_key(rig.cfg.rig)
        async with connect(rig) as bus:
            session = bus.session

            def tokens() -> list[str]:
                return [str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=2.0) if r.ok is not None]

            assert await asyncio.to_thread(tokens) == [key]
            loop = asyncio.get_running_loop()
            events: asyncio.Queue[tuple[zenoh.SampleKind, str]] = asyncio.Queue()

            def on_sample(sample: zenoh.Sample) -> None:
                loop.call_soon_threadsafe(events.put_nowait, (sample.kind, str(sample.key_expr)))

            sub = session.liveliness().declare_subscriber(key, zenoh.handlers.Callback(on_sample), history=True)
            try:
                assert await asyncio.wait_for(events.get(), HANG) == (zenoh.SampleKind.PUT, key)
                await rig.stop_daemon()
                assert await asyncio.wait_for(events.get(), HANG) == (zenoh.SampleKind.DELETE, key)
                assert await asyncio.to_thread(tokens) == []
            finally:
                await asyncio.to_thread(sub.undeclare)


async def test_stop_answers_queued_requests_and_leaves_uv_off() -> None:
    async with SimRig(daemon="task") as rig:
        async with connect(rig) as bus, subscription(bus, protocol.pairs_selector(rig.cfg.rig)) as pairs:
            statuses = bus.subscribe(protocol.status_key(rig.cfg.rig), capacity=64)
            client = RigClient(rig.cfg.rig, bus=bus)
            robots = [f"bot{i}" for i in range(4)]
            tasks = [asyncio.create_task(client.capture(robot, timeout=30.0)) for robot in robots * 2]
            # Stop the moment the first cycle is answered: the rest are still queued.
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            waiting = sum(not t.done() for t in tasks)
            await rig.stop_daemon()
            results = await asyncio.gather(*tasks, return_exceptions=True)
            done = [r for r in results if isinstance(r, CaptureResult)]
            # Robots that were told "your pair is at key" get that pair.
            got = await pairs_for(pairs, {r.pair_id for r in done}, timeout=5.0)
            # Its last word is a status saying it is stopping (the ring keeps the newest).
            last = await wait_status(statuses, lambda s: s.state == "stopping", "a final stopping status", after=0.0)
            assert last.queue.length == 0
        assert waiting >= 4
        assert all(isinstance(r, (CaptureResult, ShuttingDown)) for r in results), results
        stopped = [r for r in results if isinstance(r, ShuttingDown)]
        assert len(stopped) >= 1 and len(done) >= 1, results
        assert all(r.code == "SHUTTING_DOWN" and "shutting down" in str(r) for r in stopped)
        assert all(got[r.pair_id][0] == r.key for r in done)
        assert rig.plug("uv").relay_on is False
        await wait_uv_dark(rig)
        uv_history = lamp_readers(rig.cfg, rig, "uv")[0].state().transitions
        assert uv_history[-1].on is False


async def test_the_status_carries_the_warnings_of_certificates_near_their_end(tmp_path: Path) -> None:
    short = issue(
        tmp_path, rig="sim", router_hosts=["127.0.0.1"], parties=[Party("daemon", "sim")], days=10, ca_days=20
    )
    cert, key = short.files["daemon-sim"]
    zenoh = ZenohConfig(tls={"root_ca": str(short.ca), "certificate": str(cert), "private_key": str(key)})
    daemon = Daemon(load_rig().model_copy(update={"zenoh": zenoh}))
    daemon._check_expiry()
    status = daemon.status()
    assert len(status.warnings) == 2 and all("expires on" in w for w in status.warnings)
    assert protocol.Status.decode(status.encode()).warnings == status.warnings
