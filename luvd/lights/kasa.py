"""Kasa smart plugs through python-kasa.

Two things shape this driver. python-kasa retries internally with a one
second back-off, so a frozen plug would stall a call for many seconds: every
call here is bounded by an outer ``asyncio.timeout``, after which the
``Device`` is still usable. And python-kasa reports every failure as a
``KasaException`` whose real cause (timeout, refused, garbage) sits in
``__cause__``: the message we raise names that cause, because "connection
refused" and "no answer" send the person at the rig to different places.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from typing import Any

import kasa

from luvd.config import LightConfig
from luvd.errors import LightsUnavailable
from luvd.lights.base import Light

log = logging.getLogger(__name__)

#: Internal retries per call: one, so that a connection the plug closed (a
#: restart) is reopened transparently; more would only stretch a failure.
_RETRIES = 1

DEADMAN_RULE_NAME = "luvd-uv-deadman"


class KasaLight(Light):
    """One plug, one persistent connection, reused for every call."""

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
        #: Outer bound: one attempt's timeout, plus slack. The retry is for a
        #: connection the plug closed, which fails at once; after a timeout
        #: python-kasa sleeps a second before retrying, so a larger budget
        #: would only be spent asleep.
        self._budget = config.timeout_s + 0.05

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

    async def set(self, on: bool, *, deadman_s: float | None = None) -> None:
        request: dict[str, Any] = {"system": {"set_relay_state": {"state": int(on)}}}
        arm = on and deadman_s is not None and self._deadman is not False
        if arm:
            assert deadman_s is not None
            request["count_down"] = {
                "delete_all_rules": {},
                "add_rule": {
                    "enable": 1,
                    # Plugs count whole seconds; rounding down keeps the bound.
                    "delay": max(1, math.floor(deadman_s)),
                    "act": 0,
                    "name": DEADMAN_RULE_NAME,
                },
            }
        elif not on and self._deadman:
            # Clear the rule so it cannot cut a later, manual switch-on.
            request["count_down"] = {"delete_all_rules": {}}
        self._wanted = on
        self._deadman_until = time.monotonic() + deadman_s if on and deadman_s is not None else None
        response = await self._query(request)
        _check(response, "system", "set_relay_state", self)
        if arm:
            self._note_deadman(response)

    async def state(self) -> bool:
        response = await self._query({"system": {"get_sysinfo": {}}})
        info = _check(response, "system", "get_sysinfo", self)
        relay = info.get("relay_state")
        if relay not in (0, 1):
            raise LightsUnavailable(f"plug {self.name!r} at {self.where} sent sysinfo without a relay_state")
        return relay == 1

    async def probe_deadman(self) -> bool:
        """Ask whether the plug takes countdown rules, and clear any stale one.

        A rule left by a daemon that died would otherwise fire later, in the
        middle of someone else's exposure.
        """
        response = await self._query({"count_down": {"delete_all_rules": {}}})
        result = response.get("count_down", {}).get("delete_all_rules", {})
        self._deadman = isinstance(result, dict) and result.get("err_code") == 0
        return self._deadman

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
                log.warning(
                    "plug %r at %s is off and its dead-man time is up; leaving it off",
                    self.name,
                    self.where,
                )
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

    def _note_deadman(self, response: dict[str, Any]) -> None:
        result = response.get("count_down", {})
        ok = (
            isinstance(result, dict)
            and all(isinstance(v, dict) and v.get("err_code") == 0 for v in result.values())
            and bool(result)
        )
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
        credentials = kasa.Credentials(cfg.username, cfg.password or "") if cfg.username else None
        connection = kasa.DeviceConnectionParameters(
            kasa.DeviceFamily.IotSmartPlugSwitch,
            kasa.DeviceEncryptionType.Klap if cfg.encryption == "klap" else kasa.DeviceEncryptionType.Xor,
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
            async with asyncio.timeout(self._budget * 4):
                self._device = await kasa.Device.connect(config=device_config)
        except TimeoutError:
            self._healthy = False
            raise LightsUnavailable(f"plug {self.name!r} at {self.where}: no answer while connecting") from None
        except kasa.KasaException as exc:
            self._healthy = False
            raise LightsUnavailable(f"plug {self.name!r} at {self.where}: {_cause(exc)}") from exc
        log.info("plug %r at %s: %s %r", self.name, self.where, self._device.model, self._device.alias)
        return self._device

    async def _query(self, request: dict[str, Any]) -> dict[str, Any]:
        async with self._lock:
            recovering = not self._healthy and self._wanted is not None
            device = await self._connect()
            try:
                async with asyncio.timeout(self._budget):
                    response = await device.protocol.query(request, retry_count=_RETRIES)
            except TimeoutError:
                self._healthy = False
                raise LightsUnavailable(
                    f"plug {self.name!r} at {self.where}: no answer within {self._budget:.2f} s"
                ) from None
            except kasa.KasaException as exc:
                self._healthy = False
                raise LightsUnavailable(f"plug {self.name!r} at {self.where}: {_cause(exc)}") from exc
            if not isinstance(response, dict):
                self._healthy = False
                raise LightsUnavailable(f"plug {self.name!r} at {self.where}: answer is not a JSON object")
            self._healthy = True
        if recovering and "set_relay_state" not in json.dumps(request):
            log.info("plug %r at %s is back", self.name, self.where)
        return response


def _check(response: dict[str, Any], module: str, method: str, light: KasaLight) -> dict[str, Any]:
    result = response.get(module, {}).get(method) if isinstance(response.get(module), dict) else None
    if not isinstance(result, dict):
        raise LightsUnavailable(f"plug {light.name!r} at {light.where}: no {module}.{method} in its answer")
    if result.get("err_code", 0) != 0:
        raise LightsUnavailable(
            f"plug {light.name!r} at {light.where}: {module}.{method} failed: {result.get('err_msg', result.get('err_code'))}"
        )
    return result


def _cause(exc: BaseException) -> str:
    """The most specific human reason in a python-kasa exception chain."""
    cause = exc.__cause__ or exc.__context__
    while cause is not None and (cause.__cause__ or cause.__context__) is not None:
        cause = cause.__cause__ or cause.__context__
    if isinstance(cause, ConnectionRefusedError):
        return "connection refused (is the plug powered and on this port?)"
    if isinstance(cause, (TimeoutError, asyncio.TimeoutError)):
        return "timed out"
    if isinstance(cause, (asyncio.IncompleteReadError, ConnectionResetError, BrokenPipeError)):
        return "the plug closed the connection"
    if isinstance(cause, (ValueError, UnicodeDecodeError)):
        return f"the plug sent something that is not a Kasa answer ({type(cause).__name__})"
    return str(exc)


def _onoff(value: bool) -> str:
    return "on" if value else "off"
