"""Labeller status: round trips, unknown fields ignored, bad known ones refused."""

from __future__ import annotations

import pytest

from luvd.protocol import (
    LabellerStatus,
    ProtocolError,
)
from tests.protocol.helpers import make_worker_status, pack


@pytest.mark.parametrize("last", [6.5, None])
def test_labeller_status_round_trip(last: float | None) -> None:
    status = make_worker_status(last_label_ms=last)
    assert LabellerStatus.decode(status.encode()) == status
    assert status.dropped_total == 4


def test_labeller_status_ignores_unknown_fields_rejects_bad_ones() -> None:
    wire = make_worker_status().to_map()
    wire["gpu_mem"] = 0
    assert LabellerStatus.decode(pack(wire)) == make_worker_status()
    for change, fragment in [
        ({"state": "idle"}, "state"),
        ({"v": 9}, "v=9"),
        ({"labelled": -1}, "labelled"),
        ({"behind": True}, "behind"),
        ({"peers": ["w/1"]}, "peers"),
        ({"dropped": {"behind": 1.0}}, "dropped"),
        ({"dropped": {1: 1}}, "map key"),
        ({"queue_limit": 0}, "queue_limit"),
        ({"worker": "*"}, "worker"),
    ]:
        with pytest.raises(ProtocolError, match=fragment):
            LabellerStatus.decode(pack(wire | change))
