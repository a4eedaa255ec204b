"""``luvd bench ...``: figures measured in one run, printed and written as JSON.

One module per benchmark. Each compares what it measures with a reference
taken in the same run (a physical floor, the original code, the bare
OpenCV primitives), because this kind of machine is shared and noisy.
"""

from luvd.errors import LuvdError


class BenchError(LuvdError):
    """A bench could not run: a process it started died, or never answered."""
