"""Headless Chromium for looking at the viewer without a person: the bench, the tests, the README picture.

It is Debian's ``chromium``, driven by Playwright through its path:
``playwright install`` downloads a browser from the internet, which a lab
PC or CI box may not reach. Playwright is in the ``dev`` extra.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import AsyncIterator
from typing import Any

from .hub import ViewerError

#: The browser's path; ``LUVD_CHROMIUM`` points elsewhere.
CHROMIUM = os.environ.get("LUVD_CHROMIUM", "/usr/bin/chromium")
#: No sandbox (root in containers), no GPU, and nothing that phones home.
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
INSTALL_HINT = (
    "install Debian's chromium ('apt-get install -y --no-install-recommends chromium') "
    "and Playwright (pip install 'luvd[dev]'); bash deploy/dev.sh test does both"
)


@contextlib.asynccontextmanager
async def headless_chromium(path: str = CHROMIUM) -> AsyncIterator[Any]:
    """A launched Playwright ``Browser``, closed with the block."""
    try:
        from playwright.async_api import async_playwright
    except ImportError:
        raise ViewerError(f"Playwright is not installed: {INSTALL_HINT}") from None
    if not (os.path.exists(path) or shutil.which(path)):
        raise ViewerError(f"no Chromium at {path}: {INSTALL_HINT}")
    async with async_playwright() as p:
        browser = await p.chromium.launch(executable_path=path, args=list(CHROMIUM_ARGS))
        try:
            yield browser
        finally:
            await browser.close()
