"""Settings of how a take folder is read (``[take]`` in mocap.toml).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import ConfigError

__all__ = ['TakeConfig']


@dataclass(frozen=True)
class TakeConfig:
    """[take]: how a take folder is read."""

    #: frame rate override (frames/s); 0 = from the videos (or take.toml, else 30)
    fps: float = 0.0
    #: first frame to process (0-based)
    start: int = 0
    #: frame after the last one to process; -1 = to the end
    stop: int = -1
    #: use the shortest camera when frame counts differ (else it is an error)
    truncate: bool = False
    #: world up axis of the calibration ("z" or "y")
    up_axis: str = "z"
    #: process images resized by this factor (0.5 for 1080p footage: 4x fewer pixels)
    image_scale: float = 1.0

    def __post_init__(self):
        if self.fps < 0 or not math.isfinite(self.fps):
            raise ConfigError(f"[take] fps must be >= 0, got {self.fps}")
        if self.start < 0:
            raise ConfigError(f"[take] start must be >= 0, got {self.start}")
        if self.stop != -1 and self.stop <= self.start:
            raise ConfigError(f"[take] stop must be -1 or greater than start ({self.start}), got {self.stop}")
        if not (0.05 <= self.image_scale <= 1.0):
            raise ConfigError(f"[take] image_scale must be in [0.05, 1], got {self.image_scale}")
        if self.up_axis not in ("z", "y"):
            raise ConfigError(f"[take] up_axis must be 'z' or 'y', got {self.up_axis!r}")
