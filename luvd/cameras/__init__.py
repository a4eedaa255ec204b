"""Camera drivers behind one interface: open, set exposure, grab, close."""

from luvd.cameras.base import Camera, Frame

__all__ = ["Camera", "Frame"]
