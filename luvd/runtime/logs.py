"""Log lines nobody else can write, and bursts that cannot flood the journal.

What robots and peers send (request ids, names, key expressions, reasons
quoting their bytes) reaches log messages. A newline in one would start a
line of the sender's choosing in the journal, looking like luvd's own, and
a NUL or a terminal escape would garble what an operator reads. The
formatter escapes every control character of a message, so each line of
the log starts with luvd's own prefix; only tracebacks, which luvd writes
itself, keep their lines.

A sender that misbehaves in a loop would still write a line per message.
:class:`BurstLog` logs the first of a burst from one source in full and
then, at most once a period, one line counting the rest.
"""

from __future__ import annotations

import logging
import re
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final

#: C0 and C1 controls, DEL, the Unicode line and paragraph separators, and
#: the bidirectional overrides that make text read other than it is stored.
_UNSAFE: Final = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029\u202a-\u202e\u2066-\u2069]")
_NAMED: Final = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}
LOG_FORMAT: Final = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def escape(text: str) -> str:
    """``text`` on one line: every control character written as its escape (``\\n``, ``\\x00``, ``\\u202e``)."""
    return _UNSAFE.sub(
        lambda m: _NAMED.get(c := m[0]) or (f"\\x{ord(c):02x}" if ord(c) < 0x100 else f"\\u{ord(c):04x}"), text
    )


class OneLineFormatter(logging.Formatter):
    """luvd's log format, each message escaped onto one line."""

    def __init__(self) -> None:
        super().__init__(LOG_FORMAT)

    def formatMessage(self, record: logging.LogRecord) -> str:  # noqa: N802 - logging's name
        record.message = escape(record.message)
        return super().formatMessage(record)


def configure(level: int) -> None:
    """The process's root logger: one stderr handler, lines made by :class:`OneLineFormatter`."""
    handler = logging.StreamHandler()
    handler.setFormatter(OneLineFormatter())
    logging.basicConfig(level=level, handlers=[handler])


@dataclass
class _Burst:
    since: float
    counts: Counter[str] = field(default_factory=Counter)


class BurstLog:
    """Per source, the first event of a burst in full, then one count of the rest per ``period_s``.

    A burst ends when a whole period passes without an event from its
    source; the next event starts a new one, logged in full again. At most
    ``max_sources`` bursts are followed at once; events of further sources
    (a flood under invented names) are counted together, as ``other``.
    Call :meth:`flush` now and then, so that the count of a burst that
    stopped is logged without waiting for a later event.
    """

    OTHER: Final = "other"

    def __init__(
        self,
        logger: logging.Logger,
        what: str,
        *,
        level: int = logging.WARNING,
        period_s: float = 10.0,
        max_sources: int = 64,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._log, self._what, self._level = logger, what, level
        self._period_s, self._max_sources, self._clock = period_s, max_sources, clock
        self._bursts: dict[str, _Burst] = {}

    def event(self, source: str, kind: str, msg: str, *args: object) -> None:
        """One event of ``kind`` from ``source``; ``msg % args`` is logged if it opens a burst."""
        now = self._clock()
        self.flush(now)
        if source not in self._bursts and len(self._bursts) >= self._max_sources:
            source = self.OTHER
        burst = self._bursts.get(source)
        if burst is None:
            self._bursts[source] = _Burst(now)
            self._log.log(self._level, msg, *args)
        else:
            burst.counts[kind] += 1

    def flush(self, now: float | None = None) -> None:
        """Log the count of each burst whose period is over; end the bursts that had no more events."""
        now = self._clock() if now is None else now
        for source, burst in list(self._bursts.items()):
            if now - burst.since < self._period_s:
                continue
            if not burst.counts:
                del self._bursts[source]
                continue
            kinds = ", ".join(f"{kind} {n}" for kind, n in burst.counts.most_common())
            self._log.log(
                self._level,
                "%s: %d more %s in the last %.0f s (%s)",
                source,
                burst.counts.total(),
                self._what,
                now - burst.since,
                kinds,
            )
            self._bursts[source] = _Burst(now)
