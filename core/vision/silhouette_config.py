"""Settings of the silhouette stage (``[silhouettes]`` in mocap.toml) and its error.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ..errors import ConfigError, MocapError

__all__ = ['SilhouetteError', 'SilhouetteConfig']


class SilhouetteError(MocapError):
    """A background model or an image cannot be used for background subtraction."""


@dataclass(frozen=True)
class SilhouetteConfig:
    """Settings of background subtraction (``[silhouettes]`` in mocap.toml).

    Thresholds are in units of the per-pixel noise sigma of ``image - background``
    (grey levels of an 8-bit image); kernel sizes and areas are in pixels.

    Attributes
    ----------
    noise_floor : float
        Smallest noise sigma (grey levels) a background pixel may have; keeps clean
        plates (renders, or many averaged plates) from making every speck of compression
        noise foreground.  Default 1.5.
    misregistration_px : float
        Camera jitter tolerated, in pixels: each pixel's sigma grows by this times the
        background's gradient there.  Default 0.1.
    plate_residual_frames : int
        With background plates, this many frames of the take measure each camera's
        misregistration (a lossy video's ringing and blur at the plate's edges,
        :mod:`mocap.core.vision.plate_residuals`); it raises ``misregistration_px`` where
        the frames need more (up to 1 px).  0 turns it off.  Default 6.
    background_threshold : float
        A pixel whose every channel is within this many sigma of the gain-compensated
        background is background, whatever its neighbours; only the others can become
        foreground.  Default 2.5.
    foreground_threshold : float
        A pixel whose colour lies more than this many sigma from every scaled background
        colour ``a * mean``, ``a`` in ``[shadow_min, highlight_max]``, is foreground.
        Default 5.0.
    chroma_tolerance : float
        Chromaticity distortion forgiven, as a fraction of the pixel's brightness (real
        shadows are lit by bluer ambient light).  Default 0.01.
    shadow_min : float
        Darkest brightness ratio image / background a shadow may have.  Default 0.45.
    shadow_min_outside : float
        The same outside the model's ``shadow_region`` (where the calibration says no
        shadow of the subject can fall: pixels that do not see the floor near the capture
        area).  A dark garment in front of a lighter wall of the same hue looks exactly like
        a shadow; only geometry tells them apart.  Default 0.8.
    highlight_max : float
        Brightest ratio a highlight may have.  Default 1.25.
    window_px : int
        Side (odd) of the window of the two windowed tests.  Default 5.
    window_threshold : float
        Colour only: foreground where the chromaticity distortion squared, averaged
        over the window, exceeds this (sigma^2; noise alone averages about 1.4 there).
        Catches garments close to the background's colour.  Default 3.0.
    texture_threshold : float
        Foreground where the ratio image / background is not smooth: where its deviation
        from the window mean has a standard deviation above this many times what noise
        alone gives.  Default 1.3.
    texture_floor : float
        Ratio standard deviation always tolerated (a shadow's soft edge is a ramp whose
        curvature is not noise).  Default 0.012.
    refine_window_px : int
        Colour only: a pixel that only a windowed test made foreground stays foreground
        only when its colour is as near the mean colour of an interior around it (of the
        silhouette, or of the windowed-only pixels; a box of this odd side, pixels) as
        the background's.  The windowed tests fire up to a window beyond an object's
        outline and over blur and shadows next to it (a ragged halo on real footage); a
        garment that resembles the background still resembles itself.  0 or 1 turns it
        off.  Default 15.
    compensate_gain : bool
        Estimate and remove a global brightness gain per frame.  Default True.
    max_gain : float
        Gains outside ``[1 / max_gain, max_gain]`` are clipped and reported.  Default 1.5.
    local_gain : {"auto", "on", "off"}
        Also compensate a smooth illumination field per colour channel (daylight from a
        window drifting over a take, white balance): the image is divided by the field
        of per-cell modes of image / background before the tests.  "auto": only for a
        background estimated from the take (no plates).  Default "auto".
    local_gain_cells : int
        Cells of that field along the image's longer side.  Default 8.
    open_px : int
        Side (odd) of a square opening of the final mask (removes hairs and specks; it
        also thins limbs, hence off by default); 0 or 1 turns it off.  Default 0.
    close_px : int
        Diameter (odd) of the elliptic closing of the final mask (closes cracks); 0 or 1
        turns it off.  Default 3.
    max_hole_fraction : float
        Holes inside the silhouette of up to this fraction of its area are filled when
        they are tiny (below ``min_component_area``) or at least a quarter of their pixels
        differ from the background; holes that show the background itself (between the
        legs, between an arm and the trunk) stay open.  0 fills none.  Default 0.02.
    min_component_fraction : float
        Besides the largest component, keep every component of at least this fraction
        of its area (a forearm cut off by a faint upper arm must survive).  Default 0.02.
    min_component_area : int
        Components smaller than this are always dropped; if the largest is, the mask is
        empty.  Default 50.
    min_foreground_fraction, max_foreground_fraction : float
        A mask covering less / more of the image than this gets a warning in
        :class:`CameraSilhouette`.  Defaults 0.0005 and 0.6.
    """

    noise_floor: float = 1.5
    misregistration_px: float = 0.1
    plate_residual_frames: int = 6
    background_threshold: float = 2.5
    foreground_threshold: float = 5.0
    chroma_tolerance: float = 0.01
    shadow_min: float = 0.45
    shadow_min_outside: float = 0.8
    highlight_max: float = 1.25
    window_px: int = 5
    window_threshold: float = 3.0
    texture_threshold: float = 1.3
    texture_floor: float = 0.012
    refine_window_px: int = 15
    compensate_gain: bool = True
    max_gain: float = 1.5
    local_gain: str = "auto"
    local_gain_cells: int = 8
    open_px: int = 0
    close_px: int = 3
    max_hole_fraction: float = 0.02
    min_component_fraction: float = 0.02
    min_component_area: int = 50
    min_foreground_fraction: float = 0.0005
    max_foreground_fraction: float = 0.6

    def __post_init__(self):
        def bad(name, why):
            raise ConfigError(f"[silhouettes] {name} = {getattr(self, name)!r}: {why}")

        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("bool", bool):
                if not isinstance(v, (bool, np.bool_)):
                    bad(f.name, "expected true or false")
                object.__setattr__(self, f.name, bool(v))
                continue
            if f.type in ("str", str):
                if not isinstance(v, str):
                    bad(f.name, "expected a string")
                continue
            if isinstance(v, (bool, np.bool_)) or not isinstance(
                    v, (int, float, np.integer, np.floating)):
                bad(f.name, "expected a number")
            if not math.isfinite(float(v)) or float(v) < 0:
                bad(f.name, "expected a finite number >= 0")
        for name in ("window_px", "open_px", "close_px", "min_component_area", "refine_window_px",
                     "plate_residual_frames"):
            v = getattr(self, name)
            if float(v) != int(v):
                bad(name, "expected a whole number of pixels")
            object.__setattr__(self, name, int(v))
        for name in ("open_px", "close_px", "refine_window_px"):
            if getattr(self, name) > 1 and getattr(self, name) % 2 == 0:
                bad(name, "expected an odd kernel size (3, 5, ...) or 0 for none")
        if self.noise_floor <= 0:
            bad("noise_floor", "expected a positive sigma in grey levels, e.g. 1.5")
        for name in ("background_threshold", "foreground_threshold", "window_threshold",
                     "texture_threshold"):
            if getattr(self, name) <= 0:
                bad(name, "expected a positive threshold")
        if not 0 < self.shadow_min <= 1:
            bad("shadow_min", "expected a brightness ratio in (0, 1], e.g. 0.45")
        if not self.shadow_min <= self.shadow_min_outside <= 1:
            bad("shadow_min_outside", "expected a brightness ratio in [shadow_min, 1], e.g. 0.8")
        if self.highlight_max < 1:
            bad("highlight_max", "expected a brightness ratio >= 1, e.g. 1.25")
        if self.window_px < 3 or self.window_px % 2 == 0:
            bad("window_px", "expected an odd window side >= 3 pixels, e.g. 5")
        if self.chroma_tolerance >= 1:
            bad("chroma_tolerance", "expected a small fraction, e.g. 0.01")
        if self.max_gain < 1:
            bad("max_gain", "expected a ratio >= 1, e.g. 1.5")
        if self.local_gain not in ("auto", "on", "off"):
            bad("local_gain", 'expected "auto", "on" or "off"')
        if self.local_gain_cells < 2:
            bad("local_gain_cells", "expected at least 2 cells")
        for name in ("max_hole_fraction", "min_component_fraction",
                     "min_foreground_fraction", "max_foreground_fraction"):
            if getattr(self, name) > 1:
                bad(name, "expected a fraction between 0 and 1")
        if self.min_foreground_fraction >= self.max_foreground_fraction:
            bad("min_foreground_fraction", "must be below max_foreground_fraction")


# Fields that the tables a BackgroundModel precomputes depend on.
_TABLE_FIELDS = ("noise_floor", "misregistration_px", "background_threshold",
                 "chroma_tolerance", "texture_threshold", "texture_floor")
