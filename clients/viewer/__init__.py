"""The live viewer: ``luvd view`` serves the rig as a web page.

:mod:`~luvd_clients.viewer.hub` watches the rig over Zenoh and turns messages
into display updates, :mod:`~luvd_clients.viewer.updates` frames them for the
WebSocket and bounds what a browser may have waiting,
:mod:`~luvd_clients.viewer.previews` draws the pictures, and
:mod:`~luvd_clients.viewer.server` serves the page in ``static/``.
"""

from .browser import headless_chromium
from .command import add_command, viewing
from .hub import ViewerSettings

__all__ = ["ViewerSettings", "add_command", "headless_chromium", "viewing"]
