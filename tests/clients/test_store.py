"""The storage writer on a real bus: no loss across kills, a full disk, and the real daemon.

Everything is real: Zenoh sessions on loopback, the real DatasetWriter on a
real filesystem (a 4 MiB tmpfs for the full disk: root only, skipped with
the reason otherwise), writers as their own processes where they must be
killed or measured (``luvd store``). Most tests play the daemon themselves: a session listening where the daemon would, publishing
pairs through the daemon's own :class:`~luvd.capture.outlets.PairOutlet` (the
advanced publishers and their retention window) and labels through a
retaining publisher like the labeller's, and publishing the daemon's status
with its retention figures.

Nothing waits by sleeping: tests wait for store statuses, each with a
deadline that only turns a broken writer into a failure instead of a hang.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import errno
import os
import subprocess
import sys
import time
from collections import Counter
from collections.abc import AsyncIterator, Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, Self

import msgspec
import numpy as np
import pytest
import zenoh
from luvd_clients.labeller import LABEL_RETENTION_MAX_BYTES, LabellerWorker, WorkerSettings
from luvd_clients.robot import RigClient
from luvd_clients.store import (
    GapTracker,
    StoreError,
    StoreSettings,
    StoreWorker,
    add_command,
    settings_from,
)

from luvd import __version__, protocol
from luvd.bus import Bus, RetainingPublisher, client_config
from luvd.capture.outlets import PairOutlet
from luvd.config import RigConfig
from luvd.dataset import open_dataset
from luvd.dataset.index import read_index
from luvd.dataset.info import summarize
from luvd.runtime.tasks import terminate
from luvd.sim.harness import SimRig, sim_rig_config, write_rig
from tests.support import HANG_S, subscription

REPO = Path(__file__).resolve().parents[2]
KIND = protocol.STORE_KIND
#: Status period of writers and of the fake daemon: short, so that waits end soon.
PERIOD = 0.2
#: The fake daemon's first seq (a real daemon starts at its start time in ms).
SEQ0 = 1000
W, H = 64, 48


# -- synthetic pairs and labels --------------------------------------------------------


def images(seq: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """The std and UV images of pair ``seq``: noise (PNG cannot shrink it), the same every time."""
    rng = np.random.default_rng(seq)
    std = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    return std, [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(2)]


def pair(rig: str, seq: int, robot: str = "arm-1") -> protocol.PairMessage:
    std, uv = images(seq)
    shot = protocol.CameraShot(
        std=std,
        t_std=1.0,
        std_exposure=100.0,
        std_gain=1.0,
        uv=uv,
        uv_exposures=[1.0, 0.5],
        uv_gain=1.0,
        t_uv=[1.1, 1.2],
        verify={"white_ratio": 1.0, "uv_ratio": 0.2, "motion": 0.0},
    )
    return protocol.PairMessage(
        pair_id=f"{seq:032x}",
        seq=seq,
        rig=rig,
        robot=robot,
        request_id=f"{robot}:{seq}",
        t_request=time.time(),
        t_published=time.time(),
        lights={"uv": {"role": "uv"}, "white": {"role": "white"}},
        cameras={"cam0": shot},
    )


def labels(rig: str, seq: int, robot: str = "arm-1") -> protocol.LabelMessage:
    x = seq % (W - 10)
    mask = np.zeros((H, W), np.uint8)
    mask[10:20, x : x + 10] = 255
    cable = protocol.ClassLabels.from_mask(mask, kind="mask", area=100, bbox=(x, 10, 10, 10))
    return protocol.LabelMessage(
        pair_id=f"{seq:032x}",
        seq=seq,
        rig=rig,
        robot=robot,
        worker="w1",
        labeller_version=__version__,
        threshold_hash="0" * 16,
        hdr="best",
        t_labelled=time.time(),
        label_ms=1.0,
        cameras={"cam0": protocol.CameraLabels(shape=(H, W), classes={"cable": cable})},
    )


class FakeDaemon:
    """Plays the daemon: its session and endpoint, its pair publishing, its status."""

    def __init__(self, cfg: RigConfig) -> None:
        self.cfg = cfg
        self.rig = cfg.rig
        self.bus = Bus(cfg.zenoh)
        self.outlet: PairOutlet | None = None
        self.label_out: RetainingPublisher | None = None
        self.published = 0
        self._status: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Self:
        await self.bus.__aenter__()
        self.outlet = PairOutlet(self.bus, self.cfg.publish, seq_start=SEQ0)
        # What every labeller does with its labels (clients/labeller.py).
        self.label_out = self.bus.retaining_publisher(
            limit=self.cfg.publish.retention_labels, max_bytes=LABEL_RETENTION_MAX_BYTES
        )
        self._status = asyncio.create_task(self._publish_status())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._status is not None:
            self._status.cancel()
            await asyncio.gather(self._status, return_exceptions=True)
        await self.bus.close()

    async def publish(self, seqs: Iterable[int], *, with_labels: bool = True) -> None:
        assert self.outlet is not None and self.label_out is not None
        for seq in seqs:
            message = pair(self.rig, seq)
            await self.outlet.publish(message, message.encode())
            self.published += 1
            if with_labels:
                label = labels(self.rig, seq)
                await asyncio.to_thread(self.label_out.put, label.key, label.encode(), seq)

    def status(self) -> protocol.Status:
        assert self.outlet is not None
        return protocol.Status(
            rig=self.rig,
            version=__version__,
            state="idle",
            t=time.time(),
            uptime_s=1.0,
            queue=protocol.QueueStatus(length=0),
            lights={},
            cameras={},
            uv_on=False,
            pairs_published=self.published,
            retention=self.outlet.status(),
        )

    async def _publish_status(self) -> None:
        while True:
            await self.bus.put(
                protocol.status_key(self.rig), self.status().encode(), priority=zenoh.Priority.REAL_TIME, express=True
            )
            await asyncio.sleep(PERIOD)  # the publication period


# -- watching writers ------------------------------------------------------------------


class Statuses:
    """The latest status of every storage writer, and the processes that must stay up."""

    def __init__(self, queue: asyncio.Queue[tuple[str, bytes]]) -> None:
        self.queue = queue
        self.latest: dict[str, protocol.StoreStatus] = {}
        self.seen: list[protocol.StoreStatus] = []
        self.procs: dict[str, asyncio.subprocess.Process] = {}

    async def until(
        self,
        name: str,
        check: Callable[[protocol.StoreStatus], bool],
        what: str,
        timeout: float = 30.0,
        *,
        after: float = 0.0,
    ) -> protocol.StoreStatus:
        """The first status of ``name`` built after unix time ``after`` that passes ``check``."""
        deadline = time.monotonic() + timeout
        while True:
            status = self.latest.get(name)
            if status is not None and status.t > after and check(status):
                return status
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pytest.fail(f"no status of {name} with {what} within {timeout} s; latest: {status}")
            proc = self.procs.get(name)
            if proc is not None and proc.returncode is not None:
                pytest.fail(f"store {name} exited with code {proc.returncode} while waiting for {what}")
            with contextlib.suppress(TimeoutError):
                _, data = await asyncio.wait_for(self.queue.get(), min(remaining, 1.0))
                status = protocol.StoreStatus.decode(data)
                self.latest[status.worker] = status
                self.seen.append(status)


@contextlib.asynccontextmanager
async def watch(bus: Bus, rig: str) -> AsyncIterator[Statuses]:
    async with subscription(bus, protocol.worker_status_selector(rig, KIND)) as queue:
        yield Statuses(queue)


@contextlib.asynccontextmanager
async def store_process(
    config: Path, out: Path, name: str, logs: Path, *args: str
) -> AsyncIterator[asyncio.subprocess.Process]:
    """A writer as its own process, as deployed (``luvd store`` runs the same ``run``)."""
    with (logs / f"store-{name}.log").open("ab") as log:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "luvd",
            "--log-level",
            "debug",
            "store",
            "--config",
            str(config),
            "--out",
            str(out),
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
    try:
        yield proc
    finally:
        await terminate(proc, HANG_S)


@contextlib.asynccontextmanager
async def store_task(cfg: RigConfig, out: Path, name: str = "store", **settings: Any) -> AsyncIterator[StoreWorker]:
    """A writer in this process, on its own Zenoh session; stopped on the way out."""
    worker = StoreWorker(cfg, StoreSettings(out=out, name=name, status_period_s=PERIOD, **settings))
    stop = asyncio.Event()
    task = asyncio.create_task(worker.run(stop), name=f"store-{name}")
    try:
        yield worker
    finally:
        stop.set()
        await asyncio.wait_for(task, HANG_S)


def check_dataset(out: Path, seqs: Iterable[int], *, labelled: bool = True) -> None:
    """Every pair once, every file sound, the images those that were published."""
    seqs = set(seqs)
    summary = summarize(out)
    assert summary["ok"], (summary["bad_files"], summary["bad_index_lines"])
    assert summary["warnings"] == [], summary["warnings"]  # no temp file, no stray file
    assert summary["pairs"] == len(seqs)
    if labelled:
        assert summary["labelled"] == len(seqs) and summary["labels_without_pair"] == 0
    records = read_index(out).records
    per_kind = Counter((r.kind, r.pair_id) for r in records)
    assert all(n == 1 for n in per_kind.values()), [k for k, n in per_kind.items() if n > 1]
    dataset = open_dataset(out)
    assert {item.seq for item in dataset} == seqs and not dataset.problems
    for item in dataset:
        std, uv = images(item.seq)
        assert np.array_equal(item.std("cam0"), std)
        assert all(np.array_equal(a, b) for a, b in zip(item.uv("cam0"), uv, strict=True))
        if labelled:
            assert item.mask("cam0", "cable").sum() == 100 * 255


async def labeller_counts_itself_in(bus: Bus, rig: str, name: str) -> None:
    """Until labeller ``name`` sees its own token: from then on it labels every pair at once."""
    deadline = time.monotonic() + HANG_S
    async with subscription(bus, protocol.worker_status_selector(rig, protocol.LABELLER_KIND)) as queue:
        while time.monotonic() < deadline:
            with contextlib.suppress(TimeoutError):
                _, data = await asyncio.wait_for(queue.get(), max(0.0, deadline - time.monotonic()))
                if name in protocol.LabellerStatus.decode(data).peers:
                    return
    pytest.fail(f"labeller {name} never counted itself in within {HANG_S} s")


def stored(out: Path) -> Counter[str]:
    """Records in the dataset's index by kind (``pair``, ``labels``), read while a writer works."""
    return Counter(r.kind for r in read_index(out).records)


