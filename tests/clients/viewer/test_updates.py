"""The viewer's WebSocket messages and a browser's bounded outbox."""

from __future__ import annotations

import asyncio

import pytest
from luvd_clients.viewer.updates import STRIP, Outbox, pack, unpack


def test_an_update_carries_its_header_and_pictures_in_order() -> None:
    data = pack(
        "pair", {"camera": "cam0", "seq": 7}, [("std", "image/jpeg", b"\xff\xd8abc"), ("uv", "image/jpeg", b"xy")]
    )
    header, blobs = unpack(data)
    assert header["type"] == "pair" and header["camera"] == "cam0" and header["seq"] == 7
    assert [b["name"] for b in header["blobs"]] == ["std", "uv"]
    assert blobs == {"std": b"\xff\xd8abc", "uv": b"xy"}
    with pytest.raises(ValueError, match="accounts for"):
        unpack(data + b"extra")


def test_non_finite_numbers_are_refused_not_sent_as_invalid_json() -> None:
    with pytest.raises(ValueError):
        pack("status", {"x": float("nan")})


async def test_the_outbox_keeps_the_newest_update_per_slot_and_hands_them_over_oldest_first() -> None:
    box = Outbox(strip=3)
    box.offer("live/cam0", b"frame1")
    box.offer("status", b"s1")
    box.offer("live/cam0", b"frame2")
    assert len(box) == 2 and box.superseded == 1
    assert await box.take() == [b"s1", b"frame2"]
    assert len(box) == 0


async def test_the_outbox_holds_at_most_strip_pairs_and_take_waits_for_an_update() -> None:
    box = Outbox(strip=2, initial=[("status", b"s")])
    for i in range(5):
        box.offer(f"{STRIP}{i}", f"pair{i}".encode())
    assert [slot for slot, _ in box.items()] == ["status", f"{STRIP}3", f"{STRIP}4"]
    await box.take()
    waiting = asyncio.create_task(box.take())
    await asyncio.sleep(0)  # let it start waiting: it must not return empty-handed
    assert not waiting.done()
    box.offer("rig", b"r")
    assert await asyncio.wait_for(waiting, 1.0) == [b"r"]


def test_the_strip_lets_the_first_offered_pair_go_first_even_if_it_was_updated_since() -> None:
    box = Outbox(strip=2)
    box.offer(f"{STRIP}A", b"a")
    box.offer(f"{STRIP}B", b"b")
    box.offer(f"{STRIP}A", b"a labelled")  # an update keeps A's place: it is still the oldest
    box.offer(f"{STRIP}C", b"c")
    assert [slot for slot, _ in box.items()] == [f"{STRIP}B", f"{STRIP}C"]


def test_an_outbox_needs_room_for_a_pair() -> None:
    with pytest.raises(ValueError, match="at least one"):
        Outbox(strip=0)
