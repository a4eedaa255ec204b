"""How a program joins the ``luvd`` command line.

Every subcommand, luvd's own and those of the programs in ``clients/``, is
an ``add_command(sub)`` function named by an entry point of the
``luvd.commands`` group in ``pyproject.toml``. The CLI builds its parser
from that group alone, so it never imports a program to learn that it
exists, and a program installed beside luvd adds its command the same way.

``luvd`` builds every parser at start-up, so a command module stays light
and imports what its command needs when the command runs: :func:`deferred`
does that for modules that need an optional extra.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Awaitable, Callable
from importlib.metadata import EntryPoint, entry_points
from typing import TYPE_CHECKING, TypeAlias

from luvd.errors import LuvdError

GROUP = "luvd.commands"

Run = Callable[[argparse.Namespace], Awaitable[int]]

if TYPE_CHECKING:
    Subcommands: TypeAlias = argparse._SubParsersAction[argparse.ArgumentParser]
else:
    Subcommands: TypeAlias = argparse._SubParsersAction

#: What to install for a module that an optional extra brings.
EXTRAS = {"torch": "pip install torch==2.13.0 && pip install 'luvd[train]'"}


def registered() -> list[EntryPoint]:
    """The ``luvd.commands`` entry points, by command name."""
    return sorted(entry_points(group=GROUP), key=lambda ep: ep.name)


def add_all(sub: Subcommands) -> None:
    """Every registered command added to ``sub``; a broken registration names its entry point."""
    for ep in registered():
        try:
            add: Callable[[Subcommands], None] = ep.load()
        except (ImportError, AttributeError) as exc:
            raise LuvdError(f"command {ep.name!r} ({ep.value}) cannot be loaded: {exc}") from exc
        add(sub)


def deferred(module: str, name: str = "run") -> Run:
    """A command's ``run`` that imports ``module`` when called, saying what to install if an extra is missing."""

    async def run(args: argparse.Namespace) -> int:
        try:
            target: Run = getattr(importlib.import_module(module), name)
        except ModuleNotFoundError as exc:
            if exc.name not in EXTRAS:
                raise
            raise LuvdError(
                f"'luvd {args.command}' needs {exc.name}, which is not installed; install it and the extra:"
                f" {EXTRAS[exc.name]}"
            ) from None
        return await target(args)

    return run
