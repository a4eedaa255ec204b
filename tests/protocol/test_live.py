"""Live frames: round trips, never UV."""

from __future__ import annotations

import numpy as np
import pytest

from luvd.protocol import (
    LiveFrame,
    ProtocolError,
)
from tests.protocol.helpers import make_live, pack


@pytest.mark.parametrize("enc", ["raw", "png"])
def test_live_frame_round_trip(enc: str) -> None:
    frame = make_live()
    back = LiveFrame.decode(frame.encode(enc))
    assert (back.rig, back.camera, back.seq, back.t, back.lighting, back.exposure, back.gain) == (
        "lab",
        "cam0",
        9,
        1_700_000_000.5,
        "white",
        100.0,
        20.0,
    )
    assert np.array_equal(back.image, frame.image)
    assert back.key == "luv/lab/live/cam0"


def test_live_frame_is_never_uv() -> None:
    with pytest.raises(ProtocolError, match="lighting"):
        make_live(lighting="uv")
    wire = make_live().to_map() | {"lighting": "uv"}
    with pytest.raises(ProtocolError, match="lighting"):
        LiveFrame.decode(pack(wire))


def test_live_frame_ignores_unknown_fields_rejects_unknown_v() -> None:
    wire = make_live().to_map() | {"fps": 10.0}
    assert LiveFrame.decode(pack(wire)).seq == 9
    with pytest.raises(ProtocolError, match="v=3"):
        LiveFrame.decode(pack(wire | {"v": 3}))
    with pytest.raises(ProtocolError, match="gain"):
        LiveFrame.decode(pack(wire | {"gain": True}))
