"""The viewer's page in real headless Chromium, on a real simulated rig.

Everything runs for real: the daemon as its own process on the simulated
rig (Kasa plugs over TCP, the simulated camera), a labeller and an
inference worker as their own ``luvd`` processes, the viewer's hub and web
server in this process, and Chromium driven by Playwright. The model is a
small U-Net whose output says "towel" everywhere, so its overlay is known.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio

torch = pytest.importorskip("torch")

from luvd_clients.robot import RigClient
from luvd_clients.viewer.command import viewing
from luvd_clients.viewer.hub import ViewerHub, ViewerSettings
from luvd_clients.viewer.previews import Palette

from luvd.bus import Bus, client_config
from luvd.config import RigConfig
from luvd.demo.labels import worker_process
from luvd.learn.model import Model
from luvd.sim.harness import SimRig, free_port, sim_rig_config, write_rig
from tests.support import HANG_S

pytestmark = [pytest.mark.asyncio(loop_scope="module"), pytest.mark.slow]

CAM = "cam0"
#: Milliseconds Playwright waits for the page to show something: long, as
#: the daemon's restart (calibration included) takes seconds.
WAIT_MS = 30_000
MODEL_NAME = "towel-everywhere"


def towel_everywhere() -> Model:
    """A tiny U-Net that finds towel on every pixel and cable on none."""
    model = Model.new("seg", ["towel", "cable"], depth=2, base=4, card={"name": MODEL_NAME})
    with torch.no_grad():
        model.net.head.weight.zero_()
        model.net.head.bias.copy_(torch.tensor([20.0, -20.0]))
    return model


@contextlib.asynccontextmanager
async def viewer(cfg: RigConfig, port: int = 0) -> AsyncIterator[tuple[ViewerHub, str]]:
    async with viewing(cfg, ViewerSettings(name=f"page-viewer-{port}"), port=port) as running:
        yield running.hub, running.url


@dataclass
class Site:
    rig: SimRig
    bus: Bus
    hub: ViewerHub
    url: str


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def site(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[Site]:
    model = tmp_path_factory.mktemp("model") / "towel.pt"
    towel_everywhere().save(model)
    async with (
        SimRig(daemon="process") as rig,
        Bus(client_config(rig.cfg.zenoh)) as bus,
        worker_process(rig, bus, "label", "page-labeller"),
        worker_process(rig, bus, "infer", "page-infer", "--model", str(model)),
        viewer(rig.cfg) as (hub, url),
    ):
        yield Site(rig, bus, hub, url)


@pytest_asyncio.fixture(loop_scope="module")
async def page(browser: Any) -> AsyncIterator[Any]:
    """A fresh browser context and page; the test fails on any uncaught error in the page."""
    context = await browser.new_context(viewport={"width": 1400, "height": 1000})
    errors: list[str] = []
    tab = await context.new_page()
    tab.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        yield tab
    finally:
        await context.close()
    assert not errors, errors


async def open_page(page: Any, url: str) -> None:
    await page.goto(url)
    await page.wait_for_selector('body[data-connection="connected"][data-rig="online"]', timeout=WAIT_MS)


async def next_seq(page: Any, selector: str, after: int | None = None) -> int:
    """The ``data-seq`` of ``selector`` once it is set (and differs from ``after``)."""
    await page.wait_for_function(
        "([sel, after]) => { const e = document.querySelector(sel);"
        " return e && e.dataset.seq !== undefined && e.complete && e.naturalWidth > 0"
        " && (after === null || Number(e.dataset.seq) !== after); }",
        arg=[selector, after],
        timeout=WAIT_MS,
    )
    return int(await page.eval_on_selector(selector, "e => e.dataset.seq"))


PIXEL_AT_CENTRE = """async (sel) => {
  const img = document.querySelector(sel);
  await img.decode();
  const canvas = document.createElement("canvas");
  canvas.width = img.naturalWidth; canvas.height = img.naturalHeight;
  const g = canvas.getContext("2d");
  g.drawImage(img, 0, 0);
  return Array.from(g.getImageData(canvas.width >> 1, canvas.height >> 1, 1, 1).data);
}"""


async def test_the_page_loads_with_a_panel_per_camera_and_the_rig_online(site: Site, page: Any) -> None:
    await open_page(page, site.url)
    assert site.rig.cfg.rig in await page.title()
    names = await page.eval_on_selector_all(".camera", "els => els.map(e => e.dataset.camera)")
    assert names == list(site.rig.cfg.cameras)
    assert await page.is_hidden("#banner")
    assert await page.text_content("#rig-state") == "rig: online"
    # The workers' liveliness: both workers alive, no storage writer.
    await page.wait_for_selector(
        '#workers tr[data-kind="labeller"][data-worker="page-labeller"][data-alive="true"]', timeout=WAIT_MS
    )
    await page.wait_for_selector(
        '#workers tr[data-kind="infer"][data-worker="page-infer"][data-alive="true"]', timeout=WAIT_MS
    )
    assert "none running" in await page.text_content('#workers tr[data-kind="store"]')
    # The lamps as the daemon reports them while idle: white on, UV off.
    await page.wait_for_selector('#lamps tr[data-on="true"]', timeout=WAIT_MS)
    lamps = await page.eval_on_selector_all(
        "#lamps tr", "rows => rows.map(r => [r.cells[1].textContent, r.dataset.on])"
    )
    assert sorted(lamps) == [["uv", "false"], ["white", "true"]]


async def test_live_frames_arrive_and_keep_coming(site: Site, page: Any) -> None:
    await open_page(page, site.url)
    live = f'.camera[data-camera="{CAM}"] .live-frame'
    first = await next_seq(page, live)
    second = await next_seq(page, live, after=first)
    assert second > first
    width = await page.eval_on_selector(live, "e => e.naturalWidth")
    assert width == min(ViewerSettings().preview_width, site.rig.cfg.cameras[CAM].width)


async def test_the_prediction_overlay_is_visible_in_its_colour_and_the_toggle_hides_it(site: Site, page: Any) -> None:
    await open_page(page, site.url)
    overlay = f'.camera[data-camera="{CAM}"] .pred-overlay'
    await next_seq(page, overlay)
    assert await page.is_visible(overlay)
    r, g, b, a = await page.evaluate(PIXEL_AT_CENTRE, overlay)
    blue, green, red = Palette(site.rig.cfg.labels.classes).bgr("towel")
    # Towel, everywhere: the model's answer (the canvas rounds through premultiplied alpha).
    assert max(abs(r - red), abs(g - green), abs(b - blue)) <= 3 and a > 0, (r, g, b, a)
    info = await page.text_content(f'.camera[data-camera="{CAM}"] .pred-info')
    assert MODEL_NAME in info and "towel" in info
    await page.click(f'.camera[data-camera="{CAM}"] .overlay-toggle')
    assert await page.is_hidden(overlay)
    assert await page.is_visible(f'.camera[data-camera="{CAM}"] .live-frame')
    await page.click(f'.camera[data-camera="{CAM}"] .overlay-toggle')
    assert await page.is_visible(overlay)


async def test_a_capture_shows_in_the_status_the_latest_pair_its_labels_and_the_strip(site: Site, page: Any) -> None:
    await open_page(page, site.url)
    robot = "page-bot"
    assert await page.query_selector(f'#robots tr[data-robot="{robot}"]') is None
    async with RigClient(site.rig.cfg.rig, bus=site.bus) as client:
        result = await client.capture(robot)
    pid = result.pair_id
    await page.wait_for_selector(f'#robots tr[data-robot="{robot}"] .pairs:text-is("1")', timeout=WAIT_MS)
    cam = f'.camera[data-camera="{CAM}"]'
    await page.wait_for_selector(f'{cam} .pair[data-pair="{pid}"]', timeout=WAIT_MS)
    for img in ("pair-std", "pair-uv"):
        await page.wait_for_function(f"() => document.querySelector('{cam} .{img}').naturalWidth > 0", timeout=WAIT_MS)
    await page.wait_for_selector(f'{cam} .pair-label[data-pair="{pid}"]', timeout=WAIT_MS)  # the labeller's masks
    assert "page-labeller" in await page.text_content(f"{cam} .label-caption")
    assert "towel" in await page.text_content(f"{cam} .label-legend")
    assert f"{robot} #{result.reply.seq}" in await page.text_content(f"{cam} .pair-info")
    await page.wait_for_selector(f'.strip-item[data-pair="{pid}"][data-labelled="true"]', timeout=WAIT_MS)
    # The live model's agreement with the fresh label: on the pair in the strip, and in the status.
    await page.wait_for_selector(f'.strip-item[data-pair="{pid}"] .meta:has-text("IoU")', timeout=WAIT_MS)
    await page.wait_for_function(
        "() => { const m = document.querySelector('#model .miou'); return m && !m.textContent.includes('–'); }",
        timeout=WAIT_MS,
    )
    assert MODEL_NAME in await page.text_content("#model")
    failures = int(await page.text_content("#failures-total"))
    assert failures == sum((await site.rig.status()).verification_failures.values())


async def test_several_browsers_watch_at_once(site: Site, browser: Any) -> None:
    contexts = [await browser.new_context() for _ in range(3)]
    try:
        pages = [await c.new_page() for c in contexts]
        for p in pages:
            await open_page(p, site.url)
        live = f'.camera[data-camera="{CAM}"] .live-frame'
        firsts = [await next_seq(p, live) for p in pages]
        assert len(site.hub.browsers) >= 3
        await contexts.pop().close()
        for p, first in zip(pages[:2], firsts, strict=False):
            assert await next_seq(p, live, after=first) > first  # the others go on
    finally:
        for c in contexts:
            await c.close()


async def test_the_page_reconnects_by_itself_when_the_viewer_restarts(site: Site, page: Any) -> None:
    port = free_port()
    async with viewer(site.rig.cfg, port) as (_, url):
        await open_page(page, url)
    await page.wait_for_selector('body[data-connection="disconnected"]', timeout=WAIT_MS)
    assert "reconnecting" in await page.text_content("#banner")
    async with viewer(site.rig.cfg, port):
        await page.wait_for_selector('body[data-connection="connected"][data-rig="online"]', timeout=WAIT_MS)
        assert await page.is_hidden("#banner")
        await next_seq(page, f'.camera[data-camera="{CAM}"] .live-frame')


async def test_luvd_view_serves_the_page_before_the_rig_answers_and_stops_on_sigterm(page: Any, tmp_path: Path) -> None:
    cfg = sim_rig_config(world_dir=tmp_path)  # no daemon: nothing listens on its port
    config = write_rig(cfg, tmp_path / "rig.toml")
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "luvd",
        "view",
        "--config",
        str(config),
        "--port",
        "0",
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert proc.stdout is not None
        line = (await asyncio.wait_for(proc.stdout.readline(), HANG_S)).decode()
        assert "luvd view: rig 'sim' at http://127.0.0.1:" in line, line
        url = line.split(" at ")[1].strip()
        await page.goto(url)
        await page.wait_for_selector('body[data-connection="connected"][data-rig="connecting"]', timeout=WAIT_MS)
        assert "rig: connecting" in await page.text_content("#rig-state")
        missing = await page.request.get(url + "static/../../pyproject.toml")
        assert missing.status == 404
        assert (await page.request.get(url + "static/viewer.js")).ok
        proc.send_signal(signal.SIGTERM)
        _, err = await asyncio.wait_for(proc.communicate(), HANG_S)
        assert proc.returncode == 0, err.decode()
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


async def test_the_page_says_when_the_daemon_stops_and_recovers_when_it_returns(site: Site, page: Any) -> None:
    """Last in the module: it takes the shared daemon down and brings it back."""
    await open_page(page, site.url)
    live = f'.camera[data-camera="{CAM}"] .live-frame'
    await next_seq(page, live)
    await site.rig.stop_daemon()
    await page.wait_for_selector('body[data-rig="offline"]', timeout=WAIT_MS)
    assert await page.is_visible("#banner")
    assert "offline" in await page.text_content("#banner")
    assert await page.text_content("#connection") == "connected"  # the viewer is up; the rig is not
    await site.rig.start_daemon()
    await page.wait_for_selector('body[data-rig="online"]', timeout=WAIT_MS)
    assert await page.is_hidden("#banner")
    # Frames flow again.
    before = int(await page.eval_on_selector(live, "e => e.dataset.seq"))
    assert await next_seq(page, live, after=before) != before
