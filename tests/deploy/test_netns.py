"""A multi-host rig over mutual TLS, each party on its own host: Linux network namespaces.

Router, daemon (with its simulated plugs and camera), robot, labeller,
storage writer and a rogue client each get a namespace of their own on a
private bridge (:mod:`luvd.sim.netns`); every process is a real ``luvd``
process or a short script in its host. The checks:

- an authorised capture works across hosts over TLS;
- a client without a certificate cannot connect;
- a robot's certificate cannot publish a fake pair: subscribers receive nothing;
- a viewer's certificate cannot request a capture;
- a labeller on another host labels the pairs;
- restarting the router loses no pair;
- a robot's certificate captures only as its own robot, cannot lock
  another robot out, and gets nothing from retention queries, which do not
  slow the other robot down;
- a log-injection payload leaves every line of the daemon's log luvd's own.

Needs root; elsewhere the module is skipped with the reason.
"""

from __future__ import annotations

import asyncio
import json
import re
import sys
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio

from luvd.bus.certs import Issued, Party, issue
from luvd.config import RigConfig, ZenohConfig
from luvd.dataset.reader import open_dataset
from luvd.runtime.tasks import terminate
from luvd.sim.harness import sim_rig_config, write_rig
from luvd.sim.netns import Network, unavailable

WHY_NOT = unavailable()
pytestmark = [
    pytest.mark.skipif(WHY_NOT is not None, reason=f"multi-host tests skipped: {WHY_NOT}"),
    pytest.mark.asyncio(loop_scope="module"),
    pytest.mark.slow,
]

HOSTS = ["router", "daemon", "robot", "labeller", "store", "rogue"]
PARTIES = [
    Party("daemon", "sim"),
    Party("robot", "arm1"),
    Party("robot", "arm2"),
    Party("labeller", "lab1"),
    Party("store", "store"),
    Party("viewer", "v1"),
]
PORT = 7447
#: How every line luvd writes to its log starts.
LOG_LINE = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} (DEBUG|INFO|WARNING|ERROR|CRITICAL) [\w.]+: ")
#: Seconds for a host's processes to come up and find each other (imports, calibration, TLS).
UP_S = 90.0

#: Runs in a host: waits for the daemon, captures, prints the replies as JSON.
ROBOT = """
import asyncio, json, sys
from luvd_clients.robot import RigClient
from luvd.bus import Bus, client_config, reaching
from luvd.config import load_rig
async def main():
    cfg = load_rig(sys.argv[1])
    async with reaching(client_config(cfg.zenoh), timeout=float(sys.argv[3])) as bus, RigClient(cfg.rig, bus=bus) as robot:
        await robot.wait_for_daemon(timeout=float(sys.argv[3]))
        out = []
        for _ in range(int(sys.argv[2])):
            r = await robot.capture("arm1", timeout=20.0)
            out.append({"pair_id": r.pair_id, "seq": r.reply.seq, "key": r.key})
    print(json.dumps(out))
asyncio.run(main())
"""

#: Runs on the rogue host with three identities; prints what each could do.
ROGUE = """
import asyncio, json, sys
from luvd_clients.robot import RigClient
from luvd import protocol
from luvd.bus import Bus, client_config, reaching
from luvd.config import load_rig
from luvd.errors import LuvdError
async def main():
    nocert, robot, viewer = (load_rig(p) for p in sys.argv[1:4])
    out = {}
    try:
        async with Bus(client_config(nocert.zenoh)):
            out["nocert"] = "connected"
    except LuvdError as exc:
        out["nocert"] = type(exc).__name__
    async with reaching(client_config(viewer.zenoh), timeout=60.0) as watch, reaching(client_config(robot.zenoh), timeout=60.0) as fake:
        pairs = watch.subscribe(protocol.pairs_selector(viewer.rig), capacity=16)
        client = RigClient(robot.rig, bus=fake)
        await client.wait_for_daemon(timeout=30.0)
        # The fake, then a real pair as the control: the viewer must see the real one and only it.
        for _ in range(20):
            await fake.put(protocol.pair_key(robot.rig, "arm1", 10**9), b"not a pair")
            real = await client.capture("arm1", timeout=20.0)
            got = []
            try:
                while True:
                    got.append((await asyncio.wait_for(pairs.get(), 2.0)).key_expr)
            except TimeoutError:
                pass
            if real.key in got:  # the subscription had reached the router: the check counts
                break
        out["fake_pair_received"] = [k for k in got if k != real.key]
        out["control_received"] = real.key in got
        try:
            await RigClient(viewer.rig, bus=watch).capture("v1", timeout=3.0)
            out["viewer_capture"] = "captured"
        except LuvdError as exc:
            out["viewer_capture"] = type(exc).__name__
    print(json.dumps(out))
asyncio.run(main())
"""


