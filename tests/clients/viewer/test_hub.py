"""The viewer's Zenoh side over real sessions on loopback, with the test as the daemon's session.

No daemon runs here: the test plays the daemon's peer (where clients
connect), holds or drops its liveliness token and publishes what it likes,
well-formed or not.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from luvd_clients.viewer.hub import MAX_WORKERS, ViewerError, ViewerHub, ViewerSettings
from luvd_clients.viewer.updates import unpack

from luvd import __version__, protocol
from luvd.bus import Bus
from luvd.config import RigConfig
from luvd.sim.harness import sim_rig_config
from tests.support import HANG_S, label_message, pair_message

CAM = "cam0"


@pytest.fixture
def cfg(tmp_path: Path) -> RigConfig:
    return sim_rig_config(world_dir=tmp_path)


@contextlib.asynccontextmanager
async def hub_running(cfg: RigConfig, **settings: Any) -> AsyncIterator[ViewerHub]:
    hub = ViewerHub(cfg, ViewerSettings(**settings))
    stop = asyncio.Event()
    task = asyncio.create_task(hub.run(stop), name="hub")
    try:
        yield hub
    finally:
        stop.set()
        await asyncio.wait_for(task, HANG_S)


class Browser:
    """A browser's view of the hub: its outbox, read in order, one update at a time."""

    def __init__(self, hub: ViewerHub) -> None:
        self.box = hub.attach()
        self.pending: list[bytes] = []

    async def next(self, want: Callable[[dict[str, Any]], bool], what: str, timeout: float = HANG_S) -> dict[str, Any]:
        """The next update whose header satisfies ``want``; those before it are passed over."""
        deadline = time.monotonic() + timeout
        while True:
            while self.pending:
                header, _ = unpack(self.pending.pop(0))
                if want(header):
                    return header
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pytest.fail(f"no update with {what} within {timeout} s")
            with contextlib.suppress(TimeoutError):
                self.pending = await asyncio.wait_for(self.box.take(), remaining)


@contextlib.asynccontextmanager
async def online(cfg: RigConfig) -> AsyncIterator[tuple[Bus, ViewerHub, Browser]]:
    """The test as the daemon's session holding its token, a hub, and a browser that has seen the rig online."""
    async with Bus(cfg.zenoh) as daemon, hub_running(cfg) as hub:
        box = Browser(hub)
        daemon.liveliness_token(protocol.daemon_token_key(cfg.rig))
        await box.next(rig_state("online"), "the rig online")
        yield daemon, hub, box


def rig_state(state: str) -> Callable[[dict[str, Any]], bool]:
    return lambda h: h["type"] == "rig" and h["state"] == state


def live_frame(cfg: RigConfig, seq: int) -> bytes:
    image = np.full((36, 64, 3), seq % 256, np.uint8)
    return protocol.LiveFrame(
        rig=cfg.rig, camera=CAM, seq=seq, t=time.time(), exposure=100.0, gain=1.0, image=image
    ).encode()


def status(cfg: RigConfig) -> bytes:
    return protocol.Status(
        rig=cfg.rig,
        version=__version__,
        state="idle",
        t=time.time(),
        uptime_s=1.0,
        queue=protocol.QueueStatus(length=0),
        lights={},
        cameras={},
        uv_on=False,
        pairs_published=0,
        pairs_per_robot={"arm-1": 4},
    ).encode()


def test_bad_settings_are_refused_with_the_setting_named() -> None:
    for changes, fragment in [
        ({"name": "no spaces"}, "viewer name"),
        ({"max_fps": 0}, "max_fps"),
        ({"strip": 0}, "strip"),
        ({"jpeg_quality": 101}, "jpeg_quality"),
        ({"preview_width": 2}, "preview_width"),
    ]:
        with pytest.raises(ViewerError, match=fragment):
            ViewerSettings(**changes)


async def test_the_rig_state_follows_the_bus_the_daemon_token_and_the_age_of_its_status(cfg: RigConfig) -> None:
    async with hub_running(cfg, stale_s=0.6) as hub:
        box = Browser(hub)
        await box.next(rig_state("connecting"), "the rig connecting (nothing listens yet)")
        async with Bus(cfg.zenoh) as daemon:
            await box.next(rig_state("offline"), "the rig offline (a session, no daemon token)")
            token = daemon.liveliness_token(protocol.daemon_token_key(cfg.rig))
            await box.next(rig_state("online"), "the rig online (the token)")
            await box.next(rig_state("stale"), "the rig stale (no status for 0.6 s)")
            await daemon.put(protocol.status_key(cfg.rig), status(cfg))
            await box.next(rig_state("online"), "the rig online again (a status)")
            header, _ = unpack(dict(hub.snapshot.items())["status"])
            assert header["status"]["pairs_per_robot"] == {"arm-1": 4}
            await asyncio.to_thread(token.undeclare)
            await box.next(rig_state("offline"), "the rig offline (the token gone)")


async def test_malformed_messages_are_counted_and_the_viewer_goes_on(cfg: RigConfig) -> None:
    async with online(cfg) as (daemon, hub, box):
        junk = b"\x93\x01\x02"
        for key in (
            protocol.live_key(cfg.rig, CAM),
            protocol.pred_key(cfg.rig, CAM),
            protocol.status_key(cfg.rig),
            protocol.pair_key(cfg.rig, "arm-1", 1),
            protocol.label_key(cfg.rig, "arm-1", 1),
            protocol.worker_status_key(cfg.rig, protocol.LABELLER_KIND, "lab"),
        ):
            await daemon.put(key, junk)
        await daemon.put(protocol.status_key(cfg.rig), status(cfg))
        await box.next(lambda h: h["type"] == "status", "a good status after the junk")
        await daemon.put(protocol.live_key(cfg.rig, CAM), live_frame(cfg, 5))
        header = await box.next(lambda h: h["type"] == "live", "a good frame after the junk")
        assert header["seq"] == 5 and header["camera"] == CAM and header["width"] == 64
        assert hub.counters.malformed == 6