def rig_config(tmp_path: Path) -> RigConfig:
    return sim_rig_config(world_dir=tmp_path)


# -- pure -------------------------------------------------------------------------------


def retention(first: int | None, last: int | None, start: int = SEQ0) -> protocol.RetentionStatus:
    return protocol.RetentionStatus(
        pairs=0, bytes=0, limit_pairs=512, limit_bytes=1 << 30, seq_start=start, first_seq=first, last_seq=last
    )


def test_gap_tracker_fetches_what_is_retained_and_reports_what_is_lost() -> None:
    # The dataset holds 1000-1004 and 1008 of this run; the daemon retains 1006-1012.
    gaps = GapTracker({1000, 1001, 1002, 1003, 1004, 1008}, grace_s=1.0)
    gaps.pending[1009] += 1  # on its way to the disk
    fetch, lost = gaps.check(retention(1006, 1012), now=0.0)
    assert lost == [1005] and fetch == []  # 1005 was never stored and is no longer retained
    fetch, lost = gaps.check(retention(1006, 1012), now=1.5)  # the others had their grace
    assert fetch == [1006, 1007, 1010, 1011, 1012] and lost == []
    gaps.present |= {1006, 1007, 1010}
    for _ in range(3):  # fetches that find nothing, then lost
        gaps.fetched(1011, False, now=1.5)
    fetch, lost = gaps.check(retention(1006, 1012), now=3.0)
    assert lost == [1011] and fetch == [1012]
    assert gaps.count == 2 and list(gaps.ranges) == [(1005, 1005), (1011, 1011)]
    # A new daemon run: what the old one still owed is lost with its cache; the new run starts clean.
    fetch, lost = gaps.check(retention(5000, 5001, start=5000), now=3.0)
    assert lost == [1012] and fetch == []


