"""The daemon's status: round trips, unknown fields ignored, bad known ones refused."""

from __future__ import annotations

import msgpack
import pytest

from luvd.protocol import (
    ProtocolError,
    Status,
)
from tests.protocol.helpers import make_status, pack


@pytest.mark.parametrize("last", [450.5, None])
def test_status_round_trip(last: float | None) -> None:
    status = make_status(last_cycle_ms=last)
    assert Status.decode(status.encode()) == status


def test_status_ignores_unknown_fields_rejects_bad_ones() -> None:
    wire = make_status().to_map()
    wire["load"] = 0.5
    wire["lights"]["uv"]["watts"] = 30
    assert Status.decode(pack(wire)) == make_status()
    for change, fragment in [
        ({"state": "sleeping"}, "state"),
        ({"v": 0}, "v=0"),
        ({"uv_on": 1}, "uv_on"),
        ({"queue": {"length": 1}}, "per_robot"),
        ({"cameras": {"cam0": {"ok": True, "warnings": [1]}}}, "warnings"),
        ({"lights": {"uv": {"role": "uv", "on": "yes", "reachable": True}}}, "on"),
        ({"errors": {"SCENE_MOVED": 1.5}}, "errors"),
        ({"pairs_per_robot": {"arm-1": "many"}}, "pairs_per_robot"),
        ({"pairs_per_robot": {"bad robot": 1}}, "pairs_per_robot"),
        ({"verification_failures": [1]}, "verification_failures"),
    ]:
        with pytest.raises(ProtocolError, match=fragment):
            Status.decode(pack(wire | change))


def test_status_from_a_daemon_without_per_robot_counts_decodes_them_empty() -> None:
    wire = make_status().to_map()
    del wire["pairs_per_robot"], wire["verification_failures"]
    decoded = Status.decode(pack(wire))
    assert decoded.pairs_per_robot == {} and decoded.verification_failures == {}


def test_warnings_travel_only_when_there_are_some_so_a_status_without_keeps_its_bytes() -> None:
    quiet = make_status()
    assert "warnings" not in quiet.to_map() and "warnings" not in msgpack.unpackb(quiet.encode())
    warned = make_status(warnings=["the CA ca.pem expires on 2027-01-01, in 12 days: make a new CA"])
    assert warned.to_map()["warnings"] == warned.warnings
    assert Status.decode(warned.encode()) == warned
    assert Status.decode(pack(quiet.to_map() | {"warnings": None})).warnings == []
    with pytest.raises(ProtocolError, match="warnings"):
        Status.decode(pack(quiet.to_map() | {"warnings": "expiring"}))
