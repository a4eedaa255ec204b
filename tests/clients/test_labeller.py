"""The labeller worker on a real bus: labels, load sharing, a killed worker, floods.

Everything is real: Zenoh sessions on loopback, the daemon of the simulated
rig (end to end), and labeller workers either as tasks in this process (each
with its own session) or as separate processes (``luvd
label``) where one must be killed. Most tests play the daemon
themselves: a session listening where the daemon would, publishing real
pair messages on the real pair keys, which is much faster than capturing.

Nothing waits by sleeping: tests wait for label and status messages, each
with a deadline that only turns a broken worker into a failure instead of a
hang.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import sys
import time
from collections.abc import AsyncIterator, Callable, Sequence
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from luvd_clients.labeller import (
    LabellerError,
    LabellerWorker,
    Window,
    WorkerSettings,
    add_command,
    owner,
    settings_from,
)
from luvd_clients.robot import RigClient

from luvd import __version__, protocol
from luvd.bus import Bus, client_config
from luvd.config import RigConfig
from luvd.labelling import Labeller
from luvd.labelling.hdr import Fuser
from luvd.scenes import generate_scene, render
from luvd.sim.harness import SimRig, sim_rig_config, write_rig
from tests.support import HANG_S, subscription

REPO = Path(__file__).resolve().parents[2]
KIND = protocol.LABELLER_KIND
#: Worker status period in these tests: short, so that waits on status end soon.
PERIOD = 0.2
EXPOSURES = [1.0, 0.6, 0.3]


# -- synthetic pairs -----------------------------------------------------------


def shot(width: int, height: int, seed: int = 1, exposures: Sequence[float] = EXPOSURES) -> protocol.CameraShot:
    """A camera shot of a simulated painted scene: what the daemon would send."""
    scene = generate_scene("mixed", seed, width, height)
    rng = np.random.default_rng(seed)
    uv = [render(scene, white=0.0, uv=1.0, ambient=0.02, exposure=e, gain=1.0, noise=2.0, rng=rng) for e in exposures]
    std = render(scene, white=1.0, uv=0.0, ambient=0.02, exposure=1.0, gain=1.0, noise=2.0, rng=rng)
    return protocol.CameraShot(
        std=std,
        t_std=1.0,
        std_exposure=100.0,
        std_gain=1.0,
        uv=uv,
        uv_exposures=list(exposures),
        uv_gain=1.0,
        t_uv=[1.1 + i / 10 for i in range(len(uv))],
        verify={"white_ratio": 1.0, "uv_ratio": 0.2, "motion": 0.0},
    )


def pair(rig: str, robot: str, seq: int, cameras: dict[str, protocol.CameraShot]) -> protocol.PairMessage:
    return protocol.PairMessage(
        pair_id=f"{seq:032x}",
        seq=seq,
        rig=rig,
        robot=robot,
        request_id=f"{robot}:{seq}",
        t_request=time.time(),
        t_published=time.time(),
        lights={"uv": {"role": "uv"}, "white": {"role": "white"}},
        cameras=cameras,
    )


async def publish(bus: Bus, rig: str, robot: str, seqs: Sequence[int], cameras: dict[str, protocol.CameraShot]) -> None:
    """Real pair messages on the real pair keys; BLOCK, so that Zenoh drops none on the way."""
    for seq in seqs:
        message = pair(rig, robot, seq, cameras)
        await bus.put(message.key, message.encode(), congestion_control=zenoh.CongestionControl.BLOCK)


def rig_config(tmp_path: Path, **labels: Any) -> RigConfig:
    """The sim rig on free ports; nothing runs yet."""
    return sim_rig_config(world_dir=tmp_path, labels=labels) if labels else sim_rig_config(world_dir=tmp_path)


# -- watching the bus ------------------------------------------------------------


class Labels:
    """Every label message seen on the rig, by seq."""

    def __init__(self, queue: asyncio.Queue[tuple[str, bytes]]) -> None:
        self.queue = queue
        self.by_seq: dict[int, list[protocol.LabelMessage]] = {}

    async def until(self, seqs: set[int], timeout: float = HANG_S) -> dict[int, list[protocol.LabelMessage]]:
        """Until every seq in ``seqs`` has at least one label."""
        deadline = time.monotonic() + timeout
        while not seqs <= self.by_seq.keys():
            await self._next(deadline, f"no label for seqs {sorted(seqs - self.by_seq.keys())} within {timeout} s")
        return self.by_seq

    async def until_count(self, n: int, timeout: float = HANG_S) -> None:
        """Until ``n`` label messages have arrived in all."""
        deadline = time.monotonic() + timeout
        while sum(map(len, self.by_seq.values())) < n:
            await self._next(deadline, f"fewer than {n} labels within {timeout} s")

    async def _next(self, deadline: float, failure: str) -> None:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            pytest.fail(failure)
        with contextlib.suppress(TimeoutError):
            key, data = await asyncio.wait_for(self.queue.get(), remaining)
            label = protocol.LabelMessage.decode(data)
            assert key == label.key
            self.by_seq.setdefault(label.seq, []).append(label)


class Statuses:
    """The latest status of every labeller worker."""

    def __init__(self, queue: asyncio.Queue[tuple[str, bytes]]) -> None:
        self.queue = queue
        self.latest: dict[str, protocol.LabellerStatus] = {}
        self.seen: list[protocol.LabellerStatus] = []
        #: Worker processes that must stay up: one that exits fails the wait at once.
        self.procs: dict[str, asyncio.subprocess.Process] = {}

    async def until(
        self, check: Callable[[dict[str, protocol.LabellerStatus]], bool], what: str, timeout: float = HANG_S
    ) -> dict[str, protocol.LabellerStatus]:
        deadline = time.monotonic() + timeout
        while not check(self.latest):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pytest.fail(f"no worker status with {what} within {timeout} s; latest: {self.latest}")
            for name, proc in self.procs.items():
                if proc.returncode is not None:
                    pytest.fail(f"worker {name} exited with code {proc.returncode} while waiting for {what}")
            with contextlib.suppress(TimeoutError):
                _, data = await asyncio.wait_for(self.queue.get(), min(remaining, 1.0))
                status = protocol.LabellerStatus.decode(data)
                self.latest[status.worker] = status
                self.seen.append(status)
        return self.latest

    async def sharing(self, names: set[str]) -> None:
        """Until every worker in ``names`` counts exactly ``names`` as its peers."""
        await self.until(
            lambda s: all(n in s and set(s[n].peers) == names for n in names),
            f"every worker sharing with {sorted(names)}",
        )


@contextlib.asynccontextmanager
async def watch(bus: Bus, rig: str) -> AsyncIterator[tuple[Labels, Statuses]]:
    async with (
        subscription(bus, protocol.labels_selector(rig)) as labels,
        subscription(bus, protocol.worker_status_selector(rig, KIND)) as statuses,
    ):
        yield Labels(labels), Statuses(statuses)


@contextlib.asynccontextmanager
async def worker_task(cfg: RigConfig, name: str, **settings: Any) -> AsyncIterator[LabellerWorker]:
    """A worker in this process, on its own Zenoh session; stopped on the way out."""
    worker = LabellerWorker(cfg, WorkerSettings(name=name, status_period_s=PERIOD, **settings))
    stop = asyncio.Event()
    task = asyncio.create_task(worker.run(stop), name=f"labeller-{name}")
    try:
        yield worker
    finally:
        stop.set()
        await asyncio.wait_for(task, HANG_S)


@contextlib.asynccontextmanager
async def worker_processes(
    config: Path, names: Sequence[str], logs: Path, *args: str
) -> AsyncIterator[dict[str, asyncio.subprocess.Process]]:
    """Workers as their own processes, as deployed: ``luvd label``."""
    procs: dict[str, asyncio.subprocess.Process] = {}
    try:
        for name in names:
            with (logs / f"labeller-{name}.log").open("ab") as log:
                procs[name] = await asyncio.create_subprocess_exec(
                    sys.executable,
                    "-m",
                    "luvd",
                    "--log-level",
                    "debug",
                    "label",
                    "--config",
                    str(config),
                    "--name",
                    name,
                    "--status-period",
                    str(PERIOD),
                    *args,
                    cwd=REPO,
                    stdout=log,
                    stderr=asyncio.subprocess.STDOUT,
                    env={**os.environ, "PYTHONUNBUFFERED": "1"},
                )
        yield procs
    finally:
        for proc in procs.values():
            if proc.returncode is None:
                proc.send_signal(signal.SIGCONT)
                proc.terminate()
        for proc in procs.values():
            try:
                await asyncio.wait_for(proc.wait(), HANG_S)
            except TimeoutError:
                proc.kill()
                await proc.wait()


def expected_labels(cfg: RigConfig, name: str, camera: protocol.CameraShot) -> dict[str, Any]:
    """What :class:`Labeller` itself makes of the camera's fused UV image and its std image, with its leak model."""
    fuser = Fuser(cfg.labels.hdr)
    fused = fuser.fuse(camera.uv, camera.uv_exposures)
    return Labeller(cfg.labels, cfg.labels.leak_for(name)).label(fused, camera.std, over=fuser.over).classes


