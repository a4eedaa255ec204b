"""Make docs/viewer.png, the README's picture of the viewer, from a real demo run.

    .venv/bin/python docs/screenshot.py --model models/seg.pt

It runs ``luvd demo --view PORT --model MODEL`` (the simulated rig, two
robots, a labeller, a storage writer and live inference), opens the page
in headless Chromium once the strip is full of labelled pairs and the
live model has been scored, saves the picture, then stops the demo.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import sys
from pathlib import Path

from luvd_clients.viewer.browser import CHROMIUM, headless_chromium

from luvd.sim.harness import free_port

HERE = Path(__file__).resolve().parent


async def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="model file for the live overlay (from luvd train)")
    p.add_argument("--out", type=Path, default=HERE / "viewer.png")
    p.add_argument("--pairs", type=int, default=8, help="pairs per robot before the picture (default 8)")
    p.add_argument("--chromium", default=CHROMIUM)
    args = p.parse_args()
    port = free_port()
    demo = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd",
        "demo",
        "--view",
        str(port),
        "--model",
        str(args.model),
        "--pairs",
        str(args.pairs),
        "--json",
        stdout=asyncio.subprocess.DEVNULL,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        assert demo.stderr is not None
        while True:  # the demo says when the robots are done and the rig stays up
            line = (await asyncio.wait_for(demo.stderr.readline(), 600)).decode()
            if not line:
                raise SystemExit(f"the demo ended early (exit code {await demo.wait()})")
            if "Ctrl-C" in line:
                break
        async with headless_chromium(args.chromium) as browser:
            page = await browser.new_page(viewport={"width": 1400, "height": 1040})
            await page.goto(f"http://127.0.0.1:{port}/")
            await page.wait_for_selector('body[data-rig="online"] .strip-item[data-labelled="true"]')
            await page.wait_for_selector(".camera .pred-overlay[data-seq]")
            await page.wait_for_function("() => !document.querySelector('#model .miou').textContent.includes('–')")
            await page.wait_for_timeout(1500)  # a few more live frames: the picture, not a check
            await page.screenshot(path=str(args.out), full_page=True)
        print(f"wrote {args.out}")
    finally:
        if demo.returncode is None:
            demo.send_signal(signal.SIGINT)
            await asyncio.wait_for(demo.wait(), 60)
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
