"""``luvd view``: the rig in a browser."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from luvd.commands import Subcommands
from luvd.config import RigConfig, load_rig
from luvd.runtime.tasks import run_until_signalled, until_stopped

from .hub import ViewerError, ViewerHub, ViewerSettings
from .server import serving

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080


def add_command(sub: Subcommands) -> None:
    """Register ``luvd view``."""
    defaults = ViewerSettings()
    p = sub.add_parser("view", help="watch the rig in a browser: live frames, predictions, pairs, labels, health")
    p.add_argument("--config", type=Path, help="rig TOML file (default: the embedded simulated rig)")
    p.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help=f"HTTP port (default {DEFAULT_PORT}; 0 picks a free one)"
    )
    p.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help=f"address to serve on (default {DEFAULT_HOST}; the page has no login, so think before widening it)",
    )
    p.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="a DNS name browsers may reach the page by, besides IP addresses, localhost and this"
        " machine's name (repeatable); other names are refused, against DNS rebinding",
    )
    p.add_argument("--name", default=defaults.name, help=f"this viewer's worker name (default {defaults.name!r})")
    p.add_argument(
        "--max-fps",
        type=float,
        default=defaults.max_fps,
        help=f"live previews per camera per second, at most (default {defaults.max_fps:g})",
    )
    p.add_argument(
        "--preview-width",
        type=int,
        default=defaults.preview_width,
        help=f"width of the previews in pixels (default {defaults.preview_width})",
    )
    p.add_argument(
        "--strip", type=int, default=defaults.strip, help=f"recent pairs in the strip (default {defaults.strip})"
    )
    p.add_argument(
        "--jpeg-quality",
        type=int,
        default=defaults.jpeg_quality,
        help=f"JPEG quality of the previews, 1-100 (default {defaults.jpeg_quality})",
    )
    p.set_defaults(run=run)


@dataclass(frozen=True, slots=True)
class Viewer:
    """A running viewer: its hub, the page's address, and the task watching the rig."""

    hub: ViewerHub
    url: str
    task: asyncio.Task[None]


@contextlib.asynccontextmanager
async def viewing(
    cfg: RigConfig,
    settings: ViewerSettings | None = None,
    *,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    allow_hosts: Sequence[str] = (),
) -> AsyncIterator[Viewer]:
    """The page served and the rig watched for as long as the block runs (``port`` 0 picks a free one)."""
    hub = ViewerHub(cfg, settings)
    stop = asyncio.Event()
    async with serving(hub, host, port, allow_hosts) as bound:
        task = asyncio.create_task(hub.run(stop), name="viewer")
        try:
            yield Viewer(hub, f"http://{f'[{host}]' if ':' in host else host}:{bound}/", task)
        finally:
            stop.set()
            await task


def settings_from(args: argparse.Namespace) -> ViewerSettings:
    return ViewerSettings(
        name=args.name,
        preview_width=args.preview_width,
        max_fps=args.max_fps,
        strip=args.strip,
        jpeg_quality=args.jpeg_quality,
    )


async def run(args: argparse.Namespace) -> int:
    """``luvd view``: serve the page until SIGTERM or SIGINT."""
    cfg = load_rig(args.config)
    settings = settings_from(args)

    async def serve(stop: asyncio.Event) -> None:
        async with viewing(cfg, settings, host=args.host, port=args.port, allow_hosts=args.allow_host) as viewer:
            print(f"luvd view: rig {cfg.rig!r} at {viewer.url}", flush=True)
            await until_stopped(stop, [viewer.task], error=ViewerError, what="viewer")

    await run_until_signalled(serve)
    return 0
