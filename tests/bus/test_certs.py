"""``luvd certs``: the files it makes, and a rig whose router enforces them, over mutual TLS on loopback.

The multi-host version of the access checks, each party on its own
network namespace, is tests/deploy/test_netns.py; here everything shares
loopback, which is enough to show what the router lets through.
"""

from __future__ import annotations

import asyncio
import json
import signal
import stat
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest
from cryptography import x509
from cryptography.x509.oid import NameOID
from luvd_clients.robot import RigClient

from luvd import protocol
from luvd.bus import Bus
from luvd.bus.certs import CertsError, Issued, Party, access_control, issue
from luvd.bus.router import load_router_config
from luvd.config import ZenohConfig, load_rig
from luvd.errors import RigUnreachable
from luvd.sim.harness import SimRig, free_port, wait_for_port, write_rig
from tests.support import HANG_S

REPO = Path(__file__).resolve().parents[2]
PARTIES = [
    Party("daemon", "sim"),
    Party("robot", "arm1"),
    Party("robot", "arm2"),
    Party("viewer", "v1"),
    Party("labeller", "lab1"),
    Party("store", "st"),
]


def test_issue_writes_a_ca_a_certificate_per_party_and_the_router_config(tmp_path: Path) -> None:
    done = issue(tmp_path, rig="sim", router_hosts=["10.77.0.1", "router.lab"], parties=PARTIES)
    assert done.new_ca and set(done.files) == {
        "router-sim",
        "daemon-sim",
        "robot-arm1",
        "robot-arm2",
        "viewer-v1",
        "labeller-lab1",
        "store-st",
    }
    for cn, (cert_path, key_path) in done.files.items():
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn
        assert stat.S_IMODE(key_path.stat().st_mode) == 0o600
    router = x509.load_pem_x509_certificate(done.files["router-sim"][0].read_bytes())
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in names.get_values_for_type(x509.IPAddress)] == ["10.77.0.1"]
    assert names.get_values_for_type(x509.DNSName) == ["router.lab"]
    assert stat.S_IMODE((tmp_path / "ca.key").stat().st_mode) == 0o600
    config = load_router_config(done.router_config)  # Zenoh itself accepts it
    assert config.get_json("access_control/enabled") == "true"
    assert config.get_json("listen/endpoints") == '["tls/10.77.0.1:7447"]'
    assert config.get_json("transport/link/tls/enable_mtls") == "true"
    # A second run keeps the CA: certificates made before stay valid.
    ca_before = (tmp_path / "ca.pem").read_bytes()
    again = issue(tmp_path, rig="sim", router_hosts=["10.77.0.1"], parties=[Party("robot", "arm2")])
    assert not again.new_ca and (tmp_path / "ca.pem").read_bytes() == ca_before


def test_access_control_denies_by_default_and_has_a_policy_per_party() -> None:
    acl = access_control("sim", PARTIES)
    assert acl["default_permission"] == "deny"
    assert [p["subjects"] for p in acl["policies"]] == [[p.cn] for p in PARTIES]
    robot = next(r for r in acl["rules"] if r["id"] == "robot-arm1-own")
    assert robot["key_exprs"] == ["luv/sim/pair/arm1/*", "luv/sim/label/arm1/*", "luv/sim/status"]
    assert not any(
        r["id"].startswith("viewer-v1")
        and "ingress" in r["flows"]
        and "put" in r["messages"]
        and r["key_exprs"] != ["luv/sim/@worker/viewer/v1"]
        for r in acl["rules"]
    )


@pytest.mark.parametrize(("role", "name", "fragment"), [("pilot", "x", "unknown role"), ("robot", "a b", "robot")])
def test_a_bad_party_is_refused(role: str, name: str, fragment: str) -> None:
    with pytest.raises(CertsError, match=fragment):
        Party(role, name)


def test_half_a_ca_is_refused_rather_than_replaced(tmp_path: Path) -> None:
    issue(tmp_path, rig="sim", router_hosts=["127.0.0.1"], parties=PARTIES[:1])
    (tmp_path / "ca.key").unlink()
    with pytest.raises(CertsError, match="not its key"):
        issue(tmp_path, rig="sim", router_hosts=["127.0.0.1"], parties=PARTIES[:1])