def test_a_fresh_dataset_has_no_gaps_before_the_window() -> None:
    gaps = GapTracker(set(), grace_s=0.0)
    fetch, lost = gaps.check(retention(1200, 1202), now=0.0)
    assert lost == [] and fetch == [1200, 1201, 1202]


def test_store_command_registers_its_flags(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_command(parser.add_subparsers())
    args = parser.parse_args(["store", "--out", str(tmp_path), "--name", "disk-1", "--queue", "4"])
    assert asyncio.iscoroutinefunction(args.run) and args.config is None
    cfg = rig_config(tmp_path)
    settings = settings_from(args, cfg)
    assert (settings.out, settings.name, settings.queue, settings.status_period_s) == (tmp_path, "disk-1", 4, 1.0)
    assert settings_from(parser.parse_args(["store", "--out", "d"]), cfg).name == "store"
    with pytest.raises(SystemExit):
        parser.parse_args(["store"])  # --out is required
    with pytest.raises(StoreError, match="store name"):
        settings_from(parser.parse_args(["store", "--out", "d", "--name", "a/b"]), cfg)


async def test_the_retention_window_is_bounded_by_count_and_bytes_and_fetchable(tmp_path: Path) -> None:
    cfg = rig_config(tmp_path)
    async with Bus(cfg.zenoh) as hub, Bus(client_config(cfg.zenoh)) as client:
        window = hub.retaining_publisher(limit=3, max_bytes=1000)
        for seq in range(5):
            await asyncio.to_thread(window.put, f"luv/t/x/{seq}", bytes([seq]) * 100, seq)
        held = window.retained()
        assert (held.count, held.bytes, held.first_seq, held.last_seq, held.evicted) == (3, 300, 2, 4, 2)
        assert await client.fetch_retained("luv/t/x/1", timeout=2.0) == []  # evicted
        (got,) = await client.fetch_retained("luv/t/x/3", timeout=2.0)
        assert (got.key_expr, got.payload.to_bytes()) == ("luv/t/x/3", bytes([3]) * 100)
        assert len(await client.fetch_retained("luv/t/x/*", timeout=2.0)) == 3
        await asyncio.to_thread(window.put, "luv/t/x/5", b"y" * 950, 5)  # bytes bound: only the newest fits
        held = window.retained()
        assert (held.count, held.first_seq, held.evicted) == (1, 5, 5)


# -- no loss across kills ----------------------------------------------------------------


async def test_a_writer_killed_twice_mid_stream_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    cfg = rig_config(tmp_path)
    config = write_rig(cfg, tmp_path / "rig.toml")
    out = tmp_path / "dataset"
    seqs = range(SEQ0, SEQ0 + 300)
    a, b, c = seqs[:100], seqs[100:200], seqs[200:]
    async with FakeDaemon(cfg) as daemon, watch(daemon.bus, cfg.rig) as statuses:
        # A: writes while the first third streams in, killed mid-stream.
        async with store_process(config, out, "a", tmp_path) as proc:
            statuses.procs["a"] = proc
            await statuses.until("a", lambda s: s.state == "running", "a running")
            stream = asyncio.create_task(daemon.publish(a))
            await statuses.until("a", lambda s: s.written_pairs >= 30, "30 pairs written")
            del statuses.procs["a"]
            proc.kill()
            await proc.wait()
            await stream
        # Nobody listens for the second third; B catches up from retention and is killed doing so.
        await daemon.publish(b)
        async with store_process(config, out, "b", tmp_path) as proc:
            statuses.procs["b"] = proc
            await statuses.until("b", lambda s: s.written_pairs >= 30, "30 pairs written")
            del statuses.procs["b"]
            proc.kill()
            await proc.wait()
        # C starts with half of the last third retained only, the other half live.
        await daemon.publish(c[:50])
        async with store_process(config, out, "c", tmp_path) as proc:
            statuses.procs["c"] = proc
            await statuses.until("c", lambda s: s.state == "running", "c running")
            await daemon.publish(c[50:])
            done = await statuses.until(
                "c",
                lambda s: s.pairs_stored == 300 and s.queued == 0 and stored(out)["labels"] == 300,
                "all 300 pairs and labels stored",
                timeout=60.0,
            )
            proc.terminate()
            assert await asyncio.wait_for(proc.wait(), HANG_S) == 0
    assert done.gaps == 0 and done.failed == 0, done
    assert statuses.latest["a"].pairs_stored < 300 and statuses.latest["b"].pairs_stored < 300
    check_dataset(out, seqs)


async def test_a_writer_started_before_the_daemon_counts_malformed_messages_and_goes_on(tmp_path: Path) -> None:
    cfg = rig_config(tmp_path)
    out = tmp_path / "dataset"
    async with store_task(cfg, out), FakeDaemon(cfg) as daemon, watch(daemon.bus, cfg.rig) as statuses:
        assert daemon.outlet is not None
        await statuses.until("store", lambda s: s.state == "running", "the store running")
        await daemon.publish([SEQ0])
        await daemon.outlet.publish(pair(cfg.rig, SEQ0 + 1), b"\xc1 not msgpack")
        await daemon.outlet.publish(pair(cfg.rig, SEQ0 + 2), pair(cfg.rig, SEQ0 + 3).encode())  # not its key
        await daemon.publish([SEQ0 + 4], with_labels=False)
        first = await statuses.until(
            "store", lambda s: s.pairs_stored == 2 and s.failed == 2 and s.queued == 0, "2 pairs stored, 2 failed"
        )
        # Several gap checks later: the bad ones are not fetched again, and are no gaps.
        later = await statuses.until("store", lambda s: s.t > first.t + 1.0, "a status a second later")
    assert (later.failed, later.recovered, later.gaps, later.pairs_stored) == (2, 0, 0, 2), later
    assert stored(out) == Counter({"pair": 2, "labels": 1})


async def test_a_second_writer_on_the_same_dataset_is_refused(tmp_path: Path) -> None:
    cfg = rig_config(tmp_path)
    out = tmp_path / "dataset"
    async with FakeDaemon(cfg) as daemon, watch(daemon.bus, cfg.rig) as statuses, store_task(cfg, out, name="one"):
        await statuses.until("one", lambda s: s.state == "running", "one running")
        second = StoreWorker(cfg, StoreSettings(out=out, name="two", status_period_s=PERIOD))
        with pytest.raises(StoreError, match=f"cannot open the dataset {out}"):
            await asyncio.wait_for(second.run(asyncio.Event()), HANG_S)


def rss_mib(pid: int, field: str = "VmRSS") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no {field} for process {pid}")


async def test_memory_stays_bounded_when_the_disk_is_slower_than_capture(tmp_path: Path) -> None:
    # 100 pairs the size of the simulated rig's (3.96 MiB), published as fast
    # as loopback goes, to a writer that holds at most 2: the rest waits at
    # the publisher (back-pressure) or in the retention window, never in the
    # writer's memory.
    cfg = rig_config(tmp_path)
    config = write_rig(cfg, tmp_path / "rig.toml")
    out = tmp_path / "dataset"
    big = protocol.CameraShot(
        std=np.full((360, 640, 3), 7, np.uint8),
        t_std=1.0,
        std_exposure=100.0,
        std_gain=1.0,
        uv=[np.full((360, 640, 3), i, np.uint8) for i in range(5)],
        uv_exposures=[1.0] * 5,
        uv_gain=1.0,
        t_uv=[1.1] * 5,
        verify={"white_ratio": 1.0, "uv_ratio": 0.2, "motion": 0.0},
    )
    n = 100
    async with (
        FakeDaemon(cfg) as daemon,
        watch(daemon.bus, cfg.rig) as statuses,
        store_process(config, out, "m", tmp_path, "--queue", "2") as proc,
    ):
        statuses.procs["m"] = proc
        await statuses.until("m", lambda s: s.state == "running", "m running")
        baseline = rss_mib(proc.pid)
        assert daemon.outlet is not None
        for seq in range(SEQ0, SEQ0 + n):
            message = msgspec.structs.replace(pair(cfg.rig, seq), cameras={"cam0": big})
            data = message.encode()
            await daemon.outlet.publish(message, data)
        done = await statuses.until(
            "m", lambda s: s.pairs_stored == n and s.queued == 0, f"{n} pairs stored", timeout=60.0
        )
        peak = rss_mib(proc.pid, "VmHWM")
    published = n * len(data) / (1 << 20)
    print(f"store RSS {baseline:.0f} MiB at start, peak {peak:.0f} MiB, for {published:.0f} MiB of pairs; {done}")
    assert len(data) > 3 << 20 and done.gaps == 0
    # Unbounded, it would grow by about what was published; bounded, by a few pairs' worth.
    assert peak - baseline < published / 2, f"the writer grew from {baseline:.0f} to {peak:.0f} MiB"


# -- a full disk -------------------------------------------------------------------------


@contextlib.contextmanager
def tmpfs(path: Path, size_kib: int) -> Iterator[Path]:
    path.mkdir()
    try:
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(path)],
            check=True,
            capture_output=True,
            text=True,
        )
    except (OSError, subprocess.CalledProcessError) as exc:
        reason = getattr(exc, "stderr", "") or str(exc)
        print(f"cannot mount a tmpfs ({reason.strip()}): the disk-full test needs root (CAP_SYS_ADMIN)")
        pytest.skip(f"cannot mount a tmpfs: {reason.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False, capture_output=True)


def remount(path: Path, mode: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{mode}", str(path)], check=True, capture_output=True)


def fill(path: Path) -> Path:
    """A file that takes every byte left on ``path``'s filesystem."""
    filler = path / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    try:
        chunk = b"\0" * 4096
        while True:
            try:
                os.write(fd, chunk)
            except OSError as exc:
                assert exc.errno == errno.ENOSPC, exc
                return filler
    finally:
        os.close(fd)


async def test_a_full_or_read_only_disk_is_reported_and_the_writer_catches_up_by_itself(tmp_path: Path) -> None:
    cfg = rig_config(tmp_path)
    with tmpfs(tmp_path / "disk", 4096) as disk:
        out = disk / "dataset"
        async with (
            FakeDaemon(cfg) as daemon,
            watch(daemon.bus, cfg.rig) as statuses,
            store_task(cfg, out, queue=4) as worker,
        ):
            await daemon.publish(range(SEQ0, SEQ0 + 10))
            await statuses.until("store", lambda s: s.pairs_stored == 10 and s.written_labels == 10, "10 pairs stored")

            filler = fill(disk)
            t0 = time.monotonic()
            await daemon.publish(range(SEQ0 + 10, SEQ0 + 40))
            # The daemon is not held up by a writer that cannot write: it goes on into retention.
            assert time.monotonic() - t0 < 10.0
            full = await statuses.until("store", lambda s: s.disk == "full", "the disk full")
            assert full.state == "error" and full.last_error and str(out) in full.last_error, full
            assert "free space" in full.last_error
            assert daemon.status().retention is not None and daemon.status().retention.pairs == 40
            assert full.queued <= 4  # bounded: the rest waits upstream

            filler.unlink()
            done = await statuses.until(
                "store",
                lambda s: s.disk == "ok" and s.pairs_stored == 40 and s.queued == 0 and s.written_labels == 40,
                "every pair stored once space returned",
            )
            assert done.state == "running" and done.gaps == 0 and done.failed == 0, done
            assert done.deferred > 0 and done.recovered > 0, done  # the catch-up came from retention

            # The same for a directory that cannot be written at all: a read-only filesystem.
            remount(disk, "ro")
            await daemon.publish(range(SEQ0 + 40, SEQ0 + 45))
            ro = await statuses.until("store", lambda s: s.disk == "unwritable", "the dataset unwritable")
            assert ro.last_error and str(out) in ro.last_error and "read-only" in ro.last_error, ro
            remount(disk, "rw")
            done = await statuses.until(
                "store",
                lambda s: s.disk == "ok" and s.pairs_stored == 45 and s.queued == 0 and s.written_labels == 45,
                "every pair stored once the filesystem is writable again",
            )
            assert done.gaps == 0 and worker.disk == "ok", done
        check_dataset(out, range(SEQ0, SEQ0 + 45))


# -- the real daemon, end to end ---------------------------------------------------------


async def test_a_captured_pair_and_its_labels_reach_a_writer_started_afterwards(tmp_path: Path) -> None:
    # The writer starts only once the pair is captured and labelled: both come
    # from retention, the daemon's pair publisher's and the labeller's.
    out = tmp_path / "dataset"
    async with SimRig(daemon="task") as rig:
        cfg = rig.cfg
        async with (
            Bus(client_config(cfg.zenoh)) as bus,
            watch(bus, cfg.rig) as statuses,
            subscription(bus, protocol.labels_selector(cfg.rig)) as labelled,
        ):
            worker = LabellerWorker(cfg, WorkerSettings(name="w1", status_period_s=PERIOD))
            stop = asyncio.Event()
            labeller = asyncio.create_task(worker.run(stop))
            try:
                await labeller_counts_itself_in(bus, cfg.rig, "w1")
                result = await RigClient(cfg.rig, bus=bus).capture("arm-1", meta={"episode": 7}, timeout=10.0)
                key, _ = await asyncio.wait_for(labelled.get(), HANG_S)
                assert key == protocol.label_key(cfg.rig, "arm-1", result.seq)
                async with store_task(cfg, out):
                    done = await statuses.until(
                        "store",
                        lambda s: s.pairs_stored == 1 and s.written_labels == 1,
                        "the pair and its labels stored",
                    )
            finally:
                stop.set()
                await asyncio.wait_for(labeller, HANG_S)
            retained = rig.daemon_obj.status().retention
            assert retained is not None and retained.last_seq == retained.first_seq == result.seq == retained.seq_start
    assert done.gaps == 0 and done.recovered == 0, done  # history, not a gap fetch
    summary = summarize(out)
    assert summary["ok"] and summary["pairs"] == summary["labelled"] == 1, summary
    (item,) = open_dataset(out)
    assert (item.pair_id, item.seq, item.robot) == (result.pair_id, result.seq, "arm-1")
    assert item.meta["meta"] == {"episode": 7}
    assert item.std("cam0").shape == (360, 640, 3) and len(item.uv("cam0")) == len(cfg.cameras["cam0"].uv_exposures)
    assert item.labelled and set(item.classes("cam0")) == set(cfg.labels.classes)
    assert any(item.mask("cam0", cls).any() for cls in cfg.labels.classes)
