"""A whole simulated rig on loopback: plugs, world, daemon, ready to use.

The demo, the benchmarks and the integration tests all need the same thing:
start simulated plugs on free ports, point a rig file at them, start the
daemon on it and wait until it really serves (its liveliness token is up and
its status says idle), then take it all down again. The daemon runs either as
a child process (the real deployment shape; killable) or as a task in this
process (quicker to start, for tests that do not kill it).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Literal

import tomli_w

from luvd import protocol
from luvd.bus import Bus, client_config, reaching
from luvd.config import LightConfig, RigConfig, load_rig, validate
from luvd.errors import LuvdError, RigUnreachable
from luvd.runtime.resource import AsyncResource
from luvd.runtime.tasks import terminate
from luvd.sim.plug import SimPlug
from luvd.sim.relay import Relay, SimulatedPlug
from luvd.sim.smart import SmartSimPlug
from luvd.sim.strip import HS300_OUTLETS, SimStrip

DaemonMode = Literal["process", "task", "none"]
PlugMode = Literal["task", "process"]
#: How the simulated lights are plugged: IOT plugs, SMART plugs, or every lamp on one IOT strip (an HS300).
PlugProtocol = Literal["iot", "smart", "strip"]
#: The account every simulated SMART plug is set up with.
SIM_ACCOUNT = ("lab@example.org", "luvd-sim-password")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def wait_for_port(host: str, port: int, *, timeout: float, procs: list[Any] = ()) -> None:  # type: ignore[assignment]
    """Wait until something accepts TCP connections on ``host:port``."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            _, writer = await asyncio.open_connection(host, port)
        except OSError:
            for proc in procs:
                if proc.returncode is not None:
                    raise LuvdError(f"a simulated plug exited with code {proc.returncode}") from None
            if time.monotonic() > deadline:
                raise LuvdError(f"nothing listens on {host}:{port} after {timeout:.0f} s") from None
            await asyncio.sleep(0.05)  # polling a port that is not up yet
            continue
        writer.close()
        await writer.wait_closed()
        return


def sim_rig_config(
    base: RigConfig | None = None, *, world_dir: Path, plugs: PlugProtocol | None = None, **overrides: Any
) -> RigConfig:
    """The embedded sim rig (or ``base``) moved to free ports and ``world_dir``.

    ``plugs`` makes every plug speak that protocol family (SMART ones with
    :data:`SIM_ACCOUNT`), or puts every light on its own socket of one
    strip; ``overrides`` are merged into the config's dict form, section by
    section (e.g. ``capture={"coalesce": False}``).
    """
    data = (base or load_rig()).model_dump(mode="json", exclude_none=True)
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    data["zenoh"]["connect"] = []
    strip = free_port()
    for outlet, light in enumerate(data["lights"].values()):
        light["host"] = "127.0.0.1"
        light["port"] = strip if plugs == "strip" else free_port()
        if plugs == "strip":
            light["outlet"] = outlet
        if plugs == "smart":
            for key in ("encryption", "login_version", "password", "password_env", "password_file"):
                light.pop(key, None)
            light |= {"protocol": "smart", "username": SIM_ACCOUNT[0], "password": SIM_ACCOUNT[1]}
        elif plugs in ("iot", "strip"):
            for key in ("login_version", "username", "password", "password_env", "password_file"):
                light.pop(key, None)
            light |= {"protocol": "iot", "encryption": "xor"}
    data["sim"]["world_dir"] = str(world_dir)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            _merge(data[key], value)
        else:
            data[key] = value
    return validate(RigConfig, data, "<sim rig>")


def _merge(into: dict[str, Any], update: dict[str, Any]) -> None:
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


def write_rig(cfg: RigConfig, path: Path) -> Path:
    path.write_text(tomli_w.dumps(cfg.model_dump(mode="json", exclude_none=True)))
    return path


