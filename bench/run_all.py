"""Run every benchmark script (bench/bench_*.py) in turn; each prints its own table.

Exit status is non-zero when any benchmark script fails to run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path


def main() -> int:
    """Run each bench script as a subprocess with DDS kept on loopback."""
    here = Path(__file__).resolve().parent
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
    env.setdefault("MPLBACKEND", "Agg")
    only = sys.argv[1:]
    failed: list[str] = []
    for script in sorted(here.glob("bench_*.py")):
        if only and not any(word in script.stem for word in only):
            continue
        print(f"\n===== {script.name} =====", flush=True)
        start = time.perf_counter()
        rc = subprocess.call([sys.executable, str(script)], env=env)
        print(f"----- {script.name}: exit {rc}, {time.perf_counter() - start:.1f} s", flush=True)
        if rc != 0:
            failed.append(script.name)
    if failed:
        print("benchmarks that failed to run: " + ", ".join(failed))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