def assert_matches(cfg: RigConfig, label: protocol.LabelMessage, cameras: dict[str, protocol.CameraShot]) -> None:
    assert label.cameras.keys() == cameras.keys()
    for name, camera in cameras.items():
        want = expected_labels(cfg, name, camera)
        got = label.cameras[name]
        assert got.shape == camera.uv[0].shape[:2]
        assert got.classes.keys() == want.keys() == cfg.labels.classes.keys()
        for cls, w in want.items():
            g = got.classes[cls]
            assert np.array_equal(g.mask(), w.mask), f"{name}.{cls} mask"
            assert (g.kind, g.area, g.bbox, g.keypoints, g.count_ok) == (
                w.kind,
                w.area,
                w.bbox,
                w.keypoints,
                w.count_ok,
            )
            assert (g.contrast, g.saturated) == pytest.approx((w.contrast, w.saturated))


# -- ownership, pure ---------------------------------------------------------------


def test_ownership_is_shared_evenly_and_moves_only_the_leavers_pairs() -> None:
    names = ["w1", "w2", "w3"]
    owners = {seq: owner(seq, names) for seq in range(3000)}
    shares = {n: sum(o == n for o in owners.values()) for n in names}
    assert all(850 < share < 1150 for share in shares.values()), shares
    assert owner(7, ["w3", "w1", "w2"]) == owners[7]  # the order of the set does not matter
    survivors = {seq: owner(seq, ["w1", "w3"]) for seq in owners}
    assert all(survivors[seq] == o for seq, o in owners.items() if o != "w2")
    assert owner(1, []) is None


