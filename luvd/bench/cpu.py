"""Which CPU a figure came from: its model and the vector units that decide OpenCV's and torch's speed.

Machines differ by integer factors (one with AMX matrix units ran torch
twice as fast as another), so every bench's JSON says which one it ran on.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

__all__ = ["FLAGS", "cpu_info"]

#: The flags that matter for these benches, as /proc/cpuinfo names them.
FLAGS = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "avx512f",
    "avx512bw",
    "avx512_vnni",
    "avx512_bf16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
    "neon",
    "asimd",
)


def cpu_info(cpuinfo: Path = Path("/proc/cpuinfo")) -> dict[str, Any]:
    """``{"model", "flags", "cpus", "machine"}``: the model name and which of :data:`FLAGS` it has."""
    model, flags = "", set[str]()
    try:
        text = cpuinfo.read_text(encoding="utf-8", errors="replace")
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if not model and key in ("model name", "hardware", "cpu model"):
            model = value.strip()
        elif key in ("flags", "features") and not flags:
            flags = set(value.split())
    return {
        "model": model or platform.processor() or platform.machine(),
        "flags": [f for f in FLAGS if f in flags],
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
    }
