"""A Tapo or newer Kasa plug on loopback, speaking python-kasa's SMART protocol over KLAP v2 on HTTP.

The physical plug is :mod:`luvd.sim.relay`'s, as for the IOT simulator; this
is the network side most plugs sold since 2023 have in front of it. Each
request is JSON, ``{"method": ..., "params": ...}``, or a
``multipleRequest`` of several, inside the KLAP session of
:mod:`luvd.sim.klap`. Its answers follow a P110's (or a KP125M's): the
device info and components python-kasa reads on connecting, the relay in
``device_on``, one countdown rule with ``desired_states``, and an auto-off
timer in whole minutes.
"""

from __future__ import annotations

import asyncio
import base64
import json
import logging
import secrets
import socket
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, Final, Literal

from aiohttp import web

from luvd.sim import aes
from luvd.sim.aes import AesSession
from luvd.sim.klap import KlapError, KlapSession, auth_hash
from luvd.sim.listen import bind, identity
from luvd.sim.relay import Countdown, FaultMode, SimulatedPlug

log = logging.getLogger(__name__)

#: The port SMART plugs serve HTTP on, and the UDP port they answer discovery on.
DEFAULT_PORT: Final = 80
DISCOVERY_PORT: Final = 20002
SmartModel = Literal["P110", "KP125M"]
SMART_MODELS: Final[dict[str, dict[str, str]]] = {
    "P110": {"type": "SMART.TAPOPLUG", "hw_ver": "1.0", "fw_ver": "1.3.1 Build 240621 Rel.162048"},
    "KP125M": {"type": "SMART.KASAPLUG", "hw_ver": "1.0", "fw_ver": "1.1.3 Build 230801 Rel.092557"},
}
#: Error codes as SMART firmware reports them (the names are python-kasa's ``SmartErrorCode``).
ERR_UNKNOWN_METHOD: Final = -1002
ERR_PARAMS: Final = -1008
ERR_COUNTDOWN: Final = -1901  # no rule with that id
ERR_COUNTDOWN_CONFLICT: Final = -1902  # the one rule a plug holds is there, spent or not
#: What the plug lists in ``component_nego``: python-kasa builds its modules from it.
_COMPONENTS: Final = {"device": 2, "time": 1, "countdown": 1, "auto_off": 1, "cloud_connect": 1}
_COOKIE: Final = "TP_SESSIONID"
#: Sessions kept at once; a client past this many handshakes again.
_MAX_SESSIONS: Final = 32
_MAX_REQUEST_BYTES: Final = 64 * 1024
#: Methods that change the plug; a plug in "ignore" mode acknowledges them without acting.
_WRITES: Final = frozenset(
    {"set_device_info", "add_countdown_rule", "edit_countdown_rule", "remove_countdown_rules", "set_auto_off_config"}
)


