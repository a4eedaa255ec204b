"""Helpers shared by the integration tests."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable

import pytest
import zenoh

from luvd import protocol
from luvd.bus import Bus, Inbox

#: Bound for waits that should end at once; only there so a broken daemon fails instead of hanging.
HANG_S = 15.0


@contextlib.asynccontextmanager
async def subscription(bus: Bus, key: str) -> AsyncIterator[asyncio.Queue[tuple[str, bytes]]]:
    """``(key, payload)`` of every sample on ``key``, copied out on arrival.

    Large payloads arrive in Zenoh shared memory, and with the daemon in this
    process a sample held for a while can be overwritten by later messages
    (zenoh 1.10). Copying in the callback keeps what was received, so the
    checks judge the daemon and not that. (``Bus.subscribe`` copies too; this
    keeps the tests independent of the code under test.)
    """
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue[tuple[str, bytes]] = asyncio.Queue()

    def on_sample(sample: zenoh.Sample) -> None:
        item = (str(sample.key_expr), sample.payload.to_bytes())
        with contextlib.suppress(RuntimeError):  # the loop is gone: the test is over
            loop.call_soon_threadsafe(queue.put_nowait, item)

    sub = bus.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample))
    try:
        yield queue
    finally:
        await asyncio.to_thread(sub.undeclare)


async def wait_status(
    inbox: Inbox[zenoh.Sample],
    predicate: Callable[[protocol.Status], bool],
    what: str,
    *,
    after: float,
    timeout: float = HANG_S,
) -> protocol.Status:
    """The first status built after unix time ``after`` that satisfies ``predicate``."""
    deadline = time.monotonic() + timeout
    last: protocol.Status | None = None
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            pytest.fail(f"no status with {what} within {timeout} s; last: {last}")
        try:
            sample = await asyncio.wait_for(inbox.get(), remaining)
        except TimeoutError:
            continue
        status = protocol.Status.decode(sample.payload.to_bytes())
        if status.t <= after:
            continue
        last = status
        if predicate(status):
            return status
