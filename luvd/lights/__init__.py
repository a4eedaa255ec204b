"""Lamp drivers behind one interface: switch, read back, close."""

from .base import Light

__all__ = ["Light"]
