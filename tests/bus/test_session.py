"""The bus: sessions built from a rig's settings reach each other over loopback."""

from __future__ import annotations

import asyncio
import json
import logging
import subprocess
import sys
import time

import pytest
import zenoh

from luvd.bus import CLIENT_CONNECT_TIMEOUT_MS, CLIENT_SHARED_MEMORY_MIB, Bus, client_config, reaching
from luvd.config import ZenohConfig
from luvd.errors import RigUnreachable
from luvd.sim.harness import free_port

HANG = 10.0


def daemon_side() -> ZenohConfig:
    return ZenohConfig(listen=[f"tcp/127.0.0.1:{free_port()}"])


def test_clients_dial_the_daemon_and_listen_nowhere() -> None:
    daemon = daemon_side()
    cfg = client_config(daemon)
    assert cfg.mode == "client" and cfg.connect == daemon.listen and cfg.listen == []
    assert not cfg.multicast_scouting
    assert 0 < cfg.connect_timeout_ms <= 5000  # the daemon's "wait forever" is no good for a robot
    # A rig file that already describes a client (or a router to dial) is kept,
    # but for the shared-memory pool: only the daemon publishes pairs.
    routed = ZenohConfig(mode="client", connect=["tcp/127.0.0.1:7447"])
    # A rig file for a routed host: kept as it is, but never with an infinite connect.
    assert client_config(routed) == routed.model_copy(
        update={"shared_memory_mib": CLIENT_SHARED_MEMORY_MIB, "connect_timeout_ms": CLIENT_CONNECT_TIMEOUT_MS}
    )
    assert cfg.shared_memory_mib == CLIENT_SHARED_MEMORY_MIB < daemon.shared_memory_mib


@pytest.mark.parametrize(("pool_mib", "shared"), [(ZenohConfig().shared_memory_mib, True), (8, False)])
def test_the_daemons_pool_size_decides_whether_a_raw_720p_pair_goes_through_shared_memory(
    pool_mib: int, shared: bool
) -> None:
    # A raw 1280x720 pair of six images is 16.6 MB. Zenoh makes its pool on
    # the first large put (which may itself still go by TCP), one per
    # process: so each case runs in a process of its own, as the daemon does.
    child = subprocess.run(
        [sys.executable, "-c", _SHM_CHILD, str(free_port()), str(pool_mib)],
        capture_output=True,
        text=True,
        timeout=HANG + 20,
        check=False,
    )
    assert child.returncode == 0, child.stderr
    through_shm = json.loads(child.stdout)
    assert len(through_shm) == 3 and any(through_shm) is shared, through_shm


_SHM_CHILD = """
import contextlib, json, queue, sys
import zenoh
from luvd.bus import client_config, zenoh_config
from luvd.config import ZenohConfig

port, pool_mib = int(sys.argv[1]), int(sys.argv[2])
daemon = ZenohConfig(listen=[f"tcp/127.0.0.1:{port}"], shared_memory_mib=pool_mib)
arrived, through_shm = queue.Queue(), []
with zenoh.open(zenoh_config(daemon)) as pub, zenoh.open(zenoh_config(client_config(daemon))) as sub:
    subscriber = sub.declare_subscriber("luv/test/pair", lambda s: arrived.put(s.payload.as_shm() is not None))
    payload = bytes(6 * 1280 * 720 * 3)
    for _ in range(100):  # until the subscription has reached the publisher, and 3 pairs came
        pub.put("luv/test/pair", payload)
        with contextlib.suppress(queue.Empty):
            through_shm.append(arrived.get(timeout=0.1))
        if len(through_shm) >= 3:
            break
    subscriber.undeclare()
print(json.dumps(through_shm))
"""


