"""What every message shares: the error type, floats on the wire, and decoders that raise only ProtocolError."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from luvd.errors import CaptureError, LuvdError
from luvd.protocol import (
    CameraShot,
    LiveFrame,
    PairMessage,
    ProtocolError,
    Status,
    decode_reply,
)
from tests.protocol.helpers import examples, make_pair, make_reply, make_shot, msgpack_values, pack


def test_protocol_error_is_a_luvd_error_with_its_own_code() -> None:
    assert issubclass(ProtocolError, LuvdError) and not issubclass(ProtocolError, CaptureError)
    assert ProtocolError.code == "PROTOCOL"
    with pytest.raises(ProtocolError, match="msgpack"):
        decode_reply(b"\xc1")


def test_numpy_scalars_are_encoded_as_floats() -> None:
    shot = make_shot()
    shot = CameraShot(
        **{
            **{k: getattr(shot, k) for k in ("std", "uv", "t_uv", "uv_fused", "white_balance_k")},
            "t_std": np.float64(1.5),
            "std_exposure": np.float32(100),
            "std_gain": np.int64(20),
            "uv_exposures": [np.float32(100.0), np.float32(60.0), np.float32(20.0)],
            "uv_gain": np.float32(2),
            "verify": {"white_ratio": np.float32(0.5), "uv_ratio": np.float64(0.25), "motion": np.float32(1)},
        }
    )
    pair = PairMessage(
        **{
            **{k: getattr(make_pair(), k) for k in ("pair_id", "seq", "rig", "robot", "request_id", "lights")},
            "t_request": np.float64(1.0),
            "t_published": np.float32(2.0),
            "cameras": {"cam0": shot},
        }
    )
    back = PairMessage.decode(pair.encode()).cameras["cam0"]
    assert back.verify == {"white_ratio": 0.5, "uv_ratio": 0.25, "motion": 1.0}
    assert back.uv_exposures == [100.0, 60.0, 20.0] and back.std_gain == 20.0
    reply = make_reply(timings={k: np.float32(1.5) for k in ("queued_ms", "std_ms", "uv_ms", "cycle_ms", "total_ms")})
    assert decode_reply(reply.encode()).timings["uv_ms"] == 1.5


DAEMON_DECODERS = [decode_reply, PairMessage.decode, LiveFrame.decode, Status.decode]


@settings(max_examples=examples(300), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.binary(max_size=200)
    | msgpack_values.map(pack)
    | msgpack_values.map(lambda v: pack({"v": 1, "ok": True, "x": v}))
)
def test_daemon_message_decoders_raise_only_protocol_error(data: bytes) -> None:
    for decoder in DAEMON_DECODERS:
        try:
            decoder(data)
        except ProtocolError:
            pass
