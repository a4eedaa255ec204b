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


def test_a_reason_names_the_map_entry_and_shows_the_value() -> None:
    wire = make_pair().to_map()
    wire["cameras"]["cam1"]["t_std"] = "now"
    with pytest.raises(ProtocolError) as info:
        PairMessage.decode(pack(wire))
    assert str(info.value) == "field 'pair.cameras.cam1.t_std' must be a float, got a str"


def test_a_bad_map_key_is_shown_with_the_rule_it_breaks() -> None:
    wire = make_pair().to_map()
    wire["cameras"]["c*"] = wire["cameras"].pop("cam1")
    with pytest.raises(
        ProtocolError, match=r"'pair.cameras' has a map key that must be a camera name .* got str 'c\*'"
    ):
        PairMessage.decode(pack(wire))


def test_what_python_builds_wrongly_is_refused_before_it_reaches_the_wire() -> None:
    pair = make_pair()
    fields = {f: getattr(pair, f) for f in pair.__struct_fields__ if not f.startswith("_")}
    odd = PairMessage(**{**fields, "cameras": {"cam0": {"std": None}}})  # a map where a shot belongs
    with pytest.raises(ProtocolError, match=r"'pair.cameras.cam0.std' must be a map, got nil"):
        odd.encode()
    with pytest.raises(ProtocolError, match="'seq' must be an int >= 0"):
        PairMessage(**{**fields, "seq": -1})
