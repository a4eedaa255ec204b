"""Protocol v1 on the wire, byte for byte: the encoders write what the fixtures hold, and read it back."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.protocol import golden_cases as cases

GOLDEN: dict[str, bytes] = {
    name: bytes.fromhex(text)
    for name, text in json.loads((Path(__file__).parent / "golden" / "v1.json").read_text()).items()
}


def test_every_case_has_a_fixture_and_every_fixture_a_case() -> None:
    built = {name for case in cases.builders() for name in cases.encodings(case)}
    assert built == set(GOLDEN)


@pytest.mark.parametrize("case", sorted(cases.builders()))
def test_encoders_write_the_pinned_bytes(case: str) -> None:
    for name, data in cases.encodings(case).items():
        assert data == GOLDEN[name], name


def equal(a: Any, b: Any) -> bool:
    """Value equality, or for messages holding images (compared by identity) equality of their wire maps."""
    if type(a) is not type(b):
        return False
    return a == b or a.to_map() == b.to_map()


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_the_pinned_bytes_decode_to_the_message_and_back(name: str) -> None:
    case, _, enc = name.partition("/")
    decode, encs = cases.DECODERS[cases.family(case)]
    message = decode(GOLDEN[name])
    assert (message.encode(enc) if encs else message.encode()) == GOLDEN[name]
    built = cases.builders()[case]()
    if enc:
        assert message.to_map(enc) == built.to_map(enc)
    else:
        assert equal(message, built)
