"""The storage writer's admission: how many messages it holds, and which pairs it still lacks.

:class:`Gate` bounds what is in the writer's hands and turns a full hand
into back-pressure on the publisher; :class:`GapTracker` knows which of the
daemon run's pairs the dataset lacks, and when one is lost.
"""

from __future__ import annotations

import asyncio
import threading
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from luvd import protocol
from luvd.bus import Message

#: Fetches of one missing seq that find nothing before it counts as lost.
FETCH_TRIES = 3

# --------------------------------------------------------------------------
# Admission: Zenoh threads -> the event loop, bounded.


class Gate:
    """At most ``capacity`` messages in the writer's hands (queued or being written).

    :meth:`offer` runs on the Zenoh network thread: it waits up to
    ``wait_s`` for room (back-pressure on the publisher), then lets the
    message go and reports its key to ``defer`` (on the loop), because a
    Zenoh thread that waits too long gets its link closed. Admitted
    messages are copied out of Zenoh's buffers and handed to ``accept`` on
    the loop; each admitted message's slot is freed by :meth:`release`.
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        capacity: int,
        wait_s: float,
        accept: Callable[[Message], None],
        defer: Callable[[str], None],
    ) -> None:
        self.capacity = capacity
        self.wait_s = wait_s
        self._loop = loop
        self._slots = threading.Semaphore(capacity)
        self._accept = accept
        self._defer = defer
        self.closed = False

    def offer(self, sample: zenoh.Sample) -> None:
        """Zenoh thread: admit ``sample`` within ``wait_s``, or let it go."""
        if self.closed:
            return
        key = str(sample.key_expr)
        wait = self.wait_s
        admitted = self._slots.acquire(timeout=wait) if wait > 0 else self._slots.acquire(blocking=False)
        if not admitted or self.closed:
            if admitted:
                self._slots.release()
            self._call(self._defer, key)
            return
        if not self._call(self._accept, Message.of(sample)):
            self._slots.release()

    def admit(self) -> bool:
        """Loop side: take a slot now if one is free (for a fetched message)."""
        return not self.closed and self._slots.acquire(blocking=False)

    def put(self, message: Message) -> None:
        """Loop side: hand over a message whose slot :meth:`admit` took."""
        self._accept(message)

    def release(self) -> None:
        self._slots.release()

    def close(self) -> None:
        self.closed = True

    def _call(self, fn: Callable[..., None], arg: object) -> bool:
        try:
            self._loop.call_soon_threadsafe(fn, arg)
            return True
        except RuntimeError:  # the loop is gone: the process is stopping
            return False


# --------------------------------------------------------------------------
# Gaps: which pairs of the daemon's run the dataset lacks.


@dataclass(slots=True)
class _Suspect:
    since: float  # monotonic time it was first seen missing (or last fetched in vain)
    tries: int = 0


class GapTracker:
    """The daemon run's pair seqs that the dataset lacks: fetched while retained, reported when lost.

    The daemon numbers its pairs one after the other from ``seq_start``
    (one daemon run). Counting starts at the dataset's first pair of that
    run, or, for a dataset that has none yet, at the oldest pair the daemon
    still retains: pairs published before this dataset existed are not its
    gaps. Below ``floor`` every seq is settled (in the dataset, or lost); a
    seq above it that is missing for ``grace_s`` is fetched, and counted
    lost once it is no longer retained or :data:`FETCH_TRIES` fetches came
    back empty.
    """

    def __init__(self, present: set[int], grace_s: float) -> None:
        self.present = present
        self.pending: Counter[int] = Counter()
        #: Seqs whose message arrived but could not be stored (counted as ``failed``): not gaps, not refetched.
        self.failed: set[int] = set()
        self.grace_s = grace_s
        self.count = 0
        self.ranges: deque[tuple[int, int]] = deque(maxlen=protocol.MAX_GAP_RANGES)
        self._lost: set[int] = set()  # of the current run
        self._run: int | None = None
        self._floor = 0
        self._suspects: dict[int, _Suspect] = {}

    def _settled(self, seq: int) -> bool:
        return seq in self.present or seq in self._lost or seq in self.failed

    def check(self, retention: protocol.RetentionStatus, now: float) -> tuple[list[int], list[int]]:
        """Seqs to fetch now, and seqs found lost by this check."""
        lost: list[int] = []
        if retention.last_seq is None:
            return [], lost
        if retention.seq_start != self._run:
            lost += self._new_run(retention)
        last, first = retention.last_seq, retention.first_seq
        while self._floor <= last and self._settled(self._floor):
            self._suspects.pop(self._floor, None)
            self._floor += 1
        fetch: list[int] = []
        for seq in range(self._floor, last + 1):
            if self._settled(seq):
                self._suspects.pop(seq, None)
            elif self.pending[seq]:
                continue
            elif first is None or seq < first:
                lost.append(self._lose(seq))
            else:
                suspect = self._suspects.setdefault(seq, _Suspect(now))
                if suspect.tries >= FETCH_TRIES:
                    lost.append(self._lose(seq))
                elif now - suspect.since >= self.grace_s:
                    fetch.append(seq)
        return fetch, lost

    def fetched(self, seq: int, found: bool, now: float) -> None:
        """A fetch of ``seq`` came back (with the pair, or empty)."""
        suspect = self._suspects.get(seq)
        if suspect is not None and not found:
            suspect.tries += 1
            suspect.since = now

    def _new_run(self, retention: protocol.RetentionStatus) -> list[int]:
        """The daemon restarted: what was missing of the old run died with its cache."""
        lost = (
            [self._lose(seq) for seq in sorted(self._suspects) if not self._settled(seq)]
            if self._run is not None
            else []
        )
        self._run = retention.seq_start
        self._lost = set()
        self._suspects = {}
        mine = [seq for seq in self.present if seq >= retention.seq_start]
        oldest_retained = retention.first_seq if retention.first_seq is not None else retention.seq_start
        self._floor = min(mine) if mine else oldest_retained
        return lost

    def _lose(self, seq: int) -> int:
        self._suspects.pop(seq, None)
        self._lost.add(seq)
        self.count += 1
        if self.ranges and self.ranges[-1][1] == seq - 1:
            self.ranges[-1] = (self.ranges[-1][0], seq)
        else:
            self.ranges.append((seq, seq))
        return seq
