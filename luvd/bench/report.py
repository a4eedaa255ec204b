"""How every bench ends: the JSON written, the figures printed, each target met or missed.

One tail for all of them, so that every bench's JSON says which machine it
ran on (the CPU model and the vector units that set its speed, from
:func:`~luvd.bench.cpu.cpu_info`; a bench's own ``machine`` fields win) and every target reads ``PASS`` or ``MISS`` the same way.
A missed target is a figure, not an error: the exit status stays 0.
"""

from __future__ import annotations

import json
import platform
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from rich.console import Console

from luvd.bench.cpu import cpu_info


def report(
    result: dict[str, Any],
    *,
    out: Path,
    as_json: bool,
    figures: Iterable[str] | Mapping[str, Any],
    console: Console,
) -> int:
    """Write ``result`` to ``out`` and print it: as JSON, or ``figures`` and the targets. Returns 0.

    ``figures`` names keys of ``result`` to print, or maps names to values
    printed as they are. ``result["targets"]``, if there, maps each target's
    wording to whether it was met.
    """
    cpu = cpu_info()
    result["machine"] = {
        "cpu_model": cpu["model"],
        "cpu_flags": cpu["flags"],
        "cpus": cpu["cpus"],
        "arch": cpu["machine"],
        "python": platform.python_version(),
        **result.get("machine", {}),
    }
    text = json.dumps(result, indent=2)
    out.write_text(text + "\n", encoding="utf-8")
    if as_json:
        print(text)
    else:
        shown = dict(figures) if isinstance(figures, Mapping) else {key: result[key] for key in figures}
        width = max((len(key) for key in shown), default=0)
        for key, value in shown.items():
            console.print(f"{key:>{width}}: {value}")
        for target, ok in result.get("targets", {}).items():
            console.print(f"  {'PASS' if ok else 'MISS'}  {target}")
    console.print(f"written to {out}")
    return 0
