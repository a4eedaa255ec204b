"""Service tasks of a long-running worker: run until told to stop, and die loudly.

Every worker (labeller, storage writer) runs a few tasks that are meant to
run forever. One that ends early has crashed, even if quietly; a worker
that kept going without it would look alive and do nothing, so it stops
with the task's error instead, and systemd restarts it.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
from collections.abc import Awaitable, Callable, Sequence
from typing import TypeVar

from luvd.errors import LuvdError

T = TypeVar("T")


async def until_stopped(
    stop: asyncio.Event, tasks: Sequence[asyncio.Task[None]], *, error: type[LuvdError], what: str
) -> None:
    """Wait for ``stop``; if a task ends first, raise its exception (or ``error``)."""
    stopper = asyncio.create_task(stop.wait())
    try:
        done, _ = await asyncio.wait({stopper, *tasks}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        stopper.cancel()
    for task in done:
        if task is not stopper:
            if task.cancelled():
                raise error(f"{what} task {task.get_name()!r} was cancelled")
            exc = task.exception()
            raise exc if exc is not None else error(f"{what} task {task.get_name()!r} ended")


async def cancel_all(tasks: Sequence[asyncio.Task[None]]) -> None:
    """Cancel ``tasks`` and wait until every one has finished."""
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


async def unless_stopped(stop: asyncio.Event, step: Awaitable[T]) -> T | None:
    """``step``'s result, or ``None`` (``step`` cancelled) if ``stop`` is set first.

    For what may wait a long time before the service runs, such as a
    router that is not up yet: a SIGTERM must end the process then too.
    """
    task = asyncio.ensure_future(step)
    stopper = asyncio.ensure_future(stop.wait())
    try:
        await asyncio.wait({task, stopper}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        stopper.cancel()
    if task.done():
        return task.result()
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)
    return None


async def run_until_signalled(run: Callable[[asyncio.Event], Awaitable[None]]) -> None:
    """``run(stop)``, with ``stop`` set by SIGTERM (systemd) or SIGINT (Ctrl-C).

    Every long-running luvd process stops the same way: finish cleanly on a
    signal (UV off, queues drained) rather than die where it stood.
    """
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    await run(stop)


async def terminate(proc: asyncio.subprocess.Process, timeout: float = 10.0) -> int:
    """SIGTERM a child and wait for it; SIGKILL if it has not gone within ``timeout`` s. Its exit code."""
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            proc.terminate()
        try:
            await asyncio.wait_for(proc.wait(), timeout)
        except TimeoutError:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
            await proc.wait()
    assert proc.returncode is not None
    return proc.returncode
