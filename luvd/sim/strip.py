"""A legacy Kasa power strip on loopback (HS300): one IOT network side, six sockets, each its own relay and lamp.

A strip answers like a plug, with two differences that break a driver
written for single plugs. Its sysinfo has no top-level ``relay_state``: each
socket's state is an entry of ``children``. And a request without a
``context`` addresses every socket at once, so that switching "the plug"
switches every lamp on the strip; a request for one socket carries
``{"context": {"child_ids": [id]}}``, the socket's id being the strip's
``deviceId`` and the socket's index in two digits. Countdown rules are kept
per socket, so each socket's dead-man fires on its own.

The shapes follow python-kasa's HS300 fixtures. The strip reads energy
(``feature`` holds ``ENE``) as the real one does, and reports none drawn:
luvd never reads it, but python-kasa asks on connecting.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from luvd.sim.plug import ERR_NO_ENTRY, SimPlug, _DeviceError
from luvd.sim.relay import Relay
from luvd.sim.world import lamp_file

#: Sockets on an HS300.
HS300_OUTLETS = 6


class SimStrip(SimPlug):
    """One simulated strip: its sockets are ``outlets``, each named after the strip and its number from 1."""

    model = "HS300"

    def __init__(
        self, host: str = "127.0.0.1", port: int = 0, *, outlets: int = HS300_OUTLETS, **physical: Any
    ) -> None:
        """``physical``: the relays and lamps, as :class:`~luvd.sim.relay.SimulatedPlug` takes them."""
        super().__init__(host, port, **physical)
        if not 1 <= outlets <= 16:
            raise ValueError(f"a strip has 1 to 16 outlets, got {outlets}")
        self.outlets = tuple(self.relay.sibling(f"{self.alias} {i + 1}") for i in range(outlets))
        self.relay = self.outlets[0]
        self._modules["emeter"] = {
            "get_realtime": self._get_realtime,
            "get_daystat": lambda relay, args: {"day_list": []},
            "get_monthstat": lambda relay, args: {"month_list": []},
        }

    @property
    def relays(self) -> tuple[Relay, ...]:
        return self.outlets

    @property
    def sockets_on(self) -> list[bool]:
        """Each socket's relay state, as the strip reports it."""
        return [socket.on for socket in self.outlets]

    def outlet_lamp(self, index: int) -> Path:
        """The world file of one socket's lamp (also published under the socket's name)."""
        return lamp_file(self.world_dir, self.host, self.port, index)

    def child_id(self, index: int) -> str:
        return f"{self._identity['deviceId']}{index:02d}"

    def _attach_lamps(self) -> None:
        for i, relay in enumerate(self.outlets):
            relay.attach(*(lamp_file(self.world_dir, self.host, self.port, key) for key in (i, relay.alias)))

    def _targets(self, context: Any) -> tuple[Relay, ...]:
        """The sockets ``context.child_ids`` names; every socket when there is no context, as the firmware does."""
        if context is None:
            return self.outlets
        ids = context.get("child_ids") if isinstance(context, dict) else None
        if not isinstance(ids, list) or not ids:
            raise _DeviceError(ERR_NO_ENTRY, "child id not exist")
        by_id = {self.child_id(i): relay for i, relay in enumerate(self.outlets)}
        if not all(isinstance(cid, str) and cid in by_id for cid in ids):
            raise _DeviceError(ERR_NO_ENTRY, "child id not exist")
        return tuple(by_id[cid] for cid in ids)

    def _get_sysinfo(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        return {
            "sw_ver": "1.0.12 Build 220121 Rel.175814",
            "hw_ver": "2.0",
            "model": "HS300(US)",
            "mic_type": "IOT.SMARTPLUGSWITCH",
            "alias": self.alias,
            **self._identity,
            "rssi": -44,
            "feature": "TIM:ENE",
            "updating": 0,
            "led_off": self._led_off,
            "latitude_i": 0,
            "longitude_i": 0,
            "status": "new",
            "child_num": len(self.outlets),
            "children": [
                {
                    "id": self.child_id(i),
                    "state": int(socket.on),
                    "alias": socket.alias,
                    "on_time": socket.on_time_s,
                    "next_action": {"type": -1},
                }
                for i, socket in enumerate(self.outlets)
            ],
        }

    def _get_realtime(self, relay: Relay, args: dict[str, Any]) -> dict[str, Any]:
        slot = self.outlets.index(relay)
        return {"slot_id": slot, "voltage_mv": 120000, "current_ma": 0, "power_mw": 0, "total_wh": 0}
