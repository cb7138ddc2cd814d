"""Build ``src/`` and ``examples/`` with colcon as on a robot; run each executable's ``--help``.

``ros2 run PKG NAME`` executes ``install/PKG/lib/PKG/NAME``; this test checks exactly that
file for every console script that a package's ``setup.py`` declares.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("visnav_msgs_py", "visnav_sim", "visnav_driver", "visnav_estimator", "visnav_testbed")
#: Example packages under examples/, built the same way (a user copies them).
EXAMPLES = ("visnav_docking_controller",)


def package_dir(package: str) -> Path:
    return ROOT / ("examples" if package in EXAMPLES else "src") / package


def console_scripts(setup_py: Path) -> list[tuple[str, str]]:
    """Return ``(name, "module:function")`` for each console script of a setup.py."""
    tree = ast.parse(setup_py.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            entry_points = ast.literal_eval(node.value)
            return [
                (name.strip(), target.strip())
                for name, target in (line.split("=", 1) for line in entry_points["console_scripts"])
            ]
    return []


def test_console_scripts_parse() -> None:
    scripts = {p: console_scripts(package_dir(p) / "setup.py") for p in PACKAGES + EXAMPLES}
    assert all(isinstance(v, list) for v in scripts.values())
    for entries in scripts.values():
        for name, target in entries:
            assert name and ":" in target, (name, target)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    colcon = Path(sys.executable).with_name("colcon")
    if not colcon.exists():
        found = shutil.which("colcon")
        assert found, "colcon is part of requirements.txt; run make setup"
        colcon = Path(found)
    ws = tmp_path_factory.mktemp("colcon_ws")
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    shutil.copytree(ROOT / "src", ws / "src", ignore=ignore)
    shutil.copytree(ROOT / "examples", ws / "examples", ignore=ignore)
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    result = subprocess.run(
        [str(colcon), "--log-base", "log", "build", "--base-paths", "src", "examples"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=300, check=False,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert (ws / "install" / "setup.bash").exists(), "colcon-bash is needed for setup.bash"
    return ws


@pytest.mark.parametrize("package", PACKAGES + EXAMPLES)
def test_colcon_installs_package_index(workspace: Path, package: str) -> None:
    install = workspace / "install" / package
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / package).exists()
    assert (install / "share" / package / "package.xml").exists()


def _executables() -> list[tuple[str, str]]:
    return [
        (p, name) for p in PACKAGES + EXAMPLES
        for name, _ in console_scripts(package_dir(p) / "setup.py")
    ]


@pytest.mark.parametrize(("package", "name"), _executables())
def test_installed_executable_starts(workspace: Path, package: str, name: str) -> None:
    exe = workspace / "install" / package / "lib" / package / name
    assert exe.exists(), f"{exe} missing: setup.cfg must set script_dir/install_scripts"
    assert os.access(exe, os.X_OK)
    # Run it the way `ros2 run` does, after sourcing the workspace, and check it comes from
    # the install tree rather than from the development checkout.
    script = (
        f". {workspace / 'install' / 'setup.bash'} && "
        f"python -c 'import {package}, sys; sys.stdout.write({package}.__file__)' && echo && "
        f"{exe} --help"
    )
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    result = subprocess.run(
        ["bash", "-c", script], cwd=workspace, env=env, capture_output=True, text=True,
        timeout=60, check=False,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    first_line = result.stdout.splitlines()[0]
    assert str(workspace / "install") in first_line, first_line
    assert "usage" in result.stdout.lower(), result.stdout[-2000:]
