"""ament_python package definition for visnav_driver."""

from __future__ import annotations

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup
from visnav_msgs_py.kernel_install import kernel_commands

PACKAGE = "visnav_driver"

#: The function that compiles (or loads) every numba kernel the package's nodes use; the
#: install compiles them (visnav_msgs_py.kernel_install).
WARM_UP = "visnav_driver.kernels:warm_up"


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
    cmdclass=kernel_commands(PACKAGE, WARM_UP, Path(__file__).resolve().parent),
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