def test_the_router_address_is_required(tmp_path: Path) -> None:
    with pytest.raises(CertsError, match="--router-host"):
        issue(tmp_path, rig="sim", router_hosts=[], parties=PARTIES)


def not_after(path: Path) -> Any:
    return x509.load_pem_x509_certificate(path.read_bytes()).not_valid_after_utc


@pytest.mark.parametrize(
    ("changes", "fragment"),
    [
        ({"rig": "a/b"}, "--rig"),
        ({"parties": [Party("robot", "arm1"), Party("robot", "arm1")]}, "robot-arm1 named more than once"),
        ({"days": 0}, "at least 1"),
        ({"days": 4000}, "must outlive"),
        ({"listen": ["tcp/0.0.0.0:7447"]}, "TLS only"),
    ],
)
def test_every_argument_is_checked_before_a_file_is_written(
    tmp_path: Path, changes: dict[str, Any], fragment: str
) -> None:
    args: dict[str, Any] = {"rig": "sim", "router_hosts": ["127.0.0.1"], "parties": PARTIES[:2]} | changes
    with pytest.raises(CertsError, match=fragment):
        issue(tmp_path / "pki", **args)
    assert not (tmp_path / "pki").exists()


def test_the_ca_outlives_every_leaf_and_a_kept_ca_caps_the_leaves_it_signs(tmp_path: Path) -> None:
    done = issue(tmp_path, rig="sim", router_hosts=["127.0.0.1"], parties=PARTIES[:2], days=2000)
    ca_end = not_after(done.ca)
    assert all(not_after(cert) < ca_end for cert, _ in done.files.values()) and not done.capped
    assert (ca_end - not_after(done.files["robot-arm1"][0])).days >= 3650 - 2000 - 1
    # A CA near its end: leaves made with it end with it, and the run says so.
    short = issue(tmp_path / "short", rig="sim", router_hosts=["127.0.0.1"], parties=PARTIES[:1], days=5, ca_days=20)
    again = issue(tmp_path / "short", rig="sim", router_hosts=["127.0.0.1"], parties=PARTIES[:2], days=825)
    assert again.capped and not again.new_ca
    assert {not_after(cert) for cert, _ in again.files.values()} == {not_after(short.ca)}


# -- a rig behind the router, on loopback -------------------------------------------


def zenoh_of(done: Issued, cn: str, port: int) -> dict[str, Any]:
    cert, key = done.files[cn]
    return {
        "mode": "client",
        "listen": [],
        "connect": [f"tls/127.0.0.1:{port}"],
        "tls": {"root_ca": str(done.ca), "certificate": str(cert), "private_key": str(key), "mtls": True},
    }


@asynccontextmanager
async def secured(tmp_path: Path, *, daemon: bool = True) -> AsyncIterator[tuple[SimRig | None, Issued, int]]:
    """A router with the certificates' access control, and (``daemon``) the daemon behind it as daemon-sim."""
    port = free_port()
    done = issue(
        tmp_path / "pki", rig="sim", router_hosts=["127.0.0.1"], parties=PARTIES, listen=[f"tls/127.0.0.1:{port}"]
    )
    router = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd",
        "router",
        "--config",
        str(done.router_config),
        stdout=(log := (tmp_path / "router.log").open("wb")),  # Zenoh's own log goes to stdout
        stderr=log,
    )
    try:
        await wait_for_port("127.0.0.1", port, timeout=HANG_S, procs=[router])
        if not daemon:
            yield None, done, port
            return
        async with SimRig(daemon="process", zenoh=zenoh_of(done, "daemon-sim", port)) as rig:
            yield rig, done, port
    finally:
        router.send_signal(signal.SIGTERM)
        await asyncio.wait_for(router.wait(), HANG_S)


async def drain(inbox: Any, quiet_s: float = 2.0) -> list[str]:
    """The keys of everything that arrives until nothing has for ``quiet_s``: a check that something did *not*."""
    keys = []
    while True:
        try:
            keys.append((await asyncio.wait_for(inbox.get(), quiet_s)).key_expr)
        except TimeoutError:
            return keys


