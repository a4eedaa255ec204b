"""A writer process for the crash test: adds pairs and labels until it is killed.

``python -m tests.dataset.writer_child DIR N`` prints ``committed <seq>``
after each pair, so the parent can kill it at a moment of its choosing.
"""

from __future__ import annotations

import sys
from pathlib import Path

from luvd.dataset import DatasetWriter
from tests.dataset.helpers import make_labels, make_pair


def main() -> None:
    root, n = Path(sys.argv[1]), int(sys.argv[2])
    with DatasetWriter(root) as writer:
        for seq in range(n):
            pair = make_pair("arm-1", seq)
            writer.add_pair(pair)
            writer.add_labels(make_labels(pair))
            print(f"committed {seq}", flush=True)


if __name__ == "__main__":
    main()