async def test_two_clients_of_the_daemon_hear_each_other() -> None:
    # What labellers, the storage writer and viewers rely on: their messages
    # reach each other through the daemon's session, not only the daemon.
    daemon = daemon_side()
    async with Bus(daemon), Bus(client_config(daemon)) as a, Bus(client_config(daemon)) as b:
        inbox = b.subscribe("luv/test/hello", capacity=4)
        for _ in range(int(HANG / 0.05)):  # the subscription travels to the daemon, then on to a
            await a.put("luv/test/hello", b"hi")
            try:
                message = await asyncio.wait_for(inbox.get(), 0.05)
            except TimeoutError:
                continue
            assert message.payload.to_bytes() == b"hi"
            return
        pytest.fail(f"a client's put never reached the other client within {HANG} s")


async def test_a_liveliness_subscriber_hears_tokens_there_before_it_then_each_coming_and_going() -> None:
    daemon = daemon_side()
    async with Bus(daemon) as d, Bus(client_config(daemon)) as worker, Bus(client_config(daemon)) as watcher:
        worker.liveliness_token("luv/test/@worker/store/early")
        inbox = watcher.liveliness_subscriber("luv/test/@worker/**")
        first = await asyncio.wait_for(inbox.get(), HANG)
        assert (first.key_expr, first.kind) == ("luv/test/@worker/store/early", zenoh.SampleKind.PUT)
        late = d.liveliness_token("luv/test/@worker/label/late")
        second = await asyncio.wait_for(inbox.get(), HANG)
        assert (second.key_expr, second.kind) == ("luv/test/@worker/label/late", zenoh.SampleKind.PUT)
        await asyncio.to_thread(late.undeclare)
        third = await asyncio.wait_for(inbox.get(), HANG)
        assert (third.key_expr, third.kind) == ("luv/test/@worker/label/late", zenoh.SampleKind.DELETE)


async def test_get_with_first_returns_on_the_reply_while_the_query_is_still_open() -> None:
    # The daemon answers a capture and finalises the query afterwards; a robot
    # must not wait for that. Here the queryable holds its query open until
    # the get has returned, so a get that waited for the end would only come
    # back at its timeout.
    daemon = daemon_side()
    async with Bus(daemon) as d, Bus(client_config(daemon)) as robot:
        held: list[zenoh.Query] = []

        def answer(query: zenoh.Query) -> None:
            query.reply("luv/test/ask", b"here")
            held.append(query)  # not dropped: the query stays open

        d._declared.append(d.session.declare_queryable("luv/test/ask", zenoh.handlers.Callback(answer, indirect=False)))
        timeout = 4 * HANG
        replies: list[zenoh.Reply] = []
        t0 = time.monotonic()
        for _ in range(int(HANG / 0.05)):  # until the client's link to the daemon is up
            replies = await robot.get("luv/test/ask", b"", timeout=timeout, first=lambda r: r.ok is not None)
            if replies:
                break
            await asyncio.sleep(0.05)
        elapsed = time.monotonic() - t0
        try:
            assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == [b"here"]
            assert elapsed < timeout / 2, f"get came back after {elapsed:.1f} s: it waited for the query to end"
        finally:
            for query in held:
                query.drop()


async def test_reaching_gives_up_after_its_timeout() -> None:
    cfg = client_config(daemon_side())
    with pytest.raises(RigUnreachable, match="is the luvd daemon"):
        async with reaching(cfg, timeout=0.3, retry_s=0.1):
            pass


async def test_reaching_waits_for_a_daemon_that_starts_later(caplog: pytest.LogCaptureFixture) -> None:
    daemon = daemon_side()
    caplog.set_level(logging.WARNING, logger="luvd.bus")

    async def client() -> bytes:
        async with reaching(client_config(daemon), timeout=HANG, retry_s=0.1) as bus:
            inbox = bus.subscribe("luv/test/late", capacity=4)
            return (await inbox.get()).payload.to_bytes()

    task = asyncio.create_task(client())
    deadline = time.monotonic() + HANG
    while not any("retrying" in r.getMessage() for r in caplog.records):  # it has failed once
        assert time.monotonic() < deadline and not task.done(), "the client never tried"
        await asyncio.sleep(0.01)
    async with Bus(daemon) as server:
        while not task.done():
            await server.put("luv/test/late", b"there")
            await asyncio.wait({task}, timeout=0.05)
    assert task.result() == b"there"
