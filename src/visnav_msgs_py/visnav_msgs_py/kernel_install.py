"""Install-time compilation of a package's numba kernels (the ``setup.py`` commands).

The numba kernels (``cache=True``) of ``visnav_driver``, ``visnav_estimator`` and
``visnav_sim`` are compiled when the package is installed, into the ``__pycache__``
directories beside the installed sources where numba looks for them, so that a node on a
fresh install loads machine code instead of compiling at its first start.
``VISNAV_BUILD_KERNELS=0`` skips the step (the kernels then compile at first use). Cache
files the source tree holds already (a checkout where ``make setup`` or the tests ran)
are copied first: numba keys each on the SHA-256 of its source file and compiles again
whatever does not match, so only what is missing is compiled.

A package's ``setup.py`` takes the commands from here (``visnav_msgs_py`` is its build
dependency, so colcon builds it first and puts it on the path)::

    cmdclass=kernel_commands("visnav_driver", "visnav_driver.kernels:warm_up", HERE)

Only the standard library and setuptools are imported: this runs inside a build.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from setuptools import Command
from setuptools.command.develop import develop
from setuptools.command.install import install

__all__ = ["build_kernels", "kernel_commands"]


def build_kernels(package: str, warm_up: str, source: Path, lib_dir: str,
                  record: str | None) -> None:
    """Compile ``package``'s kernels for the copy of it under ``lib_dir``.

    Args:
        package: the package (import name). warm_up: ``module:function`` that compiles
            (or loads) every kernel its nodes use.
        source: the package's source directory (``<setup dir>/<package>``), whose cache
            files are copied first.
        lib_dir: the directory the package is installed into.
        record: the install record to append the compiled files to (an uninstall, or
            colcon's switch to ``--symlink-install``, then removes them), or None.

    Raises:
        subprocess.CalledProcessError: the warm-up failed (the install fails with it).
    """
    if os.environ.get("VISNAV_BUILD_KERNELS", "1") == "0":
        print(f"{package}: VISNAV_BUILD_KERNELS=0, kernels compile at first use")
        return
    target = Path(lib_dir).resolve() / package
    before = set(target.rglob("__pycache__/*.nb[ic]"))
    if source.resolve() != target and source.is_dir():
        for cache in source.rglob("__pycache__/*.nb[ic]"):
            dest = target / cache.relative_to(source)
            if dest.parent.parent.is_dir() and not dest.exists():
                dest.parent.mkdir(exist_ok=True)
                shutil.copy2(cache, dest)
    module, function = warm_up.split(":")
    env = dict(os.environ)
    env.pop("NUMBA_CACHE_DIR", None)  # numba would then cache there, not beside the sources
    env.pop("NUMBA_DISABLE_JIT", None)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (lib_dir, env.get("PYTHONPATH")) if p)
    code = (
        f"import time, {module} as m\n"
        f"assert m.__file__.startswith({str(target)!r}), m.__file__\n"
        f"t = time.perf_counter(); m.{function}()\n"
        f"print('{package}: kernels ready in {target}/ (%.1f s)' % (time.perf_counter() - t))\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=lib_dir, env=env, check=True)
    if record:
        added = sorted(set(target.rglob("__pycache__/*.nb[ic]")) - before)
        with open(record, "a", encoding="utf-8") as stream:
            stream.writelines(f"{path}\n" for path in added)


def kernel_commands(package: str, warm_up: str, setup_dir: Path) -> dict[str, type[Command]]:
    """``cmdclass`` for ``setup()``: ``install`` and ``develop`` that compile the kernels.

    Args:
        package: the package (import name); warm_up: ``module:function`` compiling its
            kernels; setup_dir: the directory of its ``setup.py``.
    """
    source = Path(setup_dir).resolve() / package

    class InstallWithKernels(install):  # type: ignore[misc]  # setuptools: untyped
        """``setup.py install`` (plain ``colcon build``), then the kernels."""

        def run(self) -> None:
            super().run()
            if self.root:  # a staging root (a wheel, a distribution package)
                print(f"{package}: installing under a root, kernels compile at first use")
                return
            build_kernels(package, warm_up, source, self.install_lib, self.record)

    class DevelopWithKernels(develop):  # type: ignore[misc]  # setuptools: untyped
        """``setup.py develop`` (``colcon build --symlink-install``), then the kernels."""

        def run(self) -> None:
            super().run()
            if not self.uninstall:
                build_kernels(package, warm_up, source, os.getcwd(), None)

    return {"install": InstallWithKernels, "develop": DevelopWithKernels}
