"""A writer SIGKILLed in the middle of writing leaves only complete records, and the rest can be added."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import time
from pathlib import Path

from luvd.dataset import DatasetWriter, open_dataset
from luvd.dataset.index import read_index
from luvd.dataset.info import summarize

REPO = Path(__file__).resolve().parents[2]
PAIRS = 40


def start_child(root: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.dataset.writer_child", str(root), str(PAIRS)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )


def kill_after(child: subprocess.Popen[str], commits: int, delay: float) -> int:
    """Let the child report ``commits`` more pairs, wait ``delay``, SIGKILL it; the commits seen."""
    assert child.stdout is not None
    seen = 0
    while seen < commits:
        line = child.stdout.readline()
        if not line:
            break
        seen += 1
    time.sleep(delay)
    child.send_signal(signal.SIGKILL)
    child.wait(timeout=10)
    return seen


def on_disk(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in (root / "pairs").rglob("*") if p.is_file()}


def test_sigkill_mid_write_leaves_only_complete_records_and_the_rest_can_be_added(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    rng = random.Random(4)
    debris_seen = 0
    for _ in range(5):
        present = len(open_dataset(root, check_files=False)) if (root / "index.jsonl").exists() else 0
        kill_after(start_child(root), present + rng.randint(1, 6), rng.uniform(0.0, 0.012))
        # Before anyone cleans up: every record the index names is complete and decodes.
        summary = summarize(root)
        assert summary["ok"], summary["bad_files"] + summary["bad_index_lines"]
        debris_seen += bool(summary["warnings"])
        with DatasetWriter(root) as writer:  # reopening removes what the killed commit left
            assert writer.bad == []
        assert not list(root.rglob(".tmp-*"))
        assert on_disk(root) == {e.path for r in read_index(root).records for e in r.files}
    child = start_child(root)
    assert child.wait(timeout=60) == 0
    ds = open_dataset(root)
    assert sorted(item.seq for item in ds) == list(range(PAIRS)) and all(item.labelled for item in ds)
    records = read_index(root).records
    assert len(records) == 2 * PAIRS  # every pair and every label exactly once: nothing duplicated
    summary = summarize(root)
    assert summary["ok"] and summary["warnings"] == [] and summary["pairs"] == summary["labelled"] == PAIRS
    print(f"kills that interrupted a commit: {debris_seen} of 5")
