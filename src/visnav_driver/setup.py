"""ament_python package definition for visnav_driver."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from glob import glob
from pathlib import Path

from setuptools import Command, find_packages, setup
from setuptools.command.develop import develop
from setuptools.command.install import install

PACKAGE = "visnav_driver"

#: The function that compiles (or loads) every numba kernel the package's nodes use.
WARM_UP = "visnav_driver.kernels:warm_up"

# --------------------------------------------------------------------------- kernels
# The numba kernels (cache=True) are compiled when the package is installed, into the
# ``__pycache__`` directories beside the installed sources where numba looks for them,
# so that a node on a fresh install loads machine code instead of compiling at its first
# start. ``VISNAV_BUILD_KERNELS=0`` skips the step (the kernels then compile at first
# use). Cache files the source tree holds already (a checkout where ``make setup`` or
# the tests ran) are copied first: numba keys each on the SHA-256 of its source file and
# compiles again whatever does not match, so only what is missing is compiled.


def _build_kernels(command: Command, lib_dir: str, record: str | None) -> None:
    """Compile the package's kernels for the copy of it under ``lib_dir``."""
    if os.environ.get("VISNAV_BUILD_KERNELS", "1") == "0":
        print(f"{PACKAGE}: VISNAV_BUILD_KERNELS=0, kernels compile at first use")
        return
    target = Path(lib_dir).resolve() / PACKAGE
    source = Path(__file__).resolve().parent / PACKAGE
    before = set(target.rglob("__pycache__/*.nb[ic]"))
    if source.resolve() != target.resolve() and source.is_dir():
        for cache in source.rglob("__pycache__/*.nb[ic]"):
            dest = target / cache.relative_to(source)
            if dest.parent.parent.is_dir() and not dest.exists():
                dest.parent.mkdir(exist_ok=True)
                shutil.copy2(cache, dest)
    module, function = WARM_UP.split(":")
    env = dict(os.environ)
    env.pop("NUMBA_CACHE_DIR", None)  # numba would then cache there, not beside the sources
    env.pop("NUMBA_DISABLE_JIT", None)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (lib_dir, env.get("PYTHONPATH")) if p)
    code = (
        f"import time, {module} as m\n"
        f"assert m.__file__.startswith({str(target)!r}), m.__file__\n"
        f"t = time.perf_counter(); m.{function}()\n"
        f"print('{PACKAGE}: kernels ready in {target}/ (%.1f s)' % (time.perf_counter() - t))\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=lib_dir, env=env, check=True)
    if record:  # so that an uninstall (or colcon's switch to --symlink-install) removes them
        added = sorted(set(target.rglob("__pycache__/*.nb[ic]")) - before)
        with open(record, "a", encoding="utf-8") as stream:
            stream.writelines(f"{path}\n" for path in added)


class InstallWithKernels(install):
    """``setup.py install`` (plain ``colcon build``), then the kernels."""

    def run(self) -> None:
        super().run()
        if self.root:  # a staging root (a wheel, a distribution package): not the final place
            print(f"{PACKAGE}: installing under a root, kernels compile at first use")
            return
        _build_kernels(self, self.install_lib, self.record)


class DevelopWithKernels(develop):
    """``setup.py develop`` (``colcon build --symlink-install``), then the kernels."""

    def run(self) -> None:
        super().run()
        if not self.uninstall:
            _build_kernels(self, os.getcwd(), None)


setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["py.typed", "data/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    cmdclass={"install": InstallWithKernels, "develop": DevelopWithKernels},
    zip_safe=False,
    maintainer="VisNav maintainers",
    maintainer_email="visnav@example.com",
    description=(
        "VisNav serial sensor driver: PSD frames to calibrated line-of-sight sets; calibr"
        "ation models and tool; beacon orchestration."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "driver_node = visnav_driver.driver_node:main",
            "visnav-calibrate = visnav_driver.calibrate_cli:main",
        ],
    },
)
