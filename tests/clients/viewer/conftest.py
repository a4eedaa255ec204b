"""Real headless Chromium for the viewer's page tests (:mod:`luvd_clients.viewer.browser`).

Without the browser the page tests fail with the command that installs
it, rather than skip: CI must prove the page works.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Any

import pytest_asyncio
from luvd_clients.viewer.browser import headless_chromium


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def browser() -> AsyncIterator[Any]:
    async with headless_chromium() as launched:
        yield launched
