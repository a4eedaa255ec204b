"""The queue of capture requests in front of the one set of lights.

The lights are shared, so cycles are strictly serial, and what the queue
decides is who goes next and who goes together:

- robots are served round-robin, so a chatty robot cannot starve a quiet one;
- every robot's oldest waiting request that arrived within the coalescing
  window of the batch's first joins the same light cycle (each robot is
  waiting, so every scene is still; one cycle serves them all);
- a request that cannot be served by its deadline is answered
  ``DEADLINE_EXCEEDED`` at the deadline, not when its turn comes;
- when the queue is full the answer is ``QUEUE_FULL`` at once: a fast "no"
  lets a robot do something useful instead of waiting to time out.
"""

from __future__ import annotations

import asyncio
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from luvd.config import CaptureConfig
from luvd.errors import CaptureError, DeadlineExceeded, QueueFull, ShuttingDown
from luvd.protocol import CaptureRequest

#: A robot that asked within this many seconds is expected to ask again soon,
#: so a batch waits (up to the coalescing window) for it to join.
ACTIVE_S = 2.0
#: Idle robots are forgotten only once more than this many are known, so a
#: normal rig never loses its round-robin order.
FORGET_AFTER_ROBOTS = 256


@dataclass(eq=False)
class Ticket:
    """One request on its way through the daemon."""

    request: CaptureRequest
    t_arrival: float
    deadline: float
    future: asyncio.Future[Any] = field(repr=False)
    t_dequeued: float | None = None
    #: Called at once, in the resolving call, with the finished ticket: the
    #: daemon answers the robot from here without another trip round the loop.
    on_done: Callable[[Ticket], None] | None = field(default=None, repr=False)
    #: Whatever the capture loop wants to keep with the ticket (the pair).
    outcome: Any = field(default=None, repr=False)
    #: The failure of the last attempt, named if the deadline then passes.
    last_error: CaptureError | None = field(default=None, repr=False)
    _timer: asyncio.TimerHandle | None = field(default=None, repr=False)

    @property
    def robot(self) -> str:
        return self.request.robot

    @property
    def done(self) -> bool:
        return self.future.done()

    def resolve(self, result: Any) -> None:
        if not self.future.done():
            self.future.set_result(result)
            self._finished()
        self._cancel_timer()

    def fail(self, exc: CaptureError) -> None:
        if not self.future.done():
            self.future.set_exception(exc)
            self._finished()
        self._cancel_timer()

    def _finished(self) -> None:
        if self.on_done is not None:
            self.on_done(self)

    def _cancel_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None