class _DeviceError(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


Handler = Callable[[dict[str, Any]], dict[str, Any]]


class SmartSimPlug(SimulatedPlug):
    """One simulated SMART plug: its credentials, relay, countdown rule, auto-off and lamp."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        username: str,
        password: str,
        model: SmartModel = "P110",
        encryption: Literal["klap", "aes"] = "klap",
        **physical: Any,
    ) -> None:
        """``physical``: the relay and lamp, as :class:`~luvd.sim.relay.SimulatedPlug` takes them."""
        if model not in SMART_MODELS:
            raise ValueError(f"unknown SMART model {model!r}; expected one of {sorted(SMART_MODELS)}")
        super().__init__(host, port, **physical)
        self.model, self.encryption = model, encryption
        self._account = (username, password)
        self._aes_sessions: OrderedDict[str, AesSession] = OrderedDict()
        self._auth = auth_hash(username, password)
        self._sessions: OrderedDict[str, KlapSession] = OrderedDict()
        self._auto_off = {"enable": False, "delay_min": 120}
        #: Encrypted requests answered: round trips, as a client's latency counts them.
        self.requests = 0
        #: How long each KLAP handshake request takes: real plugs spend hundreds of
        #: milliseconds on its crypto, where a request in a session is quick.
        self.handshake_delay_s = 0.0
        self._auto_off_timer: asyncio.TimerHandle | None = None
        self._runner: web.AppRunner | None = None
        self._site: web.SockSite | None = None
        self._starting: set[asyncio.Task[None]] = set()
        #: Set when a freeze ends (or the plug goes): the requests it swallowed are hung up on.
        self._thaw = asyncio.Event()
        self._ids: tuple[str, str] = ("", "")
        self._methods: dict[str, Handler] = {
            "component_nego": self._component_nego,
            "get_device_info": self._get_device_info,
            "set_device_info": self._set_device_info,
            "get_device_usage": lambda args: {"time_usage": {"today": 0, "past7": 0, "past30": 0}},
            "get_device_time": lambda args: {"time_diff": 0, "timestamp": int(time.time()), "region": "UTC"},
            "get_connect_cloud_state": lambda args: {"status": 0},
            "get_countdown_rules": self._get_countdown_rules,
            "add_countdown_rule": self._add_countdown_rule,
            "edit_countdown_rule": self._edit_countdown_rule,
            "remove_countdown_rules": self._remove_countdown_rules,
            "get_auto_off_config": lambda args: dict(self._auto_off),
            "set_auto_off_config": self._set_auto_off_config,
        }

    # -- public state -------------------------------------------------------

    @property
    def auto_off(self) -> tuple[bool, int]:
        """``(enabled, minutes)`` as the plug holds its auto-off setting."""
        return bool(self._auto_off["enable"]), int(self._auto_off["delay_min"])

    # -- lifecycle ----------------------------------------------------------

    async def open(self) -> None:
        sock = bind(self.host, self._port)
        self._port = sock.getsockname()[1]
        self._ids = identity(self.host, self.port)
        self._attach_lamps()
        app = web.Application(client_max_size=_MAX_REQUEST_BYTES, middlewares=[self._faults])
        if self.encryption == "aes":
            app.router.add_post("/app", self._aes)
        else:
            app.router.add_post("/app/handshake1", self._handshake1)
            app.router.add_post("/app/handshake2", self._handshake2)
            app.router.add_post("/app/request", self._request)
        # A client that hangs up cancels its handler: a frozen plug holds nothing for it.
        self._runner = web.AppRunner(app, access_log=None, handler_cancellation=True, shutdown_timeout=0.1)
        await self._runner.setup()
        await self._serve(sock)
        await self._listen_for_discovery(DISCOVERY_PORT)
        if self._fault == "refuse":
            self._unlisten()

    async def close(self) -> None:
        """Unplug it: the network goes, rules and sessions are gone and the lamp goes dark."""
        runner, self._runner = self._runner, None
        self._thaw.set()
        self._stop_discovery()
        if runner is not None:
            await runner.cleanup()
        self._power_cut()

    async def restart(self) -> None:
        """A power cycle: sessions are gone (a client's next request is refused and it handshakes again),
        rules and auto-off vanish, and the relay comes back off."""
        self._power_cut()

    def _power_cut(self) -> None:
        self._sessions.clear()
        self._aes_sessions.clear()
        self._cancel_auto_off()
        super()._power_cut()

    async def _serve(self, sock: socket.socket) -> None:
        assert self._runner is not None
        site = web.SockSite(self._runner, sock)
        await site.start()
        self._site = site

    def _unlisten(self) -> None:
        """Close the listening socket now; connections already open are hung up on their next request."""
        server = getattr(self._site, "_server", None)
        if server is not None:
            server.close()

    def _discovered(self, data: bytes) -> bytes | None:
        """A discovery reply as SMART firmware sends it: a 16-byte header, then JSON naming the transport."""
        if len(data) < 16:
            return None
        mac, digest = self._ids
        result = {
            "device_id": digest[:32],
            "owner": "",
            "device_type": SMART_MODELS[self.model]["type"],
            "device_model": f"{self.model}(EU)",
            "ip": self.host,
            "mac": mac.replace(":", "-"),
            "is_support_iot_cloud": True,
            "obd_src": "tplink",
            "factory_default": False,
            "mgt_encrypt_schm": {
                "is_support_https": False,
                "encrypt_type": self.encryption.upper(),
                "http_port": self.port,
                "lv": 2,
            },
        }
        return bytes(16) + json.dumps({"error_code": 0, "result": result}).encode()

    def _refault(self, previous: FaultMode, mode: FaultMode) -> None:
        if previous == "freeze":
            self._thaw.set()
        if mode == "freeze":
            self._thaw = asyncio.Event()
        if self._runner is None:
            return
        if mode == "refuse" and previous != "refuse":
            self._unlisten()
        elif previous == "refuse" and mode != "refuse":
            sock = bind(self.host, self.port)  # accepts into the backlog from now on
            task = asyncio.get_running_loop().create_task(self._serve(sock))
            self._starting.add(task)
            task.add_done_callback(self._starting.discard)

    @web.middleware
    async def _faults(self, request: web.Request, handler: Any) -> web.StreamResponse:
        """The network side's faults, before any handler sees the request."""
        fault = self._fault
        if fault in ("refuse", "drop") and request.transport is not None:
            request.transport.abort()  # a refusing plug hangs up on connections it had
            return web.Response(status=503)
        if fault == "freeze":
            await self._thaw.wait()  # swallowed: the relay never hears of it
            if request.transport is not None:
                request.transport.abort()
            return web.Response(status=503)
        if fault == "garbage":
            return web.Response(body=self._rng.randbytes(64))  # a KLAP length, never a KLAP signature
        response: web.StreamResponse = await handler(request)
        return response

    # -- HTTP and KLAP ------------------------------------------------------

    async def _handshake1(self, request: web.Request) -> web.Response:
        await asyncio.sleep(self.handshake_delay_s)  # the plug's own crypto, not a wait for something
        try:
            session = KlapSession(await request.read(), self._auth)
        except KlapError:
            return web.Response(status=400)
        cookie = secrets.token_hex(16).upper()
        self._sessions[cookie] = session
        while len(self._sessions) > _MAX_SESSIONS:
            self._sessions.popitem(last=False)
        response = web.Response(body=session.handshake1_reply())
        response.set_cookie(_COOKIE, cookie)
        response.set_cookie("TIMEOUT", "86400")
        return response

    async def _handshake2(self, request: web.Request) -> web.Response:
        await asyncio.sleep(self.handshake_delay_s)
        session = self._sessions.get(request.cookies.get(_COOKIE, ""))
        if session is None or not session.confirm(await request.read()):
            return web.Response(status=403)
        return web.Response()

    async def _request(self, request: web.Request) -> web.Response:
        session = self._sessions.get(request.cookies.get(_COOKIE, ""))
        try:
            seq = int(request.query["seq"])
        except (KeyError, ValueError):
            return web.Response(status=400)
        if session is None or not session.confirmed:
            return web.Response(status=403)  # python-kasa handshakes again after a 403
        try:
            message = json.loads(session.decrypt(seq, await request.read()))
        except KlapError:
            return web.Response(status=403)
        except ValueError:
            message = None
        self.requests += 1
        if isinstance(message, dict):
            answer = self.handle(message, ignore=self._fault == "ignore")
        else:
            answer = {"error_code": -1003}
        return web.Response(body=session.encrypt(seq, json.dumps(answer).encode()))

    async def _aes(self, request: web.Request) -> web.Response:
        """The AES transport: a handshake, or one securePassthrough request (a login, or a SMART request)."""
        try:
            body = await request.json()
        except ValueError:
            return web.json_response({"error_code": -1003})
        params = body.get("params") if isinstance(body, dict) else None
        method = body.get("method") if isinstance(body, dict) else None
        if method == "handshake" and isinstance(params, dict) and isinstance(params.get("key"), str):
            try:
                session = AesSession(params["key"])
            except ValueError:
                return web.json_response({"error_code": -1010})  # INVALID_PUBLIC_KEY_ERROR
            cookie = secrets.token_hex(16).upper()
            self._aes_sessions[cookie] = session
            while len(self._aes_sessions) > _MAX_SESSIONS:
                self._aes_sessions.popitem(last=False)
            response = web.json_response({"error_code": 0, "result": {"key": session.handshake_key}})
            response.set_cookie(_COOKIE, cookie)
            response.set_cookie("TIMEOUT", "86400")
            return response
        known = self._aes_sessions.get(request.cookies.get(_COOKIE, ""))
        if method != "securePassthrough" or not isinstance(params, dict):
            return web.json_response({"error_code": ERR_UNKNOWN_METHOD})
        if known is None:
            return web.json_response({"error_code": aes.ERR_SESSION})
        session = known
        try:
            inner = json.loads(session.decrypt(str(params.get("request", ""))))
        except ValueError:
            return web.json_response({"error_code": aes.ERR_AES_DECODE})
        if not isinstance(inner, dict):
            answer: dict[str, Any] = {"error_code": -1003}
        elif inner.get("method") == "login_device":
            ok = session.log_in(inner.get("params") or {}, *self._account)
            answer = {"error_code": 0, "result": {"token": session.token}} if ok else {"error_code": aes.ERR_LOGIN}
        elif session.token is None or request.query.get("token") != session.token:
            answer = {"error_code": aes.ERR_SESSION}
        else:
            self.requests += 1
            answer = self.handle(inner, ignore=self._fault == "ignore")
        encrypted = session.encrypt(json.dumps(answer).encode())
        return web.json_response({"error_code": 0, "result": {"response": encrypted}})

    # -- requests -----------------------------------------------------------

    def handle(self, message: dict[str, Any], *, ignore: bool = False) -> dict[str, Any]:
        """One SMART request, or a ``multipleRequest`` answered in order until the first failure, as firmware does.

        With ``ignore``, a write is acknowledged and not carried out: the
        failure a client only notices by reading state back.
        """
        if message.get("method") != "multipleRequest":
            return self._call(message, ignore)
        requests = (message.get("params") or {}).get("requests")
        if not isinstance(requests, list):
            return {"error_code": ERR_PARAMS}
        responses = []
        for one in requests:
            answer = self._call(one if isinstance(one, dict) else {}, ignore) | {"method": one.get("method")}
            responses.append(answer)
            if answer["error_code"] != 0:
                break
        return {"error_code": 0, "result": {"responses": responses}}

    def _call(self, request: dict[str, Any], ignore: bool) -> dict[str, Any]:
        method = request.get("method", "")
        handler = self._methods.get(method)
        if handler is None:
            return {"error_code": ERR_UNKNOWN_METHOD}
        params = request.get("params", {})
        if not isinstance(params, dict):
            return {"error_code": ERR_PARAMS}
        if ignore and method in _WRITES:
            return {
                "error_code": 0,
                "result": {"id": self.relay.new_rule_id()} if method == "add_countdown_rule" else {},
            }
        try:
            return {"error_code": 0, "result": handler(params)}
        except _DeviceError as exc:
            return {"error_code": exc.code}

    def _component_nego(self, args: dict[str, Any]) -> dict[str, Any]:
        return {"component_list": [{"id": name, "ver_code": version} for name, version in _COMPONENTS.items()]}

    def _get_device_info(self, args: dict[str, Any]) -> dict[str, Any]:
        mac, digest = self._ids
        return {
            "device_id": digest[:32],
            **SMART_MODELS[self.model],
            "model": self.model,
            "mac": mac.replace(":", "-"),
            "hw_id": digest[32:64],
            "fw_id": digest[:32][::-1],
            "oem_id": digest[32:64][::-1],
            "ip": self.host,
            "time_diff": 0,
            "ssid": _b64("luvd-sim"),
            "rssi": -40,
            "signal_level": 3,
            "latitude": 0,
            "longitude": 0,
            "lang": "en_US",
            "avatar": "plug",
            "region": "UTC",
            "specs": "",
            "nickname": _b64(self.alias),
            "has_set_location_info": False,
            "device_on": self.relay.on,
            "on_time": self.relay.on_time_s,
            "auto_off_status": "on" if self._auto_off_timer is not None else "off",
            "default_states": {"type": "last_states", "state": {}},
            "overheated": False,
        }

    def _set_device_info(self, args: dict[str, Any]) -> dict[str, Any]:
        if "device_on" in args:
            on = _bool(args, "device_on")
            self.relay.switch(on)
            self._cancel_auto_off()
            if on and self._auto_off["enable"]:
                delay = 60 * int(self._auto_off["delay_min"])
                self._auto_off_timer = asyncio.get_running_loop().call_later(delay, self._auto_off_fired)
        if "nickname" in args:
            self.alias = base64.b64decode(str(args["nickname"])).decode()
        return {}

    def _get_countdown_rules(self, args: dict[str, Any]) -> dict[str, Any]:
        if not args:
            raise _DeviceError(ERR_PARAMS)  # as a P110 answers null params
        now = time.monotonic()
        rules = [_wire(rule, now) for rule in self.relay.rules.values()]
        enabled = any(rule.enabled for rule in self.relay.rules.values())
        return {
            "enable": enabled,
            "countdown_rule_max_count": 1,
            "rule_list": rules,
            "start_index": 0,
            "sum": len(rules),
        }

    def _add_countdown_rule(self, args: dict[str, Any]) -> dict[str, Any]:
        if self.relay.rules:
            raise _DeviceError(ERR_COUNTDOWN_CONFLICT)  # remove it first
        rule = Countdown(self.relay.new_rule_id(), "", _bool(args, "enable"), _delay(args), _desired_on(args))
        self.relay.rules[rule.id] = rule
        self.relay.arm(rule)
        return {"id": rule.id}

    def _edit_countdown_rule(self, args: dict[str, Any]) -> dict[str, Any]:
        rule = self.relay.rules.get(str(args.get("id")))
        if rule is None:
            raise _DeviceError(ERR_COUNTDOWN)
        enabled = _bool(args, "enable") if "enable" in args else rule.enabled
        delay = _delay(args) if "delay" in args else rule.delay
        turn_on = _desired_on(args) if "desired_states" in args else rule.turn_on
        rule.enabled, rule.delay, rule.turn_on = enabled, delay, turn_on
        self.relay.arm(rule)
        return {}

    def _remove_countdown_rules(self, args: dict[str, Any]) -> dict[str, Any]:
        if args.get("remove_all") is True:
            self.relay.clear_rules()
            return {}
        rule = self.relay.rules.pop(str(args.get("id")), None)
        if rule is None:
            raise _DeviceError(ERR_COUNTDOWN)
        rule.disarm()
        return {}

    def _set_auto_off_config(self, args: dict[str, Any]) -> dict[str, Any]:
        enable = _bool(args, "enable") if "enable" in args else self._auto_off["enable"]
        minutes = args.get("delay_min", self._auto_off["delay_min"])
        if isinstance(minutes, bool) or not isinstance(minutes, int) or not 1 <= minutes <= 24 * 60:
            raise _DeviceError(ERR_PARAMS)
        self._auto_off = {"enable": enable, "delay_min": minutes}
        return {}

    def _auto_off_fired(self) -> None:
        self._auto_off_timer = None
        log.info("sim plug %s: auto-off after %d min", self.alias, self._auto_off["delay_min"])
        self.relay.switch(False)

    def _cancel_auto_off(self) -> None:
        if self._auto_off_timer is not None:
            self._auto_off_timer.cancel()
            self._auto_off_timer = None


def _wire(rule: Countdown, now: float) -> dict[str, Any]:
    """A rule as SMART firmware lists it."""
    return {
        "id": rule.id,
        "enable": rule.enabled,
        "delay": rule.delay,
        "desired_states": {"on": rule.turn_on},
        "remain": rule.remain(now),
    }


def _b64(text: str) -> str:
    return base64.b64encode(text.encode()).decode()


def _bool(args: dict[str, Any], key: str) -> bool:
    value = args.get(key)
    if not isinstance(value, bool):
        raise _DeviceError(ERR_PARAMS)
    return value


def _delay(args: dict[str, Any]) -> float:
    """Seconds; firmware takes whole seconds, fractions are for fast tests."""
    value = args.get("delay")
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 86400:
        raise _DeviceError(ERR_PARAMS)
    return value


def _desired_on(args: dict[str, Any]) -> bool:
    states = args.get("desired_states")
    if not isinstance(states, dict):
        raise _DeviceError(ERR_PARAMS)
    return _bool(states, "on")
