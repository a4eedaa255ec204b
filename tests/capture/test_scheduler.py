"""Behaviour of the capture queue (luvd.capture.scheduler).

Synchronisation is done with futures and tasks, never with sleeps. Real time
only passes where the behaviour itself is about time (a coalescing window, a
deadline), and those assertions carry generous margins: they check *which*
side of a bound something lands on, not how fast it is.

Where a test only needs arrival times to be in a certain order relative to the
coalescing window, it uses ``submit(..., t_arrival=...)`` instead of waiting.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from collections import deque

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from luvd.capture.scheduler import ACTIVE_S, Scheduler, Ticket
from luvd.config import CaptureConfig
from luvd.errors import DeadlineExceeded, QueueFull, ShuttingDown
from luvd.protocol import CaptureRequest

_ids = itertools.count()

#: Upper bound for awaiting anything that should happen "at once" or at a
#: short deadline: only there so that a broken scheduler fails instead of hanging.
HANG = 3.0


def req(robot: str, deadline_ms: int | None = None) -> CaptureRequest:
    return CaptureRequest(robot=robot, request_id=f"r{next(_ids)}", deadline_ms=deadline_ms)


def make(**kw) -> Scheduler:
    kw.setdefault("default_deadline_ms", 600_000)
    return Scheduler(CaptureConfig(**kw))


async def prime(s: Scheduler, *robots: str) -> None:
    """Make ``robots`` recently active: each asks once and is served."""
    tickets = [s.submit(req(r)) for r in robots]
    served: list[Ticket] = []
    while len(served) < len(tickets):
        batch = await asyncio.wait_for(s.next_batch(timeout=HANG), HANG)
        assert batch, "priming requests were not served"
        served += batch
    assert set(served) == set(tickets)
    for t in served:
        t.resolve(None)
    assert len(s) == 0


async def started(task: asyncio.Task) -> None:
    """Let ``task`` run up to its first real wait (a few loop iterations)."""
    for _ in range(5):
        await asyncio.sleep(0)
    assert not task.done(), f"next_batch returned early: {task.result()!r}"


# --------------------------------------------------------------- basics


async def test_submit_returns_ticket_that_next_batch_returns():
    s = make()
    r = req("alpha")
    ticket = s.submit(r)
    assert isinstance(ticket, Ticket)
    assert ticket.request is r
    assert ticket.robot == "alpha"
    assert not ticket.done
    assert ticket.t_dequeued is None
    assert ticket.deadline == pytest.approx(ticket.t_arrival + 600.0)

    batch = await asyncio.wait_for(s.next_batch(timeout=HANG), HANG)
    assert batch == [ticket]
    assert ticket.t_dequeued is not None and ticket.t_dequeued >= ticket.t_arrival
    assert not ticket.done  # handing out does not answer it

    ticket.resolve("pair")
    assert ticket.done
    assert ticket.future.result() == "pair"


async def test_explicit_t_arrival_and_request_deadline_are_used():
    s = make(default_deadline_ms=5000)
    t0 = time.monotonic()
    a = s.submit(req("alpha"), t_arrival=t0 - 1.0)
    b = s.submit(req("beta", deadline_ms=2500))
    assert a.t_arrival == t0 - 1.0
    assert a.deadline == pytest.approx(t0 - 1.0 + 5.0)
    assert b.deadline == pytest.approx(b.t_arrival + 2.5)


async def test_len_and_per_robot_bookkeeping():
    s = make(coalesce=False)
    assert len(s) == 0 and s.per_robot() == {} and not s.pending()

    a1 = s.submit(req("alpha"))
    a2 = s.submit(req("alpha"))
    b1 = s.submit(req("beta"))
    assert len(s) == 3 and s.pending()
    assert s.per_robot() == {"alpha": 2, "beta": 1}

    assert await s.next_batch(timeout=HANG) == [a1]
    assert len(s) == 2
    assert s.per_robot() == {"alpha": 1, "beta": 1}

    assert await s.next_batch(timeout=HANG) == [b1]
    assert s.per_robot() == {"alpha": 1}  # robots with nothing waiting are left out

    assert await s.next_batch(timeout=HANG) == [a2]
    assert len(s) == 0 and s.per_robot() == {} and not s.pending()


async def test_pending_next_batch_wakes_on_submit():
    s = make()
    task = asyncio.create_task(s.next_batch(timeout=HANG * 2))
    await started(task)
    ticket = s.submit(req("alpha"))
    assert await asyncio.wait_for(task, HANG) == [ticket]


async def test_next_batch_timeout_returns_empty_without_work():
    s = make()
    t0 = time.monotonic()
    assert await asyncio.wait_for(s.next_batch(timeout=0.05), HANG) == []
    assert time.monotonic() - t0 < HANG
    # and the scheduler still works afterwards
    ticket = s.submit(req("alpha"))
    assert await s.next_batch(timeout=HANG) == [ticket]


async def test_next_batch_zero_timeout_without_work():
    s = make()
    assert await asyncio.wait_for(s.next_batch(timeout=0), HANG) == []


# ----------------------------------------------------------- QUEUE_FULL


async def test_queue_limit():
    s = make(queue_limit=3, per_robot_limit=10, coalesce=False)
    for robot in ("alpha", "beta", "gamma"):
        s.submit(req(robot))
    with pytest.raises(QueueFull) as err:
        s.submit(req("delta"))
    assert err.value.code == "QUEUE_FULL"
    assert "queue_limit" in str(err.value)
    assert "per_robot_limit" not in str(err.value)
    # the refused request left no trace
    assert len(s) == 3
    assert s.per_robot() == {"alpha": 1, "beta": 1, "gamma": 1}

    # room again once a batch is taken
    await s.next_batch(timeout=HANG)
    s.submit(req("delta"))
    assert len(s) == 3


async def test_per_robot_limit_leaves_room_for_other_robots():
    s = make(queue_limit=10, per_robot_limit=2)
    s.submit(req("alpha"))
    s.submit(req("alpha"))
    with pytest.raises(QueueFull) as err:
        s.submit(req("alpha"))
    assert err.value.code == "QUEUE_FULL"
    assert "per_robot_limit" in str(err.value)
    assert "alpha" in str(err.value)
    assert s.per_robot() == {"alpha": 2}

    beta = s.submit(req("beta"))  # another robot is not affected
    assert s.per_robot() == {"alpha": 2, "beta": 1}
    assert not beta.done


async def test_per_robot_limit_frees_up_when_served():
    s = make(queue_limit=10, per_robot_limit=1, coalesce=False)
    s.submit(req("alpha"))
    with pytest.raises(QueueFull):
        s.submit(req("alpha"))
    await s.next_batch(timeout=HANG)
    s.submit(req("alpha"))
    assert s.per_robot() == {"alpha": 1}


async def test_expired_request_frees_its_slot():
    s = make(queue_limit=1)
    ticket = s.submit(req("alpha", deadline_ms=30))
    with pytest.raises(QueueFull):
        s.submit(req("beta"))
    with pytest.raises(DeadlineExceeded):
        await asyncio.wait_for(ticket.future, HANG)
    s.submit(req("beta"))
    assert s.per_robot() == {"beta": 1}


# ------------------------------------------------------------- fairness


async def drain(s: Scheduler) -> list[list[Ticket]]:
    batches = []
    while len(s):
        batch = await asyncio.wait_for(s.next_batch(timeout=HANG), HANG)
        assert batch
        batches.append(batch)
    return batches


async def test_chatty_robot_does_not_starve_quiet_one():
    s = make(coalesce=False)
    a = [s.submit(req("alpha")) for _ in range(5)]
    b = s.submit(req("beta"))
    batches = await drain(s)
    assert [t.robot for batch in batches for t in batch] == ["alpha", "beta", "alpha", "alpha", "alpha", "alpha"]
    assert batches[1] == [b]
    # each robot's own requests keep their order
    assert [batch[0] for batch in batches if batch[0].robot == "alpha"] == a


async def test_round_robin_three_robots():
    s = make(coalesce=False)
    for robot, n in (("alpha", 3), ("beta", 3), ("gamma", 1)):
        for _ in range(n):
            s.submit(req(robot))
    order = [t.robot for batch in await drain(s) for t in batch]
    assert order == ["alpha", "beta", "gamma", "alpha", "beta", "alpha", "beta"]


async def test_idle_robot_keeps_its_place_behind_nobody_it_was_not_served_after():
    s = make(coalesce=False)
    await prime(s, "alpha", "beta")  # both known, both idle
    s.submit(req("alpha"))
    s.submit(req("alpha"))
    assert [t.robot for t in await s.next_batch(timeout=HANG)] == ["alpha"]
    # beta asks after alpha's second request, but alpha was just served
    s.submit(req("beta"))
    assert [t.robot for t in await s.next_batch(timeout=HANG)] == ["beta"]
    assert [t.robot for t in await s.next_batch(timeout=HANG)] == ["alpha"]


ROBOTS = ["r0", "r1", "r2", "r3", "r4"]

# An op is either a robot index (that robot submits) or None (take a batch).
ops_strategy = st.lists(st.one_of(st.none(), st.integers(0, len(ROBOTS) - 1)), max_size=60)


class FairnessModel:
    """What the test knows independently: who has work and for how long."""

    def __init__(self) -> None:
        self.queues: dict[str, deque[Ticket]] = {}
        self.behind: dict[str, int] = {}  # batches served to others since it last got a turn
        self.served: list[Ticket] = []

    def submitted(self, ticket: Ticket) -> None:
        q = self.queues.setdefault(ticket.robot, deque())
        if not q:
            self.behind[ticket.robot] = 0
        q.append(ticket)

    def check_batch(self, batch: list[Ticket]) -> None:
        robots = [t.robot for t in batch]
        assert len(set(robots)) == len(robots), f"two requests of one robot in one batch: {robots}"
        for t in batch:
            assert self.queues[t.robot] and self.queues[t.robot][0] is t, "not the robot's oldest request"
            self.queues[t.robot].popleft()
            self.behind[t.robot] = 0
            self.served.append(t)
        bound = len(self.queues) - 1
        for robot, q in self.queues.items():
            if q and robot not in robots:
                self.behind[robot] += 1
                assert self.behind[robot] <= bound, (
                    f"{robot} has waited {self.behind[robot]} batches with {len(self.queues)} robots"
                )


@settings(max_examples=150, deadline=None)
@given(ops=ops_strategy)
def test_round_robin_property_without_coalescing(ops):
    async def scenario() -> None:
        s = make(coalesce=False, queue_limit=10000, per_robot_limit=10000)
        model = FairnessModel()
        submitted: list[Ticket] = []
        for op in [*ops, *([None] * len(ops))]:  # then drain
            if op is not None:
                t = s.submit(req(ROBOTS[op]))
                submitted.append(t)
                model.submitted(t)
            else:
                batch = await s.next_batch(timeout=0)
                if not any(model.queues.values()):
                    assert batch == []
                    continue
                assert len(batch) == 1
                model.check_batch(batch)
            assert len(s) == sum(len(q) for q in model.queues.values())
        assert len(s) == 0
        assert sorted(map(id, model.served)) == sorted(map(id, submitted))

    asyncio.run(scenario())


@settings(max_examples=150, deadline=None)
@given(
    ops=st.lists(st.one_of(st.none(), st.tuples(st.integers(0, len(ROBOTS) - 1), st.integers(0, 150))), max_size=60),
    window_ms=st.sampled_from([0, 10, 50, 120]),
)
def test_coalescing_property_with_arrival_times(ops, window_ms):
    """Coalescing on, arrival times given explicitly and all in the past.

    Every robot was last seen long ago (more than ACTIVE_S), so no batch waits
    for anyone in real time, and the window opens when the batch is taken:
    every robot with a request waiting shares it, one request each.
    """

    async def scenario() -> None:
        s = make(coalesce=True, coalesce_window_ms=window_ms, queue_limit=10000, per_robot_limit=10000)
        model = FairnessModel()
        clock = time.monotonic() - ACTIVE_S - 60.0
        for op in [*ops, *([None] * len(ops))]:
            if op is not None:
                robot, gap_ms = op
                clock += gap_ms / 1000.0
                model.submitted(s.submit(req(ROBOTS[robot]), t_arrival=clock))
                continue
            batch = await asyncio.wait_for(s.next_batch(timeout=0), HANG)
            if not any(model.queues.values()):
                assert batch == []
                continue
            assert batch
            members = {t.robot for t in batch}
            for robot, q in model.queues.items():
                if q:
                    assert robot in members, f"{robot} was waiting but was left out"
            assert len(members) == len(batch), "a robot has two requests in one batch"
            model.check_batch(batch)
        assert len(s) == 0

    asyncio.run(scenario())


# ----------------------------------------------------------- coalescing


async def test_coalescing_off_one_ticket_per_batch():
    s = make(coalesce=False, coalesce_window_ms=500)
    tickets = [s.submit(req(r)) for r in ("alpha", "beta", "gamma")]
    batches = await drain(s)
    assert batches == [[t] for t in tickets]


async def test_coalescing_waiting_robots_share_one_batch_one_each():
    s = make(coalesce=True, coalesce_window_ms=500)
    a1 = s.submit(req("alpha"))
    a2 = s.submit(req("alpha"))
    b = s.submit(req("beta"))
    c = s.submit(req("gamma"))
    t0 = time.monotonic()
    batch = await asyncio.wait_for(s.next_batch(timeout=HANG), HANG)
    # everyone active is already waiting, so there is nothing to wait for
    assert time.monotonic() - t0 < 0.25
    assert set(batch) == {a1, b, c}
    assert batch[0] is a1
    assert len(s) == 1
    assert await s.next_batch(timeout=HANG) == [a2]


async def test_requests_that_waited_for_the_last_cycle_share_the_next_however_far_apart():
    # The cycle starts after all of them were made, so it is fresh for each.
    s = make(coalesce=True, coalesce_window_ms=100)
    now = time.monotonic()
    a = s.submit(req("alpha"), t_arrival=now - 0.5)
    b = s.submit(req("beta"), t_arrival=now - 0.45)
    c = s.submit(req("gamma"), t_arrival=now - 0.2)  # 300 ms after alpha
    assert await asyncio.wait_for(s.next_batch(timeout=HANG), HANG) == [a, b, c]


async def test_coalescing_request_after_the_window_real_time():
    """The batch is being formed when alpha asks; beta asks 250 ms later, after the 60 ms window."""
    s = make(coalesce=True, coalesce_window_ms=60)
    await prime(s, "alpha", "beta")
    a = s.submit(req("alpha"))
    first = asyncio.create_task(s.next_batch(timeout=HANG))
    assert await asyncio.wait_for(first, HANG) == [a]
    await asyncio.sleep(0.25)  # the behaviour under test is the window itself
    b = s.submit(req("beta"))
    assert b.t_arrival - a.t_arrival > 0.06
    assert await asyncio.wait_for(s.next_batch(timeout=HANG), HANG) == [b]


async def test_a_robot_served_alone_joins_the_next_cycle_of_one_that_waited():
    # Two robots capturing back to back, out of step: beta's request waited
    # through alpha's cycle, and alpha asks again a few ms after its pair.
    # The window opens when the rig is free, so alpha joins beta's cycle and
    # from then on they share every cycle.
    s = make(coalesce=True, coalesce_window_ms=200)
    await prime(s, "alpha", "beta")
    b = s.submit(req("beta"), t_arrival=time.monotonic() - 0.5)  # asked during alpha's cycle
    task = asyncio.create_task(s.next_batch(timeout=HANG))
    await started(task)  # the rig is free: waiting for alpha, within the window
    a = s.submit(req("alpha"))
    assert await asyncio.wait_for(task, HANG) == [b, a]


async def test_lone_robot_is_not_delayed_by_the_window():
    s = make(coalesce=True, coalesce_window_ms=500)
    for _ in range(3):  # its first request, and later ones after being served
        ticket = s.submit(req("alpha"))
        t0 = time.monotonic()
        assert await asyncio.wait_for(s.next_batch(timeout=HANG), HANG) == [ticket]
        assert time.monotonic() - t0 < 0.25
        ticket.resolve(None)


async def test_robot_not_seen_lately_does_not_delay_the_window():
    s = make(coalesce=True, coalesce_window_ms=500)
    old = s.submit(req("beta"), t_arrival=time.monotonic() - ACTIVE_S - 1.0)
    assert await asyncio.wait_for(s.next_batch(timeout=HANG), HANG) == [old]
    old.resolve(None)
    ticket = s.submit(req("alpha"))
    t0 = time.monotonic()
    assert await asyncio.wait_for(s.next_batch(timeout=HANG), HANG) == [ticket]
    assert time.monotonic() - t0 < 0.25


async def test_waits_for_other_active_robot_and_includes_it():
    s = make(coalesce=True, coalesce_window_ms=500)
    await prime(s, "alpha", "beta")
    a = s.submit(req("alpha"))
    task = asyncio.create_task(s.next_batch(timeout=HANG))
    await started(task)  # waiting for beta, although alpha's request is ready
    b = s.submit(req("beta"))
    t0 = time.monotonic()
    batch = await asyncio.wait_for(task, HANG)
    assert batch == [a, b]
    # once beta is in, everyone is waiting: the batch goes without waiting out the window
    assert time.monotonic() - t0 < 0.25


async def test_waits_at_most_the_window_for_other_active_robot():
    s = make(coalesce=True, coalesce_window_ms=300)
    await prime(s, "alpha", "beta")
    a = s.submit(req("alpha"))
    t0 = time.monotonic()
    batch = await asyncio.wait_for(s.next_batch(timeout=HANG), HANG)
    elapsed = time.monotonic() - t0
    assert batch == [a]
    assert 0.2 <= elapsed < 2.0


async def test_expired_first_ticket_is_not_returned_after_the_window():
    s = make(coalesce=True, coalesce_window_ms=400)
    await prime(s, "alpha", "beta")
    a = s.submit(req("alpha", deadline_ms=50))
    task = asyncio.create_task(s.next_batch(timeout=0.2))
    await started(task)
    with pytest.raises(DeadlineExceeded):
        await asyncio.wait_for(asyncio.shield(a.future), HANG)
    assert len(s) == 0
    assert await asyncio.wait_for(task, HANG) == []


async def test_expired_first_ticket_other_robot_still_served():
    s = make(coalesce=True, coalesce_window_ms=300)
    await prime(s, "alpha", "beta")
    a = s.submit(req("alpha", deadline_ms=50))
    task = asyncio.create_task(s.next_batch(timeout=HANG))
    await started(task)
    with pytest.raises(DeadlineExceeded):
        await asyncio.wait_for(asyncio.shield(a.future), HANG)
    b = s.submit(req("beta"))
    assert await asyncio.wait_for(task, HANG) == [b]


# ------------------------------------------------------------ deadlines


async def test_queued_request_fails_at_its_deadline_not_when_dequeued():
    s = make()
    other = s.submit(req("beta"))  # ahead of it, never taken out
    ticket = s.submit(req("alpha", deadline_ms=100))
    t0 = time.monotonic()
    with pytest.raises(DeadlineExceeded) as err:
        await asyncio.wait_for(asyncio.shield(ticket.future), HANG)
    elapsed = time.monotonic() - t0
    assert err.value.code == "DEADLINE_EXCEEDED"
    assert 0.08 <= elapsed < 2.0
    # it left the queue; the other request is untouched
    assert len(s) == 1
    assert s.per_robot() == {"beta": 1}
    assert not other.done
    assert await s.next_batch(timeout=HANG) == [other]
    assert await s.next_batch(timeout=0.01) == []


async def test_deadline_counts_from_arrival():
    s = make()
    ticket = s.submit(req("alpha", deadline_ms=1000), t_arrival=time.monotonic() - 0.95)
    t0 = time.monotonic()
    with pytest.raises(DeadlineExceeded):
        await asyncio.wait_for(asyncio.shield(ticket.future), HANG)
    assert time.monotonic() - t0 < 0.5  # well before a full second from now
    assert len(s) == 0


async def test_handed_out_ticket_fails_at_deadline_and_resolve_is_harmless():
    s = make()
    ticket = s.submit(req("alpha", deadline_ms=100))
    assert await s.next_batch(timeout=HANG) == [ticket]
    assert len(s) == 0
    with pytest.raises(DeadlineExceeded):
        await asyncio.wait_for(asyncio.shield(ticket.future), HANG)
    assert len(s) == 0  # bookkeeping does not go negative
    ticket.resolve("late pair")  # the capture loop finishing late must not raise
    ticket.fail(ShuttingDown("late"))
    assert isinstance(ticket.future.exception(), DeadlineExceeded)
    # and the scheduler is still healthy
    again = s.submit(req("alpha"))
    assert len(s) == 1
    assert await s.next_batch(timeout=HANG) == [again]


async def test_resolved_ticket_is_not_failed_by_its_deadline():
    s = make()
    ticket = s.submit(req("alpha", deadline_ms=50))
    assert await s.next_batch(timeout=HANG) == [ticket]
    ticket.resolve("pair")
    await asyncio.sleep(0.15)  # past the deadline: that is the behaviour under test
    assert ticket.future.result() == "pair"
    assert len(s) == 0


# ---------------------------------------------------------------- close


async def test_close_fails_queued_tickets_and_refuses_new_ones():
    s = make(coalesce=False)
    handed_out = s.submit(req("gamma"))
    assert await s.next_batch(timeout=HANG) == [handed_out]
    queued = [s.submit(req(r)) for r in ("alpha", "alpha", "beta")]
    s.close()
    for t in queued:
        with pytest.raises(ShuttingDown) as err:
            await asyncio.wait_for(asyncio.shield(t.future), HANG)
        assert err.value.code == "SHUTTING_DOWN"
    assert len(s) == 0 and s.per_robot() == {} and not s.pending()
    assert not handed_out.done  # in-flight work is the capture loop's to finish
    with pytest.raises(ShuttingDown):
        s.submit(req("alpha"))
    assert len(s) == 0
    t0 = time.monotonic()
    assert await asyncio.wait_for(s.next_batch(timeout=HANG), HANG) == []
    assert await asyncio.wait_for(s.next_batch(), HANG) == []  # even without a timeout
    assert time.monotonic() - t0 < 0.5


async def test_close_releases_pending_next_batch():
    s = make()
    task = asyncio.create_task(s.next_batch())  # no timeout: only close can end it
    await started(task)
    s.close()
    assert await asyncio.wait_for(task, HANG) == []


async def test_close_during_coalescing_wait_returns_promptly():
    s = make(coalesce=True, coalesce_window_ms=2000)
    await prime(s, "alpha", "beta")
    a = s.submit(req("alpha"))
    task = asyncio.create_task(s.next_batch(timeout=HANG))
    await started(task)  # waiting out the window for beta
    t0 = time.monotonic()
    s.close()
    assert await asyncio.wait_for(task, HANG) == []
    assert time.monotonic() - t0 < 1.0, "shutdown waited for the coalescing window"
    with pytest.raises(ShuttingDown):
        await asyncio.wait_for(asyncio.shield(a.future), HANG)


# ------------------------------------------------------ robots and errors
async def test_idle_robots_are_forgotten_once_there_are_many():
    from luvd.capture.scheduler import FORGET_AFTER_ROBOTS

    s = make(coalesce=False, queue_limit=10_000, per_robot_limit=10)
    old = time.monotonic() - 10 * ACTIVE_S
    tickets = [s.submit(req(f"bot{i}"), t_arrival=old) for i in range(FORGET_AFTER_ROBOTS + 20)]
    while len(s):
        for t in await asyncio.wait_for(s.next_batch(timeout=HANG), HANG):
            t.resolve(None)
    assert all(t.done for t in tickets)
    s.submit(req("newcomer"))
    # Everything idle and long unseen is dropped; the newcomer stays.
    assert s.per_robot() == {"newcomer": 1}
    assert len(s._last_seen) == 1 and list(s._queues) == ["newcomer"]


async def test_deadline_after_a_failed_attempt_names_the_failure():
    from luvd.errors import LightsUnavailable

    s = make(coalesce=False)
    ticket = s.submit(req("a", deadline_ms=50))
    [got] = await asyncio.wait_for(s.next_batch(timeout=HANG), HANG)
    assert got is ticket
    ticket.last_error = LightsUnavailable("plug 'uv' at 127.0.0.1:1: connection refused")
    with pytest.raises(DeadlineExceeded, match=r"last attempt: LIGHTS_UNAVAILABLE: plug 'uv'"):
        await asyncio.wait_for(ticket.future, HANG)
