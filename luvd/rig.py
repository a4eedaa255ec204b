"""Building a rig's drivers from its configuration."""

from __future__ import annotations

from pathlib import Path

from .cameras.base import Camera
from .config import RigConfig
from .lights.kasa import KasaLight
from .sim.world import default_world_dir, lamp_file


def world_dir(rig: RigConfig) -> Path:
    return Path(rig.sim.world_dir) if rig.sim.world_dir else default_world_dir()


def make_lights(rig: RigConfig) -> list[KasaLight]:
    return [KasaLight(name, cfg) for name, cfg in rig.lights.items()]


def make_camera(rig: RigConfig, name: str) -> Camera:
    cfg = rig.cameras[name]
    if cfg.driver == "sim":
        from .cameras.sim import SimCamera

        world = world_dir(rig)
        lamps = {
            role: [lamp_file(world, light.host, light.port) for light in rig.lights_with_role(role).values()]
            for role in ("uv", "white")
        }
        return SimCamera(name, cfg, world_dir=world, uv_lamps=lamps["uv"], white_lamps=lamps["white"])
    from .cameras.opencv import OpenCVCamera

    return OpenCVCamera(name, cfg)
