"""Real headless Chromium for the viewer's page tests: Debian's ``chromium``, driven by Playwright.

Playwright's own browser download never runs here (``playwright install``
needs the internet); the system browser is launched by path. Without it the
page tests fail with the command that installs it, rather than skip: CI
must prove the page works.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import AsyncIterator

import pytest
import pytest_asyncio

CHROMIUM = os.environ.get("LUVD_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync",
]


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def browser() -> AsyncIterator[object]:
    from playwright.async_api import async_playwright

    if not (os.path.exists(CHROMIUM) or shutil.which(CHROMIUM)):
        pytest.fail(f"no Chromium at {CHROMIUM}: install it with "
                    "'apt-get install -y --no-install-recommends chromium' (bash deploy/dev.sh test does)")
    async with async_playwright() as p:
        launched = await p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield launched
        finally:
            await launched.close()
