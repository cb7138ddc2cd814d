"""ament_python package definition for visnav_msgs_py."""

from __future__ import annotations

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visnav_msgs_py"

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
    zip_safe=False,
    maintainer="VisNav maintainers",
    maintainer_email="visnav@example.com",
    description=(
        "VisNav wire: message layouts and codecs, frame and attitude conventions, bag I/O"
        ", the recorder."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "recorder_node = visnav_msgs_py.recorder_node:main",
            "visnav-replay = visnav_msgs_py.replay:main",
        ],
    },
)