@pytest.mark.slow
async def test_the_router_lets_each_certificate_do_its_role_and_nothing_else(tmp_path: Path) -> None:
    async with secured(tmp_path) as (rig, done, port):
        assert rig is not None
        # The labeller runs on its own rig file: its own certificate.
        lab_rig = write_rig(
            rig.cfg.model_copy(update={"zenoh": ZenohConfig(**zenoh_of(done, "labeller-lab1", port))}),
            tmp_path / "labeller.toml",
        )
        async with (
            Bus(ZenohConfig(**zenoh_of(done, "viewer-v1", port))) as viewer,
            Bus(ZenohConfig(**zenoh_of(done, "robot-arm1", port))) as arm,
            Bus(ZenohConfig(**zenoh_of(done, "robot-arm2", port))) as other,
            RigClient("sim", bus=arm) as robot,
        ):
            pairs = viewer.subscribe(protocol.pairs_selector("sim"), capacity=16, policy="block")
            # arm2 asks for every robot's pairs (arm1's fake below comes from another session:
            # a session's own puts reach its own subscribers without passing the router).
            own = other.subscribe(protocol.pairs_selector("sim"), capacity=16, policy="block")
            labels = viewer.subscribe(protocol.labels_selector("sim"), capacity=16, policy="block")
            proc = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "luvd",
                "label",
                "--config",
                str(lab_rig),
                "--name",
                "lab1",
                stdout=asyncio.subprocess.DEVNULL,
                stderr=asyncio.subprocess.DEVNULL,
            )
            try:
                await robot.wait_for_daemon(timeout=HANG_S)
                deadline = time.monotonic() + 30.0  # the labeller's start-up: imports, then its subscriptions
                while not any(
                    r.ok is not None
                    for r in await asyncio.to_thread(
                        lambda: list(viewer.session.liveliness().get("luv/sim/@worker/labeller/lab1", timeout=0.5))
                    )
                ):
                    assert proc.returncode is None, "the labeller exited"
                    assert time.monotonic() < deadline, "the labeller never joined"
                    await asyncio.sleep(0.2)  # retry pacing: its token shows once it has subscribed
                # An authorised capture over TLS, and the robot's pair reaches a reader.
                result = await robot.capture("arm1")
                # A robot's certificate cannot publish a pair: subscribers get nothing.
                await arm.put(protocol.pair_key("sim", "arm1", result.reply.seq + 1000), b"a fake pair")
                # Another robot's pair reaches the viewer; each robot gets only its own.
                theirs = await RigClient("sim", bus=other).capture("arm2")
                got = await drain(pairs)
                assert got == [result.key, theirs.key], got
                assert await drain(own, quiet_s=0.5) == [theirs.key]
                # The labeller on its own certificate labels the pair.
                label = protocol.LabelMessage.decode((await asyncio.wait_for(labels.get(), HANG_S)).payload.to_bytes())
                assert (label.pair_id, label.worker) == (result.pair_id, "lab1")
                # The retention windows answer the store (a cache replies on the sample's own
                # key), and no robot: arm2 gets nothing of arm1's.
                async with Bus(ZenohConfig(**zenoh_of(done, "store-st", port))) as store:
                    kept = await store.fetch_retained(protocol.pairs_selector("sim"), timeout=3.0)
                    assert result.key in {m.key_expr for m in kept}
                    kept_labels = await store.fetch_retained(protocol.labels_selector("sim"), timeout=3.0)
                    assert protocol.label_key("sim", "arm1", result.reply.seq) in {m.key_expr for m in kept_labels}
                stolen = await other.fetch_retained(protocol.pairs_selector("sim", "arm1"), timeout=3.0)
                assert stolen == [], [m.key_expr for m in stolen]
                # A viewer's certificate cannot ask for a capture: no answer comes.
                with pytest.raises(RigUnreachable):
                    await RigClient("sim", bus=viewer).capture("v1", timeout=3.0)
            finally:
                proc.terminate()
                await proc.wait()
        # Without a certificate the router does not let a session in.
        with pytest.raises(RigUnreachable):
            async with Bus(
                ZenohConfig(
                    mode="client",
                    connect=[f"tls/127.0.0.1:{port}"],
                    connect_timeout_ms=2000,
                    tls={"root_ca": str(done.ca)},
                )
            ):
                pass


def _body(path: Path) -> Any:
    return json.loads("\n".join(line for line in path.read_text().splitlines() if not line.startswith("//")))


