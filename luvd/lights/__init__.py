"""Lamp drivers behind one interface: switch, read back, close."""

from luvd.lights.base import Light

__all__ = ["Light"]
