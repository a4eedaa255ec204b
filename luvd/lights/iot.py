"""Legacy Kasa plugs (HS100/103/105/110, KP100/105/115, EP10, HS200/220) in python-kasa's IOT protocol.

IOT requests are JSON maps of module to method: ``system.set_relay_state``
switches, ``system.get_sysinfo`` reads ``relay_state`` back, and the
``count_down`` module holds the one countdown rule the UV dead-man is. The
switch and the rule travel in one request, so the rule is armed in the same
round trip as the switch-on.
"""

from __future__ import annotations

import math
from typing import Any

import kasa

from luvd.errors import LightsUnavailable
from luvd.lights.kasa import KasaPlug

DEADMAN_RULE_NAME = "luvd-uv-deadman"


class IotLight(KasaPlug):
    """One IOT plug."""

    family = kasa.DeviceFamily.IotSmartPlugSwitch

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
        self._asked(on, deadman_s)
        response = await self._query(request)
        _check(response, "system", "set_relay_state", self)
        if arm:
            result = response.get("count_down", {})
            self._note_deadman(
                isinstance(result, dict)
                and bool(result)
                and all(isinstance(v, dict) and v.get("err_code") == 0 for v in result.values())
            )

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


def _check(response: dict[str, Any], module: str, method: str, light: KasaPlug) -> dict[str, Any]:
    result = response.get(module, {}).get(method) if isinstance(response.get(module), dict) else None
    if not isinstance(result, dict):
        raise LightsUnavailable(f"plug {light.name!r} at {light.where}: no {module}.{method} in its answer")
    if result.get("err_code", 0) != 0:
        raise LightsUnavailable(
            f"plug {light.name!r} at {light.where}: {module}.{method} failed: {result.get('err_msg', result.get('err_code'))}"
        )
    return result
