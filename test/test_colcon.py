"""Build ``src/`` and ``examples/`` with colcon as on a robot; run each executable's ``--help``.

``ros2 run PKG NAME`` executes ``install/PKG/lib/PKG/NAME``; this test checks exactly that
file for every console script that a package's ``setup.py`` declares.

The build compiles the numba kernels into the install tree (the packages' ``setup.py``
install/develop hooks), and the installed ``estimator_node`` is started with an empty
user cache: it must subscribe to ``los`` loading every kernel from the install tree and
compiling none (the 5 s target itself is timed by ``bench/bench_first_start.py``: speed
targets are benchmarks, and this suite also runs on loaded machines). The workspace's
sources carry the checkout's kernel cache files (numba keys each on its source file's
SHA-256, so only current ones are used), which keeps the build at seconds;
``bench/bench_first_start.py`` builds from no cache at all and prints both first-start
times.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import signal
import subprocess
import sys
import time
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


#: A bound for the installed ``estimator_node``'s ``los`` subscription that only a
#: compile at start (about a minute) breaks, whatever the machine's load; the 5 s target
#: is timed by ``bench/bench_first_start.py``.
FIRST_START_LIMIT = 20.0


def _colcon_build(ws: Path, *extra: str) -> None:
    """``colcon build`` of ``ws/src`` (a copy of this checkout's sources) in ``ws``."""
    colcon = Path(sys.executable).with_name("colcon")
    if not colcon.exists():
        found = shutil.which("colcon")
        assert found, "colcon is part of requirements.txt; run make setup"
        colcon = Path(found)
    # The kernel cache files (*.nbi, *.nbc) come along, byte code and egg-info do not.
    ignore = shutil.ignore_patterns("*.pyc", "*.egg-info")
    shutil.copytree(ROOT / "src", ws / "src", ignore=ignore)
    shutil.copytree(ROOT / "examples", ws / "examples", ignore=ignore)
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.pop("NUMBA_CACHE_DIR", None)
    result = subprocess.run(
        [str(colcon), "--log-base", "log", "build", "--base-paths", "src", "examples", *extra],
        cwd=ws, env=env, capture_output=True, text=True, timeout=600, check=False,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert (ws / "install" / "setup.bash").exists(), "colcon-bash is needed for setup.bash"


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ws = tmp_path_factory.mktemp("colcon_ws")
    _colcon_build(ws)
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


def _first_start(ws: Path, cache_home: Path) -> tuple[float, str]:
    """Start ``ws``'s installed ``estimator_node`` with an empty user cache.

    Returns:
        Seconds until its ``los`` subscription is in the ROS graph (``inf`` if not within
        :data:`FIRST_START_LIMIT` and a margin), and the node's output (with numba's
        cache log, ``NUMBA_DEBUG_CACHE=1``).
    """
    import rclpy

    topic = f"/colcon_first_start_{os.getpid()}/los"
    exe = ws / "install" / "visnav_estimator" / "lib" / "visnav_estimator" / "estimator_node"
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.pop("NUMBA_CACHE_DIR", None)
    env["XDG_CACHE_HOME"] = str(cache_home)  # numba's user-wide cache: empty
    env["NUMBA_DEBUG_CACHE"] = "1"
    context = rclpy.Context()
    rclpy.init(context=context)
    probe = rclpy.create_node("colcon_first_start_probe", context=context)
    script = f". {ws / 'install' / 'setup.bash'} && exec {exe} --ros-args -r los:={topic}"
    try:
        start = time.monotonic()
        proc = subprocess.Popen(
            ["bash", "-c", script], cwd=ws, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True,
        )
        try:
            elapsed = float("inf")
            while time.monotonic() - start < 3 * FIRST_START_LIMIT and proc.poll() is None:
                if probe.count_subscribers(topic) > 0:
                    elapsed = time.monotonic() - start
                    break
                time.sleep(0.02)
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            output = proc.communicate(timeout=30)[0]
    finally:
        probe.destroy_node()
        rclpy.shutdown(context=context)
    return elapsed, output


def _check_loaded_from(output: str, tree: Path) -> None:
    """Every kernel came from ``tree``'s cache files and none was compiled."""
    loaded = re.findall(r"\[cache\] data loaded from '([^']+)'", output)
    assert loaded, output[-3000:]
    outside = [p for p in loaded if not p.startswith(str(tree))]
    assert not outside, outside[:5]
    assert "[cache] data saved" not in output, "a kernel was compiled at start:\n" + "\n".join(
        line for line in output.splitlines() if "data saved" in line
    )


def test_installed_estimator_node_loads_its_kernels_from_the_install_tree(
    workspace: Path, tmp_path: Path
) -> None:
    site = next((workspace / "install" / "visnav_estimator" / "lib").glob("python3*"))
    caches = sorted((site / "site-packages" / "visnav_estimator" / "__pycache__").glob("*.nbc"))
    assert caches, "colcon build put no compiled kernel into the install tree"
    record = (workspace / "build" / "visnav_estimator" / "install.log").read_text()
    assert str(caches[0]) in record, "the kernel cache files are part of the install record"
    elapsed, output = _first_start(workspace, tmp_path / "cache")
    assert elapsed < FIRST_START_LIMIT, f"subscribed after {elapsed:.2f} s\n{output[-3000:]}"
    _check_loaded_from(output, workspace / "install")
    assert not any((tmp_path / "cache").rglob("*.nbi")), "the user cache stays empty"


def test_symlink_install_estimator_node_loads_its_kernels_from_the_build_tree(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path
) -> None:
    ws = tmp_path_factory.mktemp("colcon_symlink_ws")
    _colcon_build(ws, "--symlink-install", "--packages-up-to", "visnav_estimator")
    elapsed, output = _first_start(ws, tmp_path / "cache")
    assert elapsed < FIRST_START_LIMIT, f"subscribed after {elapsed:.2f} s\n{output[-3000:]}"
    # --symlink-install runs the package from build/ (links into src/): its caches are there
    _check_loaded_from(output, ws)
