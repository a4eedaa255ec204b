"""The capture queryable under random and mutated requests: one well-formed reply each, and the daemon serves on.

``LUVD_FUZZ_PAYLOADS`` sets how many (default 200 here; the page's figure
is 10 000). Payloads go 16 at a time, as several robots would send them,
on a few robots' own keys; the seed is printed, so a failure can be rerun.
"""

from __future__ import annotations

import os
import random
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import msgpack

from tests.conformance.conftest import CODES, RIG, Daemon

PAYLOADS = int(os.environ.get("LUVD_FUZZ_PAYLOADS", "200"))
#: A reply must come within this; the slowest honest one is a capture's deadline.
REPLY_S = 15.0
SCALARS: list[Any] = [None, True, False, 0, -1, 2**63, 2**64 - 1, -(2**63), 1.5, float("nan"), "", "x", b"", b"\x00"]
NAMES = ["v", "robot", "request_id", "cameras", "meta", "deadline_ms", "deadline", "Robot", "", "v "]


def value(rng: random.Random, depth: int = 0) -> Any:
    kind = rng.randrange(6 if depth < 4 else 3)
    if kind < 3:
        return rng.choice(SCALARS + ["arm-1", "cam0", "a/b", "**", "x" * rng.randrange(200)])
    if kind == 3:
        return [value(rng, depth + 1) for _ in range(rng.randrange(4))]
    if kind == 4:
        return {rng.choice(NAMES + [1, b"k"]): value(rng, depth + 1) for _ in range(rng.randrange(4))}
    return msgpack.ExtType(rng.randrange(128), b"e")


def payload(rng: random.Random, robot: str, i: int) -> bytes:
    good: dict[Any, Any] = {"v": 1, "robot": robot, "request_id": f"f{i}", "deadline_ms": rng.choice([1, 50, 3000])}
    roll = rng.random()
    if roll < 0.15:
        return rng.randbytes(rng.randrange(40))
    if roll < 0.3:
        return msgpack.packb(value(rng), use_bin_type=rng.random() < 0.8)
    if roll < 0.75:  # a good request with one field changed, dropped or added
        field = rng.choice(NAMES)
        if rng.random() < 0.3:
            good.pop(field, None)
        else:
            good[field] = value(rng)
        return msgpack.packb(good, use_single_float=rng.random() < 0.3)
    data = bytearray(msgpack.packb(good))
    for _ in range(rng.randrange(1, 4)):  # bytes flipped, cut or repeated
        at = rng.randrange(len(data))
        op = rng.randrange(3)
        if op == 0:
            data[at] ^= 1 << rng.randrange(8)
        elif op == 1:
            del data[at:]
        else:
            data[at:at] = data[at : at + rng.randrange(8)]
        if not data:
            break
    return bytes(data) if rng.random() < 0.9 or not data else bytes(data) * 2


def judge(daemon: Daemon, key: str, data: bytes) -> str:
    """``ok``, or what was wrong with the answer to ``data``."""
    t0 = time.monotonic()
    replies = daemon.get(key, data, timeout=REPLY_S)
    ours = [r for r in replies if r.ok is not None or r.err.payload.to_bytes() != b"Timeout"]
    if not ours:
        return f"hang: no reply within {time.monotonic() - t0:.1f} s"
    if len(ours) > 1:
        return f"{len(ours)} replies"
    sample = ours[0].ok or ours[0].err
    try:
        answer = msgpack.unpackb(sample.payload.to_bytes())
    except ValueError as exc:
        return f"reply is not msgpack: {exc}"
    if type(answer) is not dict or answer.get("v") != 1 or answer.get("ok") is not (ours[0].ok is not None):
        return f"malformed reply {answer!r}"
    if answer["ok"]:
        fields = {"request_id", "robot", "pair_id", "seq", "key", "cameras", "timings", "attempts", "coalesced"}
        return "ok" if fields <= set(answer) else f"success reply without {fields - set(answer)}"
    if answer.get("code") not in CODES or type(answer.get("message")) is not str:
        return f"malformed error reply {answer!r}"
    rid = answer.get("request_id")
    return "ok" if rid is None or type(rid) is str else f"request_id {rid!r}"


def test_random_and_mutated_requests_each_get_one_well_formed_reply_and_the_daemon_serves_on(daemon: Daemon) -> None:
    seed = int(os.environ.get("LUVD_FUZZ_SEED", str(time.time_ns() % 10**6)))
    print(f"fuzz seed {seed}, {PAYLOADS} payloads")
    rng = random.Random(seed)
    robots = ["fz-0", "fz-1", "fz-2"]
    work = [(f"luv/{RIG}/capture/{(robot := rng.choice(robots))}", payload(rng, robot, i)) for i in range(PAYLOADS)]
    with ThreadPoolExecutor(16) as pool:
        verdicts = list(pool.map(lambda job: judge(daemon, *job), work))
    bad = [(data[:80], v) for (_, data), v in zip(work, verdicts, strict=True) if v != "ok"]
    assert bad == [], f"seed {seed}: {len(bad)} of {PAYLOADS}: {bad[:5]}"
    assert daemon.proc.poll() is None, "the daemon died"
    # It still captures.
    ok, answer = daemon.ask({"v": 1, "robot": "fz-0", "request_id": "after", "deadline_ms": 10000}, robot="fz-0")
    assert ok and answer["request_id"] == "after", answer
