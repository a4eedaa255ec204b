"""Legacy Kasa plugs (HS100/103/105/110, KP100/105/115, EP10, HS200/220) in python-kasa's IOT protocol.

IOT requests are JSON maps of module to method: ``system.set_relay_state``
switches, ``system.get_sysinfo`` reads ``relay_state`` back, and the
``count_down`` module holds the one countdown rule the UV dead-man is. The
switch and the rule travel in one request, so the rule is armed in the same
round trip as the switch-on.

A power strip (HS300, KP303, KP400) takes the same requests, but one
without a ``context`` acts on every socket, and its sysinfo has a
``children`` entry per socket instead of a ``relay_state``. A light with an
``outlet`` therefore names its socket's id in every request's
``{"context": {"child_ids": [...]}}`` (as python-kasa's ``IotStripPlug``
does) and reads its state from that socket's entry. A strip without an
``outlet``, or an ``outlet`` on a single plug, is refused before anything is
sent.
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
    #: The socket's id on a strip; ``None`` on a single plug.
    _child: str | None = None

    def _fits(self, device: kasa.Device) -> None:
        sockets = [(getattr(child, "child_id", ""), child.alias or "") for child in device.children]
        outlet, at = self.config.outlet, f"{device.model} at {self.where}"
        listing = ", ".join(f"{i} {alias!r}" for i, (_, alias) in enumerate(sockets))
        if outlet is None:
            if sockets:
                raise self._misfits(
                    "outlet", f"the {at} is a strip with sockets {listing}: name one, or luvd would switch them all"
                )
            return
        if not sockets:
            raise self._misfits("outlet", f"the {at} is a single plug, not a strip: remove outlet")
        found = [cid for i, (cid, alias) in enumerate(sockets) if outlet in (i, alias)]
        if not found:
            quoted = isinstance(outlet, str) and outlet.isdigit()
            hint = f" (an index is written without quotes: outlet = {outlet})" if quoted else ""
            raise self._misfits("outlet", f"the {at} has no socket {outlet!r}; its sockets are {listing}{hint}")
        self._child = found[0]

    def _addressed(self, request: dict[str, Any]) -> dict[str, Any]:
        return request if self._child is None else {"context": {"child_ids": [self._child]}, **request}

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
        if self._child is not None:
            sockets = info.get("children")
            found = (
                (c for c in sockets if isinstance(c, dict) and c.get("id") == self._child)
                if isinstance(sockets, list)
                else ()
            )
            relay = next((c.get("state") for c in found), None)
        else:
            relay = info.get("relay_state")
        if relay not in (0, 1):
            raise LightsUnavailable(
                f"plug {self.name!r} at {self.where} sent sysinfo without {'its socket' if self._child else 'a'} relay state"
            )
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
