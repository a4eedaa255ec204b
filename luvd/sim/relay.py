"""The physical side of a simulated plug, whatever protocol its network side speaks.

A relay answers at once but its contacts close tens of milliseconds later;
a countdown rule belongs to the plug, not to a connection, and switches the
relay when its time is up even if whoever armed it has died. The lamp behind
the relay is published through :mod:`luvd.sim.world`, so a simulated camera
in another process sees the light whatever state the network side is in.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
import time
from abc import abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, TypeAlias

from luvd.runtime.resource import AsyncResource
from luvd.sim.listen import answer_datagrams
from luvd.sim.world import LampWriter, default_world_dir, lamp_file

log = logging.getLogger(__name__)

#: How a plug's network side misbehaves: it refuses connections, swallows
#: requests, answers garbage, hangs up, or acknowledges writes without acting.
FaultMode: TypeAlias = Literal["refuse", "freeze", "garbage", "drop", "ignore"] | None
FAULT_MODES: frozenset[FaultMode] = frozenset({None, "refuse", "freeze", "garbage", "drop", "ignore"})


@dataclass(frozen=True, slots=True)
class CountdownRule:
    """A countdown rule as the plug holds it; ``remain_s`` is 0 unless armed."""

    id: str
    name: str
    enabled: bool
    delay_s: float
    turn_on: bool
    remain_s: float


@dataclass
class Countdown:
    """One rule: after ``delay`` seconds switch the relay to ``turn_on``, once, then stay disabled."""

    id: str
    name: str
    enabled: bool
    delay: float
    turn_on: bool
    deadline: float | None = None
    timer: asyncio.TimerHandle | None = None

    def remain(self, now: float) -> float:
        if self.deadline is None:
            return 0
        left = max(0.0, self.deadline - now)
        # Firmware counts whole seconds; keep fractions only for fractional delays.
        return math.ceil(left) if isinstance(self.delay, int) else round(left, 3)

    def disarm(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
        self.timer = None
        self.deadline = None


class Relay:
    """The relay, its lamp and its countdown rules; the protocol front ends only word them."""

    def __init__(self, alias: str, latency_s: tuple[float, float], ramp_s: float, rng: random.Random) -> None:
        lo, hi = latency_s
        if not 0 <= lo <= hi:
            raise ValueError(f"relay_latency_s must be 0 <= low <= high, got {latency_s!r}")
        if ramp_s < 0:
            raise ValueError(f"led_ramp_s must be >= 0, got {ramp_s!r}")
        self.alias = alias
        self._latency = (float(lo), float(hi))
        self._ramp_s = ramp_s
        self._rng = rng
        self.on = False
        #: Relay changes commanded so far (a toggle counter for benchmarks).
        self.flips = 0
        self.on_since: float | None = None
        self.rules: dict[str, Countdown] = {}
        self._lamps: list[LampWriter] = []

    def sibling(self, alias: str) -> Relay:
        """Another relay of the same make, as the sockets of one strip are."""
        return Relay(alias, self._latency, self._ramp_s, self._rng)

    def attach(self, *lamp_paths: Path) -> None:
        """Start publishing the lamp, dark, in each file (a strip's socket is found by its index and its name)."""
        self._lamps = [LampWriter(path, self._ramp_s) for path in lamp_paths]
        self._record(time.monotonic(), False)

    def _record(self, t: float, on: bool) -> None:
        for lamp in self._lamps:
            lamp.record(t, on)

    @property
    def on_time_s(self) -> int:
        return int(time.monotonic() - self.on_since) if self.on and self.on_since is not None else 0

    @property
    def counting(self) -> bool:
        """Whether a rule is armed."""
        return any(rule.deadline is not None for rule in self.rules.values())

    def snapshot(self) -> tuple[CountdownRule, ...]:
        """The rules, fired (disabled) ones included."""
        now = time.monotonic()
        return tuple(
            CountdownRule(r.id, r.name, r.enabled, float(r.delay), r.turn_on, float(r.remain(now)))
            for r in self.rules.values()
        )

    def new_rule_id(self) -> str:
        return f"{self._rng.getrandbits(128):032X}"

    def arm(self, rule: Countdown) -> None:
        """(Re)start a rule's timer from now; a timer, not a task, so nothing to leak."""
        rule.disarm()
        if rule.enabled:
            rule.deadline = time.monotonic() + rule.delay
            rule.timer = asyncio.get_running_loop().call_later(rule.delay, self._fire, rule.id)

    def clear_rules(self) -> None:
        for rule in self.rules.values():
            rule.disarm()
        self.rules.clear()

    def switch(self, on: bool) -> None:
        """The relay reports the new state at once; the contacts follow later."""
        now = time.monotonic()
        if on and not self.on:
            self.on_since = now
        if on != self.on:
            self.flips += 1
        self.on = on
        assert self._lamps, "attach() the lamp first"
        self._record(now + self._rng.uniform(*self._latency), on)

    def power_cut(self) -> None:
        """Power goes: rules vanish, no relay latency, the lamp is dark from now on."""
        self.clear_rules()
        self.on = False
        self.on_since = None
        self._record(time.monotonic(), False)

    def _fire(self, rule_id: str) -> None:
        rule = self.rules.get(rule_id)
        if rule is None:
            return
        # Like firmware: the rule stays, disabled, until someone deletes it.
        rule.disarm()
        rule.enabled = False
        log.info("sim plug %s: countdown %r fired, relay %s", self.alias, rule.name, "on" if rule.turn_on else "off")
        self.switch(rule.turn_on)


class SimulatedPlug(AsyncResource):
    """What every simulated plug is, whatever protocol its network side speaks: a host, a port and a relay."""

    #: The device it answers as.
    model: str

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        alias: str = "luvd-sim",
        world_dir: Path | None = None,
        relay_latency_s: tuple[float, float] = (0.040, 0.080),
        led_ramp_s: float = 0.010,
        rng_seed: int | None = None,
        discoverable: bool = False,
    ) -> None:
        self._rng = random.Random(rng_seed)
        #: Whether it answers python-kasa's discovery (UDP, on a port fixed per protocol, so one such plug a host).
        self.discoverable = discoverable
        self._discovery: asyncio.DatagramTransport | None = None
        self.relay = Relay(alias, relay_latency_s, led_ramp_s, self._rng)
        self.host, self.alias = host, alias
        self._port = port
        self._world_dir = world_dir
        self._fault: FaultMode = None

    @property
    def port(self) -> int:
        """The TCP port; with ``port=0`` known only once started."""
        if self._port == 0:
            raise RuntimeError(f"{type(self).__name__} was asked for a free port and has not started yet")
        return self._port

    @property
    def relay_on(self) -> bool:
        """The commanded relay state, as the plug reports it."""
        return self.relay.on

    @property
    def flips(self) -> int:
        """Relay changes commanded so far (a toggle counter for benchmarks)."""
        return self.relay.flips

    @property
    def countdown_rules(self) -> tuple[CountdownRule, ...]:
        """A snapshot of the rules, fired (disabled) ones included."""
        return self.relay.snapshot()

    async def serve_forever(self) -> None:
        """Serve until cancelled, for ``luvd sim-plug``."""
        async with self:
            log.info("sim plug %s (%s) listening on %s:%d", self.alias, self.model, self.host, self.port)
            await asyncio.get_running_loop().create_future()

    @property
    def relays(self) -> tuple[Relay, ...]:
        """Every relay behind this network side: one, or a strip's sockets."""
        return (self.relay,)

    @property
    def world_dir(self) -> Path:
        return self._world_dir if self._world_dir is not None else default_world_dir()

    @property
    def lamp_path(self) -> Path:
        """The world file this plug's lamp is published in."""
        return lamp_file(self.world_dir, self.host, self.port)

    def _attach_lamps(self) -> None:
        self.relay.attach(self.lamp_path)

    def _power_cut(self) -> None:
        for relay in self.relays:
            relay.power_cut()

    @property
    def fault(self) -> FaultMode:
        """The current fault mode; None when the plug behaves."""
        return self._fault

    def set_fault(self, mode: FaultMode) -> None:
        """Change how the network side misbehaves, effective immediately.

        Synchronous on purpose: from the moment it returns a "refuse" port
        refuses and a cleared port accepts (into the kernel backlog, served
        as soon as the loop runs), so tests need no settling time. The fault
        is the test's knob, not the plug's state: it survives a restart.
        """
        if mode not in FAULT_MODES:
            raise ValueError(f"unknown fault mode {mode!r}; expected one of {sorted(map(str, FAULT_MODES))}")
        previous = self._fault
        self._refault(previous, mode)
        self._fault = mode
        if previous != mode:
            log.info("sim plug %s: fault %s -> %s", self.alias, previous, mode)

    async def _listen_for_discovery(self, port: int) -> None:
        if self.discoverable:
            self._discovery = await answer_datagrams(self.host, port, self._discovery_answer)

    def _stop_discovery(self) -> None:
        transport, self._discovery = self._discovery, None
        if transport is not None:
            transport.close()

    def _discovery_answer(self, data: bytes) -> bytes | None:
        """The answer to one discovery datagram; ``None`` for silence (a faulty network side says nothing)."""
        return None if self._fault in ("refuse", "freeze", "drop") else self._discovered(data)

    @abstractmethod
    def _discovered(self, data: bytes) -> bytes | None:
        """What this plug answers python-kasa's discovery with."""

    @abstractmethod
    def _refault(self, previous: FaultMode, mode: FaultMode) -> None:
        """Make the network side follow a new fault mode (listen again, hang up, ...)."""

    @abstractmethod
    async def restart(self) -> None:
        """A power cycle: connections drop, rules vanish, the relay comes back off."""