def test_window_is_bounded_and_reassigns_a_leavers_pairs() -> None:
    window = Window(limit=4, max_bytes=1000, max_age_s=10.0)
    for seq in range(6):
        window.hold(("r", seq), b"x" * 10, owner(seq, ["a", "b"]), now=0.0)
    assert len(window) == 4 and window.expired == 2 and ("r", 0) not in window
    window.hold(("r", 6), b"x" * 995, "a", now=0.0)
    assert len(window) == 1 and window.expired == 6  # bytes bound
    window.hold(("r", 7), b"x", "a", now=11.0)
    assert len(window) == 1 and window.expired == 7  # age bound
    # Workers a and c each hold the pairs the other two own; b leaves.
    names = ["a", "b", "c"]
    windows = {me: Window(limit=100, max_bytes=1 << 20, max_age_s=10.0) for me in ("a", "c")}
    for me, window in windows.items():
        for seq in range(40):
            if owner(seq, names) != me:
                window.hold(("r", seq), b"p", owner(seq, names), now=0.0)
    b_had = {seq for seq in range(40) if owner(seq, names) == "b"}
    gets = {me: {ref[1] for ref, _ in window.orphans({"a", "c"}, me)} for me, window in windows.items()}
    assert gets["a"] | gets["c"] == b_had and not gets["a"] & gets["c"] and gets["a"] and gets["c"]
    assert all(window.orphans({"a", "c"}, me) == [] for me, window in windows.items())  # once only
    # c leaves too, nothing labelled: a is left with everything it held.
    c_had = {seq for seq in range(40) if owner(seq, names) == "c"}
    assert {ref[1] for ref, _ in windows["a"].orphans({"a"}, "a")} == c_had | gets["c"]
    assert len(windows["a"]) == 0


# -- one worker ------------------------------------------------------------------


