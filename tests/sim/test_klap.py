"""The simulator's KLAP v2 against python-kasa's own: the same proofs, and each side reads what the other wrote."""

from __future__ import annotations

import secrets

import kasa
import pytest
from kasa.transports.klaptransport import KlapEncryptionSession, KlapTransportV2

from luvd.sim.klap import KlapError, KlapSession, auth_hash

CREDENTIALS = kasa.Credentials("lab@example.org", "uv-s3cret")


def pair() -> tuple[KlapSession, KlapEncryptionSession]:
    auth = auth_hash(CREDENTIALS.username, CREDENTIALS.password)
    plug = KlapSession(secrets.token_bytes(16), auth)
    return plug, KlapEncryptionSession(plug.client_seed, plug.plug_seed, auth)


def test_the_credentials_hash_is_python_kasas() -> None:
    assert auth_hash(CREDENTIALS.username, CREDENTIALS.password) == KlapTransportV2.generate_auth_hash(CREDENTIALS)


def test_each_side_proves_the_credentials_as_the_other_expects() -> None:
    auth = auth_hash(CREDENTIALS.username, CREDENTIALS.password)
    plug = KlapSession(secrets.token_bytes(16), auth)
    reply = plug.handshake1_reply()
    seed, proof = reply[:16], reply[16:]
    assert proof == KlapTransportV2.handshake1_seed_auth_hash(plug.client_seed, seed, auth)
    assert not plug.confirmed
    assert plug.confirm(KlapTransportV2.handshake2_seed_auth_hash(plug.client_seed, seed, auth))
    wrong = auth_hash(CREDENTIALS.username, "not-it")
    assert not KlapSession(plug.client_seed, auth, seed).confirm(
        KlapTransportV2.handshake2_seed_auth_hash(plug.client_seed, seed, wrong)
    )


def test_requests_and_answers_cross_between_the_implementations() -> None:
    plug, client = pair()
    assert plug.seq == client._seq
    for text in ('{"method": "get_device_info"}', "x" * 16, "é" * 100):
        message, seq = client.encrypt(text)
        assert plug.decrypt(seq, message) == text.encode()
        answer = plug.encrypt(seq, b'{"error_code": 0}')
        assert client.is_signed(answer, seq)
        assert client.decrypt(answer) == '{"error_code": 0}'


@pytest.mark.parametrize("damage", ["signature", "body", "seq", "length"])
def test_a_message_not_of_this_session_is_refused(damage: str) -> None:
    plug, client = pair()
    message, seq = client.encrypt('{"method": "set_device_info", "params": {"device_on": true}}')
    if damage == "signature":
        message = bytes([message[0] ^ 1]) + message[1:]
    elif damage == "body":
        message = message[:-1] + bytes([message[-1] ^ 1])
    elif damage == "seq":
        seq += 1
    else:
        message = message[:-3]
    with pytest.raises(KlapError):
        plug.decrypt(seq, message)


def test_a_seed_of_the_wrong_size_is_refused() -> None:
    with pytest.raises(KlapError, match="16-byte seed"):
        KlapSession(b"short", auth_hash("u", "p"))
