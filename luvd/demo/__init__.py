"""The simulated rig, end to end: :mod:`.run` is ``luvd demo``, :mod:`.labels` its workers and their scoring."""
