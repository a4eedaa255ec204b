"""``luvd bench bus``: how fast pairs travel the bus, on one host and between hosts.

Three ways a pair goes from the daemon to a subscriber, each measured with
a publisher and a subscriber that are processes of their own:

- ``one_host``: the publisher is a peer listening on loopback (as the
  daemon is) and the subscriber its client; large payloads go through
  shared memory;
- ``netns_tcp``: publisher, router and subscriber on three hosts (network
  namespaces, :mod:`luvd.sim.netns`), over TCP through the router;
- ``netns_tls``: the same over mutual TLS, with the access control that
  ``luvd certs`` makes (the publisher is a daemon, the subscriber a store).

Each payload is the size of a raw pair of the simulated rig. A burst sent
flat out gives ``pairs_per_s`` (with congestion control BLOCK, as the
daemon publishes pairs); pairs sent at ``--rate`` per second give
``latency_ms_p50`` and ``_p95``, from the send time in the payload to its
arrival (one machine, one clock). Compare the three within one run.
"""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from rich.console import Console

from luvd import protocol
from luvd.bench.report import report
from luvd.bus import client_config, reaching
from luvd.config import TlsConfig, ZenohConfig, load_rig
from luvd.metrics import percentile
from luvd.runtime.tasks import terminate
from luvd.sim import netns
from luvd.sim.harness import free_port

RIG = "bench"
ROBOT = "arm1"
_STAMP = struct.Struct("<dq")  # send time (unix s), sequence number
#: Seconds a role waits for the other end and for the last pair.
WAIT_S = 60.0


def pair_bytes() -> int:
    """The size of a raw pair of the embedded simulated rig: every camera's std and UV images."""
    cfg = load_rig()
    return sum(c.width * c.height * 3 * (1 + len(c.uv_exposures)) for c in cfg.cameras.values())


# --------------------------------------------------------------------------
# The two roles, each in its own process (and host).


async def publisher(cfg: ZenohConfig, burst: int, paced: int, rate: float, size: int) -> dict[str, Any]:
    import zenoh

    token = f"luv/{RIG}/@worker/{protocol.STORE_KIND}/bench"
    body = os.urandom(size - _STAMP.size)
    async with reaching(cfg, timeout=WAIT_S) as bus:
        deadline = time.monotonic() + WAIT_S
        while not any(
            r.ok is not None
            for r in await asyncio.to_thread(lambda: list(bus.session.liveliness().get(token, timeout=0.5)))
        ):
            if time.monotonic() > deadline:
                raise TimeoutError("the subscriber never showed its token")
            await asyncio.sleep(0.1)  # retry pacing while the subscriber starts
        pub_qos = {"congestion_control": zenoh.CongestionControl.BLOCK}
        for seq in range(burst + paced):
            if seq >= burst:
                await asyncio.sleep(1.0 / rate)  # the pace of the latency phase
            data = _STAMP.pack(time.time(), seq) + body
            await bus.put(protocol.pair_key(RIG, ROBOT, seq + 1), data, **pub_qos)
    return {"sent": burst + paced}


async def subscriber(cfg: ZenohConfig, burst: int, paced: int) -> dict[str, Any]:
    async with reaching(cfg, timeout=WAIT_S) as bus:
        inbox = bus.subscribe(protocol.pairs_selector(RIG, ROBOT), capacity=8, policy="block")
        bus.liveliness_token(f"luv/{RIG}/@worker/{protocol.STORE_KIND}/bench")
        arrivals: list[tuple[float, float, int]] = []
        while len(arrivals) < burst + paced:
            message = await asyncio.wait_for(inbox.get(), WAIT_S)
            t_sent, seq = _STAMP.unpack_from(message.payload)
            arrivals.append((time.time(), t_sent, seq))
    first = [a for a in arrivals if a[2] < burst]
    window = max(a[0] for a in first) - min(a[1] for a in first)
    latencies = [1e3 * (t_recv - t_sent) for t_recv, t_sent, seq in arrivals if seq >= burst]
    return {
        "pairs_per_s": round(len(first) / window, 2),
        "latency_ms_p50": round(statistics.median(latencies), 3),
        "latency_ms_p95": percentile(latencies, 95),
        "received": len(arrivals),
    }


async def _role(argv: list[str]) -> None:
    role, cfg_json, burst, paced, rate, size = argv
    cfg = ZenohConfig.model_validate_json(cfg_json)
    if role == "pub":
        result = await publisher(cfg, int(burst), int(paced), float(rate), int(size))
    else:
        result = await subscriber(cfg, int(burst), int(paced))
    print(json.dumps(result), flush=True)


# --------------------------------------------------------------------------
# The scenarios.


