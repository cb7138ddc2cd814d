"""ament_python package definition for visnav_docking_controller (an example to copy)."""

from __future__ import annotations

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visnav_docking_controller"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="VisNav maintainers",
    maintainer_email="visnav@example.com",
    description=(
        "Reference docking controller on VisNav estimates: a state machine (approach, align,"
        " final approach, contact; hold, retreat, abort with error codes) and a thin rclpy node."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "docking_controller = visnav_docking_controller.controller_node:main",
        ],
    },
)
