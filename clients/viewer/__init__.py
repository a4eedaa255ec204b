"""The live viewer: ``luvd view`` serves the rig as a web page.

:mod:`~clients.viewer.hub` watches the rig over Zenoh and turns messages
into display updates, :mod:`~clients.viewer.updates` frames them for the
WebSocket and bounds what a browser may have waiting,
:mod:`~clients.viewer.previews` draws the pictures, and
:mod:`~clients.viewer.server` serves the page in ``static/``.
"""

from .command import add_command

__all__ = ["add_command"]
