"""``luvd bench view``: what watching the rig in browsers costs the rig.

One run on the simulated rig, the daemon, the plugs and the viewer each
their own process, so the figures share the machine's load; compare the
ratios, not the absolute numbers.

- ``cycle_ratio``: the median light cycle with ``luvd view`` serving
  ``--browsers`` headless Chromium pages, over the median without a
  viewer. 1.0 means watching costs the rig nothing.
- ``daemon_cpu_pct``: the daemon's CPU (percent of one core) in both
  phases; ``viewer_cpu_pct`` the viewer's while the pages watch.
- ``live_shown``: the share of the live frames the daemon published
  (between captures only: it never streams during one) that each page
  showed; at most the viewer's ``max_fps`` per camera is ever shown.
- ``stalled``: the same with one more page whose JavaScript is frozen
  (a tab in the background, a browser on a dead link): its socket stops
  draining, and the rig must not notice.
"""

from __future__ import annotations

import asyncio
import os
import statistics
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, Final

from rich.console import Console

from luvd import protocol
from luvd.bench.cycle import ROBOT_MOVE_S
from luvd.bench.report import report
from luvd.bus import Bus, Inbox, Message, client_config
from luvd.config import load_rig
from luvd.errors import LuvdError
from luvd.metrics import percentile
from luvd.programs import program_attr
from luvd.sim.harness import SimRig, free_port, wait_for_port

#: The figures its report prints, besides the targets.
FIGURES: Final = (
    "cycle_s",
    "cycle_ratio",
    "cycle_ratio_stalled",
    "daemon_cpu_pct",
    "viewer_cpu_pct",
    "live_fps_published",
    "live_shown",
)

#: Counts the live previews a page shows: a MutationObserver on each live image's ``data-seq``.
COUNT_FRAMES = """() => {
  window.__frames = 0;
  for (const img of document.querySelectorAll('.live-frame')) {
    new MutationObserver(() => { window.__frames++; }).observe(img, {attributes: true, attributeFilter: ['data-seq']});
  }
}"""