@pytest.mark.parametrize("hdr", ["best", "first"])
async def test_labels_are_the_labellers_on_the_fused_uv_image(tmp_path: Path, hdr: str) -> None:
    cfg = rig_config(tmp_path, hdr=hdr)
    cameras = {"cam0": shot(160, 90, seed=1), "cam1": shot(120, 80, seed=2)}
    async with Bus(cfg.zenoh) as hub, watch(hub, cfg.rig) as (labels, statuses), worker_task(cfg, "w1"):
        await statuses.sharing({"w1"})
        await publish(hub, cfg.rig, "arm-1", [5], cameras)
        label = (await labels.until({5}))[5][0]
    assert (label.seq, label.pair_id, label.robot, label.rig, label.worker) == (5, f"{5:032x}", "arm-1", cfg.rig, "w1")
    assert (label.labeller_version, label.threshold_hash, label.hdr) == (__version__, cfg.labels.threshold_hash(), hdr)
    assert label.label_ms > 0 and abs(label.t_labelled - time.time()) < 60
    assert_matches(cfg, label, cameras)
    assert any(c.area for c in label.cameras["cam0"].classes.values()), "the painted scene gave no label at all"


async def test_worker_keeps_serving_after_malformed_pairs(tmp_path: Path) -> None:
    cfg = rig_config(tmp_path)
    cameras = {"cam0": shot(64, 64)}
    good = pair(cfg.rig, "arm-1", 9, cameras)
    async with Bus(cfg.zenoh) as hub, watch(hub, cfg.rig) as (labels, statuses), worker_task(cfg, "w1"):
        await statuses.sharing({"w1"})
        block = {"congestion_control": zenoh.CongestionControl.BLOCK}  # Zenoh drops none on the way, even under load
        await hub.put(protocol.pair_key(cfg.rig, "arm-1", 1), b"\xc1 not msgpack", **block)
        await hub.put(protocol.pair_key(cfg.rig, "arm-1", 2), msgpack_map({"v": 1, "pair_id": "x"}), **block)
        await hub.put(f"luv/{cfg.rig}/pair/arm-1/seven", good.encode(), **block)
        await hub.put(protocol.pair_key(cfg.rig, "arm-1", 3), good.encode(), **block)  # pair 9 on the key of pair 3
        await hub.put(good.key, good.encode(), **block)
        await labels.until({9})
        status = (await statuses.until(lambda s: s["w1"].received == 5 and s["w1"].queued == 0, "all 5 pairs done"))[
            "w1"
        ]
    assert set(labels.by_seq) == {9}
    assert (status.labelled, status.failed, status.owned) == (1, 4, 5)
    assert status.dropped == {}


def msgpack_map(obj: dict[str, Any]) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


async def test_a_flooded_worker_reports_falling_behind_and_counts_every_drop(tmp_path: Path) -> None:
    # Mertens fusion on 640x360 costs tens of ms a pair: far slower than the flood.
    cfg = rig_config(tmp_path, hdr="mertens")
    cameras = {"cam0": shot(640, 360)}
    sent = 24
    async with Bus(cfg.zenoh) as hub, watch(hub, cfg.rig) as (labels, statuses), worker_task(cfg, "w1", inbox=1):
        await statuses.sharing({"w1"})
        await publish(hub, cfg.rig, "arm-1", range(sent), cameras)

        def accounted(s: dict[str, protocol.LabellerStatus]) -> bool:
            w = s["w1"]
            return w.received + w.dropped.get("overflow", 0) == sent and w.queued == 0

        status = (await statuses.until(accounted, f"all {sent} pairs accounted for", timeout=30.0))["w1"]
        await labels.until_count(status.labelled)
    assert status.behind > 0, status
    assert status.dropped.get("behind") == status.behind
    assert (
        status.labelled + status.dropped["behind"] + status.failed + status.skipped == status.owned == status.received
    )
    assert status.labelled > 0
    assert any(s.state == "behind" for s in statuses.seen)
    assert len(labels.by_seq) == status.labelled and all(len(v) == 1 for v in labels.by_seq.values())


# -- the real daemon, end to end -----------------------------------------------------


async def test_pairs_captured_by_the_daemon_are_labelled() -> None:
    async with SimRig(daemon="task") as rig:
        cfg = rig.cfg
        async with (
            Bus(client_config(cfg.zenoh)) as bus,
            watch(bus, cfg.rig) as (labels, statuses),
            subscription(bus, protocol.pairs_selector(cfg.rig)) as pairs,
            worker_task(cfg, "w1"),
        ):
            await statuses.sharing({"w1"})
            client = RigClient(cfg.rig, bus=bus)
            results = [await client.capture("arm-1", timeout=10.0) for _ in range(2)]
            seqs = {r.seq for r in results}
            got = await labels.until(seqs)
            captured: dict[int, protocol.PairMessage] = {}
            while not seqs <= captured.keys():
                _, data = await asyncio.wait_for(pairs.get(), HANG_S)
                p = protocol.PairMessage.decode(data)
                captured[p.seq] = p
        for result in results:
            (label,) = got[result.seq]
            assert (label.pair_id, label.robot, label.worker) == (result.pair_id, "arm-1", "w1")
            assert label.hdr == cfg.labels.hdr
            assert_matches(cfg, label, captured[result.seq].cameras)
            assert any(c.area for c in label.cameras["cam0"].classes.values())


