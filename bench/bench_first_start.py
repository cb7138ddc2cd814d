"""First start of ``estimator_node`` on a fresh colcon install, from an empty kernel cache.

Two workspaces are built from this checkout's sources without any numba cache file:

- *before*: ``VISNAV_BUILD_KERNELS=0 colcon build`` (the install step compiles nothing),
  so the node compiles its kernels at its first start, as before the build hook;
- *after*: ``colcon build`` (the packages' setup.py hooks compile every kernel into the
  install tree).

In each, the installed ``estimator_node`` is started with an empty user cache
(``XDG_CACHE_HOME`` a new directory, ``NUMBA_CACHE_DIR`` unset) and the time until its
``los`` subscription shows in the ROS graph is measured from a probe node; then once
more (a second start). Printed side by side, with the build times.

Usage: ``.venv/bin/python bench/bench_first_start.py [--keep DIR]`` (several minutes on
2 cores: the kernels are compiled twice from nothing).
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = "visnav_estimator"  # and the packages below it (--packages-up-to)
LIMIT = 600.0  # s, longest wait for a subscription


def build(ws: Path, build_kernels: bool) -> float:
    """Copy the sources (no caches) to ``ws`` and colcon-build; return the build's seconds."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    shutil.copytree(ROOT / "src", ws / "src", ignore=ignore)
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.pop("NUMBA_CACHE_DIR", None)
    env["VISNAV_BUILD_KERNELS"] = "1" if build_kernels else "0"
    start = time.monotonic()
    result = subprocess.run(
        [str(Path(sys.executable).with_name("colcon")), "--log-base", "log", "build",
         "--base-paths", "src", "--packages-up-to", PACKAGES],
        cwd=ws, env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    if result.returncode:
        sys.exit(f"colcon build failed in {ws}:\n{result.stdout[-3000:]}{result.stderr[-3000:]}")
    return time.monotonic() - start


def first_start(ws: Path, cache_home: Path) -> tuple[float, int, int]:
    """Seconds until the installed estimator_node subscribes; kernels loaded, compiled."""
    import rclpy

    topic = f"/first_start_{os.getpid()}/los"
    exe = ws / "install" / "visnav_estimator" / "lib" / "visnav_estimator" / "estimator_node"
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.pop("NUMBA_CACHE_DIR", None)
    env["XDG_CACHE_HOME"] = str(cache_home)
    env["NUMBA_DEBUG_CACHE"] = "1"
    context = rclpy.Context()
    rclpy.init(context=context)
    probe = rclpy.create_node("first_start_probe", context=context)
    script = f". {ws / 'install' / 'setup.bash'} && exec {exe} --ros-args -r los:={topic}"
    try:
        start = time.monotonic()
        proc = subprocess.Popen(
            ["bash", "-c", script], cwd=ws, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        elapsed = float("inf")
        while time.monotonic() - start < LIMIT and proc.poll() is None:
            if probe.count_subscribers(topic) > 0:
                elapsed = time.monotonic() - start
                break
            time.sleep(0.02)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        output = proc.communicate(timeout=60)[0]
    finally:
        probe.destroy_node()
        rclpy.shutdown(context=context)
    return elapsed, output.count("[cache] data loaded"), output.count("[cache] data saved")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keep", type=Path, help="build the workspaces here and keep them")
    args = parser.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    base = args.keep or Path(tempfile.mkdtemp(prefix="visnav_first_start_"))
    rows = []
    try:
        for name, build_kernels in (("before (compile at start)", False),
                                    ("after (built at install)", True)):  # fmt: skip
            ws = base / name.split()[0]
            seconds = build(ws, build_kernels)
            cache = ws / "user_cache"  # empty: numba's user-wide cache
            first = first_start(ws, cache)
            second = first_start(ws, cache)
            rows.append((name, seconds, first, second))
            print(f"{name}: built in {seconds:.1f} s, first start {first[0]:.2f} s", flush=True)
    finally:
        if args.keep is None:
            shutil.rmtree(base, ignore_errors=True)
    print()
    print("estimator_node on a fresh colcon install, empty user cache: time to `los` subscribed")
    print(f"{'':28s} {'colcon build':>13s} {'first start':>12s} {'compiled':>9s} "
          f"{'second start':>13s}")  # fmt: skip
    from _results import record

    for name, seconds, first, second in rows:
        print(f"{name:28s} {seconds:11.1f} s {first[0]:10.2f} s {first[2]:9d} "
              f"{second[0]:11.2f} s")  # fmt: skip
    if len(rows) == 2:
        (_, b_build, b_first, _), (_, a_build, a_first, _) = rows
        section = "First start of estimator_node on a fresh colcon install, empty user cache"
        record(section, "time to the los subscription, kernels built at install",
               f"{a_first[0]:.2f} s ({a_first[2]} compiled)",
               f"compiled at start: {b_first[0]:.2f} s ({b_first[2]} compiled)", "<= 5 s",
               a_first[0] <= 5.0)
        record(section, "colcon build", f"{a_build:.1f} s", f"without the kernels {b_build:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
