"""VisNav wire.

message layouts and codecs, frame and attitude conventions, bag I/O, the recorder.
"""

from __future__ import annotations

__version__ = "0.1.0"
