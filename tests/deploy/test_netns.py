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
- restarting the router loses no pair.

Needs root; elsewhere the module is skipped with the reason.
"""

from __future__ import annotations

import asyncio
import json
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
    Party("labeller", "lab1"),
    Party("store", "store"),
    Party("viewer", "v1"),
]
PORT = 7447
#: Seconds for a host's processes to come up and find each other (imports, calibration, TLS).
UP_S = 90.0

#: Runs in a host: waits for the daemon, captures, prints the replies as JSON.
ROBOT = """
import asyncio, json, sys
from luvd_clients.robot import RigClient
from luvd.bus import Bus, client_config
from luvd.config import load_rig
async def main():
    cfg = load_rig(sys.argv[1])
    async with Bus(client_config(cfg.zenoh)) as bus, RigClient(cfg.rig, bus=bus) as robot:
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
from luvd.bus import Bus, client_config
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
    async with Bus(client_config(viewer.zenoh)) as watch, Bus(client_config(robot.zenoh)) as fake:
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
        path = self.tmp / f"{host}-{abs(hash(code))}.py"
        path.write_text(code)
        proc = await self.net.run(
            host, sys.executable, str(path), *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
        )
        out, err = await asyncio.wait_for(proc.communicate(), timeout)
        assert proc.returncode == 0, err.decode()[-3000:]
        return json.loads(out.decode().strip().splitlines()[-1])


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