class Scheduler:
    def __init__(self, cfg: CaptureConfig) -> None:
        self.cfg = cfg
        self._queues: OrderedDict[str, deque[Ticket]] = OrderedDict()
        self._size = 0
        self._wakeup = asyncio.Event()
        self._closed: CaptureError | None = None
        self.coalesce = cfg.coalesce
        self._last_seen: dict[str, float] = {}

    @property
    def closed(self) -> bool:
        return self._closed is not None

    def __len__(self) -> int:
        return self._size

    def per_robot(self) -> dict[str, int]:
        return {robot: len(q) for robot, q in self._queues.items() if q}

    def pending(self) -> bool:
        return self._size > 0

    def submit(
        self,
        request: CaptureRequest,
        *,
        t_arrival: float | None = None,
        on_done: Callable[[Ticket], None] | None = None,
    ) -> Ticket:
        """Queue a request, or raise the error its robot should get now."""
        if self._closed is not None:
            raise ShuttingDown("the daemon is shutting down")
        now = time.monotonic() if t_arrival is None else t_arrival
        queue = self._queues.get(request.robot)
        if self._size >= self.cfg.queue_limit:
            raise QueueFull(f"{self._size} requests are waiting (capture.queue_limit = {self.cfg.queue_limit})")
        if queue is not None and len(queue) >= self.cfg.per_robot_limit:
            raise QueueFull(
                f"robot {request.robot!r} already has {len(queue)} requests waiting "
                f"(capture.per_robot_limit = {self.cfg.per_robot_limit})"
            )
        deadline_ms = request.deadline_ms if request.deadline_ms is not None else self.cfg.default_deadline_ms
        loop = asyncio.get_running_loop()
        ticket = Ticket(request, now, now + deadline_ms / 1000.0, loop.create_future(), on_done=on_done)
        ticket._timer = loop.call_at(loop.time() + (ticket.deadline - time.monotonic()), self._expire, ticket)
        if queue is None:
            queue = self._queues[request.robot] = deque()
        queue.append(ticket)
        self._size += 1
        self._last_seen[request.robot] = now
        self._forget_idle(now)
        self._wakeup.set()
        return ticket

    def _forget_idle(self, now: float) -> None:
        """Drop robots with nothing queued that have not asked for a while.

        Robot names come from the wire; remembering every one ever seen
        would let a misbehaving client grow the daemon without bound.
        """
        if len(self._last_seen) <= FORGET_AFTER_ROBOTS:
            return
        horizon = now - ACTIVE_S
        for robot in [r for r, t in self._last_seen.items() if t < horizon and not self._queues.get(r)]:
            del self._last_seen[robot]
            self._queues.pop(robot, None)

    def _expire(self, ticket: Ticket) -> None:
        ticket._timer = None
        queue = self._queues.get(ticket.robot)
        if queue is not None and ticket in queue:
            queue.remove(ticket)
            self._size -= 1
            ticket.fail(DeadlineExceeded("the deadline passed while the request was queued"))
            # A next_batch waiting out the window for this ticket starts over.
            self._wakeup.set()
        else:
            why = "the deadline passed before the capture finished"
            if ticket.last_error is not None:
                # Say what went wrong, not just that time ran out.
                why += f" (last attempt: {ticket.last_error.code}: {ticket.last_error})"
            ticket.fail(DeadlineExceeded(why))

    async def next_batch(self, timeout: float | None = None) -> list[Ticket]:
        """Wait for work and return the tickets that share the next cycle.

        Returns an empty list after ``timeout`` seconds without work, so the
        capture loop can still prove it is alive to systemd's watchdog.
        """
        while True:
            if self._size == 0:
                if self._closed is not None:
                    return []
                self._wakeup.clear()
                try:
                    await asyncio.wait_for(self._wakeup.wait(), timeout)
                except TimeoutError:
                    return []
                continue
            first_robot, first = self._oldest_head()
            batch = [first]
            if self.coalesce:
                # The window opens when the rig can start the cycle: the first
                # request's arrival, or now if it waited for the last cycle.
                # Robots capturing back to back ask again a few ms after their
                # pair, so one that was served alone last time joins this cycle
                # instead of waiting a whole cycle behind the other: two robots
                # out of step would otherwise stay out of step, at half the rate.
                # Every request already waiting shares the cycle: it starts
                # after each of them was made, so it is fresh for all of them.
                window_end = max(first.t_arrival, time.monotonic()) + self.cfg.coalesce_window_ms / 1000.0
                # Wait for the window to close unless every robot that has been
                # active lately is already waiting: a lone robot never waits.
                # Stop early when the first is answered meanwhile (it expired,
                # or close() failed it): waiting on would only delay others.
                while not first.done and (delay := window_end - time.monotonic()) > 0 and not self._everyone_waiting():
                    self._wakeup.clear()
                    try:
                        await asyncio.wait_for(self._wakeup.wait(), delay)
                    except TimeoutError:
                        break
                if first.done:
                    continue  # it expired while we waited
                batch += [
                    q[0]
                    for robot, q in self._queues.items()
                    if robot != first_robot and q and q[0].t_arrival <= window_end
                ]
            now = time.monotonic()
            for ticket in batch:
                self._queues[ticket.robot].remove(ticket)
                self._size -= 1
                ticket.t_dequeued = now
                # Round-robin: a robot that was just served goes to the back.
                self._queues.move_to_end(ticket.robot)
            return batch

    def _everyone_waiting(self) -> bool:
        horizon = time.monotonic() - ACTIVE_S
        return all(q for robot, q in self._queues.items() if self._last_seen.get(robot, 0.0) >= horizon)

    def _oldest_head(self) -> tuple[str, Ticket]:
        # Round-robin order is the OrderedDict order; the first robot with
        # work goes next.
        for robot, queue in self._queues.items():
            if queue:
                return robot, queue[0]
        raise AssertionError("next_batch called with an empty queue")

    def close(self) -> None:
        """Answer everything still queued with SHUTTING_DOWN."""
        self._closed = ShuttingDown("the daemon is shutting down")
        for queue in self._queues.values():
            while queue:
                queue.popleft().fail(ShuttingDown("the daemon is shutting down"))
        self._size = 0
        self._wakeup.set()