# -- several workers, one killed ---------------------------------------------------------


async def test_workers_share_pairs_and_survive_a_killed_worker(tmp_path: Path) -> None:
    cfg = rig_config(tmp_path)
    config = write_rig(cfg, tmp_path / "rig.toml")
    names = ["w1", "w2", "w3"]
    victim, survivors = "w3", {"w1", "w2"}
    cameras = {"cam0": shot(64, 64, exposures=[1.0])}
    phase_a, phase_b, phase_c = range(30), range(30, 45), range(45, 75)
    async with (
        Bus(cfg.zenoh) as hub,
        watch(hub, cfg.rig) as (labels, statuses),
        # A queue for all of a burst: this test is about sharing, not about falling behind.
        worker_processes(config, names, tmp_path, "--inbox", "32") as procs,
    ):
        statuses.procs = dict(procs)
        await statuses.sharing(set(names))

        # Steady state: every pair once, by its rendezvous owner, each worker a share.
        await publish(hub, cfg.rig, "arm-1", phase_a, cameras)
        await labels.until(set(phase_a))
        await statuses.until(
            lambda s: all(s[n].received == len(phase_a) and s[n].queued == 0 for n in names),
            "every worker past phase A",
        )
        assert sum(statuses.latest[n].labelled for n in names) == len(phase_a)
        for seq in phase_a:
            assert [label.worker for label in labels.by_seq[seq]] == [owner(seq, names)]
        assert all(statuses.latest[n].labelled > 0 and not statuses.latest[n].dropped for n in names)

        # The victim freezes with its share of the next pairs unlabelled, then dies.
        procs[victim].send_signal(signal.SIGSTOP)
        await publish(hub, cfg.rig, "arm-1", phase_b, cameras)
        await statuses.until(
            lambda s: all(s[n].received == len(phase_a) + len(phase_b) for n in survivors),
            "the survivors holding phase B",
        )
        del statuses.procs[victim]
        procs[victim].kill()
        await procs[victim].wait()
        await labels.until(set(phase_b))
        await statuses.sharing(survivors)
        orphaned = [seq for seq in phase_b if owner(seq, names) == victim]
        assert orphaned, "the victim owned none of phase B: pick other seqs"
        for seq in orphaned:
            assert {label.worker for label in labels.by_seq[seq]} <= survivors
        assert sum(statuses.latest[n].taken_over for n in survivors) >= len(orphaned)

        # Recovered steady state: every pair once, by its owner among the survivors.
        # Count from statuses that already include every label seen so far
        # (a status may have gone out before the last takeovers were done).
        seen = {n: sum(label.worker == n for ls in labels.by_seq.values() for label in ls) for n in survivors}
        await statuses.until(
            lambda s: all(s[n].labelled == seen[n] for n in survivors),
            "the survivors' statuses counting every label so far",
        )
        before = {n: statuses.latest[n].labelled for n in survivors}
        await publish(hub, cfg.rig, "arm-1", phase_c, cameras)
        await labels.until(set(phase_c))
        total = len(phase_a) + len(phase_b) + len(phase_c)
        await statuses.until(
            lambda s: all(s[n].received == total and s[n].queued == 0 for n in survivors), "the survivors past phase C"
        )
        assert sum(statuses.latest[n].labelled - before[n] for n in survivors) == len(phase_c)
        for seq in phase_c:
            assert [label.worker for label in labels.by_seq[seq]] == [owner(seq, survivors)]
    assert set(labels.by_seq) == set(range(total))


