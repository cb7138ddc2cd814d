"""ament_python package definition for visnav_estimator."""

from __future__ import annotations

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup
from visnav_msgs_py.kernel_install import kernel_commands

PACKAGE = "visnav_estimator"

#: The function that compiles (or loads) every numba kernel the package's nodes use; the
#: install compiles them (visnav_msgs_py.kernel_install).
WARM_UP = "visnav_estimator.estimator:warm_up"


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
        "VisNav estimator: measurement model, GLSDC, zero-acceleration and IMU EKFs; live"
        " node, offline estimator and accuracy report."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "estimator_node = visnav_estimator.estimator_node:main",
            "visnav-estimate = visnav_estimator.estimate_cli:main",
            "visnav-report = visnav_estimator.report_cli:main",
            "visnav-demo = visnav_estimator.demo:main",
        ],
    },
)
