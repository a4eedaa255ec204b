"""``luvd bench protocol``: microseconds per message for the protocol's decoders, next to bare msgpack.

- ``request_decode``: :func:`~luvd.protocol.decode_capture_request` on a
  typical request, as :class:`~clients.robot` sends it; ``request_decode_reordered``
  the same fields in the order the Python example of docs/protocol.md packs
  them (another robot's encoder), and ``request_encode`` building and
  encoding one.
- ``reply_decode``: :func:`~luvd.protocol.decode_reply` on a success reply.
- ``pair_header_decode``: a two-camera PNG pair decoded with ``pixels=False``,
  as a storage writer reads it: every field and PNG header checked, no pixels.
- ``msgpack_us``: ``msgpack.unpackb`` of the same bytes (``packb`` of the same map, for
  ``request_encode``): the floor under any codec that checks what it reads.

``--baseline FILE`` times another implementation of the protocol module
(``git show <commit>:luvd/protocol.py > FILE``) in the same run, on the same
bytes; it is loaded as a sibling module of the ``luvd`` package, so that its
relative imports resolve. ``ratio`` is baseline over ours: above 1, ours is faster.
"""

from __future__ import annotations

import importlib.util
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import msgpack
import msgspec
import numpy as np
from rich.console import Console

from luvd import protocol
from luvd.bench.cpu import cpu_info
from luvd.bench.report import report
from luvd.errors import LuvdError

LIMITS = {"max_meta_bytes": 4096, "max_deadline_ms": 120_000}
REQUEST: dict[str, Any] = {
    "robot": "arm-1",
    "request_id": "arm-1:9f3c2a7e41b84d2c",
    "cameras": ["cam0", "cam1"],
    "meta": {"task": "towel", "pose": [0.41, -0.12, 0.33], "episode": 17},
    "deadline_ms": 8000,
}
REPLY: dict[str, Any] = {
    "request_id": REQUEST["request_id"],
    "robot": "arm-1",
    "pair_id": "9f3c2a7e41b84d2c9f3c2a7e41b84d2c",
    "seq": 1234,
    "key": "luv/lab/pair/arm-1/1234",
    "cameras": ["cam0", "cam1"],
    "timings": {"queued_ms": 0.4, "std_ms": 61.2, "uv_ms": 188.9, "cycle_ms": 262.0, "total_ms": 263.1},
}


def load_baseline(path: Path) -> ModuleType:
    """``path`` as the module ``luvd._bench_baseline``: a sibling of :mod:`luvd.protocol`, its relative imports resolved."""
    if not path.is_file():
        raise LuvdError(f"luvd bench protocol: --baseline {path} is not a file")
    name = "luvd._bench_baseline"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception:
        del sys.modules[name]
        raise
    return module


def _pair(impl: Any) -> bytes:
    rng = np.random.default_rng(3)

    def shot() -> Any:
        images = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(3)]
        return impl.CameraShot(
            std=images[0],
            t_std=1.7e9,
            std_exposure=100.0,
            std_gain=1.0,
            uv=images[1:],
            uv_exposures=[100.0, 40.0],
            uv_gain=1.0,
            t_uv=[1.7e9 + 0.1, 1.7e9 + 0.2],
            verify={"white_ratio": 1.0, "uv_ratio": 0.2, "motion": 0.0},
        )

    fields = {k: REPLY[k] for k in ("pair_id", "seq", "robot", "request_id")}
    return impl.PairMessage(
        **fields,
        rig="lab",
        meta=REQUEST["meta"],
        t_request=1.7e9,
        t_published=1.7e9 + 0.3,
        lights={"uv": {"role": "uv"}, "white": {"role": "white"}},
        cameras={"cam0": shot(), "cam1": shot()},
    ).encode("png")


def cases(impl: Any, data: dict[str, bytes]) -> dict[str, Callable[[], object]]:
    """What is timed with one implementation of the protocol, on bytes made once for every implementation."""
    return {
        "request_decode": lambda: impl.decode_capture_request(data["request"], **LIMITS),
        "request_decode_reordered": lambda: impl.decode_capture_request(data["request_reordered"], **LIMITS),
        "request_encode": lambda: impl.CaptureRequest(**REQUEST).encode(),
        "reply_decode": lambda: impl.decode_reply(data["reply"]),
        "pair_header_decode": lambda: impl.PairMessage.decode(data["pair"], pixels=False),
    }


def median_us(fn: Callable[[], object], *, repeats: int, budget_s: float = 0.05) -> float:
    """Median over ``repeats`` runs of enough calls to fill ``budget_s``, in microseconds per call."""
    fn()
    t0, n = time.perf_counter(), 0
    while time.perf_counter() - t0 < budget_s / 10:
        fn()
        n += 1
    number = max(10, n * 10)
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) / number)
    return statistics.median(runs) * 1e6


def measure(*, repeats: int, baseline: ModuleType | None = None) -> dict[str, Any]:
    request = protocol.CaptureRequest(**REQUEST).encode()
    order = ("v", "robot", "request_id", "deadline_ms", "cameras", "meta")
    data = {
        "request": request,
        "request_reordered": msgpack.packb({k: msgpack.unpackb(request)[k] for k in order}),
        "reply": protocol.CaptureReply(**REPLY).encode(),
        "pair": _pair(protocol),
    }
    impls = {"new": cases(protocol, data)} | ({"baseline": cases(baseline, data)} if baseline else {})
    floors: dict[str, Callable[[], object]] = {
        "request_decode": lambda: msgpack.unpackb(data["request"]),
        "request_decode_reordered": lambda: msgpack.unpackb(data["request_reordered"]),
        "request_encode": lambda: msgpack.packb({"v": 1, **REQUEST}),
        "reply_decode": lambda: msgpack.unpackb(data["reply"]),
        "pair_header_decode": lambda: msgpack.unpackb(data["pair"]),
    }
    # Case by case, both implementations and the floor in turn, so that all see the same load on a shared machine.
    out: dict[str, Any] = {}
    for case, floor in floors.items():
        row = {f"{name}_us": round(median_us(fns[case], repeats=repeats), 3) for name, fns in impls.items()}
        row["msgpack_us"] = round(median_us(floor, repeats=repeats), 3)
        if baseline is not None:
            row["ratio"] = round(row["baseline_us"] / row["new_us"], 2)
        out[case] = row
    return out


async def run_bench(args: Any) -> int:
    """``luvd bench protocol``: print the figures, and write them as JSON to ``--out``."""
    console = Console(stderr=args.json)
    baseline = None if args.baseline is None else load_baseline(args.baseline)
    console.print(f"timing the protocol's codecs{'' if baseline is None else f' against {args.baseline}'} ...")
    figures = measure(repeats=args.repeats, baseline=baseline)
    result: dict[str, Any] = {
        "us_per_message": figures,
        "baseline": None if baseline is None else str(args.baseline),
        "repeats": args.repeats,
        "machine": {
            "python": platform.python_version(),
            "msgspec": msgspec.__version__,
            "msgpack": ".".join(map(str, msgpack.version)),
            "cpu": cpu_info(),
        },
        "targets": {},
    }
    if baseline is not None:
        result["targets"]["request_decode at least as fast as the baseline"] = figures["request_decode"]["ratio"] >= 1.0
    shown = {case: ", ".join(f"{k} {v}" for k, v in row.items()) for case, row in figures.items()}
    return report(result, out=args.out, as_json=args.json, figures=shown, console=console)
