"""The client programs luvd's own tools run, found by name.

``luvd demo`` drives robots and starts a labeller, a storage writer and a
viewer; the benches measure those programs. The programs live in
``clients/`` (imported as ``luvd_clients``), a layer above the daemon, and
luvd never imports them: each registers its module under a name in the
``luvd.programs`` entry-point group, and the tools load it by that name when
they run. So luvd installs, imports and type-checks without them, and a
missing program is an error that says what to install, not an ImportError
deep inside a demo.
"""

from __future__ import annotations

from importlib.metadata import entry_points
from types import ModuleType
from typing import Any

from luvd.errors import LuvdError

GROUP = "luvd.programs"


def program(name: str) -> ModuleType:
    """The module registered as ``name`` (``robot``, ``labeller``, ``store``, ``infer``, ``viewer``)."""
    found = entry_points(group=GROUP, name=name)
    if not found:
        known = ", ".join(sorted(ep.name for ep in entry_points(group=GROUP))) or "none"
        raise LuvdError(
            f"no client program {name!r} is installed (registered: {known}); "
            "install luvd with its clients from the repository: pip install -e ."
        )
    (ep,) = tuple(found)
    module: ModuleType = ep.load()
    return module


def program_attr(name: str, attr: str) -> Any:
    """One name from a registered program, e.g. ``program_attr("robot", "RigClient")``."""
    module = program(name)
    try:
        return getattr(module, attr)
    except AttributeError:
        raise LuvdError(f"client program {name!r} ({module.__name__}) has no {attr!r}") from None
