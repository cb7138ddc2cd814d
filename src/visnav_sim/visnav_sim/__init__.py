"""VisNav simulator.

the approach world, beacons, PSD sensor, IMU; live node, bag writer and serial sensor emulator.
"""

from __future__ import annotations

__version__ = "0.1.0"