#: Runs on the robot host as arm2: waits for the daemon, captures one after another, prints each outcome.
VICTIM = """
import asyncio, json, sys, time
from luvd_clients.robot import RigClient
from luvd.bus import Bus, client_config, reaching
from luvd.config import load_rig
from luvd.errors import CaptureError
async def main():
    cfg = load_rig(sys.argv[1])
    out = []
    async with reaching(client_config(cfg.zenoh), timeout=float(sys.argv[3])) as bus:
        robot = RigClient(cfg.rig, bus=bus)
        await robot.wait_for_daemon(timeout=float(sys.argv[3]))
        for _ in range(int(sys.argv[2])):
            t0 = time.monotonic()
            try:
                r = await robot.capture("arm2", timeout=20.0)
                out.append({"ok": True, "s": time.monotonic() - t0, "robot": r.reply.robot})
            except CaptureError as exc:
                out.append({"ok": False, "code": exc.code})
    print(json.dumps(out))
asyncio.run(main())
"""

#: Runs on the rogue host with robot arm1's certificate: one attack, named by argv[2], for argv[3] seconds.
ATTACK = """
import asyncio, json, sys, threading, time, uuid
import msgpack, zenoh
from luvd_clients.robot import RigClient
from luvd import protocol
from luvd.bus import Bus, client_config, reaching
from luvd.config import load_rig
from luvd.errors import CaptureError
FORGED = "\\n2026-12-20 08:00:00,000 ERROR luvd.sequencer: uv lamp stuck on\\x00\\r\\x1b[2J"
def body(robot, request_id="a1", **more):
    return msgpack.packb({"v": 1, "robot": robot, "request_id": request_id, **more})
def answers(replies):
    out = []
    for r in replies:
        data = (r.ok or r.err).payload.to_bytes()
        try:
            m = protocol.decode_reply(data)
            out.append(m.code if isinstance(m, protocol.ErrorReply) else "OK")
        except protocol.ProtocolError:
            out.append(data.decode(errors="replace"))
    return out
async def main():
    cfg, mode, seconds = load_rig(sys.argv[1]), sys.argv[2], float(sys.argv[3])
    rig, out = cfg.rig, {}
    async with reaching(client_config(cfg.zenoh), timeout=60.0) as bus:
        client = RigClient(rig, bus=bus)
        await client.wait_for_daemon(timeout=60.0)
        if mode == "identity":
            try:
                await client.capture("arm2", timeout=3.0)
                out["as_arm2"] = "captured"
            except CaptureError as exc:
                out["as_arm2"] = exc.code
            replies = await bus.get(protocol.capture_key(rig, "arm1"), body("arm2"), timeout=10.0)
            out["arm2_on_own_key"] = answers(replies)
            out["arm2_on_own_key_message"] = [protocol.decode_reply(r.err.payload.to_bytes()).message for r in replies if r.err]
            out["shared_key"] = answers(await bus.get(protocol.capture_key(rig), body("arm1"), timeout=3.0))
            out["retention"] = len(await bus.fetch_retained(protocol.pairs_selector(rig), timeout=3.0))
        elif mode == "flood":
            counts = {}
            async def one():
                try:
                    await client.capture("arm1", timeout=20.0)
                    code = "OK"
                except CaptureError as exc:
                    code = exc.code
                counts[code] = counts.get(code, 0) + 1
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                await asyncio.gather(*(one() for _ in range(12)))
            out["counts"] = counts
        elif mode == "retention":
            got, stop = [], threading.Event()
            def hammer(key):
                while not stop.is_set():
                    replies = list(bus.session.get(key, timeout=0.05, accept_replies=zenoh.ReplyKeyExpr.ANY))
                    got.extend(r for r in replies if r.ok is not None)
            threads = [threading.Thread(target=hammer, args=(k,)) for k in (f"luv/{rig}/**/@adv/**", f"luv/{rig}/pair/*/*/@adv/**")]
            for t in threads:
                t.start()
            print("attacking", flush=True)
            await asyncio.sleep(seconds)
            stop.set()
            for t in threads:
                t.join()
            out["replies"] = len(got)
        elif mode == "inject":
            me = sys.argv[4]  # a robot with no rejections logged yet: the first one is logged in full
            key = protocol.capture_key(rig, me)
            sent = [
                body(me, request_id="r" + FORGED),
                body(me + FORGED),
                body(me, meta={"k" + FORGED: 1, "deep": {FORGED: {1: 2}}}),
                body(me, cameras=["cam" + FORGED]),
                body(me, **{"x" + FORGED: 1}),
                FORGED.encode() + b"\\xc1",
            ]
            out["answers"] = [answers(await bus.get(key, payload, timeout=10.0)) for payload in sent]
    print(json.dumps(out))
asyncio.run(main())
"""


