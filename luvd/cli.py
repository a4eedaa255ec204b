"""The ``luvd`` command line: one program, a subcommand per job.

The subcommands come from the ``luvd.commands`` entry points
(:mod:`luvd.commands`); this module only parses, runs the chosen command on
an event loop, and turns luvd's errors into exit codes and messages.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

from luvd.commands import add_all
from luvd.errors import CaptureError, ConfigError, LuvdError
from luvd.runtime import logs

log = logging.getLogger("luvd")


def main(argv: list[str] | None = None) -> int:
    try:
        parser = _parser()
    except LuvdError as exc:
        print(f"luvd: {exc}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    logs.configure(getattr(logging, args.log_level.upper()))
    if not hasattr(args, "run"):
        parser.print_help()
        return 2
    try:
        return int(asyncio.run(args.run(args)) or 0)
    except ConfigError as exc:
        print(f"luvd: configuration error\n{exc}", file=sys.stderr)
        return 2
    except CaptureError as exc:
        print(f"luvd: {exc.code}: {exc}", file=sys.stderr)
        return 1
    except LuvdError as exc:
        print(f"luvd: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="luvd", description="Capture daemon for LUV (Labels from UltraViolet).")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    add_all(p.add_subparsers(metavar="COMMAND"))
    return p
