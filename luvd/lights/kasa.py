"""TP-Link plugs through python-kasa: what the IOT and SMART drivers share.

Two things shape these drivers. python-kasa retries internally with a one
second back-off, so a frozen plug would stall a call for many seconds: every
call here is sent once, bounded by an outer ``asyncio.timeout`` (after which
the ``Device`` is still usable), and retried here only when the plug answered
that the session is gone, as a restarted plug does. That retry opens a new
session first (KLAP's two handshakes, or a new TCP connection), so it has a
budget of its own: a plug slow at the handshake's crypto still comes back,
while a frozen plug, which never answers, is given up after one budget. And python-kasa reports every failure as a
``KasaException`` whose real cause (timeout, refused, garbage, a challenge
that does not match) sits in ``__cause__``: the message we raise names that
cause and the fix, because "connection refused", "no answer" and "wrong
password" send the person at the rig to different places.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from abc import abstractmethod
from typing import Any

import kasa
from aiohttp import ServerDisconnectedError

from luvd.config import LightConfig
from luvd.errors import LightsUnavailable
from luvd.lights.base import Light
from luvd.lights.discover import UnsupportedPlug, discover

log = logging.getLogger(__name__)

#: Connecting is up to three requests on HTTP plugs (KLAP's two handshakes, then
#: the query), each with python-kasa's own retry: a budget of its own.
_CONNECT_CALLS = 4
#: What python-kasa raises when the plug answered without the session: a 403
#: or a session error code, or a connection it closed. Private names, but the
#: only way to tell "restarted" from "broken"; every other failure is final.
_SESSION_LOST: tuple[type[Exception], ...] = (kasa.exceptions._RetryableError, kasa.exceptions._ConnectionError)
#: How python-kasa words a KLAP answer that is not one (garbage, or another transport's).
_NOT_KLAP = ("unexpected klap response", "not a KLAP message", "invalid signature", "Error trying to decrypt")


class KasaPlug(Light):
    """One plug, one persistent connection reused for every call; the protocol family says what to send."""

    #: python-kasa's name for the family, for the connection parameters.
    family: kasa.DeviceFamily

    def __init__(self, name: str, config: LightConfig) -> None:
        super().__init__(name, config.role, f"{config.host}:{config.port}")
        self.config = config
        self._device: kasa.Device | None = None
        self._lock = asyncio.Lock()
        self._deadman: bool | None = None
        self._wanted: bool | None = None
        #: When the dead-man asked for with the wanted "on" runs out (monotonic);
        #: a restored switch-on must not outlive it.
        self._deadman_until: float | None = None
        self._healthy = False
        #: The plug answered the handshake and refused the account: no retry mends that.
        self._refused = False
        #: The plug answered but is not what the config says (a strip for a plug): the key to fix, and how.
        self._misfit: tuple[str, str] | None = None
        #: Outer bound of a call: one request's timeout, plus slack. A frozen
        #: plug fails a call in this, however many calls the daemon makes.
        self._budget = config.timeout_s + 0.05
        #: The retry after a lost session: up to three requests over HTTP
        #: (KLAP's handshakes or AES's handshake and login, then the call), a
        #: connection and the call over XOR.
        self._session_budget = config.timeout_s * (2 if config.encryption == "xor" else 3) + 0.05

    @property
    def supports_deadman(self) -> bool | None:
        return self._deadman

    @property
    def reachable(self) -> bool:
        """Whether the last call to the plug succeeded."""
        return self._healthy

    @property
    def wanted(self) -> bool | None:
        """The state luvd last asked for, re-sent after the plug comes back."""
        return self._wanted

    async def open(self) -> None:
        try:
            await self._connect()
        except LightsUnavailable as exc:
            # A plug that is down at start-up is retried on every use; the
            # daemon reports it as degraded meanwhile.
            log.warning("%s", exc)

    async def close(self) -> None:
        device, self._device = self._device, None
        if device is not None:
            try:
                async with asyncio.timeout(self.config.timeout_s):
                    await device.disconnect()
            except (TimeoutError, kasa.KasaException, OSError):
                pass

    @abstractmethod
    async def state(self) -> bool: ...

    async def ensure(self) -> bool:
        """Read the relay back and re-send the wanted state if the plug lost it.

        A plug that restarts comes back with its relay off; python-kasa only
        reconnects lazily and would never notice. A switch-on with a dead-man
        is restored only with the dead-man's remaining time, and not at all
        once that time is up: then it was the countdown that switched it off.
        Returns the relay state.
        """
        actual = await self.state()
        if self._wanted is None or actual == self._wanted:
            return actual
        deadman_s: float | None = None
        if self._wanted and self._deadman_until is not None:
            # Wanted on with a dead-man: either its countdown fired (the plug
            # did its job) or the plug restarted and lost the rule. Never undo
            # the first, and restore the second only with the time that is left.
            deadman_s = self._deadman_until - time.monotonic()
            if deadman_s < 1:  # plugs count whole seconds
                log.warning("plug %r at %s is off and its dead-man time is up; leaving it off", self.name, self.where)
                self._wanted = False
                self._deadman_until = None
                return actual
        log.warning(
            "plug %r at %s is %s but luvd wants it %s (restarted?); sending it again",
            self.name,
            self.where,
            _onoff(actual),
            _onoff(self._wanted),
        )
        await self.set(self._wanted, deadman_s=deadman_s)
        return self._wanted

    def _asked(self, on: bool, deadman_s: float | None) -> None:
        """Remember a switch luvd asked for, before it is sent: a plug that comes back gets it again."""
        self._wanted = on
        self._deadman_until = time.monotonic() + deadman_s if on and deadman_s is not None else None

    def _note_deadman(self, ok: bool) -> None:
        if self._deadman is None or ok != self._deadman:
            if ok:
                log.info("plug %r at %s: UV dead-man countdown armed", self.name, self.where)
            else:
                log.warning(
                    "plug %r at %s refuses countdown rules: UV will NOT switch itself off "
                    "if luvd dies; only luvd's own %s s bound protects it",
                    self.name,
                    self.where,
                    "max_uv_s",
                )
        self._deadman = ok

    async def _connect(self) -> kasa.Device:
        if self._device is not None:
            return self._device
        cfg = self.config
        try:
            password = cfg.secret()
        except ValueError as exc:
            self._healthy = False
            raise LightsUnavailable(f"plug {self.name!r}: lights.{self.name}.{exc}") from None
        credentials = kasa.Credentials(cfg.username, password or "") if cfg.username else None
        encryption = {"xor": kasa.DeviceEncryptionType.Xor, "klap": kasa.DeviceEncryptionType.Klap}
        connection = kasa.DeviceConnectionParameters(
            self.family,
            encryption.get(cfg.encryption, kasa.DeviceEncryptionType.Aes),
            login_version=None if cfg.encryption == "xor" else cfg.login,
        )
        device_config = kasa.DeviceConfig(
            host=cfg.host,
            port_override=cfg.port,
            # python-kasa types this as int but uses it as a float timeout.
            timeout=cfg.timeout_s,  # type: ignore[arg-type]
            credentials=credentials,
            connection_type=connection,
        )
        try:
            async with asyncio.timeout(self._budget * _CONNECT_CALLS):
                self._device = await kasa.Device.connect(config=device_config)
        except TimeoutError:
            self._healthy = False
            raise LightsUnavailable(f"plug {self.name!r} at {self.where}: no answer while connecting") from None
        except kasa.AuthenticationError as exc:
            self._healthy = False
            self._refused = True
            raise LightsUnavailable(
                f"plug {self.name!r} at {self.where} does not accept the account: check lights.{self.name}.username "
                f"and its password (the plug's Kasa or Tapo app login, case-sensitive) ({exc})"
            ) from exc
        except kasa.KasaException as exc:
            self._healthy = False
            raise LightsUnavailable(f"plug {self.name!r} at {self.where}: {self._explain(exc)}") from exc
        try:
            self._fits(self._device)
        except LightsUnavailable:
            self._healthy = False
            await self.close()
            raise
        self._healthy = True
        log.info("plug %r at %s: %s %r", self.name, self.where, self._device.model, self._device.alias)
        return self._device

    def _fits(self, device: kasa.Device) -> None:
        """Refuse (:meth:`_misfits`) a device that answers but is not what the config says, before anything is sent."""

    def _addressed(self, request: dict[str, Any]) -> dict[str, Any]:
        """``request`` as sent to the one device this light is (a strip's socket adds its address)."""
        return request

    def _misfits(self, key: str, fix: str) -> LightsUnavailable:
        self._misfit = (key, fix)
        return LightsUnavailable(f"plug {self.name!r}: {fix} (lights.{self.name}.{key})")

    async def misconfigured(self) -> tuple[str, str] | None:
        """Told positively, never guessed from one failure: a refused account, or discovery (asking this host
        only) finding the plug speaks another protocol, encryption or port than the config says."""
        cfg = self.config
        if self._refused:
            return "username", (
                f"the plug at {self.where} refuses this account; set the Kasa or Tapo app login and its password"
            )
        if self._misfit is not None:
            return self._misfit
        try:
            found = await discover(cfg.host, port=cfg.port if cfg.protocol == "iot" else None, timeout=1.0)
        except UnsupportedPlug as exc:
            return "encryption", str(exc)
        except (LookupError, kasa.KasaException, OSError):
            return None  # silent: down, or no discovery on this network
        said = {"protocol": cfg.protocol, "encryption": cfg.encryption, "port": cfg.port}
        wrong = {key: found[key] for key in said if found[key] != said[key]}
        if not wrong:
            return None
        setting = ", ".join(f"{key} = {value!r}" for key, value in wrong.items())
        return next(iter(wrong)), (
            f"the plug at {cfg.host} answers discovery as a {found['family']} plug: set {setting} "
            f"(`luvd plugs discover --host {cfg.host}` prints its whole block)"
        )

    def _explain(self, exc: kasa.KasaException) -> str:
        """Why connecting failed, and where a wrong protocol, port or encryption would show."""
        cause, odd = _diagnose(exc)
        cfg = self.config
        hint = (
            f" (lights.{self.name} says protocol = {cfg.protocol!r}, encryption = {cfg.encryption!r}, port {cfg.port}:"
            f" if the plug speaks another, `luvd plugs discover --host {cfg.host}` tells which)"
        )
        return cause + hint if odd else cause

    async def _query(self, request: dict[str, Any]) -> dict[str, Any]:
        async with self._lock:
            recovering = not self._healthy and self._wanted is not None
            device = await self._connect()
            try:
                response = await self._send(device, self._addressed(request))
            except TimeoutError as exc:
                self._healthy = False
                raise LightsUnavailable(
                    f"plug {self.name!r} at {self.where}: no answer within {exc.args[0]:.2f} s"
                ) from None
            except kasa.KasaException as exc:
                self._healthy = False
                raise LightsUnavailable(f"plug {self.name!r} at {self.where}: {_cause(exc)}") from exc
            if not isinstance(response, dict):
                self._healthy = False
                raise LightsUnavailable(f"plug {self.name!r} at {self.where}: answer is not a JSON object")
            self._healthy = True
        if recovering and not self._switches(request):
            log.info("plug %r at %s is back", self.name, self.where)
        return response

    async def _send(self, device: kasa.Device, request: dict[str, Any]) -> Any:
        """One call, and once more in a new session if the plug answered that the old one is gone.

        A ``TimeoutError`` carries the budget that ran out.
        """
        for budget in (self._budget, self._session_budget):
            try:
                async with asyncio.timeout(budget):
                    return await device.protocol.query(request, retry_count=0)
            except _SESSION_LOST as exc:
                if budget == self._session_budget:
                    raise
                log.info("plug %r at %s: session gone (%s); opening a new one", self.name, self.where, _cause(exc))
            except TimeoutError:
                raise TimeoutError(budget) from None
        raise AssertionError("unreachable: the second send returns or raises")

    @staticmethod
    def _switches(request: dict[str, Any]) -> bool:
        """Whether ``request`` switches the relay (which logs of its own)."""
        text = json.dumps(request)
        return "set_relay_state" in text or "device_on" in text


def _cause(exc: BaseException) -> str:
    """The most specific human reason in a python-kasa exception chain."""
    return _diagnose(exc)[0]


def _diagnose(exc: BaseException) -> tuple[str, bool]:
    """``(reason, answered_oddly)``: the reason, and whether something answered that is not this plug as configured
    (refused, hung up, garbage, an HTTP error): the signs of a wrong protocol, port or encryption."""
    cause = exc.__cause__ or exc.__context__
    while cause is not None and (cause.__cause__ or cause.__context__) is not None:
        cause = cause.__cause__ or cause.__context__
    if isinstance(cause, ConnectionRefusedError):
        return "connection refused (is the plug powered and on this port?)", True
    if isinstance(cause, (TimeoutError, asyncio.TimeoutError)):
        return "timed out", False
    if isinstance(cause, (asyncio.IncompleteReadError, ConnectionResetError, BrokenPipeError, ServerDisconnectedError)):
        return "the plug closed the connection", True
    if isinstance(cause, (ValueError, UnicodeDecodeError)):
        return f"the plug sent something that is not a Kasa answer ({type(cause).__name__})", True
    if any(sign in str(cause or exc) for sign in _NOT_KLAP):
        return "the plug sent something that is not a Kasa answer (no valid KLAP message)", True
    return str(exc), "responded with" in str(exc)


def _onoff(value: bool) -> str:
    return "on" if value else "off"
