"""``python -m luvd.labelling.calibrate``: the command on its own, errors as messages."""

import sys

from .command import main

sys.exit(main())
