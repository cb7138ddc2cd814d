"""ament_python package definition for visnav_testbed."""

from __future__ import annotations

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "visnav_testbed"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["py.typed", "data/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/campaigns", glob("campaigns/*.yaml")),
    ],
    install_requires=[
        "setuptools",
        "visnav_msgs_py",
        "visnav_sim",
        "visnav_estimator",
        "numpy",
        "pyyaml",
        # campaigns (pinned in requirements.txt)
        "scipy",
        "matplotlib",
        "dask",
        "distributed",
        "pyarrow",
    ],
    zip_safe=False,
    maintainer="VisNav maintainers",
    maintainer_email="visnav@example.com",
    description=(
        "VisNav testbed: the offline closed loop (world, estimator, controller), Monte Carlo"
        " campaigns on Dask and their reports, the pytest plugin for docking controllers."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "visnav-campaign = visnav_testbed.campaign_cli:main",
        ],
        "pytest11": ["visnav_testbed = visnav_testbed.pytest_plugin"],
    },
)