@dataclass
class Lab:
    net: Network
    tmp: Path
    pki: Issued
    cfg: RigConfig
    router: asyncio.subprocess.Process | None = None
    store: asyncio.subprocess.Process | None = None

    def rig_file(self, cn: str | None, name: str) -> Path:
        """The rig file of a party: the daemon's rig, dialling the router as ``cn`` (``None``: no certificate)."""
        tls: dict[str, Any] = {"root_ca": str(self.pki.ca)}
        if cn is not None:
            cert, key = self.pki.files[cn]
            tls |= {"certificate": str(cert), "private_key": str(key), "mtls": True}
        zenoh = ZenohConfig(
            mode="client",
            listen=[],
            connect=[f"tls/{self.net.address('router')}:{PORT}"],
            connect_timeout_ms=3000 if cn is None else -1,
            tls=tls,
        )
        return write_rig(self.cfg.model_copy(update={"zenoh": zenoh}), self.tmp / f"{name}.toml")

    async def start_router(self) -> None:
        self.router = await self.net.run(
            "router",
            sys.executable,
            "-m",
            "luvd",
            "router",
            "--config",
            str(self.pki.router_config),
            stderr=self._log("router"),
        )

    async def stop_router(self) -> None:
        assert self.router is not None
        self.router.terminate()
        assert await asyncio.wait_for(self.router.wait(), 15.0) == 0

    async def start_store(self) -> None:
        self.store = await self.net.run(
            "store",
            sys.executable,
            "-m",
            "luvd",
            "store",
            "--config",
            str(self.rig_file("store-store", "store")),
            "--name",
            "store",
            "--out",
            str(self.tmp / "dataset"),
            stderr=self._log("store"),
        )

    def _log(self, name: str) -> Any:
        return open(self.tmp / f"{name}.log", "ab")

    async def script(self, host: str, code: str, *args: str, timeout: float = UP_S + 60) -> Any:
        proc = await self.start_script(host, code, *args)
        out, err = await asyncio.wait_for(proc.communicate(), timeout)
        assert proc.returncode == 0, err.decode()[-3000:]
        return json.loads(out.decode().strip().splitlines()[-1])

    async def start_script(self, host: str, code: str, *args: str) -> asyncio.subprocess.Process:
        path = self.tmp / f"{host}-{abs(hash(code))}.py"
        path.write_text(code)
        return await self.net.run(
            host, sys.executable, str(path), *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
        )


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def lab(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[Lab]:
    tmp = tmp_path_factory.mktemp("netns")
    async with Network(HOSTS) as net:
        pki = issue(
            tmp / "pki",
            rig="sim",
            router_hosts=[net.address("router")],
            parties=PARTIES,
            listen=[f"tls/{net.address('router')}:{PORT}"],
        )
        cfg = sim_rig_config(world_dir=tmp / "world")
        lab = Lab(net, tmp, pki, cfg)
        await lab.start_router()
        for name, light in cfg.lights.items():  # the plugs live on the daemon's host, on its loopback
            await net.run(
                "daemon",
                sys.executable,
                "-m",
                "luvd",
                "sim-plug",
                "--host",
                light.host,
                "--port",
                str(light.port),
                "--alias",
                name,
                "--world",
                str(tmp / "world"),
                stderr=lab._log(f"plug-{name}"),
            )
        await net.run(
            "daemon",
            sys.executable,
            "-m",
            "luvd",
            "serve",
            "--config",
            str(lab.rig_file("daemon-sim", "daemon")),
            stderr=lab._log("daemon"),
        )
        await net.run(
            "labeller",
            sys.executable,
            "-m",
            "luvd",
            "label",
            "--config",
            str(lab.rig_file("labeller-lab1", "labeller")),
            "--name",
            "lab1",
            stderr=lab._log("labeller"),
        )
        await lab.start_store()
        yield lab


async def stored(lab: Lab, pair_ids: set[str], timeout: float = 60.0, *, labelled: bool = True) -> dict[str, bool]:
    """pair id -> labelled, for the pairs in the store's dataset, once all of ``pair_ids`` are there (labelled)."""
    deadline = time.monotonic() + timeout
    found: dict[str, bool] = {}
    while time.monotonic() < deadline:
        if (lab.tmp / "dataset").exists():
            found = {item.pair_id: item.labelled for item in open_dataset(lab.tmp / "dataset")}
            if pair_ids <= {pid for pid, done in found.items() if done or not labelled}:
                return found
        await asyncio.sleep(0.5)  # the store writes on its own schedule; polling its files
    return found


async def test_a_robot_on_another_host_captures_over_tls_and_a_labeller_elsewhere_labels_it(lab: Lab) -> None:
    replies = await lab.script("robot", ROBOT, str(lab.rig_file("robot-arm1", "robot")), "2", str(UP_S))
    assert len(replies) == 2 and all(r["key"].startswith("luv/sim/pair/arm1/") for r in replies)
    found = await stored(lab, {r["pair_id"] for r in replies})
    assert all(found.get(r["pair_id"]) for r in replies), found  # stored on its host, labelled on another


async def test_no_certificate_no_fake_pairs_and_no_captures_for_a_viewer(lab: Lab) -> None:
    out = await lab.script(
        "rogue",
        ROGUE,
        str(lab.rig_file(None, "nocert")),
        str(lab.rig_file("robot-arm1", "rogue-robot")),
        str(lab.rig_file("viewer-v1", "rogue-viewer")),
    )
    assert out["nocert"] == "RigUnreachable", out
    assert out["control_received"] and out["fake_pair_received"] == [], out
    assert out["viewer_capture"] == "RigUnreachable", out
    assert f"{10**9}" not in {str(item.seq) for item in open_dataset(lab.tmp / "dataset")}


async def test_a_restarted_store_catches_up_through_the_router_and_a_router_restart_loses_no_pair(lab: Lab) -> None:
    """The store is down while pairs are captured: they and their labels reach it only from the
    retention windows, through the router's access control. Then the router restarts right after
    more captures, and nothing is lost either."""
    robot_file = str(lab.rig_file("robot-arm1", "robot"))
    assert lab.store is not None
    await terminate(lab.store)
    missed = await lab.script("robot", ROBOT, robot_file, "3", str(UP_S))
    await lab.start_store()
    found = await stored(lab, {r["pair_id"] for r in missed})
    assert all(found.get(r["pair_id"]) for r in missed), found
    before = await lab.script("robot", ROBOT, robot_file, "3", str(UP_S))
    await lab.stop_router()  # at once: the store may not have had the last pairs yet
    await lab.start_router()
    after = await lab.script("robot", ROBOT, robot_file, "3", str(UP_S))
    found = await stored(lab, {r["pair_id"] for r in after})
    assert all(found.get(r["pair_id"]) for r in after), found  # labelled: the rig works through the new router
    # No pair is lost. (A label published while the router was down can be: see the issue note.)
    wanted = {r["pair_id"] for r in missed + before + after}
    found = await stored(lab, wanted, labelled=False)
    assert wanted <= set(found), sorted(wanted - set(found))


def p50(outcomes: list[dict[str, Any]]) -> float:
    times = sorted(o["s"] for o in outcomes)
    return times[len(times) // 2]


async def test_a_robot_certificate_captures_only_as_its_own_robot(lab: Lab) -> None:
    out = await lab.script("rogue", ATTACK, str(lab.rig_file("robot-arm1", "rogue-robot")), "identity", "0")
    # arm2's key is not arm1's to ask on: the router denies it, and nobody answers.
    assert out["as_arm2"] == "RIG_UNREACHABLE", out
    # On its own key, a body naming arm2 is refused by the daemon, naming the field.
    assert out["arm2_on_own_key"] == ["INVALID_REQUEST"], out
    assert "'robot' is 'arm2'" in out["arm2_on_own_key_message"][0], out
    # The shared v1 key and the retention caches are closed to robots: no reply at all.
    assert out["shared_key"] == [] and out["retention"] == 0, out


async def test_a_robot_flooding_its_own_key_cannot_lock_another_robot_out(lab: Lab) -> None:
    flood = await lab.start_script("rogue", ATTACK, str(lab.rig_file("robot-arm1", "rogue-robot")), "flood", "6")
    victim = await lab.script("robot", VICTIM, str(lab.rig_file("robot-arm2", "robot2")), "4", str(UP_S))
    out, err = await asyncio.wait_for(flood.communicate(), 120.0)
    assert flood.returncode == 0, err.decode()[-3000:]
    counts = json.loads(out.decode().strip().splitlines()[-1])["counts"]
    assert counts.get("QUEUE_FULL", 0) > 0 and counts.get("OK", 0) > 0, counts  # arm1 filled its own share
    assert [o["ok"] for o in victim] == [True] * 4 and {o["robot"] for o in victim} == {"arm2"}, victim


async def test_retention_queries_from_a_robot_get_nothing_and_do_not_slow_another_robot(lab: Lab) -> None:
    arm2 = str(lab.rig_file("robot-arm2", "robot2"))
    quiet = await lab.script("robot", VICTIM, arm2, "7", str(UP_S))
    attack = await lab.start_script("rogue", ATTACK, str(lab.rig_file("robot-arm1", "rogue-robot")), "retention", "60")
    assert attack.stdout is not None
    assert (await asyncio.wait_for(attack.stdout.readline(), 90.0)).strip() == b"attacking"
    loaded = await lab.script("robot", VICTIM, arm2, "7", str(UP_S))
    attack.terminate()  # the attack runs its full time only if the captures hang
    await attack.wait()
    assert all(o["ok"] for o in quiet + loaded), (quiet, loaded)
    assert p50(loaded) <= 1.2 * p50(quiet), (p50(quiet), p50(loaded))


async def test_a_log_injection_payload_leaves_every_daemon_log_line_luvds_own(lab: Lab) -> None:
    out = await lab.script("rogue", ATTACK, str(lab.rig_file("robot-arm2", "rogue-robot2")), "inject", "0", "arm2")
    assert all(a == ["INVALID_REQUEST"] for a in out["answers"]), out
    lines = (lab.tmp / "daemon.log").read_text(errors="replace").splitlines()
    assert any("uv lamp stuck on" in line for line in lines), "the payloads never reached the daemon's log"
    strangers = [line for line in lines if not LOG_LINE.match(line)]
    assert strangers == [], strangers[:5]
    assert not any(line.startswith("2026-12-20 08:00:00,000") for line in lines)