async def _pair_of_roles(
    launch: Any, pub: ZenohConfig, sub: ZenohConfig, burst: int, paced: int, rate: float, size: int
) -> dict[str, Any]:
    """Run a subscriber and a publisher (``launch(role_argv)`` starts one) and return the subscriber's figures."""
    args = [str(burst), str(paced), str(rate), str(size)]
    procs = [await launch(["sub", sub.model_dump_json(), *args]), await launch(["pub", pub.model_dump_json(), *args])]
    try:
        outs = [await asyncio.wait_for(p.communicate(), 3 * WAIT_S) for p in procs]
    finally:
        for p in procs:
            await terminate(p)
    for p, (_, err) in zip(procs, outs, strict=True):
        if p.returncode != 0:
            raise RuntimeError(f"a bench process failed: {err.decode()[-2000:]}")
    figures = json.loads(outs[0][0].decode().strip().splitlines()[-1])
    figures["mb_per_s"] = round(figures["pairs_per_s"] * size / 1e6, 1)
    return figures


def _role_argv(role_args: list[str]) -> list[str]:
    return [sys.executable, "-m", "luvd.bench.bus", *role_args]


async def one_host(burst: int, paced: int, rate: float, size: int) -> dict[str, Any]:
    daemon_side = ZenohConfig(listen=[f"tcp/127.0.0.1:{free_port()}"])

    async def launch(role_args: list[str]) -> asyncio.subprocess.Process:
        return await asyncio.create_subprocess_exec(
            *_role_argv(role_args), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
        )

    return await _pair_of_roles(launch, daemon_side, client_config(daemon_side), burst, paced, rate, size)


async def across_hosts(tls: bool, burst: int, paced: int, rate: float, size: int, tmp: Path) -> dict[str, Any]:
    from luvd.bus.certs import Party, issue

    async with netns.Network(["router", "pub", "sub"], subnet=78) as net:
        router_ip = net.address("router")
        if tls:
            pki = issue(
                tmp / "pki",
                rig=RIG,
                router_hosts=[router_ip],
                parties=[Party("daemon", RIG), Party("store", "bench")],
                listen=[f"tls/{router_ip}:7447"],
            )
            config = pki.router_config

            def zenoh_of(cn: str) -> ZenohConfig:
                cert, key = pki.files[cn]
                return ZenohConfig(
                    mode="client",
                    connect=[f"tls/{router_ip}:7447"],
                    shared_memory=False,
                    tls=TlsConfig(root_ca=str(pki.ca), certificate=str(cert), private_key=str(key), mtls=True),
                )

            pub, sub = zenoh_of(f"daemon-{RIG}"), zenoh_of("store-bench")
        else:
            config = tmp / "router-tcp.json5"
            config.write_text(
                json.dumps(
                    {
                        "mode": "router",
                        "listen": {"endpoints": [f"tcp/{router_ip}:7447"]},
                        "scouting": {"multicast": {"enabled": False}},
                        "transport": {"shared_memory": {"enabled": False}},
                    }
                )
            )
            pub = sub = ZenohConfig(mode="client", connect=[f"tcp/{router_ip}:7447"], shared_memory=False)
        router = await net.run(
            "router",
            sys.executable,
            "-m",
            "luvd",
            "router",
            "--config",
            str(config),
            stdout=asyncio.subprocess.DEVNULL,
            stderr=asyncio.subprocess.DEVNULL,
        )

        async def launch(role_args: list[str]) -> asyncio.subprocess.Process:
            host = "pub" if role_args[0] == "pub" else "sub"
            return await net.run(
                host, *_role_argv(role_args), stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
            )

        try:
            return await _pair_of_roles(launch, pub, sub, burst, paced, rate, size)
        finally:
            await terminate(router)


async def run_bus_bench(*, pairs: int, rate: float, as_json: bool, out: Path) -> int:
    console = Console(stderr=True)
    size = pair_bytes()
    burst, paced = pairs, max(10, pairs // 2)
    result: dict[str, Any] = {"pair_bytes": size, "burst_pairs": burst, "paced_pairs": paced, "paced_rate": rate}
    console.print(f"one host: {burst} pairs of {size / 1e6:.1f} MB flat out, then {paced} at {rate:g}/s ...")
    result["one_host"] = await one_host(burst, paced, rate, size)
    why = netns.unavailable()
    with tempfile.TemporaryDirectory(prefix="luvd-bench-bus-") as tmp:
        for name, tls in (("netns_tcp", False), ("netns_tls", True)):
            if why is not None:
                result[name] = {"skipped": why}
                continue
            console.print(f"{name}: three hosts, through a router ...")
            result[name] = await across_hosts(tls, burst, paced, rate, size, Path(tmp))
    return report(result, out=out, as_json=as_json, figures=("one_host", "netns_tcp", "netns_tls"), console=console)


if __name__ == "__main__":
    asyncio.run(_role(sys.argv[1:]))
