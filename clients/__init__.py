"""The programs that use a rig over the bus: the robot client and the workers.

The folder is ``clients/``; the installed package is ``luvd_clients``, a
name no other distribution is likely to take (a bare ``clients`` would
collide). luvd itself never imports it: the CLI finds these programs'
commands through the ``luvd.commands`` entry points, and the demo and the
benches find the programs through ``luvd.programs``.

From a checkout, ``from clients.robot import RigClient`` still works for
scripts run in the repository (the folder is a package of its own name
there); installed code imports ``luvd_clients``.
"""
