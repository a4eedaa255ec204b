"""systemd's notify protocol (luvd.runtime.notify), and the daemon speaking it.

The test plays systemd: it binds the unix datagram socket that
``$NOTIFY_SOCKET`` names, both as a filesystem path and in the abstract
namespace ("@name"), and reads what arrives. The end-to-end test runs
``luvd serve`` as a child process, as systemd would, on a simulated rig.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from luvd_clients.robot import RigClient

from luvd import protocol
from luvd.bus import client_config, reaching
from luvd.capture.daemon import Daemon
from luvd.runtime.notify import Notifier
from luvd.sim.harness import SimRig

#: Upper bound on waiting for a datagram that should come.
HANG = 15.0
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(params=["path", "abstract"])
def systemd(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    """``(value for NOTIFY_SOCKET, the bound socket)``."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if request.param == "path":
        path = tmp_path / "notify.sock"
        sock.bind(str(path))
        address = str(path)
    else:
        name = f"luvd-test-{os.getpid()}-{uuid.uuid4().hex}"
        sock.bind(b"\0" + name.encode())
        address = "@" + name
    sock.settimeout(HANG)
    try:
        yield address, sock
    finally:
        sock.close()


def recv(sock: socket.socket) -> str:
    return sock.recv(4096).decode()


def test_ready_status_stopping(systemd: tuple[str, socket.socket]) -> None:
    address, sock = systemd
    notifier = Notifier({"NOTIFY_SOCKET": address})
    assert notifier.enabled
    notifier.ready("serving rig sim")
    notifier.status("degraded: the white plug is not answering")
    notifier.stopping()
    assert recv(sock) == "READY=1\nSTATUS=serving rig sim"
    assert recv(sock) == "STATUS=degraded: the white plug is not answering"
    assert recv(sock) == "STOPPING=1\nSTATUS=stopping"
    notifier.close()


