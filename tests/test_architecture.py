"""The house rules that keep the code readable: layers, sizes, registrations.

The import contracts live in pyproject.toml and the test command runs
``lint-imports``; these tests prove the contracts bite, by breaking a copy
of the tree on purpose, and check what lint-imports cannot: module sizes,
the package list, and that every registered name loads.
"""

from __future__ import annotations

import argparse
import ast
import shutil
import subprocess
import sys
import tomllib
from importlib.metadata import entry_points
from pathlib import Path
from typing import get_args

import pytest

from luvd.capture.drivers import GROUP as CAMERAS
from luvd.commands import GROUP as COMMANDS
from luvd.config.cameras import CameraConfig
from luvd.programs import GROUP as PROGRAMS
from luvd.programs import program

REPO = Path(__file__).resolve().parents[1]
MAX_LINES = 800
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _broken_copy(tmp_path: Path, module: str, line: str) -> Path:
    """The tree copied to ``tmp_path`` with ``line`` appended to ``module``, importable as its own packages."""
    for top in ("luvd", "clients"):
        shutil.copytree(REPO / top, tmp_path / top, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    (tmp_path / "luvd_clients").symlink_to(tmp_path / "clients", target_is_directory=True)
    target = tmp_path / module
    target.write_text(target.read_text(encoding="utf-8") + f"\n{line}\n", encoding="utf-8")
    return tmp_path


def _lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(LINT_IMPORTS), "--config", str(root / "pyproject.toml"), "--no-cache"],
        cwd=root,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_contracts_hold_on_an_unbroken_copy(tmp_path: Path) -> None:
    out = _lint_imports(_broken_copy(tmp_path, "luvd/errors.py", "# nothing broken"))
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout


def test_an_import_from_a_higher_layer_breaks_the_layers_contract(tmp_path: Path) -> None:
    root = _broken_copy(tmp_path, "luvd/config/base.py", "from luvd.capture import daemon  # noqa")
    out = _lint_imports(root)
    assert out.returncode != 0
    assert "luvd's layers BROKEN" in out.stdout
    assert "luvd.config.base -> luvd.capture.daemon" in out.stdout


def test_a_function_level_import_of_a_client_program_breaks_its_contract(tmp_path: Path) -> None:
    line = "def _sneaky():\n    import luvd_clients.robot  # noqa"
    out = _lint_imports(_broken_copy(tmp_path, "luvd/dataset/layout.py", line))
    assert out.returncode != 0
    assert "luvd never imports the client programs BROKEN" in out.stdout


def test_no_source_module_is_over_800_lines() -> None:
    sizes = {
        str(path.relative_to(REPO)): len(path.read_text(encoding="utf-8").splitlines())
        for top in ("luvd", "clients")
        for path in (REPO / top).rglob("*.py")
    }
    assert sizes, "no source found"
    assert {name: n for name, n in sizes.items() if n > MAX_LINES} == {}


def test_pyproject_lists_every_package_folder() -> None:
    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "luvd").rglob("__init__.py")}
    found |= {
        ".".join(("luvd_clients", *p.parent.relative_to(REPO / "clients").parts))
        for p in (REPO / "clients").rglob("__init__.py")
    }
    assert listed == found


def test_every_registered_command_loads_and_adds_the_command_it_is_named_for() -> None:
    eps = list(entry_points(group=COMMANDS))
    assert len(eps) >= 20, "the entry points are missing: reinstall with pip install -e ."
    for ep in eps:
        parser = argparse.ArgumentParser()
        sub = parser.add_subparsers()
        ep.load()(sub)
        assert list(sub.choices) == [ep.name], ep.value


@pytest.mark.parametrize("name", ["robot", "labeller", "store", "infer", "viewer"])
def test_every_client_program_the_tools_run_is_registered(name: str) -> None:
    module = program(name)
    assert module.__name__.startswith("luvd_clients.")


def test_the_camera_driver_table_has_a_driver_for_every_name_a_rig_file_may_give() -> None:
    allowed = set(get_args(CameraConfig.model_fields["driver"].annotation))
    registered = {ep.name: ep.load() for ep in entry_points(group=CAMERAS)}
    assert set(registered) == allowed
    assert all(callable(make) for make in registered.values())


def test_a_missing_program_names_what_is_registered() -> None:
    from luvd.errors import LuvdError

    with pytest.raises(LuvdError, match="no client program 'nonesuch' is installed .*robot"):
        program("nonesuch")
    assert PROGRAMS == "luvd.programs"


def test_the_robot_client_keeps_its_old_import_path_in_a_checkout() -> None:
    code = (
        "from clients.robot import RigClient; from luvd_clients.robot import RigClient as R; print(RigClient.__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "RigClient"


def test_the_conformance_suite_knows_the_daemon_only_from_the_protocol_page() -> None:
    """It stands for a robot author with nothing but docs/protocol.md: no luvd module may help it."""
    for path in (REPO / "tests" / "conformance").glob("*.py"):
        imported = {
            name
            for node in ast.walk(ast.parse(path.read_text()))
            for name in (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom) and node.level == 0
                else []
            )
        }
        helped = {n for n in imported if n.split(".")[0] in ("luvd", "luvd_clients", "clients", "tests")}
        assert helped <= {"tests.conformance.conftest"}, (path, helped)
