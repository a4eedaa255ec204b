"""Camera drivers behind one interface: open, set exposure, grab, close."""

from .base import Camera, Frame

__all__ = ["Camera", "Frame"]