def test_the_shipped_router_tls_config_is_what_luvd_certs_makes_for_the_command_in_its_header(tmp_path: Path) -> None:
    shipped = REPO / "deploy" / "zenoh" / "router-tls.json5"
    command = shipped.read_text().splitlines()[1].removeprefix("//").split()
    assert command[:4] == ["luvd", "certs", "--out", "DIR"]
    out = subprocess.run(
        [sys.executable, "-m", "luvd", "certs", "--out", str(tmp_path), *command[4:]],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert "made the CA" in out.stdout and "robot-arm1" in out.stdout
    assert _body(tmp_path / "router.json5") == _body(shipped)
    assert load_router_config(shipped).get_json("scouting/multicast/enabled") == "false"


def unreachable_rig(tmp_path: Path, done: Issued, cn: str, port: int) -> Path:
    """A party's rig file dialling ``port`` over TLS as ``cn`` and, as multi-host rig files do, waiting forever."""
    zenoh = ZenohConfig(**zenoh_of(done, cn, port), connect_timeout_ms=-1)
    return write_rig(load_rig().model_copy(update={"zenoh": zenoh}), tmp_path / f"{cn}.toml")


async def test_a_client_the_router_refuses_fails_within_its_timeout_with_the_reason(tmp_path: Path) -> None:
    async with secured(tmp_path, daemon=False) as (_, _, port):
        # A certificate from another CA, and a port where nothing listens.
        stranger = issue(tmp_path / "other", rig="sim", router_hosts=["127.0.0.1"], parties=[Party("robot", "arm1")])
        for rig in (
            unreachable_rig(tmp_path, stranger, "robot-arm1", port),
            unreachable_rig(tmp_path / "other", stranger, "robot-arm1", free_port()),
        ):
            t0 = time.monotonic()
            out = await asyncio.wait_for(
                asyncio.to_thread(
                    subprocess.run,
                    [
                        sys.executable,
                        "-m",
                        "luvd",
                        "capture",
                        "--config",
                        str(rig),
                        "--robot",
                        "arm1",
                        "--timeout",
                        "3",
                    ],
                    capture_output=True,
                    text=True,
                    check=False,
                ),
                30.0,
            )
            assert out.returncode == 1, out.stderr[-2000:]
            assert "RIG_UNREACHABLE" in out.stderr and "For TLS" in out.stderr, out.stderr[-2000:]
            assert time.monotonic() - t0 < 3.0 + 5.0  # the timeout, and a process start
        # The router says it refused the stranger's handshake.
        refused = [line for line in (tmp_path / "router.log").read_text().splitlines() if "zenoh_link_tls" in line]
        assert refused and all("WARN" in line and "\x1b" not in line for line in refused), refused


#: Each long-running process, as the role whose certificate it holds.
WAITERS = {
    "store-st": ["store", "--name", "st", "--out", "{tmp}/ds"],
    "viewer-v1": ["view", "--name", "v1", "--port", "0"],
    "labeller-lab1": ["label", "--name", "lab1"],
    "daemon-sim": ["serve"],
}


async def waiting_for_the_router(tmp_path: Path, done: Issued, cn: str) -> asyncio.subprocess.Process:
    """``cn``'s process on a rig whose router is down, once it says it is waiting for it."""
    command = [a.replace("{tmp}", str(tmp_path)) for a in WAITERS[cn]]
    rig = unreachable_rig(tmp_path, done, cn, free_port())
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd",
        command[0],
        "--config",
        str(rig),
        *command[1:],
        stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.PIPE,
    )
    assert proc.stderr is not None
    seen: list[str] = []
    try:
        async with asyncio.timeout(60.0):
            while not any("nothing answers at tls/" in line for line in seen):
                line = (await proc.stderr.readline()).decode()
                assert line, f"{cn} exited before waiting for the router: {seen[-5:]}"
                seen.append(line)
    except BaseException:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        raise
    return proc


async def test_every_process_waiting_for_an_unreachable_router_stops_on_sigterm(tmp_path: Path) -> None:
    done = issue(tmp_path / "pki", rig="sim", router_hosts=["127.0.0.1"], parties=PARTIES)
    procs = await asyncio.gather(*(waiting_for_the_router(tmp_path, done, cn) for cn in WAITERS))
    try:
        for proc in procs:
            proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        await asyncio.wait_for(asyncio.gather(*(proc.wait() for proc in procs)), 15.0)
        assert time.monotonic() - t0 <= 10.0
    finally:
        for proc in procs:  # one that ignored the signal must not outlive the test
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