def cpu_s(pid: int) -> float:
    """CPU seconds (user + system) a process has used, from ``/proc``."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def _count(inbox: Inbox[Message], seen: list[int]) -> None:
    async for _ in inbox:
        seen[0] += 1


async def _captures(
    rig: SimRig, pairs: int, pids: dict[str, int], start: Callable[[], Awaitable[Any]] | None = None
) -> dict[str, Any]:
    """``pairs`` captures at a robot's pace: cycle times, live frames published, and each process's CPU.

    ``start`` runs as the measured stretch begins (it resets the pages' counters).
    """
    RigClient = program_attr("robot", "RigClient")

    async with Bus(client_config(rig.cfg.zenoh)) as bus, RigClient(rig.cfg.rig, bus=bus) as client:
        await client.wait_for_daemon()
        await client.capture("bench-view", timeout=10.0)  # warm-up
        live: list[int] = [0]
        counter = asyncio.create_task(_count(bus.subscribe(protocol.live_selector(rig.cfg.rig), capacity=64), live))
        if start is not None:
            await start()
        cpu0, t0 = {k: cpu_s(p) for k, p in pids.items()}, time.monotonic()
        cycles = []
        for _ in range(pairs):
            await asyncio.sleep(ROBOT_MOVE_S)  # the robot moving its objects
            result = await client.capture("bench-view", timeout=10.0)
            cycles.append(result.timings["cycle_ms"] / 1e3)
        wall = time.monotonic() - t0
        counter.cancel()
    cpu = {k: round(100 * (cpu_s(p) - cpu0[k]) / wall, 1) for k, p in pids.items()}
    return {
        "cycle_s": statistics.median(cycles),
        "cycle_s_p95": percentile(cycles, 95),
        "cpu_pct": cpu,
        "wall_s": wall,
        "live_published": live[0],
    }


async def run_view_bench(*, pairs: int, browsers: int, as_json: bool, out: Path) -> int:
    headless_chromium = program_attr("viewer", "headless_chromium")
    ViewerSettings = program_attr("viewer", "ViewerSettings")

    if pairs < 1 or browsers < 1:
        raise LuvdError("--pairs and --browsers must be at least 1")
    console = Console(stderr=True)
    async with SimRig(load_rig(), daemon="process", plugs="process") as rig:
        assert rig.process is not None
        daemon = {"daemon": rig.process.pid}
        console.print(f"no viewer: {pairs} captures ...")
        alone = await _captures(rig, pairs, daemon)
        port = free_port()
        viewer = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "luvd",
            "view",
            "--config",
            str(rig.config_path),
            "--port",
            str(port),
            stdout=asyncio.subprocess.DEVNULL,
            stderr=asyncio.subprocess.DEVNULL,
        )
        try:
            await wait_for_port("127.0.0.1", port, timeout=30.0, procs=[viewer])
            async with headless_chromium() as browser:
                pages = []
                for _ in range(browsers):
                    page = await browser.new_page()
                    await page.goto(f"http://127.0.0.1:{port}/")
                    await page.wait_for_selector('body[data-rig="online"] .live-frame[data-seq]', timeout=30_000)
                    await page.evaluate(COUNT_FRAMES)
                    pages.append(page)

                async def reset() -> None:
                    for p in pages:
                        await p.evaluate("() => { window.__frames = 0; }")

                console.print(f"luvd view with {browsers} browser(s): {pairs} captures ...")
                watched = await _captures(rig, pairs, {**daemon, "viewer": viewer.pid}, start=reset)
                frames = [await p.evaluate("() => window.__frames") for p in pages]
                stalled_page = await browser.new_page()
                await stalled_page.goto(f"http://127.0.0.1:{port}/")
                await stalled_page.wait_for_selector('body[data-rig="online"]', timeout=30_000)
                cdp = await stalled_page.context.new_cdp_session(stalled_page)
                await cdp.send("Debugger.enable")
                await cdp.send("Debugger.pause")  # its JavaScript stops: nothing reads the socket
                console.print(f"... and one stalled browser: {pairs} captures ...")
                stalled = await _captures(rig, pairs, {**daemon, "viewer": viewer.pid})
        finally:
            viewer.terminate()
            await viewer.wait()
    # What a page can show: every published frame, unless a camera's come faster than the viewer's cap.
    cameras = len(rig.cfg.cameras)
    published_fps = watched["live_published"] / watched["wall_s"]
    showable = cameras * min(published_fps / cameras, ViewerSettings().max_fps) * watched["wall_s"]
    result = {
        "cycle_s": {
            "no_viewer": round(alone["cycle_s"], 4),
            "watched": round(watched["cycle_s"], 4),
            "stalled": round(stalled["cycle_s"], 4),
        },
        "cycle_s_p95": {
            "no_viewer": alone["cycle_s_p95"],
            "watched": watched["cycle_s_p95"],
            "stalled": stalled["cycle_s_p95"],
        },
        "cycle_ratio": round(watched["cycle_s"] / alone["cycle_s"], 3),
        "cycle_ratio_stalled": round(stalled["cycle_s"] / alone["cycle_s"], 3),
        "daemon_cpu_pct": {
            "no_viewer": alone["cpu_pct"]["daemon"],
            "watched": watched["cpu_pct"]["daemon"],
            "stalled": stalled["cpu_pct"]["daemon"],
        },
        "viewer_cpu_pct": {"watched": watched["cpu_pct"]["viewer"], "stalled": stalled["cpu_pct"]["viewer"]},
        "live_fps_per_browser": [round(n / watched["wall_s"], 2) for n in frames],
        "live_fps_published": round(published_fps, 2),
        "live_shown": [round(n / showable, 3) if showable else None for n in frames],
        "browsers": browsers,
        "pairs": pairs,
    }
    result["targets"] = {
        "cycle_ratio <= 1.05": result["cycle_ratio"] <= 1.05,
        "cycle_ratio_stalled <= 1.05": result["cycle_ratio_stalled"] <= 1.05,
        "every browser shows >= 80% of the live frames": min(s or 0.0 for s in result["live_shown"]) >= 0.8,
    }
    return report(result, out=out, as_json=as_json, figures=FIGURES, console=console)
