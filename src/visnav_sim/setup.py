"""ament_python package definition for visnav_sim."""

from __future__ import annotations

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup
from visnav_msgs_py.kernel_install import kernel_commands

PACKAGE = "visnav_sim"

#: The function that compiles (or loads) every numba kernel of the simulator's world; the
#: install compiles them (visnav_msgs_py.kernel_install).
WARM_UP = "visnav_sim.closed_loop:warm_up"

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
        "VisNav simulator: the approach world, beacons, PSD sensor, IMU; live node, bag w"
        "riter and serial sensor emulator."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_node = visnav_sim.sim_node:main",
            "visnav-sim = visnav_sim.cli:main",
            "sensor_emulator = visnav_sim.emulator:main",
            "visnav-sim-lab = visnav_sim.lab:main",
        ],
    },
)
