"""What a long-running service needs: :mod:`.tasks` (forever-tasks that die loudly, signals),
:mod:`.notify` (systemd's notify protocol) and :mod:`.resource` (open, close, ``async with``)."""
