"""A Kasa smart plug on loopback, speaking the legacy IOT protocol.

luvd's UV safety rests on what a real plug does, not on what python-kasa
promises: the relay answers at once but its contacts close tens of
milliseconds later, a countdown rule turns the UV off even after the daemon
that armed it has died, and a plug on a lab network sometimes refuses, hangs,
babbles or lies. This simulator reproduces exactly those behaviours so the
daemon can be tested against them over real TCP with the real client
library.

The relay, its lamp and its countdown rules are :mod:`luvd.sim.relay`'s;
this module is the IOT network side in front of them.

Wire format (what python-kasa's ``XorTransport`` speaks): each message is a
4-byte big-endian length, then that many bytes of JSON encrypted with the XOR
autokey cipher whose first key is 171.
"""

from __future__ import annotations

import asyncio
import functools
import json
import logging
import math
import socket
import struct
import time
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any, TypeAlias

from luvd.sim.listen import bind, identity
from luvd.sim.relay import Countdown, FaultMode, Relay, SimulatedPlug

log = logging.getLogger(__name__)

#: The port real IOT plugs listen on.
DEFAULT_PORT = 9999

#: Error codes as IOT firmware reports them.
ERR_MODULE = -1  # "module not support"
ERR_METHOD = -2  # "member not support"
ERR_ARG = -3  # "invalid argument"
ERR_TABLE_FULL = -10  # a plug keeps one countdown rule
ERR_NO_ENTRY = -14  # no rule with that id

#: Real plugs choke on requests of a few KiB; anything far larger is not a
#: Kasa client, and reading it whole would let one peer pin our memory.
MAX_REQUEST_BYTES = 64 * 1024

_HEADER = struct.Struct(">I")
_FIRST_KEY = 171
#: IOT firmware timezone index 38 is "UCT": the simulator reports UTC
#: because it has no timezone setting and UTC is never ambiguous.
_TZ_INDEX_UTC = 38


def xor_encrypt(plain: bytes) -> bytes:
    """Autokey XOR: each ciphertext byte is the key for the next one."""
    out = bytearray(len(plain))
    key = _FIRST_KEY
    for i, byte in enumerate(plain):
        key ^= byte
        out[i] = key
    return bytes(out)


def xor_decrypt(cipher: bytes) -> bytes:
    """Inverse of :func:`xor_encrypt`."""
    out = bytearray(len(cipher))
    key = _FIRST_KEY
    for i, byte in enumerate(cipher):
        out[i] = key ^ byte
        key = byte
    return bytes(out)


def encode_frame(message: dict[str, Any]) -> bytes:
    """One message as it travels on the wire, length prefix included."""
    payload = json.dumps(message, separators=(",", ":")).encode()
    return _HEADER.pack(len(payload)) + xor_encrypt(payload)