async def test_a_browser_that_never_reads_holds_one_update_per_slot(cfg: RigConfig) -> None:
    async with Bus(cfg.zenoh) as daemon, hub_running(cfg, max_fps=60) as hub:
        reader, idle = Browser(hub), hub.attach()
        daemon.liveliness_token(protocol.daemon_token_key(cfg.rig))
        await reader.next(rig_state("online"), "the rig online")
        for seq in range(1, 41):
            for _ in range(int(HANG_S / 0.2)):  # sent again if it came sooner than 1/max_fps after the last
                await daemon.put(protocol.live_key(cfg.rig, CAM), live_frame(cfg, seq))
                with contextlib.suppress(pytest.fail.Exception):
                    await reader.next(lambda h, s=seq: h["type"] == "live" and h["seq"] == s, f"frame {seq}", 0.2)
                    break
            else:
                pytest.fail(f"frame {seq} was never previewed")
        slots = {slot for slot, _ in idle.items()}
        assert slots <= {"hello", "rig", "workers", f"live/{CAM}"}, slots  # one each: never a backlog
        assert idle.superseded >= 39
        _, newest = next((s, d) for s, d in idle.items() if s == f"live/{CAM}")
        assert unpack(newest)[0]["seq"] == 40


async def test_no_browser_no_previews(cfg: RigConfig) -> None:
    async with Bus(cfg.zenoh) as daemon, hub_running(cfg) as hub:
        box = Browser(hub)
        await box.next(rig_state("offline"), "the hub on the bus")
        hub.detach(box.box)
        # The hub says "offline" before its subscriptions reach the daemon's
        # session; a status it counts proves they have (live is declared first).
        for _ in range(int(HANG_S / 0.1)):
            await daemon.put(protocol.status_key(cfg.rig), status(cfg))
            deadline = time.monotonic() + 0.1
            while hub.counters.statuses == 0 and time.monotonic() < deadline:
                await asyncio.sleep(0.01)  # polling a counter the hub's own task bumps
            if hub.counters.statuses:
                break
        for seq in range(1, 6):  # one at a time: a ring of one would drop a burst before the hub saw it
            await daemon.put(protocol.live_key(cfg.rig, CAM), live_frame(cfg, seq))
            deadline = time.monotonic() + HANG_S
            while hub.counters.skipped < seq and time.monotonic() < deadline:
                await asyncio.sleep(0.02)  # polling a counter the hub's own task bumps
            assert hub.counters.skipped == seq
        assert hub.counters.live_previews == 0


async def test_a_label_that_overtakes_its_pair_is_laid_over_it_when_the_pair_comes(cfg: RigConfig) -> None:
    async with online(cfg) as (daemon, hub, box):
        await daemon.put(protocol.label_key(cfg.rig, "arm-1", 7), label_message(cfg.rig, 7).encode())
        await daemon.put(protocol.pair_key(cfg.rig, "arm-1", 7), pair_message(cfg.rig, 7).encode())
        header = await box.next(lambda h: h["type"] == "label", "the label over its pair")
        assert header["pair_id"] == f"{7:032x}" and header["classes"]["cable"]["area"] == 100
        strip = await box.next(lambda h: h["type"] == "strip" and h["labelled"], "the strip entry labelled")
        assert (strip["robot"], strip["seq"]) == ("arm-1", 7)
        # A label whose pair_id is not the pair's (another daemon run's seq 7) is not laid over it.
        await daemon.put(protocol.label_key(cfg.rig, "arm-1", 7), label_message(cfg.rig, 7, pair_id="f" * 32).encode())
        await daemon.put(protocol.status_key(cfg.rig), status(cfg))
        await box.next(lambda h: h["type"] == "status", "a status after the stray label")
        assert hub.counters.labels == 1


async def test_workers_are_listed_alive_then_gone_and_the_list_stays_bounded(cfg: RigConfig) -> None:
    async with online(cfg) as (daemon, _hub, box):
        tokens = [
            daemon.liveliness_token(protocol.worker_token_key(cfg.rig, protocol.STORE_KIND, f"s{i}"))
            for i in range(MAX_WORKERS + 6)
        ]

        def listed(h: dict[str, Any]) -> list[tuple[str, bool]]:
            return [(w["name"], w["alive"]) for w in h["workers"] if w["kind"] == protocol.STORE_KIND]

        header = await box.next(lambda h: h["type"] == "workers" and len(listed(h)) == len(tokens), "every token")
        assert all(alive for _, alive in listed(header))
        for token in tokens:
            await asyncio.to_thread(token.undeclare)
        header = await box.next(lambda h: h["type"] == "workers" and not any(a for _, a in listed(h)), "all gone")
        assert len(header["workers"]) == MAX_WORKERS  # the viewer itself, and the stores that went last
        kept = MAX_WORKERS - 1
        assert {name for name, _ in listed(header)} == {f"s{i}" for i in range(len(tokens) - kept, len(tokens))}
