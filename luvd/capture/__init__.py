"""The capture core: the daemon and what it runs a light cycle with.

:mod:`.daemon` serves capture requests and publishes pairs, live frames and
status; :mod:`.scheduler` queues the requests in front of the one set of
lights; :mod:`.sequencer` runs a verified light cycle, waiting with the
loops of :mod:`.settling` and checking against :mod:`.calibration`;
:mod:`.lighting` keeps the UV rules; :mod:`.feed` reads each camera
continuously and :mod:`.photometry` measures its frames; :mod:`.drivers`
builds the rig's drivers from the table of names; :mod:`.uv_off` and
:mod:`.commands` are ``luvd uv-off``, ``luvd serve`` and ``luvd status``.
"""
