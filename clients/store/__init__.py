"""``luvd store``, the storage writer: :mod:`.worker` writes the dataset, :mod:`.admission` bounds its intake."""

from .admission import GapTracker, Gate
from .worker import StoreError, StoreSettings, StoreWorker, add_command, disk_state, run, settings_from

__all__ = [
    "GapTracker",
    "Gate",
    "StoreError",
    "StoreSettings",
    "StoreWorker",
    "add_command",
    "disk_state",
    "run",
    "settings_from",
]