def test_label_command_registers_its_flags() -> None:
    parser = argparse.ArgumentParser()
    add_command(parser.add_subparsers())
    args = parser.parse_args(["label", "--name", "gpu-1", "--inbox", "3", "--status-period", "0.5"])
    assert asyncio.iscoroutinefunction(args.run)
    cfg = sim_rig_config(world_dir=Path("/nonexistent"))
    settings = settings_from(args, cfg)
    assert (settings.name, settings.inbox, settings.status_period_s) == ("gpu-1", 3, 0.5)
    assert args.config is None  # the embedded sim rig
    default = settings_from(parser.parse_args(["label"]), cfg)
    assert protocol.validate_name("worker", default.name) and default.status_period_s == cfg.publish.status_period_s
    with pytest.raises(LabellerError, match="worker name"):
        settings_from(parser.parse_args(["label", "--name", "a/b"]), cfg)


def test_a_jump_in_seq_the_inbox_did_not_cause_is_a_gap_to_fetch(tmp_path: Path) -> None:
    worker = LabellerWorker(sim_rig_config(world_dir=tmp_path), WorkerSettings(name="w", window=4))

    def key(seq: int) -> str:
        return protocol.pair_key("sim", "arm1", seq)

    assert worker.gap_before(key(10), 0) == range(0)  # the first pair: nothing known before it
    assert worker.gap_before(key(11), 0) == range(0)
    assert worker.gap_before(key(14), 0) == range(12, 14)  # 12 and 13 went by unseen
    assert worker.gap_before(key(17), 2) == range(0)  # the inbox dropped two: our loss, not the link's
    assert worker.gap_before(key(30), 2) == range(0)  # wider than the window: a new daemon run
    assert worker.gap_before(key(12), 2) == range(0)  # an older pair changes nothing
    assert worker.gap_before(key(33), 2) == range(31, 33)
    assert worker.gap_before("luv/sim/pair/bad key/1", 2) == range(0)


async def test_pairs_that_went_by_while_the_link_was_down_are_fetched_and_labelled(tmp_path: Path) -> None:
    """Daemon side and worker both dial a router; a pair published while it is down is caught up."""
    from luvd.bus import client_config
    from luvd.capture.outlets import PairOutlet
    from luvd.config import ZenohConfig
    from luvd.runtime.tasks import terminate
    from luvd.sim.harness import free_port, wait_for_port
    from tests.support import pair_message

    port = free_port()
    router_file = tmp_path / "router.json5"
    router_file.write_text(f'{{ mode: "router", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }} }}')

    async def router() -> asyncio.subprocess.Process:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "luvd",
            "router",
            "--config",
            str(router_file),
            stdout=asyncio.subprocess.DEVNULL,
            stderr=asyncio.subprocess.DEVNULL,
        )
        await wait_for_port("127.0.0.1", port, timeout=HANG_S, procs=[proc])
        return proc

    via = ZenohConfig(mode="client", listen=[], connect=[f"tcp/127.0.0.1:{port}"])
    cfg = sim_rig_config(world_dir=tmp_path, zenoh=via.model_dump())
    seq0 = 1000
    first = await router()
    try:
        async with (
            Bus(client_config(cfg.zenoh)) as daemon,
            subscription(daemon, protocol.labels_selector(cfg.rig)) as q,
        ):
            outlet = PairOutlet(daemon, cfg.publish, seq_start=seq0)
            labels = Labels(q)

            async def publish(seq: int) -> None:
                pair = pair_message(cfg.rig, seq)
                await outlet.publish(pair, pair.encode())

            async with worker_task(cfg, "catcher") as worker:
                deadline = time.monotonic() + HANG_S
                while "catcher" not in worker.peers:  # it owns every pair once it sees its own token
                    assert time.monotonic() < deadline, "the worker never saw its own token"
                    await asyncio.sleep(0.05)  # polling the worker's own state
                await publish(seq0)
                await labels.until({seq0})
                await terminate(first)
                await publish(seq0 + 1)  # nobody hears it: only the daemon's retention keeps it
                second = await router()
                try:
                    deadline = time.monotonic() + HANG_S
                    while not any(
                        r.ok is not None
                        for r in await asyncio.to_thread(
                            lambda: list(
                                daemon.session.liveliness().get(
                                    protocol.worker_token_key(cfg.rig, KIND, "catcher"), timeout=0.5
                                )
                            )
                        )
                    ):
                        assert time.monotonic() < deadline, "the worker never came back through the new router"
                        await asyncio.sleep(0.1)  # retry pacing while both sessions redial
                    await publish(seq0 + 2)
                    await labels.until({seq0 + 1, seq0 + 2})
                    assert worker.counters.recovered == 1
                finally:
                    await terminate(second)
    finally:
        await terminate(first)