class _DeviceError(Exception):
    """A method failed the way firmware reports it: an err_code in the reply."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


class _Malformed(Exception):
    """Input no Kasa client would send; the plug hangs up on it."""


#: A method of the plug: the relay it acts on (a strip's socket) and its arguments, to its answer.
Handler: TypeAlias = Callable[[Relay, dict[str, Any]], dict[str, Any]]

#: Methods that act on one socket of a strip, each socket its ``context`` names.
_PER_SOCKET = frozenset(
    {
        ("system", "set_relay_state"),
        ("count_down", "get_rules"),
        ("count_down", "add_rule"),
        ("count_down", "edit_rule"),
        ("count_down", "delete_rule"),
        ("count_down", "delete_all_rules"),
        ("emeter", "get_realtime"),
    }
)
#: Methods that change the plug; a plug in "ignore" mode acknowledges them
#: without acting, the failure a client only notices by reading state back.
_WRITES = frozenset(
    {
        ("system", "set_relay_state"),
        ("system", "set_led_off"),
        ("system", "set_dev_alias"),
        ("count_down", "add_rule"),
        ("count_down", "edit_rule"),
        ("count_down", "delete_rule"),
        ("count_down", "delete_all_rules"),
    }
)


class SimPlug(SimulatedPlug):
    """One simulated plug: relay, countdown rules, lamp, faults.

    Rules and the lamp belong to the plug, not to a connection, so they keep
    going while clients come and go, and while the network side is faulty.
    """

    model = "HS103"

    def __init__(self, host: str = "127.0.0.1", port: int = 0, **physical: Any) -> None:
        """``physical``: the relay and lamp, as :class:`~luvd.sim.relay.SimulatedPlug` takes them."""
        super().__init__(host, port, **physical)
        self._led_off = 0
        self._identity: dict[str, str] = {}

        self._started = False
        self._server: asyncio.Server | None = None
        self._starting: set[asyncio.Task[None]] = set()
        #: Bumped whenever the listener goes away, so a connection accepted
        #: just before that hangs up instead of outliving it.
        self._generation = 0
        self._connections: dict[asyncio.Task[Any], asyncio.StreamWriter] = {}

        self._modules: dict[str, dict[str, Handler]] = {
            "system": {
                "get_sysinfo": self._get_sysinfo,
                "set_relay_state": self._set_relay_state,
                "set_led_off": self._set_led_off,
                "set_dev_alias": self._set_dev_alias,
            },
            "time": {
                "get_time": self._get_time,
                "get_timezone": self._get_timezone,
            },
            "count_down": {
                "get_rules": self._get_rules,
                "add_rule": self._add_rule,
                "edit_rule": self._edit_rule,
                "delete_rule": self._delete_rule,
                "delete_all_rules": self._delete_all_rules,
            },
        }

    # -- public state -------------------------------------------------------

    @property
    def connection_count(self) -> int:
        """Open client connections; lets tests see that a hang-up happened."""
        return len(self._connections)

    # -- lifecycle ----------------------------------------------------------

    async def start(self) -> None:
        if self._started:
            raise RuntimeError("SimPlug already started")
        self._listen()  # binds now, so a free port is known from here on
        try:
            # Before the first await: no request may find the plug half-built.
            self._identity = _identity(self.host, self.port)
            self._attach_lamps()
            await self._await_starting()
            await self._listen_for_discovery(self.port)  # IOT discovery goes to the plug's own port, over UDP
        except BaseException:
            self._unlisten()
            await self._close_connections()
            raise
        self._started = True
        if self._fault == "refuse":
            self._unlisten()

    async def stop(self) -> None:
        """Unplug it: the network goes, rules are gone and the lamp goes dark.

        A stopped simulator must not leave a lamp lit in the world files, or
        a camera would see UV that nothing can switch off any more.
        """
        if not self._started:
            return
        self._started = False
        self._stop_discovery()
        self._unlisten()
        await self._close_connections()
        self._power_cut()

    async def restart(self) -> None:
        """A power cycle: connections drop, rules vanish, the relay comes back off.

        The fault mode is the test's knob, not the plug's state, so it
        survives; a plug set to "refuse" stays refusing.
        """
        if not self._started:
            raise RuntimeError("SimPlug is not started")
        self._unlisten()
        await self._close_connections()
        self._power_cut()
        if self._fault != "refuse":
            self._listen()
            await self._await_starting()

    def _discovered(self, data: bytes) -> bytes | None:
        """Discovery is a request without its length prefix (``system.get_sysinfo``), answered the same way."""
        return xor_encrypt(json.dumps(self.handle(_decode(data))).encode())

    def _refault(self, previous: FaultMode, mode: FaultMode) -> None:
        if self._started and mode == "refuse" and previous != "refuse":
            self._unlisten()
            self._hang_up_all()
        elif self._started and previous == "refuse" and mode != "refuse":
            self._listen()  # may raise if someone took the port; the fault stays then

    async def open(self) -> None:
        await self.start()

    async def close(self) -> None:
        await self.stop()

    # -- listening ----------------------------------------------------------

    def _listen(self) -> None:
        """Bind and listen synchronously; asyncio starts accepting in a moment."""
        sock = bind(self.host, self._port)
        self._port = sock.getsockname()[1]
        task = asyncio.get_running_loop().create_task(self._serve(sock, self._generation))
        self._starting.add(task)
        task.add_done_callback(self._starting.discard)

    async def _serve(self, sock: socket.socket, generation: int) -> None:
        try:
            server = await asyncio.start_server(functools.partial(self._on_client, generation), sock=sock)
        except BaseException:
            sock.close()
            raise
        if generation != self._generation:  # refused or stopped while starting
            server.close()
            return
        self._server = server

    def _unlisten(self) -> None:
        self._generation += 1
        if self._server is not None:
            self._server.close()  # closes the listening socket right away
            self._server = None

    async def _await_starting(self) -> None:
        while self._starting:
            await asyncio.gather(*self._starting)

    async def _close_connections(self) -> None:
        # Never cancel a starting server: it could be left listening unseen.
        # It notices the bumped generation and closes itself.
        await self._await_starting()
        self._hang_up_all()
        while self._connections:
            await asyncio.gather(*self._connections, return_exceptions=True)

    def _hang_up_all(self) -> None:
        """Abort every connection; each handler then ends on its own.

        Abort, not close: close waits for unsent data a stuck client may never
        read. And no ``Task.cancel()``: on Python 3.11 asyncio's stream server
        logs a cancelled connection handler as an error.
        """
        for writer in list(self._connections.values()):
            writer.transport.abort()

    # -- one connection -----------------------------------------------------

    async def _on_client(self, generation: int, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if generation != self._generation or self._fault == "refuse":
            writer.close()
            return
        task = asyncio.current_task()
        assert task is not None
        self._connections[task] = writer
        try:
            await self._converse(reader, writer)
        except (asyncio.IncompleteReadError, ConnectionError):
            pass  # the client went away, mid-message or between messages
        except _Malformed as exc:
            log.debug("sim plug %s: hanging up on malformed input: %s", self.alias, exc)
        except Exception:
            # A bug here must cost one connection, never the plug.
            log.exception("sim plug %s: connection handler failed", self.alias)
        finally:
            self._connections.pop(task, None)
            writer.close()

    async def _converse(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Answer requests one after another on one persistent connection."""
        while True:
            (length,) = _HEADER.unpack(await reader.readexactly(_HEADER.size))
            if length > MAX_REQUEST_BYTES:
                raise _Malformed(f"request of {length} bytes")
            body = await reader.readexactly(length)
            fault = self._fault
            if fault in ("drop", "refuse"):
                return
            if fault == "freeze":
                continue  # swallowed: the relay never hears of it
            if fault == "garbage":
                writer.write(self._garbage())
            else:
                reply = self.handle(_decode(body), ignore=fault == "ignore")
                writer.write(encode_frame(reply))
            await writer.drain()

    def _garbage(self) -> bytes:
        """A well-framed reply whose payload is never valid UTF-8, hence never JSON."""
        plain = b"\xff" + self._rng.randbytes(self._rng.randrange(8, 64))
        return _HEADER.pack(len(plain)) + xor_encrypt(plain)

    # -- requests -----------------------------------------------------------

    def handle(self, request: dict[str, Any], *, ignore: bool = False) -> dict[str, Any]:
        """Answer every module and method of one request, in request order.

        Order matters: ``delete_all_rules`` then ``add_rule`` in one request
        is how a client replaces the single countdown rule.
        """
        reply: dict[str, Any] = {}
        try:
            relays = self._targets(request.get("context"))
        except _DeviceError as exc:
            return {module: _error(exc.code, exc.message) for module in request if module != "context"}
        for module, methods in request.items():
            if module == "context":
                continue
            handlers = self._modules.get(module)
            if handlers is None:
                reply[module] = _error(ERR_MODULE, "module not support")
                continue
            if not isinstance(methods, dict):
                reply[module] = _error(ERR_ARG, "invalid argument")
                continue
            answers: dict[str, Any] = {}
            for method, args in methods.items():
                handler = handlers.get(method)
                for relay in relays if (module, method) in _PER_SOCKET else relays[:1]:
                    answers[method] = self._call(relay, module, method, handler, args, ignore)
                    if answers[method]["err_code"]:
                        break
            reply[module] = answers
        return reply

    def _targets(self, context: Any) -> tuple[Relay, ...]:
        """The relays a request's ``context`` addresses; a single plug has no children and ignores it."""
        return (self.relay,)

    def _call(
        self, relay: Relay, module: str, method: str, handler: Handler | None, args: Any, ignore: bool
    ) -> dict[str, Any]:
        if handler is None:
            return _error(ERR_METHOD, "member not support")
        if args is None:
            args = {}
        if not isinstance(args, dict):
            return _error(ERR_ARG, "invalid argument")
        if ignore and (module, method) in _WRITES:
            fake = {"id": relay.new_rule_id()} if method == "add_rule" else {}
            return {**fake, "err_code": 0}
        try:
            return {**handler(relay, args), "err_code": 0}
        except _DeviceError as exc:
            return _error(exc.code, exc.message)

    # system

    def _get_sysinfo(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        return {
            "sw_ver": "1.0.5 Build 240101 Rel.000000",
            "hw_ver": "5.0",
            "model": f"{self.model}(US)",
            "type": "IOT.SMARTPLUGSWITCH",
            # Must not contain "light" or "Dimmer": python-kasa would take it
            # for a wall switch or a dimmer.
            "dev_name": "Smart Wi-Fi Plug Mini (luvd sim)",
            "alias": self.alias,
            **self._identity,
            "icon_hash": "",
            "rssi": -40,
            "feature": "TIM",  # no "ENE": no energy meter
            "updating": 0,
            "led_off": self._led_off,
            "relay_state": int(self.relay.on),
            "on_time": self.relay.on_time_s,
            "active_mode": "count_down" if self.relay.counting else "none",
            "next_action": {"type": -1},
        }

    def _set_relay_state(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        relay.switch(_flag(args, "state"))
        return {}

    def _set_led_off(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        self._led_off = int(_flag(args, "off"))
        return {}

    def _set_dev_alias(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        alias = args.get("alias")
        if not isinstance(alias, str):
            raise _DeviceError(ERR_ARG, "invalid argument")
        self.alias = alias
        return {}

    # time

    def _get_time(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        now = datetime.now(UTC)
        return {
            "year": now.year,
            "month": now.month,
            "mday": now.day,
            "hour": now.hour,
            "min": now.minute,
            "sec": now.second,
        }

    def _get_timezone(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        return {"index": _TZ_INDEX_UTC}

    # count_down

    def _get_rules(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        now = time.monotonic()
        return {"rule_list": [_wire(rule, now) for rule in relay.rules.values()]}

    def _add_rule(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        if relay.rules:
            # Real plugs hold one countdown, fired or not: replace it with
            # delete_all_rules + add_rule, or edit_rule.
            raise _DeviceError(ERR_TABLE_FULL, "table is full")
        rule = Countdown(
            id=relay.new_rule_id(),
            name=_name(args.get("name", "")),
            enabled=_flag(args, "enable") if "enable" in args else True,
            delay=_delay(args),
            turn_on=_flag(args, "act"),
        )
        relay.rules[rule.id] = rule
        relay.arm(rule)
        return {"id": rule.id}

    def _edit_rule(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        rule = _rule(relay, args)
        # Validate everything before changing anything.
        name = _name(args["name"]) if "name" in args else rule.name
        enabled = _flag(args, "enable") if "enable" in args else rule.enabled
        delay = _delay(args) if "delay" in args else rule.delay
        turn_on = _flag(args, "act") if "act" in args else rule.turn_on
        rule.name, rule.enabled, rule.delay, rule.turn_on = name, enabled, delay, turn_on
        relay.arm(rule)
        return {}

    def _delete_rule(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        rule = _rule(relay, args)
        rule.disarm()
        del relay.rules[rule.id]
        return {}

    def _delete_all_rules(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        relay.clear_rules()
        return {}


def _identity(host: str, port: int) -> dict[str, str]:
    mac, digest = identity(host, port)
    return {"mac": mac, "deviceId": digest[:40], "hwId": digest[40:56] * 2, "oemId": digest[56:64] * 4}


def _wire(rule: Countdown, now: float) -> dict[str, Any]:
    """A rule as IOT firmware lists it."""
    return {
        "id": rule.id,
        "name": rule.name,
        "enable": int(rule.enabled),
        "delay": rule.delay,
        "act": int(rule.turn_on),
        "remain": rule.remain(now),
    }


def _decode(body: bytes) -> dict[str, Any]:
    try:
        request = json.loads(xor_decrypt(body).decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise _Malformed(f"not JSON: {exc}") from None
    if not isinstance(request, dict):
        raise _Malformed(f"JSON {type(request).__name__}, not an object")
    return request


def _rule(relay: Relay, args: dict[str, Any]) -> Countdown:
    rule_id = args.get("id")
    rule = relay.rules.get(rule_id) if isinstance(rule_id, str) else None
    if rule is None:
        raise _DeviceError(ERR_NO_ENTRY, "entry not exist")
    return rule


def _error(code: int, message: str) -> dict[str, Any]:
    return {"err_code": code, "err_msg": message}


def _flag(args: dict[str, Any], key: str) -> bool:
    value = args.get(key)
    if isinstance(value, bool) or value not in (0, 1):
        raise _DeviceError(ERR_ARG, "invalid argument")
    return value == 1


def _delay(args: dict[str, Any]) -> float:
    """Seconds; firmware takes whole seconds, fractions are for fast tests."""
    value = args.get("delay")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise _DeviceError(ERR_ARG, "invalid argument")
    return value


def _name(value: Any) -> str:
    if not isinstance(value, str):
        raise _DeviceError(ERR_ARG, "invalid argument")
    return value
