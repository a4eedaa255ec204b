"""Tapo plugs (P100, P110, P115) and newer Kasa ones (KP125M, EP25 v2) in python-kasa's SMART protocol.

SMART requests are methods with parameters, several in one
``multipleRequest`` round trip; python-kasa's ``SmartProtocol`` answers a
method that failed with its ``SmartErrorCode`` in place of the result, so
every result is checked. The requests, as python-kasa and the Tapo app send them:

- switch: ``set_device_info {"device_on": bool}``; read back:
  ``get_device_info``, its ``device_on`` (python-kasa's ``SmartDevice``);
- the UV dead-man: ``remove_countdown_rules {"remove_all": true}`` then
  ``add_countdown_rule {"enable": true, "delay": s, "desired_states": {"on": false}}``,
  in the same round trip as the switch-on; ``get_countdown_rules {"start_index": 0}``
  lists them (never with null params: a P110 answers -1008 to those);
- the coarser backstop: ``get_auto_off_config`` and ``set_auto_off_config
  {"enable", "delay_min"}`` (python-kasa's ``AutoOff`` module), whole minutes
  after any switch-on, restored to the lab's own setting on close.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import kasa

from luvd.errors import LightsUnavailable
from luvd.lights.kasa import KasaPlug

log = logging.getLogger(__name__)

_CLEAR = {"remove_countdown_rules": {"remove_all": True}}


class SmartLight(KasaPlug):
    """One SMART plug."""

    family = kasa.DeviceFamily.SmartTapoPlug
    #: The plug's own auto-off setting, while luvd holds it as a backstop (``{}``: the plug has none to hold).
    _auto_off_saved: dict[str, Any] | None = None

    async def set(self, on: bool, *, deadman_s: float | None = None) -> None:
        request: dict[str, Any] = {"set_device_info": {"device_on": on}}
        arm = on and deadman_s is not None and self._deadman is not False
        if arm:
            assert deadman_s is not None
            # Plugs count whole seconds; rounding down keeps the bound.
            rule = {"enable": True, "delay": max(1, math.floor(deadman_s)), "desired_states": {"on": False}}
            request |= _CLEAR | {"add_countdown_rule": rule}
            await self._hold_auto_off(deadman_s)
        elif not on and self._deadman:
            request |= _CLEAR  # so that it cannot cut a later, manual switch-on
        self._asked(on, deadman_s)
        response = await self._query(request)
        self._result(response, "set_device_info")
        if arm:
            self._note_deadman(
                all(_ok(response, method) for method in ("remove_countdown_rules", "add_countdown_rule"))
            )

    async def state(self) -> bool:
        info = self._result(await self._query({"get_device_info": None}), "get_device_info")
        on = info.get("device_on")
        if not isinstance(on, bool):
            raise LightsUnavailable(f"plug {self.name!r} at {self.where} sent device info without device_on")
        return on

    async def probe_deadman(self) -> bool:
        """Ask whether the plug takes countdown rules, and clear any stale one (a dead daemon's).

        Two methods, so that a plug without countdowns answers with an error
        code in place of a result instead of failing the whole request.
        """
        response = await self._query(_CLEAR | {"get_countdown_rules": {"start_index": 0}})
        self._deadman = _ok(response, "remove_countdown_rules") and _ok(response, "get_countdown_rules")
        return self._deadman

    async def close(self) -> None:
        saved, self._auto_off_saved = self._auto_off_saved, None
        if saved is not None and self._device is not None:
            try:
                await self._query({"set_auto_off_config": saved})
            except LightsUnavailable as exc:
                log.warning("plug %r: could not restore its auto-off setting %s: %s", self.name, saved, exc)
        await super().close()

    async def _hold_auto_off(self, deadman_s: float) -> None:
        """Set the plug's auto-off to the whole minutes just past the dead-man, once; a plug without it is no error."""
        if self._auto_off_saved is not None:
            return
        minutes = max(1, math.ceil(deadman_s / 60))
        response = await self._query({"get_auto_off_config": {"start_index": 0}})
        current = response.get("get_auto_off_config")
        if not isinstance(current, dict) or {"enable", "delay_min"} - current.keys():
            log.info("plug %r at %s has no auto-off; the countdown rule is its only backstop", self.name, self.where)
            self._auto_off_saved = {}
            return
        wanted = {"enable": True, "delay_min": minutes}
        if {k: current[k] for k in wanted} != wanted:
            response = await self._query({"set_auto_off_config": wanted})
            if not _ok(response, "set_auto_off_config"):
                log.warning("plug %r at %s refused auto-off %s", self.name, self.where, wanted)
                self._auto_off_saved = {}
                return
        self._auto_off_saved = {"enable": current["enable"], "delay_min": current["delay_min"]}

    def _result(self, response: dict[str, Any], method: str) -> dict[str, Any]:
        result = response.get(method)
        if isinstance(result, kasa.exceptions.SmartErrorCode):
            raise LightsUnavailable(
                f"plug {self.name!r} at {self.where}: {method} failed: {result.name} ({result.value})"
            )
        if not isinstance(result, dict):
            raise LightsUnavailable(f"plug {self.name!r} at {self.where}: no {method} in its answer")
        return result


def _ok(response: dict[str, Any], method: str) -> bool:
    """Whether one method of a multi-request succeeded (python-kasa puts the error code in place of its result)."""
    return method in response and not isinstance(response[method], kasa.exceptions.SmartErrorCode)
