"""A rig's drivers, built from its configuration through a table of names.

A camera's ``driver`` names an entry point of the ``luvd.cameras`` group in
``pyproject.toml``: a callable ``(name, rig) -> Camera``. luvd registers
``opencv`` (:mod:`luvd.cameras.opencv`) and the simulator registers ``sim``
(:mod:`luvd.sim.camera`), so the capture core never imports the simulator,
and a lab's own camera driver, installed as a package with an entry point
of its own, needs no change here.
"""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import entry_points

from luvd.cameras.base import Camera
from luvd.config import RigConfig
from luvd.errors import ConfigError
from luvd.lights.base import Light
from luvd.lights.iot import IotLight
from luvd.lights.smart import SmartLight

GROUP = "luvd.cameras"

CameraDriver = Callable[[str, RigConfig], Camera]


def make_camera(rig: RigConfig, name: str) -> Camera:
    """Camera ``name`` of ``rig``, from the driver its config names."""
    driver = rig.cameras[name].driver
    found = entry_points(group=GROUP, name=driver)
    if not found:
        known = ", ".join(sorted(ep.name for ep in entry_points(group=GROUP))) or "none"
        raise ConfigError(
            f"rig {rig.rig!r}",
            [(f"cameras.{name}.driver", f"no camera driver {driver!r} is installed; installed: {known}")],
        )
    (ep,) = tuple(found)
    make: CameraDriver = ep.load()
    return make(name, rig)


def make_lights(rig: RigConfig) -> list[Light]:
    """Every plug of ``rig``, each by its protocol family."""
    return [(SmartLight if cfg.protocol == "smart" else IotLight)(name, cfg) for name, cfg in rig.lights.items()]
