"""luvd: the capture daemon for LUV (Labels from UltraViolet).

The daemon owns the lights and cameras of one rig, serialises capture cycles
and publishes verified standard/UV image pairs on a Zenoh bus.
"""

__version__ = "0.1.0"