class SimRig(AsyncResource):
    """Plugs, world and (optionally) a daemon for one simulated rig."""

    def __init__(
        self,
        base: RigConfig | None = None,
        *,
        daemon: DaemonMode = "process",
        plugs: PlugMode = "task",
        protocol: PlugProtocol | None = None,
        world_dir: Path | None = None,
        ready_timeout: float = 30.0,
        **overrides: Any,
    ) -> None:
        self._own_world = world_dir is None
        self.world_dir = world_dir or Path(tempfile.mkdtemp(prefix="luvd-sim-"))
        self.cfg = sim_rig_config(base, world_dir=self.world_dir, plugs=protocol, **overrides)
        self.mode = daemon
        #: ``task``: plugs in this process, for tests that inject faults;
        #: ``process``: each plug its own ``luvd sim-plug``, as real plugs are
        #: their own devices (and do not share this process's CPU).
        self.plug_mode = plugs
        self.plug_processes: list[asyncio.subprocess.Process] = []
        self.ready_timeout = ready_timeout
        self.config_path = write_rig(self.cfg, self.world_dir / "rig.toml")
        self.log_path = self.world_dir / "daemon.log"
        self.plugs: dict[str, SimulatedPlug] = {}
        self.process: asyncio.subprocess.Process | None = None
        self.daemon_obj: Any = None
        self._task: asyncio.Task[None] | None = None
        self._stop = asyncio.Event()
        self._log: Any = None

    async def open(self) -> None:
        try:
            await self.start_plugs()
            if self.mode != "none":
                await self.start_daemon()
        except BaseException:
            await self.close()
            raise

    async def start_plugs(self) -> None:
        if self.plug_mode == "process":
            await self._start_plug_processes()
            return
        for names, light in self._devices():
            physical: dict[str, Any] = {
                "alias": "strip" if light.outlet is not None else names[0],
                "world_dir": self.world_dir,
                "relay_latency_s": self.cfg.sim.latency_s(light.role),
                "led_ramp_s": self.cfg.sim.led_ramp_ms / 1000.0,
            }
            if light.protocol == "smart":
                username, password = light.username or "", light.secret() or ""
                encryption: Literal["klap", "aes"] = "aes" if light.encryption == "aes" else "klap"
                plug: SimulatedPlug = SmartSimPlug(
                    light.host, light.port, username=username, password=password, encryption=encryption, **physical
                )
            elif light.outlet is not None:
                plug = SimStrip(light.host, light.port, outlets=max(HS300_OUTLETS, len(names)), **physical)
            else:
                plug = SimPlug(light.host, light.port, **physical)
            await plug.open()
            self.plugs |= dict.fromkeys(names, plug)

    def _devices(self) -> list[tuple[list[str], LightConfig]]:
        """The plugs to simulate: the names of the lights each serves (one, or a strip's), and the first's config."""
        devices: dict[tuple[str, int], tuple[list[str], LightConfig]] = {}
        for name, light in self.cfg.lights.items():
            devices.setdefault((light.host, light.port), ([], light))[0].append(name)
        return list(devices.values())

    async def _start_plug_processes(self) -> None:
        for names, light in self._devices():
            latency = self.cfg.sim.latency_s(light.role)
            log = open(self.world_dir / f"plug-{names[0]}.log", "ab")  # noqa: SIM115, ASYNC230 - the plug's log, closed in close()
            proc = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "luvd",
                "sim-plug",
                "--host",
                light.host,
                "--port",
                str(light.port),
                "--alias",
                "strip" if light.outlet is not None else names[0],
                "--world",
                str(self.world_dir),
                "--latency-ms",
                str(latency[0] * 1e3),
                str(latency[1] * 1e3),
                "--ramp-ms",
                str(self.cfg.sim.led_ramp_ms),
                *(("--model", "HS300") if light.outlet is not None else ()),
                *(
                    (
                        *("--protocol", "smart", "--encryption", light.encryption),
                        *("--username", light.username or "", "--password", light.secret() or ""),
                    )
                    if light.protocol == "smart"
                    else ()
                ),
                stdout=log,
                stderr=asyncio.subprocess.STDOUT,
            )
            log.close()
            self.plug_processes.append(proc)
        for _, light in self._devices():
            await wait_for_port(light.host, light.port, timeout=self.ready_timeout, procs=self.plug_processes)

    def uv_lamp_output(self) -> float:
        """What the UV lamps emit right now, from their lamp files (0 = dark)."""
        from luvd.sim.world import LampReader, light_lamp

        now = time.monotonic()
        lamps = [LampReader(light_lamp(self.world_dir, light)) for light in self.cfg.lights_with_role("uv").values()]
        return max(lamp.state().output_at(now) for lamp in lamps)

    async def status(self, timeout: float = 5.0) -> protocol.Status:
        """The daemon's next status message."""
        async with reaching(client_config(self.cfg.zenoh), timeout=timeout) as bus:
            inbox = bus.subscribe(protocol.status_key(self.cfg.rig), capacity=1)
            try:
                sample = await asyncio.wait_for(inbox.get(), timeout)
            except TimeoutError:
                raise LuvdError(f"no status from the daemon within {timeout:.0f} s") from None
            return protocol.Status.decode(sample.payload.to_bytes())

    def relay(self, role: str) -> Relay:
        """The relay switching the (first) lamps of a role: a plug's, or its socket's on a strip."""
        name, light = next((n, light) for n, light in self.cfg.lights.items() if light.role == role)
        plug = self.plugs[name]
        if light.outlet is None:
            return plug.relay
        return next(relay for i, relay in enumerate(plug.relays) if light.outlet in (i, relay.alias))

    def plug(self, role: str) -> SimulatedPlug:
        """The (first) plug with a role."""
        for name, light in self.cfg.lights.items():
            if light.role == role:
                return self.plugs[name]
        raise KeyError(role)

    async def start_daemon(self) -> None:
        if self.mode == "process":
            self._log = open(self.log_path, "ab")  # noqa: SIM115, ASYNC230 - the daemon's log, closed in close()
            self.process = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "luvd",
                "serve",
                "--config",
                str(self.config_path),
                stdout=self._log,
                stderr=asyncio.subprocess.STDOUT,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
        else:
            from luvd.capture.daemon import Daemon

            self._stop = asyncio.Event()
            self.daemon_obj = Daemon(self.cfg)
            self._task = asyncio.create_task(self.daemon_obj.run(self._stop), name="daemon")
        await self.wait_ready()

    async def wait_ready(self, state: str = "idle") -> protocol.Status:
        """Wait until the daemon publishes a status with ``state``."""
        deadline = time.monotonic() + self.ready_timeout
        while True:  # the daemon may not listen yet: keep dialling while it lives
            self._check_alive()
            try:
                async with reaching(client_config(self.cfg.zenoh), timeout=1.0) as bus:
                    return await self._status_with(bus, state, deadline)
            except RigUnreachable:
                if time.monotonic() > deadline:
                    raise LuvdError(f"the simulated rig's daemon never listened; log:\n{self.log_tail()}") from None

    async def _status_with(self, bus: Bus, state: str, deadline: float) -> protocol.Status:
        inbox = bus.subscribe(protocol.status_key(self.cfg.rig), capacity=4)
        while True:
            self._check_alive()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LuvdError(f"the simulated rig's daemon did not become {state!r}; log:\n{self.log_tail()}")
            try:
                sample = await asyncio.wait_for(inbox.get(), min(remaining, 0.5))
            except TimeoutError:
                continue
            status = protocol.Status.decode(sample.payload.to_bytes())
            if status.state == state:
                return status

    def _check_alive(self) -> None:
        if self.process is not None and self.process.returncode is not None:
            raise LuvdError(f"the daemon exited with code {self.process.returncode}; log:\n{self.log_tail()}")
        if self._task is not None and self._task.done():
            exc = self._task.exception() if not self._task.cancelled() else None
            raise LuvdError(f"the daemon task ended: {exc!r}")

    def log_tail(self, lines: int = 40) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no log)"

    async def stop_daemon(self, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int | None:
        """Stop the daemon with ``sig`` (process mode) and return its exit code."""
        if self.process is not None:
            proc, self.process = self.process, None
            if proc.returncode is None:
                proc.send_signal(sig)
                try:
                    await asyncio.wait_for(proc.wait(), timeout)
                except TimeoutError:
                    proc.kill()
                    await proc.wait()
            if self._log is not None:
                self._log.close()
                self._log = None
            return proc.returncode
        if self._task is not None:
            task, self._task = self._task, None
            self._stop.set()
            try:
                await asyncio.wait_for(task, timeout)
            finally:
                self.daemon_obj = None
        return None

    async def close(self) -> None:
        with contextlib.suppress(Exception):
            await self.stop_daemon()
        for plug in {id(plug): plug for plug in self.plugs.values()}.values():
            with contextlib.suppress(Exception):
                await plug.close()
        self.plugs.clear()
        for proc in self.plug_processes:
            await terminate(proc, 5.0)
        self.plug_processes.clear()
        if self._own_world and not os.environ.get("LUVD_KEEP_WORLD"):
            shutil.rmtree(self.world_dir, ignore_errors=True)
