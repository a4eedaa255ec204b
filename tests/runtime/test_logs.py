from __future__ import annotations

import io
import logging
import re

import pytest

from luvd.runtime.logs import BurstLog, OneLineFormatter, escape

PREFIX = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} (DEBUG|INFO|WARNING|ERROR|CRITICAL) [\w.]+: ")
FORGED = "r1\n2026-12-20 08:00:00,000 ERROR luvd.sequencer: uv lamp stuck on\r\x00\x1b[2J\u2028\u202eevil"


@pytest.mark.parametrize(
    ("text", "escaped"),
    [
        ("plain text, unicode ✓ ロボット", "plain text, unicode ✓ ロボット"),
        ("a\nb\rc\td", "a\\nb\\rc\\td"),
        ("nul\x00 esc\x1b del\x7f c1\x85", "nul\\x00 esc\\x1b del\\x7f c1\\x85"),
        ("line\u2028para\u2029bidi\u202e\u2066", "line\\u2028para\\u2029bidi\\u202e\\u2066"),
    ],
)
def test_escape_writes_every_control_character_as_its_escape(text: str, escaped: str) -> None:
    assert escape(text) == escaped
    assert escape(escaped) == escaped  # escaping twice changes nothing


def _logger(stream: io.StringIO) -> logging.Logger:
    handler = logging.StreamHandler(stream)
    handler.setFormatter(OneLineFormatter())
    logger = logging.getLogger(f"luvd.test.{id(stream)}")
    logger.handlers[:] = [handler]
    logger.propagate = False
    logger.setLevel(logging.DEBUG)
    return logger


def test_a_forged_line_in_a_logged_value_stays_inside_luvds_own_line() -> None:
    stream = io.StringIO()
    _logger(stream).warning("rejected request %s: %s", FORGED, "reason")
    lines = stream.getvalue().splitlines()
    assert len(lines) == 1 and PREFIX.match(lines[0]), lines
    assert "\x00" not in lines[0] and "\x1b" not in lines[0] and "\u202e" not in lines[0]
    assert "r1\\n2026-12-20 08:00:00,000 ERROR luvd.sequencer: uv lamp stuck on\\r\\x00" in lines[0]


def test_a_traceback_keeps_its_lines_but_its_message_line_is_escaped() -> None:
    stream = io.StringIO()
    try:
        raise ValueError("boom")
    except ValueError:
        _logger(stream).exception("failed on %s", "a\nb")
    first, *rest = stream.getvalue().splitlines()
    assert PREFIX.match(first) and first.endswith("failed on a\\nb")
    assert rest[0] == "Traceback (most recent call last):" and rest[-1] == "ValueError: boom"


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _burst(period_s: float = 10.0, max_sources: int = 64) -> tuple[BurstLog, Clock, list[str]]:
    clock, lines = Clock(), []

    class Collect(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(record.getMessage())

    logger = logging.getLogger(f"luvd.test.burst.{id(clock)}")
    logger.handlers[:] = [Collect()]
    logger.propagate = False
    logger.setLevel(logging.DEBUG)
    return BurstLog(logger, "requests rejected", period_s=period_s, max_sources=max_sources, clock=clock), clock, lines


def test_a_burst_logs_its_first_event_in_full_and_the_rest_as_one_count_per_period() -> None:
    burst, clock, lines = _burst()
    for i in range(1000):
        clock.now += 0.005  # 5 s of a flood
        burst.event("arm1", "INVALID_REQUEST" if i % 4 else "QUEUE_FULL", "rejected %d", i)
    assert lines == ["rejected 0"]
    clock.now += 5.4
    burst.flush()
    assert lines[1:] == ["arm1: 999 more requests rejected in the last 10 s (INVALID_REQUEST 750, QUEUE_FULL 249)"]
    # The flood goes on: still no full line, one count per period.
    for i in range(10):
        clock.now += 1.0
        burst.event("arm1", "INVALID_REQUEST", "rejected again %d", i)
    assert lines[2:] == ["arm1: 9 more requests rejected in the last 10 s (INVALID_REQUEST 9)"]


def test_a_burst_ends_after_a_quiet_period_and_the_next_event_is_logged_in_full() -> None:
    burst, clock, lines = _burst()
    burst.event("arm1", "QUEUE_FULL", "first")
    clock.now += 10.0
    burst.flush()  # nothing more came: no count, and the burst is over
    burst.event("arm1", "QUEUE_FULL", "second")
    assert lines == ["first", "second"]


def test_sources_are_followed_apart_and_a_flood_of_invented_ones_is_counted_together() -> None:
    burst, clock, lines = _burst(max_sources=3)
    burst.event("arm1", "QUEUE_FULL", "arm1 first")
    burst.event("arm2", "QUEUE_FULL", "arm2 first")
    for i in range(500):
        burst.event(f"junk{i}", "INVALID_REQUEST", "junk %d", i)
    # junk0 took the last slot; junk1 opened the burst of all the others
    assert lines == ["arm1 first", "arm2 first", "junk 0", "junk 1"]
    clock.now += 10.0
    burst.flush()
    assert lines[4:] == ["other: 498 more requests rejected in the last 10 s (INVALID_REQUEST 498)"]