def test_watchdog_pings_at_most_every_sixth_of_the_interval(systemd: tuple[str, socket.socket]) -> None:
    address, sock = systemd
    notifier = Notifier({"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "2000000"})
    assert notifier.watchdog_s == 2.0
    assert notifier.ping_interval == pytest.approx(2.0 / 3)
    notifier.watchdog()
    notifier.watchdog()  # within 1/6 of the interval: not sent again
    notifier.status("marker")
    assert recv(sock) == "WATCHDOG=1"
    assert recv(sock) == "STATUS=marker", "a second ping was sent within a sixth of the watchdog interval"
    notifier.close()


def test_watchdog_pings_again_once_the_interval_allows(systemd: tuple[str, socket.socket]) -> None:
    address, sock = systemd
    # 6 us: a sixth is 1 us, far less than one datagram takes to send.
    notifier = Notifier({"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "6"})
    notifier.watchdog()
    notifier.watchdog()
    notifier.status("marker")
    assert [recv(sock) for _ in range(3)] == ["WATCHDOG=1", "WATCHDOG=1", "STATUS=marker"]
    notifier.close()


@pytest.mark.parametrize(
    "env",
    [
        {},  # no WATCHDOG_USEC: no watchdog configured
        {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"},  # meant for another process
        {"WATCHDOG_USEC": "two seconds"},
    ],
    ids=["unset", "other-pid", "garbage"],
)
def test_watchdog_off_unless_meant_for_us(systemd: tuple[str, socket.socket], env: dict[str, str]) -> None:
    address, sock = systemd
    notifier = Notifier({"NOTIFY_SOCKET": address, **env})
    assert notifier.watchdog_s is None
    assert notifier.ping_interval == 1.0
    notifier.watchdog()
    notifier.status("marker")
    assert recv(sock) == "STATUS=marker"
    notifier.close()


def test_watchdog_for_this_pid(systemd: tuple[str, socket.socket]) -> None:
    address, sock = systemd
    notifier = Notifier({"NOTIFY_SOCKET": address, "WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())})
    notifier.watchdog()
    assert recv(sock) == "WATCHDOG=1"
    notifier.close()


def test_without_notify_socket_everything_is_a_no_op() -> None:
    notifier = Notifier({"WATCHDOG_USEC": "2000000"})
    assert not notifier.enabled
    notifier.ready("x")
    notifier.status("x")
    notifier.watchdog()
    notifier.stopping()
    notifier.close()


def test_nobody_listening_is_logged_not_raised(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    notifier = Notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    notifier.ready("x")  # systemd went away: the daemon carries on
    assert any("systemd notify failed" in r.getMessage() for r in caplog.records)
    notifier.close()


# -- the daemon under a pretend systemd ------------------------------------------


class Listener:
    """Datagrams on the notify socket, with the time each arrived."""

    def __init__(self, sock: socket.socket) -> None:
        sock.setblocking(False)
        self.sock = sock
        self.messages: list[tuple[float, str]] = []
        self._queue: asyncio.Queue[tuple[float, str]] = asyncio.Queue()
        asyncio.get_running_loop().add_reader(sock.fileno(), self._read)

    def _read(self) -> None:
        while True:
            try:
                data = self.sock.recv(4096)
            except BlockingIOError:
                return
            item = (time.monotonic(), data.decode())
            self.messages.append(item)
            self._queue.put_nowait(item)

    async def until(self, line: str, timeout: float = HANG) -> float:
        """Wait for a datagram holding ``line``; returns when it arrived."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                t, message = await asyncio.wait_for(self._queue.get(), max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                pytest.fail(f"no {line!r} from the daemon within {timeout} s; got {[m for _, m in self.messages]}")
            if line in message.split("\n"):
                return t

    def close(self) -> None:
        asyncio.get_running_loop().remove_reader(self.sock.fileno())


async def test_daemon_under_systemd(tmp_path: Path) -> None:
    watchdog_usec = 2_000_000
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify.sock"))
    async with SimRig(daemon="none") as rig:  # the plugs and the rig file; the daemon is ours to start
        env = {k: v for k, v in os.environ.items() if k not in ("WATCHDOG_PID", "NOTIFY_SOCKET", "WATCHDOG_USEC")}
        env.update(NOTIFY_SOCKET=str(tmp_path / "notify.sock"), WATCHDOG_USEC=str(watchdog_usec), PYTHONUNBUFFERED="1")
        listener = Listener(sock)
        with open(tmp_path / "daemon.log", "wb") as log:  # noqa: ASYNC230 - the child's log
            proc = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "luvd",
                "serve",
                "--config",
                str(rig.config_path),
                cwd=REPO,
                env=env,
                stdout=log,
                stderr=asyncio.subprocess.STDOUT,
            )
        try:
            # The daemon may not listen yet: dial until it does.
            async with reaching(client_config(rig.cfg.zenoh), timeout=HANG) as bus:
                statuses = bus.subscribe(protocol.status_key(rig.cfg.rig), capacity=64)
                t_ready = await listener.until("READY=1")
                unix_ready = time.time()
                # Serving at once: every status from now on says idle, and a capture works.
                while True:
                    sample = await asyncio.wait_for(statuses.get(), HANG)
                    status = protocol.Status.decode(sample.payload.to_bytes())
                    if status.t > unix_ready:
                        break
                assert status.state == "idle", f"READY=1 came while the daemon was {status.state!r}"
                client = RigClient(rig.cfg.rig, bus=bus)
                await client.wait_for_daemon(timeout=1.0)
                # Captures back to back for longer than the watchdog interval: the
                # capture loop feeds the watchdog between cycles.
                t_captures = time.monotonic()
                while time.monotonic() - t_captures < 1.5 * watchdog_usec / 1e6:
                    result = await client.capture("systemd-bot")
                    assert result.reply.robot == "systemd-bot"
                t_captured = time.monotonic()
                # The watchdog keeps being fed while the daemon idles.
                for _ in range(3):
                    await listener.until("WATCHDOG=1")
                assert proc.returncode is None
                proc.send_signal(signal.SIGTERM)
                t_stopping = await listener.until("STOPPING=1")
                assert await asyncio.wait_for(proc.wait(), HANG) == 0
        finally:
            listener.close()
            sock.close()
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        assert rig.plug("uv").relay_on is False

    log_text = (tmp_path / "daemon.log").read_text(errors="replace")
    messages = [m for _, m in listener.messages]
    assert sum("READY=1" in m.split("\n") for m in messages) == 1, messages
    pings = [t for t, m in listener.messages if m == "WATCHDOG=1" and t_ready <= t <= t_stopping]
    assert len(pings) >= 3, messages
    assert sum(t_captures <= t <= t_captured for t in pings) >= 2, (t_captures, t_captured, pings)
    gaps = [b - a for a, b in zip([t_ready, *pings], [*pings, t_stopping])]
    # systemd kills a service that stays silent for WATCHDOG_USEC.
    assert max(gaps) < watchdog_usec / 1e6, (gaps, log_text[-2000:])
    assert messages[-1] == "STOPPING=1\nSTATUS=stopping", messages


async def test_no_watchdog_while_the_capture_loop_hangs(tmp_path: Path) -> None:
    """The watchdog is fed by the capture loop, not by a timer: a loop stuck in
    a cycle stops it, while the rest of the daemon (its statuses) goes on."""
    watchdog_s = 1.0
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify.sock"))
    env = {"NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": str(int(watchdog_s * 1e6))}
    listener = Listener(sock)
    never = asyncio.Event()

    async def hung(*args: object, **kwargs: object) -> None:
        await never.wait()  # a cycle that never ends: the bug the watchdog is for

    try:
        async with SimRig(daemon="none") as rig:
            daemon = Daemon(rig.cfg, notifier=Notifier(env))
            stop = asyncio.Event()
            task = asyncio.create_task(daemon.run(stop))
            try:
                await listener.until("READY=1")
                await listener.until("WATCHDOG=1")
                assert daemon._sequencer is not None
                daemon._sequencer.capture = hung  # type: ignore[method-assign]  # the one faked collaborator
                async with reaching(client_config(rig.cfg.zenoh), timeout=HANG) as bus:
                    statuses = bus.subscribe(protocol.status_key(rig.cfg.rig), capacity=64)
                    client = RigClient(rig.cfg.rig, bus=bus)
                    await client.wait_for_daemon(timeout=HANG)
                    stuck = asyncio.create_task(client.capture("stuck-bot", timeout=60.0))
                    while True:  # until the daemon says it is inside the cycle
                        status = protocol.Status.decode(
                            (await asyncio.wait_for(statuses.get(), HANG)).payload.to_bytes()
                        )
                        if status.state == "capturing":
                            break
                    t_hung = time.monotonic()
                    seen = 0
                    while time.monotonic() - t_hung < 3 * watchdog_s:  # the daemon still publishes...
                        await asyncio.wait_for(statuses.get(), HANG)
                        seen += 1
                    assert seen >= 2
                    # ... but nobody feeds the watchdog any more, and systemd would restart it.
                    late = [t for t, m in listener.messages if m == "WATCHDOG=1" and t > t_hung]
                    assert late == [], late
                    stuck.cancel()
            finally:
                stop.set()
                never.set()
                await asyncio.wait_for(task, HANG)
    finally:
        listener.close()
        sock.close()


async def test_a_daemon_whose_plugs_are_down_says_ready_degraded_then_serving_once_they_answer(tmp_path: Path) -> None:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify.sock"))
    listener = Listener(sock)
    try:
        async with SimRig(daemon="none") as rig:
            rig.plug("white").set_fault("refuse")
            daemon = Daemon(rig.cfg, notifier=Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify.sock")}))
            stop = asyncio.Event()
            task = asyncio.create_task(daemon.run(stop))
            try:
                await listener.until("READY=1")
                ready = next(m for _, m in listener.messages if "READY=1" in m.split("\n"))
                assert "STATUS=degraded" in ready, ready
                rig.plug("white").set_fault(None)
                await listener.until(f"STATUS=serving rig {rig.cfg.rig}")
                assert sum("READY=1" in m.split("\n") for _, m in listener.messages) == 1
            finally:
                stop.set()
                await asyncio.wait_for(task, HANG)
    finally:
        listener.close()
        sock.close()
