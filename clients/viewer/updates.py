"""What the viewer sends a browser, and how much of it may wait.

**One binary WebSocket message per update**: a 4-byte big-endian length, a
UTF-8 JSON header, then the pictures the header lists (``blobs``: name,
MIME type and size, in order). Pictures travel as bytes, not base64 in
JSON: a third less data and no decoding in the page.

**Newest first, never a backlog.** Every update has a *slot* (``live/cam0``,
``status``, ``strip/<pair id>``...). A browser's :class:`Outbox` holds only
the newest update per slot, so a browser on a slow link sees fewer frames,
never older ones, and the viewer's memory per browser is bounded by the
number of slots, whatever the browser does. The viewer's own snapshot of
the rig, which a browser gets on connecting, is an outbox nobody drains.
"""

from __future__ import annotations

import asyncio
import json
import struct
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from typing import Any

#: Slots whose names start with this are the strip of recent pairs: at most
#: ``strip`` of them are kept, the first offered going first (a pair updated
#: later, once labelled, keeps its place in that order).
STRIP = "strip/"
_LENGTH = struct.Struct(">I")

#: A picture in an update: (name, MIME type, bytes).
Blob = tuple[str, str, bytes]


def pack(kind: str, header: dict[str, Any], blobs: Sequence[Blob] = ()) -> bytes:
    """One update as its WebSocket message."""
    head = {"type": kind, **header, "blobs": [{"name": n, "mime": m, "size": len(b)} for n, m, b in blobs]}
    text = json.dumps(head, separators=(",", ":"), allow_nan=False).encode()
    return b"".join([_LENGTH.pack(len(text)), text, *(b for _, _, b in blobs)])


def unpack(data: bytes) -> tuple[dict[str, Any], dict[str, bytes]]:
    """The header and the pictures (by name) of one update: what the page does, in Python."""
    (n,) = _LENGTH.unpack_from(data)
    header = json.loads(data[_LENGTH.size : _LENGTH.size + n])
    blobs, at = {}, _LENGTH.size + n
    for blob in header["blobs"]:
        blobs[blob["name"]] = data[at : at + blob["size"]]
        at += blob["size"]
    if at != len(data):
        raise ValueError(f"an update of {len(data)} bytes whose header accounts for {at}")
    return header, blobs


class Outbox:
    """The updates one browser has yet to receive: the newest per slot."""

    def __init__(self, strip: int, initial: Iterable[tuple[str, bytes]] = ()) -> None:
        if strip < 1:
            raise ValueError(f"the strip holds at least one pair, got {strip}")
        self.strip = strip
        self._slots: OrderedDict[str, bytes] = OrderedDict()
        #: The strip's slots in the order they were first offered, sent or not.
        self._strip: OrderedDict[str, None] = OrderedDict()
        self._ready = asyncio.Event()
        #: Updates replaced by a newer one before they were sent.
        self.superseded = 0
        for slot, data in initial:
            self.offer(slot, data)

    def offer(self, slot: str, data: bytes) -> None:
        if self._slots.pop(slot, None) is not None:
            self.superseded += 1
        self._slots[slot] = data
        if slot.startswith(STRIP):
            self._strip.setdefault(slot)
            while len(self._strip) > self.strip:
                old, _ = self._strip.popitem(last=False)
                self._slots.pop(old, None)
        self._ready.set()

    def items(self) -> list[tuple[str, bytes]]:
        """What is waiting, oldest first, left in place (the snapshot's use)."""
        return list(self._slots.items())

    def __len__(self) -> int:
        return len(self._slots)

    async def take(self) -> list[bytes]:
        """Wait for at least one update, then hand over everything waiting, oldest first."""
        while not self._slots:
            self._ready.clear()
            await self._ready.wait()
        out = list(self._slots.values())
        self._slots.clear()
        self._ready.clear()
        return out
