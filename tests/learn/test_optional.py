"""torch stays optional: what a rig runs without the [train] extra never imports it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_the_daemon_labeller_store_and_cli_start_up_without_importing_torch() -> None:
    code = (
        "import sys\n"
        "import luvd.capture.daemon, luvd.cli, luvd_clients.labeller, luvd_clients.store, luvd.dataset, luvd.export\n"
        "luvd.cli._parser()\n"
        "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_a_learning_command_without_torch_says_what_to_install(tmp_path: Path) -> None:
    # A Python that cannot import torch: a path entry that shadows it with a broken package.
    shadow = tmp_path / "shadow" / "torch"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text("raise ModuleNotFoundError('No module named torch', name='torch')\n")
    env = {"PYTHONPATH": f"{tmp_path / 'shadow'}:{REPO}", "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [sys.executable, "-m", "luvd", "eval", "m.pt", str(tmp_path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    assert out.returncode != 0
    assert "needs torch" in out.stderr and "pip install torch==2.13.0" in out.stderr, out.stderr
