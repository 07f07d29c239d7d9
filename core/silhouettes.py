"""Silhouettes by background subtraction (DESIGN.md stage 1; the paper's Section 5).

The paper obtains "the foreground silhouette ... using a simple background subtraction
algorithm" on grey images, and notes that it "does not perform very well" there.  This
module keeps the idea (compare each frame with a per-camera background model) and makes
it robust to what real takes contain:

* **Sensor noise.**  Every test is in units of a per-pixel, per-channel noise sigma of
  ``image - background``: measured across several plates, estimated from one plate (a
  robust MAD of Immerkaer's Laplacian-difference high-pass), or from the take itself.
  (The colour-distortion test uses one sigma per pixel, the RMS over the channels.)
* **Soft shadows and highlights.**  After Horprasert, Harwood & Davis (ICCV Frame-Rate
  Workshop 1999), a pixel's colour is split into a brightness distortion ``alpha`` (the
  scale of the background colour that explains it best) and a chromaticity distortion
  (what is left over, in sigma).  A pixel that is the background scaled by ``alpha`` in
  ``[shadow_min, highlight_max]`` may be a shadow or a highlight.
* **Look-alikes.**  A garment of nearly the background's colour, or one that looks like
  a shadow of it, is told apart over a small window rather than per pixel: its
  chromaticity distortion averaged over the window stays above noise, and the ratio
  image / background is not smooth over it (a shadow scales the background's texture,
  an object replaces it).  Grey images have no chromaticity: for them that texture test
  does all the work, which is why they segment worse (as the paper found).
* **Global brightness changes** (auto-exposure, flicker): a gain per frame, the mode of
  the luminance ratio image / background on a sparse grid of pixels, is compensated
  before the tests.
* **Halo**: a pixel that only a windowed test marked stays only if its colour is as near
  a foreground interior around it as the background (``refine_window_px``).
* **Clean-up**: a closing, small holes filled where they differ from the background
  (a real gap between the legs shows the background and stays open), the largest
  component and every component above a fraction of its area kept, specks dropped.

Speed: a per-channel gate ``|image - gain * mean| > background_threshold * sigma`` in
uint8 runs on the whole image; everything else runs inside the bounding box of the 16x16
tiles where the gate fired densely, with OpenCV kernels throughout.

Usage::

    config = SilhouetteConfig()
    models = [BackgroundModel.from_plates(p, camera=name, config=config) for ...]
    result = segment_frames(models, images, config)    # one frame of the rig
    result.masks[i]          # (H, W) bool
    result.bad_cameras       # names of cameras whose mask looks wrong
"""
from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, fields, replace
from typing import Mapping, Sequence

import cv2
import numpy as np

from .errors import ConfigError, MocapError

__all__ = [
    "SilhouetteError",
    "SilhouetteConfig",
    "BackgroundModel",
    "CameraSilhouette",
    "SilhouetteResult",
    "segment",
    "floor_shadow_region",
    "segment_frames",
    "estimate_noise_sigma",
    "estimate_gain",
    "mask_iou",
]

# OpenCV's BGR -> grey weights (ITU-R BT.601), used for every luminance in this module.
_LUM_BGR = np.array([0.114, 0.587, 0.299], np.float32)
_TILE = 16        # pixels; side of the tiles of the gate's activity map
_GAIN_STEP = 12   # pixels; spacing of the grid the gain is estimated on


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
        for name in ("window_px", "open_px", "close_px", "min_component_area", "refine_window_px"):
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


# --------------------------------------------------------------------------------------
# input checks


def _as_image(image, camera: str, what: str) -> np.ndarray:
    """``image`` as a C-contiguous uint8 (H, W) or (H, W, 3) BGR array."""
    arr = np.asarray(image)
    if arr.dtype == np.bool_:
        arr = arr.astype(np.uint8) * 255
    elif arr.dtype == np.uint16:
        arr = (arr >> 8).astype(np.uint8)
    elif arr.dtype != np.uint8:
        raise SilhouetteError(
            f"camera '{camera}': {what} has dtype {arr.dtype}; expected 8-bit (uint8) or "
            "16-bit images as read by cv2.imread / a video decoder")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    elif arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[:, :, :3]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)) or min(arr.shape[:2]) < 1:
        raise SilhouetteError(
            f"camera '{camera}': {what} has shape {arr.shape}; expected (H, W) grey or "
            "(H, W, 3) BGR")
    return np.ascontiguousarray(arr)


def _image_list(images, camera: str, what: str) -> list[np.ndarray]:
    """One image, a list of images, or an (N, H, W[, C]) stack -> list of images."""
    if isinstance(images, np.ndarray):
        if images.ndim == 2 or (images.ndim == 3 and images.shape[2] in (1, 3, 4)):
            items = [images]
        elif images.ndim in (3, 4):
            items = list(images)
        else:
            raise SilhouetteError(
                f"camera '{camera}': {what} has shape {images.shape}; expected an image "
                "or a stack of images")
    else:
        try:
            items = list(images)
        except TypeError:
            raise SilhouetteError(
                f"camera '{camera}': {what} must be an image or a list of images") from None
    if not items:
        raise SilhouetteError(
            f"camera '{camera}': no {what} given; pass at least one background image, "
            "or build the model with BackgroundModel.from_frames from the take")
    out = [_as_image(im, camera, f"{what} {i}") for i, im in enumerate(items)]
    shapes = {im.shape for im in out}
    if len(shapes) > 1:
        raise SilhouetteError(
            f"camera '{camera}': {what} differ in size / channels: "
            f"{', '.join(_size_str(s) for s in sorted(shapes))}; all must match the camera")
    return out


def _size_str(shape) -> str:
    h, w = shape[:2]
    c = shape[2] if len(shape) == 3 else 1
    return f"{w}x{h}" + (" colour" if c == 3 else " grey")


# --------------------------------------------------------------------------------------
# noise and gain


def estimate_noise_sigma(image) -> np.ndarray:
    """Sensor noise sigma of one image, per channel, in grey levels.

    Immerkaer's (1996) high-pass ``[[1,-2,1],[-2,4,-2],[1,-2,1]]`` cancels smooth image
    content and answers white noise of sigma ``s`` with sigma ``6 s``; the median
    absolute response (robust to edges) divided by ``0.6745 * 6`` estimates ``s``.  Fine
    texture inflates the estimate somewhat, which errs on the safe side.

    Parameters
    ----------
    image : (H, W) or (H, W, C) uint8 array

    Returns
    -------
    sigma : (C,) float array (C = 1 for grey)
    """
    arr = _as_image(image, "?", "image")
    img = arr.astype(np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    if min(img.shape[:2]) < 3:
        raise SilhouetteError(f"image of {img.shape[1]}x{img.shape[0]} pixels is too small "
                              "to estimate its noise")
    kern = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    out = []
    for c in range(img.shape[2]):
        resp = cv2.filter2D(np.ascontiguousarray(img[:, :, c]), -1, kern,
                            borderType=cv2.BORDER_REFLECT)[1:-1, 1:-1]
        out.append(float(np.median(np.abs(resp))) / (0.6745 * 6.0))
    return np.array(out)


def _ratio_mode(r: np.ndarray, fallback: float = 1.0) -> float:
    """Robust location of the main cluster of the ratios ``r`` (1-D array): the mode of
    a histogram of log-ratios in 1 % bins, refined by the median of the ratios within
    5 % of it."""
    r = r[(r > 0.2) & (r < 5.0)]
    if r.size < 50:
        return fallback
    lr = np.log(r)
    bins = ((lr + 1.7) * 100.0).astype(np.int64)  # 1 % bins over [0.18, 5.5]
    hist = np.bincount(bins, minlength=340).astype(np.float64)
    hist = np.convolve(hist, np.array([1.0, 2.0, 3.0, 2.0, 1.0]), mode="same")
    mode = (int(np.argmax(hist)) + 0.5) * 0.01 - 1.7
    near = lr[np.abs(lr - mode) < 0.05]
    if near.size < 20:
        return float(np.exp(mode))
    return float(np.exp(np.median(near)))


def estimate_gain(model: "BackgroundModel", image) -> float:
    """Global brightness gain of ``image`` relative to ``model`` (1.0: unchanged).

    The luminance ratio image / background on a sparse grid of well-exposed pixels; the
    mode of its histogram (pixels covered by the subject or its shadow are outliers),
    refined by the median near the mode.  Not clipped to ``max_gain``.
    """
    return _estimate_gain(model, _check_image(model, image))


def _estimate_gain(model: "BackgroundModel", img: np.ndarray) -> float:
    t = model._t
    idx = t["gain_idx"]
    if idx.size == 0:
        return 1.0
    if t["colour"]:
        samples = img.reshape(-1, 3)[idx].astype(np.float32)
        lum = samples @ _LUM_BGR
    else:
        lum = img.reshape(-1)[idx].astype(np.float32)
    return _ratio_mode(lum * t["gain_inv_lum"])


def illumination_field(model: "BackgroundModel", image, *, cells: int = 8, max_gain: float = 1.5,
                       step_px: int = 6, min_share: float = 0.15):
    """Smooth illumination change of ``image`` against ``model``: (H, W, C) float32 gains
    per pixel and channel (image ~ gain * background), or None when it is flat (within
    1 % of a single gain everywhere).

    The image is cut into about ``cells`` cells along its longer side; in each, the mode
    of image / background per channel on a sparse grid (every ``step_px``) of well-exposed
    pixels, where at least ``min_share`` of them agree (a person covering part of a cell
    shows scattered ratios; the background one tight ratio).  Cells without such a mode
    take the median of the others; a 3 x 3 median over the cells, clipping to
    ``[1 / max_gain, max_gain]`` and bilinear interpolation make the field.
    """
    img = _check_image(model, image)
    mean = model.mean
    colour = mean.ndim == 3
    h, w = img.shape[:2]
    im = img.astype(np.float32)
    if not colour:
        im, mean = im[..., None], mean[..., None]
    ys = np.arange(step_px // 2, h, step_px)
    xs = np.arange(step_px // 2, w, step_px)
    a = im[np.ix_(ys, xs)]
    b = mean[np.ix_(ys, xs)]
    ok = (b > 25.0) & (b < 235.0) & (a > 5.0) & (a < 250.0)
    side = max(h, w) / float(cells)
    ny, nx = max(1, int(round(h / side))), max(1, int(round(w / side)))
    cy = np.minimum((ys * ny) // h, ny - 1)
    cx = np.minimum((xs * nx) // w, nx - 1)
    C = im.shape[2]
    grid = np.full((ny, nx, C), np.nan, np.float32)
    lr = np.log(np.where(ok, a, 1.0) / np.where(ok, b, 1.0))
    for iy in range(ny):
        rows = cy == iy
        for ix in range(nx):
            cols = cx == ix
            for c in range(C):
                v = lr[np.ix_(rows, cols)][..., c][ok[np.ix_(rows, cols)][..., c]]
                if v.size < 30:
                    continue
                bins = np.clip(((v + 0.7) * 100.0).astype(np.int64), 0, 139)
                hist = np.convolve(np.bincount(bins, minlength=140).astype(np.float64),
                                   np.ones(3), mode="same")
                k = int(np.argmax(hist))
                if hist[k] < min_share * v.size:
                    continue
                near = v[np.abs(v - ((k + 0.5) * 0.01 - 0.7)) < 0.03]
                grid[iy, ix, c] = float(np.median(near)) if near.size else (k + 0.5) * 0.01 - 0.7
    for c in range(C):
        g = grid[..., c]
        good = np.isfinite(g)
        if not good.any():
            return None
        g[~good] = np.median(g[good])
        if ny >= 3 and nx >= 3:
            pad = np.pad(g, 1, mode="edge")
            win = np.stack([pad[dy:dy + ny, dx:dx + nx] for dy in range(3) for dx in range(3)])
            g = np.median(win, axis=0)
        grid[..., c] = g
    lim = float(np.log(max_gain))
    grid = np.exp(np.clip(grid, -lim, lim)).astype(np.float32)
    if float(grid.max() - grid.min()) < 0.02 and abs(float(grid.mean()) - 1.0) < 0.01:
        return None
    field = cv2.resize(grid, (w, h), interpolation=cv2.INTER_LINEAR)
    return field.reshape(h, w, C)


# --------------------------------------------------------------------------------------
# the background model


@dataclass(frozen=True, eq=False)
class BackgroundModel:
    """Per-pixel background statistics of one camera.

    Attributes
    ----------
    camera : str
        Camera name (used in messages and diagnostics).
    mean : (H, W) or (H, W, 3) float32 array
        Background colour (BGR) or grey level per pixel.
    sigma : same shape as ``mean``, float32
        Noise sigma of ``image - mean`` per pixel and channel, in grey levels (it counts
        the noise left in ``mean`` itself), at least ``config.noise_floor``.
    estimated : bool
        True when the background was estimated from the take (no plates).
    n_images : int
        Number of plates / frames the statistics come from.
    config : SilhouetteConfig
        Settings the precomputed tables were built for (see :func:`segment`).
    shadow_region : (H, W) bool array, optional
        Where shadows of the subject may fall (see :func:`floor_shadow_region`); outside
        it the darkest tolerated shadow is ``config.shadow_min_outside``.  None: shadows
        are tolerated everywhere.
    """

    camera: str
    mean: np.ndarray
    sigma: np.ndarray
    estimated: bool = False
    n_images: int = 1
    config: SilhouetteConfig = field(default_factory=SilhouetteConfig)
    shadow_region: np.ndarray | None = field(default=None, repr=False, compare=False)
    _t: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        cam = str(self.camera)
        object.__setattr__(self, "camera", cam)
        mean = np.array(self.mean, np.float32)
        sigma = np.array(self.sigma, np.float32)
        if mean.ndim == 3 and mean.shape[2] == 1:
            mean, sigma = mean[:, :, 0], sigma.reshape(mean.shape)[:, :, 0]
        if not (mean.ndim == 2 or (mean.ndim == 3 and mean.shape[2] == 3)):
            raise SilhouetteError(
                f"camera '{cam}': background mean has shape {mean.shape}; expected (H, W) "
                "or (H, W, 3)")
        if sigma.shape != mean.shape:
            raise SilhouetteError(
                f"camera '{cam}': background sigma has shape {sigma.shape}, mean "
                f"{mean.shape}; they must match")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(sigma))):
            raise SilhouetteError(f"camera '{cam}': background statistics contain NaN/inf")
        if not isinstance(self.config, SilhouetteConfig):
            raise SilhouetteError(f"camera '{cam}': config must be a SilhouetteConfig")
        sigma = np.maximum(sigma, np.float32(self.config.noise_floor))
        mean.setflags(write=False)
        sigma.setflags(write=False)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "sigma", sigma)
        object.__setattr__(self, "estimated", bool(self.estimated))
        object.__setattr__(self, "n_images", int(self.n_images))
        region = self.shadow_region
        if region is not None:
            region = np.asarray(region, dtype=bool)
            if region.shape != mean.shape[:2]:
                raise SilhouetteError(
                    f"camera '{cam}': shadow region is {_size_str(region.shape)} but the "
                    f"background is {_size_str(mean.shape)}")
            region.setflags(write=False)
            object.__setattr__(self, "shadow_region", region)
        object.__setattr__(self, "_t", _build_tables(mean, sigma, self.config, region))

    # ---- shape helpers

    @property
    def size(self) -> tuple[int, int]:
        """Image ``(width, height)`` in pixels."""
        return int(self.mean.shape[1]), int(self.mean.shape[0])

    @property
    def channels(self) -> int:
        """3 for colour (BGR), 1 for grey."""
        return 3 if self.mean.ndim == 3 else 1

    def with_config(self, config: SilhouetteConfig) -> "BackgroundModel":
        """The same statistics with tables rebuilt for ``config``."""
        return replace(self, config=config)

    # ---- constructors

    @classmethod
    def from_plates(cls, images, *, camera: str = "", config: SilhouetteConfig | None = None
                    ) -> "BackgroundModel":
        """Model from one or several background plates (the empty scene).

        Parameters
        ----------
        images : (H, W[, 3]) uint8 array, a list of them, or an (N, H, W[, 3]) stack
            Plates of one camera, BGR colour or grey.
        camera : str
            Camera name, for messages.
        config : SilhouetteConfig, optional

        Notes
        -----
        With N >= 2 plates, each plate's global gain is divided out first (auto-exposure
        between plates is not noise), then the per-pixel variance across plates (smoothed
        over 7x7 pixels so that a few plates suffice) gives sigma.  With one plate the
        noise is estimated globally from the image (:func:`estimate_noise_sigma`).
        Either way sigma is that of ``image - mean``: the single-image noise times
        ``sqrt(1 + 1/N)``.  Plates are accumulated one at a time, so a long video of
        the empty scene is fine.
        """
        config = config or SilhouetteConfig()
        plates = _image_list(images, camera or "?", "background plates")
        n = len(plates)
        if n == 1:
            mean = plates[0].astype(np.float32)
            s = estimate_noise_sigma(plates[0]).astype(np.float32)
            sigma = np.broadcast_to(s if mean.ndim == 3 else s[0], mean.shape).copy()
        else:
            pick = np.unique(np.linspace(0, n - 1, min(n, 9)).round().astype(int))
            ref = _temporal_median(np.stack([plates[i] for i in pick]), None)[0]
            gains = _frame_gains(plates, ref)
            gains /= np.median(gains)
            acc = np.zeros(plates[0].shape, np.float64)
            acc2 = np.zeros(plates[0].shape, np.float64)
            for plate, g in zip(plates, gains):
                x = plate.astype(np.float64) * (1.0 / g)
                acc += x
                acc2 += x * x
            mean = (acc / n).astype(np.float32)
            var = np.maximum(acc2 - acc * acc / n, 0.0) / (n - 1)
            var = cv2.blur(var.astype(np.float32), (7, 7), borderType=cv2.BORDER_REFLECT)
            sigma = np.sqrt(np.maximum(var, 0.0))  # box filters leave -1e-15 rounding residue
        sigma *= np.float32(math.sqrt(1.0 + 1.0 / n))
        return cls(camera=camera, mean=mean, sigma=sigma, estimated=False, n_images=n,
                   config=config)

    @classmethod
    def from_frames(cls, frames, *, camera: str = "", config: SilhouetteConfig | None = None,
                    max_frames: int = 60) -> "BackgroundModel":
        """Model estimated from the take itself, when there are no plates.

        A per-pixel temporal median over up to ``max_frames`` frames spread evenly over
        what is given: the subject moves, so each pixel shows the background in most
        frames.  Pass several takes of the same camera (a list of frame stacks) when the
        subject stands still in one of them: where it stands in one take, it does not in
        the others.  With three or more takes the pooled median settles it; with two,
        where their medians disagree the take whose frames vary less there wins (a
        standing subject still sways).  Each frame's global gain is estimated and divided
        out first.  Sigma is 1.4826 x the per-pixel median absolute deviation (robust to
        the frames where the subject covers the pixel), smoothed over 7x7 pixels.

        Parameters
        ----------
        frames : (N, H, W[, 3]) uint8 stack, a list of frames, or a list of such stacks
        camera : str
        config : SilhouetteConfig, optional
        max_frames : int
            Frames used at most (memory and time grow with it).

        Returns
        -------
        BackgroundModel with ``estimated=True``.
        """
        config = config or SilhouetteConfig()
        cam = camera or "?"
        if isinstance(frames, np.ndarray):
            groups = [frames]
        else:
            try:
                groups = list(frames)
            except TypeError:
                raise SilhouetteError(
                    f"camera '{cam}': frames must be an image stack or a list") from None
            # a list of takes (stacks or lists of frames) or a list of single frames
            is_take = [isinstance(g, (list, tuple)) or (
                isinstance(g, np.ndarray) and
                (g.ndim == 4 or (g.ndim == 3 and g.shape[2] not in (1, 3, 4))))
                for g in groups]
            if any(is_take) and not all(is_take):
                raise SilhouetteError(
                    f"camera '{cam}': frames mix single images and stacks; pass one take "
                    "(a stack or list of frames) or a list of takes")
            if not any(is_take):
                groups = [groups]
        lists = [_image_list(g, cam, "frames") for g in groups]
        if not lists:
            raise SilhouetteError(
                f"camera '{cam}': no frames given to estimate the background from")
        shapes = {lst[0].shape for lst in lists}
        if len(shapes) > 1:
            raise SilhouetteError(
                f"camera '{cam}': the takes' frames differ in size / channels: "
                f"{', '.join(_size_str(s) for s in sorted(shapes))}")
        max_frames = max(3, int(max_frames))
        total = sum(len(lst) for lst in lists)
        chosen: list[np.ndarray] = []
        take_of: list[int] = []
        for ti, lst in enumerate(lists):  # each take contributes in proportion to its length
            k = max(1, int(round(max_frames * len(lst) / total)))
            idx = np.unique(np.linspace(0, len(lst) - 1, min(k, len(lst))).round().astype(int))
            chosen.extend(lst[i] for i in idx)
            take_of.extend([ti] * len(idx))
        if len(chosen) < 3:
            raise SilhouetteError(
                f"camera '{cam}': {len(chosen)} frame(s) cannot give a background by a "
                "temporal median; pass at least 3 frames spread over the take (better 20+)")
        stack = np.stack(chosen)  # (N, H, W[, C]) uint8
        n = stack.shape[0]
        # a first median, then each frame's global gain against it (auto-exposure would
        # otherwise read as noise), then median and MAD of the gain-normalised frames
        med0 = _temporal_median(stack, None)[0]
        gains = _frame_gains(stack, med0)
        mean, mad = _temporal_median(stack, gains, with_mad=True)
        take_of = np.array(take_of)
        if len(lists) == 2 and min(np.bincount(take_of)) >= 3:
            # Two takes tie where the subject stood still in one of them (half of the
            # frames show it).  Where their medians disagree, trust the take whose frames
            # agree best there: a standing subject still sways and breathes.
            per = [_temporal_median(stack[take_of == i], gains[take_of == i], with_mad=True)
                   for i in (0, 1)]
            noise = 1.4826 * float(np.median(mad)) + config.noise_floor
            diff = np.abs(per[0][0] - per[1][0])
            mad_a, mad_b = per[0][1], per[1][1]
            if diff.ndim == 3:
                diff, mad_a, mad_b = diff.max(axis=2), mad_a.sum(axis=2), mad_b.sum(axis=2)
            differ = diff > 4.0 * noise
            pick_b = differ & (mad_b < mad_a)
            pick_a = differ & ~pick_b
            for pick, (m_i, d_i) in ((pick_a, per[0]), (pick_b, per[1])):
                mean[pick] = m_i[pick]
                mad[pick] = d_i[pick]
        var = (1.4826 * mad) ** 2
        # box filters leave -1e-15 rounding residue where the MAD is 0: clip before the root
        var = np.maximum(cv2.blur(var, (7, 7), borderType=cv2.BORDER_REFLECT), 0.0)
        # the median of n frames keeps about pi/2 / n of one frame's noise variance
        sigma = np.sqrt(var * np.float32(1.0 + (math.pi / 2) / n))
        return cls(camera=camera, mean=mean, sigma=sigma, estimated=True, n_images=n,
                   config=config)


def _temporal_median(stack: np.ndarray, gains, with_mad: bool = False):
    """Per-pixel median (and median absolute deviation) over axis 0 of the uint8
    ``stack`` divided by ``gains`` (None: 1), in row bands that keep the float
    temporaries near 16 MB.  Returns ``(median, mad or None)``, float32."""
    n = stack.shape[0]
    med = np.empty(stack.shape[1:], np.float32)
    mad = np.empty(stack.shape[1:], np.float32) if with_mad else None
    row = max(1, stack[0, 0].size * n)
    step = max(1, (1 << 22) // row)
    scale = None if gains is None else \
        (1.0 / np.asarray(gains, np.float32)).reshape((n,) + (1,) * (stack.ndim - 1))
    for r0 in range(0, stack.shape[1], step):
        block = stack[:, r0:r0 + step].astype(np.float32)
        if scale is not None:
            block *= scale
        m = np.median(block, axis=0)
        med[r0:r0 + step] = m
        if with_mad:
            np.subtract(block, m, out=block)
            np.abs(block, out=block)
            mad[r0:r0 + step] = np.median(block, axis=0)
    return med, mad


def _frame_gains(stack, ref: np.ndarray) -> np.ndarray:
    """Global gain of each frame of ``stack`` (an array or a list of frames) against the
    image ``ref`` (float32), from the luminance ratio on a sparse grid (see
    :func:`estimate_gain`)."""
    s = _GAIN_STEP // 2
    grid = ref[s::_GAIN_STEP, s::_GAIN_STEP]
    lum_ref = grid @ _LUM_BGR if grid.ndim == 3 else grid
    ok = (lum_ref > 16) & (lum_ref < 240)
    gains = np.ones(len(stack))
    for i, frame in enumerate(stack):
        g = frame[s::_GAIN_STEP, s::_GAIN_STEP].astype(np.float32)
        lum = g @ _LUM_BGR if g.ndim == 3 else g
        gains[i] = _ratio_mode(lum[ok] / lum_ref[ok])
    return gains


def _build_tables(mean: np.ndarray, sigma: np.ndarray, config: SilhouetteConfig,
                  shadow_region: np.ndarray | None = None) -> dict:
    """Per-pixel arrays :func:`segment` reads, precomputed for ``config``'s
    :data:`_TABLE_FIELDS` (float32 unless noted)."""
    colour = mean.ndim == 3
    m3 = mean if colour else mean[:, :, None]
    s3 = sigma if colour else sigma[:, :, None]
    # misregistration: sigma_eff^2 = sigma^2 + (d * |grad mean|)^2, per channel
    var = s3 * s3
    if config.misregistration_px > 0:
        g2 = np.empty_like(var)
        for c in range(m3.shape[2]):
            ch = np.ascontiguousarray(m3[:, :, c])
            gx = cv2.Sobel(ch, cv2.CV_32F, 1, 0, ksize=1, scale=0.5,
                           borderType=cv2.BORDER_REFLECT)
            gy = cv2.Sobel(ch, cv2.CV_32F, 0, 1, ksize=1, scale=0.5,
                           borderType=cv2.BORDER_REFLECT)
            g2[:, :, c] = gx * gx + gy * gy
        var = var + np.float32(config.misregistration_px ** 2) * g2
    # one sigma per pixel for the colour test (the channels' noise hardly differs):
    # the mean of the channel variances
    w = (1.0 / var.mean(axis=2)).astype(np.float32)
    ee = np.maximum((m3 * m3).sum(axis=2), 1e-6).astype(np.float32)  # |mean|^2
    if colour:
        lum = (m3 @ _LUM_BGR).astype(np.float32)
        var_lum = (var @ (_LUM_BGR ** 2)).astype(np.float32)
    else:
        lum = m3[:, :, 0]
        var_lum = var[:, :, 0]
    lum_c = np.maximum(lum, 1.0)
    # what the windowed ratio statistic may reach before an object is declared: noise's
    # variance of the ratio image / mean, times texture_threshold^2, plus the floor
    tex_limit = (var_lum / (lum_c * lum_c)) * np.float32(config.texture_threshold ** 2) \
        + np.float32(config.texture_floor ** 2)
    gate = np.clip(np.floor(np.sqrt(var) * config.background_threshold), 0, 255)
    h, w_px = mean.shape[:2]
    gy, gx = np.mgrid[_GAIN_STEP // 2:h:_GAIN_STEP, _GAIN_STEP // 2:w_px:_GAIN_STEP]
    gy, gx = gy.ravel(), gx.ravel()
    ok = (lum[gy, gx] > 16) & (lum[gy, gx] < 240)
    t = {
        "colour": colour,
        "mean_u8": np.clip(np.rint(mean), 0, 255).astype(np.uint8),
        "gate_u8": gate.astype(np.uint8) if colour else gate[:, :, 0].astype(np.uint8),
        "mean": np.ascontiguousarray(mean, np.float32),
        "w": w,
        "inv_ee": (1.0 / ee).astype(np.float32),
        # |mean|^2, less the chromaticity distortion forgiven
        "ee_tol": (ee * np.float32(1.0 - config.chroma_tolerance ** 2)).astype(np.float32),
        "inv_lum": (1.0 / lum_c).astype(np.float32),
        "tex_limit": tex_limit.astype(np.float32),
        "gain_idx": (gy[ok] * w_px + gx[ok]).astype(np.intp),
        "gain_inv_lum": (1.0 / lum[gy[ok], gx[ok]]).astype(np.float32),
        # darkest tolerated shadow, per pixel where a shadow region is known
        "shadow_min": (np.float32(config.shadow_min) if shadow_region is None else
                       np.where(shadow_region, np.float32(config.shadow_min),
                                np.float32(config.shadow_min_outside)).astype(np.float32)),
    }
    for v in t.values():
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    return t


# --------------------------------------------------------------------------------------
# segmentation


def _check_image(model: BackgroundModel, image) -> np.ndarray:
    img = _as_image(image, model.camera, "image")
    if img.shape[:2] != model.mean.shape[:2]:
        raise SilhouetteError(
            f"camera '{model.camera}': image is {img.shape[1]}x{img.shape[0]} pixels but its "
            f"background model is {model.size[0]}x{model.size[1]}; use plates / frames "
            "from the same camera at the same resolution")
    if model.channels == 1 and img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    elif model.channels == 3 and img.ndim == 2:
        raise SilhouetteError(
            f"camera '{model.camera}': image is grey but its background model is colour; "
            "build the model from grey plates, or pass colour frames")
    return img


def segment(model: BackgroundModel, image, config: SilhouetteConfig | None = None
            ) -> np.ndarray:
    """Foreground mask of one camera image.

    Parameters
    ----------
    model : BackgroundModel
        The camera's background.  Build it with the same ``config``: otherwise its
        tables are rebuilt on every call, which is slow.
    image : (H, W) or (H, W, 3) uint8 array
        The frame, grey or BGR, at the model's size (a colour frame is converted for a
        grey model).
    config : SilhouetteConfig, optional
        Defaults to ``model.config``.

    Returns
    -------
    mask : (H, W) bool array, True on the silhouette.

    Raises
    ------
    SilhouetteError
        The image's size differs from the model's, or it is grey for a colour model.
    """
    return _segment(model, image, config)[0]


def _segment(model: BackgroundModel, image, config: SilhouetteConfig | None
             ) -> tuple[np.ndarray, float, float]:
    """(mask, gain compensated, gain estimated before clipping)."""
    cfg = config or model.config
    if any(getattr(cfg, f) != getattr(model.config, f) for f in _TABLE_FIELDS):
        model = model.with_config(cfg)
    img = _check_image(model, image)
    t = model._t
    colour = t["colour"]
    h, w = img.shape[:2]
    if cfg.local_gain == "on" or (cfg.local_gain == "auto" and model.estimated):
        field = illumination_field(model, img, cells=cfg.local_gain_cells, max_gain=cfg.max_gain)
        if field is not None:
            img = cv2.divide(img, field, dtype=cv2.CV_8U) if colour else \
                np.clip(np.rint(img / field[..., 0]), 0, 255).astype(np.uint8)

    raw_gain = _estimate_gain(model, img) if cfg.compensate_gain else 1.0
    gain = float(np.clip(raw_gain, 1.0 / cfg.max_gain, cfg.max_gain))
    if abs(gain - 1.0) < 2e-3:
        gain, ref = 1.0, t["mean_u8"]
    else:
        ref = cv2.convertScaleAbs(t["mean_u8"], alpha=gain)

    # 1. gate: pixels with a channel beyond background_threshold sigma ("differ")
    over = cv2.compare(cv2.absdiff(img, ref), t["gate_u8"], cv2.CMP_GT)
    if colour:  # any channel: the grey of 0/255 channels is > 0; back to 0 / 255
        over = cv2.threshold(cv2.cvtColor(over, cv2.COLOR_BGR2GRAY), 0, 255,
                             cv2.THRESH_BINARY)[1]
    differ_u8 = over  # 0 / 255
    mask = np.zeros((h, w), np.bool_)
    roi = _active_roi(differ_u8, cfg)
    if roi is None:
        return mask, gain, raw_gain
    sl = (slice(roi[0], roi[1]), slice(roi[2], roi[3]))
    m = _classify(img[sl], differ_u8[sl], {k: (v[sl] if isinstance(v, np.ndarray) and
                                                v.ndim >= 2 else v) for k, v in t.items()},
                  gain, cfg)
    m = _clean(m, differ_u8[sl], cfg)
    if m is not None:
        mask[sl] = m.view(np.bool_)
    return mask, gain, raw_gain


def _classify(im: np.ndarray, differ_u8: np.ndarray, t: dict, gain: float,
              cfg: SilhouetteConfig) -> np.ndarray:
    """0/1 uint8 foreground of an ROI ``im`` before clean-up; ``t`` holds the tables cut
    to the ROI."""
    colour = t["colour"]
    f32 = np.float32
    differ = differ_u8 > 0
    k = (cfg.window_px, cfg.window_px)
    reflect = cv2.BORDER_REFLECT

    # 2. pixel test: distance (sigma) of the colour from the segment of scaled
    #    backgrounds {a * gain * mean : shadow_min <= a <= highlight_max}
    p = cv2.multiply(im, t["mean"], dtype=cv2.CV_32F)     # I.E
    ii = cv2.multiply(im, im, dtype=cv2.CV_32F)           # |I|^2
    if colour:
        ones = np.ones((1, 3), f32)
        p = cv2.transform(p, ones)      # sums over the channels
        ii = cv2.transform(ii, ones)
        lum = cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
    else:
        lum = im
    a = cv2.multiply(p, t["inv_ee"], scale=1.0 / gain)   # brightness distortion alpha
    smin = t["shadow_min"]
    a = cv2.max(cv2.min(a, cfg.highlight_max), smin if isinstance(smin, np.ndarray) else float(smin))
    # d2 = |I - a g E|^2 / s^2 less the chromaticity forgiven
    #    = (ii - a (2 g p - a g^2 ee_tol)) / s^2
    q = cv2.multiply(a, t["ee_tol"], scale=gain * gain)
    cv2.scaleAdd(p, -2.0 * gain, q, dst=q)                # q = a g^2 ee_tol - 2 g p
    d2 = cv2.multiply(a, q)
    cv2.add(d2, ii, dst=d2)
    d2 = cv2.multiply(d2, t["w"])
    np.maximum(d2, 0, out=d2)
    fg = (d2 > f32(cfg.foreground_threshold ** 2)) & differ

    # 3. windowed tests, for what passes pixel by pixel but not as a patch
    ratio = cv2.multiply(lum, t["inv_lum"], scale=1.0 / gain, dtype=cv2.CV_32F)
    # deviation from the window mean, squared and averaged over the window again: a
    # linear ramp (the soft edge of a shadow) leaves nothing, noise and texture do
    resid = cv2.subtract(ratio, cv2.blur(ratio, k, borderType=reflect))
    var = cv2.sqrBoxFilter(resid, -1, k, borderType=reflect)
    raw = var > t["tex_limit"]
    if colour:
        raw |= cv2.blur(d2, k, borderType=reflect) > f32(cfg.window_threshold)
    raw |= fg

    # A windowed test also fires up to a reach (2 * window_px - 1 wide) outside an
    # object.  Against plain background that does little harm: only pixels that differ
    # by themselves may become foreground, and an opening removes the few noise pixels
    # in that band.  Against a shadow it would, as every shadow pixel differs, so near
    # "smooth" patches (pixels that differ but fire no test: shadows, highlights) a
    # windowed detection counts only where it survives an erosion by the reach.  Grey
    # images have only the texture test, whose evidence is patchy: there it is closed
    # over the reach before the erosion and kept where a quarter of the pixels around
    # differ.
    reach = 2 * cfg.window_px - 1
    square = cv2.getStructuringElement(cv2.MORPH_RECT, (reach, reach))
    smooth = (differ & ~raw).view(np.uint8) * np.uint8(255)
    near = cv2.dilate((cv2.blur(smooth, k) >= 128).view(np.uint8), square)
    part = (raw & differ & ~near.view(np.bool_)).view(np.uint8)
    if colour:
        part = cv2.morphologyEx(part, cv2.MORPH_OPEN,
                                cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3)))
        core = cv2.erode(raw.view(np.uint8), square, borderType=cv2.BORDER_REPLICATE)
        core &= differ.view(np.uint8)
    else:
        closed = cv2.morphologyEx(raw.view(np.uint8), cv2.MORPH_CLOSE,
                                  cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (reach, reach)))
        core = cv2.erode(closed, square, borderType=cv2.BORDER_REPLICATE)
        core &= (cv2.blur(differ_u8, k) >= 64).view(np.uint8)
    refine = colour and cfg.refine_window_px > 1
    pixel_fg = fg.copy() if refine else None
    out = fg.view(np.uint8)
    out |= part
    out |= core
    if refine:
        out = _refine_windowed(im, out, pixel_fg, t["mean"], gain, cfg.refine_window_px)
    return out


def _refine_windowed(im: np.ndarray, out: np.ndarray, fg: np.ndarray, mean: np.ndarray,
                     gain: float, box_px: int) -> np.ndarray:
    """Boundary refinement of the 0/1 uint8 ROI mask ``out`` (in place; returned).

    A pixel that only a windowed test made foreground (in ``out``, not in ``fg``, the
    pixel test) stays only if its colour is at least as near the mean colour of an
    interior around it as the background ``gain * mean``.  Two interiors are tried,
    each eroded by a 5-pixel disc and averaged over a ``box_px`` box: the whole mask's
    (a limb next to it) and that of the windowed-only pixels (a garment that resembles
    the background resembles itself, even beside a limb of another colour).  A thin
    halo of blended background pixels outside an outline has no interior of its own and
    looks like the background, not the body: it goes.  Pixels with no interior of the
    mask in their box are kept.  ``im``: (H, W, 3) uint8 BGR; ``mean``: (H, W, 3) float32.
    """
    win = out & ~fg.view(np.uint8)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    # only pixels with some of the mask's interior in their box can go (scattered specks
    # far from it stay, for the clean-up to drop): they bound the work
    inner = cv2.erode(out, disc, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    near = cv2.dilate(inner, cv2.getStructuringElement(cv2.MORPH_RECT, (box_px, box_px)))
    nz = cv2.findNonZero(win & near)  # (N, 1, 2) x, y in row-major order
    if nz is None:
        return out
    xs, ys = nz[:, 0, 0].astype(np.intp), nz[:, 0, 1].astype(np.intp)
    # work in the bounding box of those pixels grown by the box's reach (+ the erosion)
    h, w = out.shape
    r = box_px // 2
    y0, y1 = max(int(ys.min()) - r - 2, 0), min(int(ys.max()) + r + 3, h)
    x0, x1 = max(int(xs.min()) - r - 2, 0), min(int(xs.max()) + r + 3, w)
    sub = (slice(y0, y1), slice(x0, x1))
    sy, sx = ys - y0, xs - x0
    hb, wb = y1 - y0, x1 - x0
    # box corners per pixel, clipped at the box's border (zero outside)
    ya, yb = np.clip(sy - r, 0, hb) * (wb + 1), np.clip(sy + r + 1, 0, hb) * (wb + 1)
    xa, xb = np.clip(sx - r, 0, wb), np.clip(sx + r + 1, 0, wb)
    corners = (yb + xb, ya + xb, yb + xa, ya + xa)   # flat indices into the integral images
    pix = im[ys, xs].astype(np.float32)     # (the ROI is a view: no reshape copies)
    d_bg = pix - np.float32(gain) * mean[ys, xs]
    d_bg = (d_bg * d_bg).sum(axis=1)
    im_s = im[sub]
    keep = np.zeros(ys.size, bool)
    # the whole mask's interior is the erosion above (the box reaches r < r + 2 pixels
    # past the pixels, so the cut's own border never matters); the windowed-only one here
    interiors = (np.ascontiguousarray(inner[sub]),
                 cv2.erode(win[sub], disc, borderType=cv2.BORDER_CONSTANT, borderValue=0))
    for whole, interior in zip((True, False), interiors):
        ic = cv2.integral(interior).reshape(-1)                                  # (hb+1)(wb+1)
        ii = cv2.integral(cv2.bitwise_and(im_s, im_s, mask=interior)).reshape(-1, 3)
        den = (ic[corners[0]] - ic[corners[1]] - ic[corners[2]] + ic[corners[3]]).astype(np.float32)
        num = (ii[corners[0]] - ii[corners[1]] - ii[corners[2]] + ii[corners[3]]).astype(np.float32)
        d_fg = pix - num / np.maximum(den, 1.0)[:, None]
        if whole:
            keep |= den == 0
        keep |= (den > 0) & ((d_fg * d_fg).sum(axis=1) <= d_bg)
    out[ys[~keep], xs[~keep]] = 0
    return out


def _clean(m: np.ndarray, differ_u8: np.ndarray, cfg: SilhouetteConfig):
    """Morphology, components and holes of the 0/1 uint8 ROI mask ``m``; None if
    nothing is left."""
    if cfg.open_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN,
                             cv2.getStructuringElement(cv2.MORPH_RECT, (cfg.open_px,) * 2))
    if cfg.close_px > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE,
                             cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.close_px,) * 2),
                             borderType=cv2.BORDER_CONSTANT, borderValue=0)
    m = _keep_components(m, cfg)
    if m is not None and cfg.max_hole_fraction > 0:
        m = _fill_holes(m, differ_u8, cfg.max_hole_fraction, cfg.min_component_area)
    return m


def _active_roi(differ_u8: np.ndarray, cfg: SilhouetteConfig):
    """Bounding box ``(y0, y1, x0, x1)`` of the 16x16 tiles where at least 1/8 of the
    pixels passed the gate (``differ_u8``: 0 / 255), grown by a margin for the windows
    and kernels; None if no tile is active.  Noise alone makes about
    1 - 0.988^3 = 3.7 % of colour pixels pass a 2.5 sigma gate; scattered pixels outside
    the box could only have made specks."""
    h, w = differ_u8.shape
    s = cv2.integral(differ_u8)  # (h+1, w+1) int32 sums
    ty = np.r_[np.arange(0, h, _TILE), h]
    tx = np.r_[np.arange(0, w, _TILE), w]
    c = s[ty][:, tx]
    counts = c[1:, 1:] - c[:-1, 1:] - c[1:, :-1] + c[:-1, :-1]
    area = np.outer(np.diff(ty), np.diff(tx))
    active = counts * 8 >= area * 255
    if not active.any():
        return None
    rows = np.flatnonzero(active.any(axis=1))
    cols = np.flatnonzero(active.any(axis=0))
    # the windowed tests, their erosion and dilation reach 2 * window_px pixels
    margin = 2 * cfg.window_px + max(cfg.open_px, cfg.close_px) // 2 + 3
    y0 = max(0, int(ty[rows[0]]) - margin)
    y1 = min(h, int(ty[rows[-1] + 1]) + margin)
    x0 = max(0, int(tx[cols[0]]) - margin)
    x1 = min(w, int(tx[cols[-1] + 1]) + margin)
    return y0, y1, x0, x1


def _relabel(m: np.ndarray, labels: np.ndarray, stats: np.ndarray, which: np.ndarray,
             value: int) -> np.ndarray:
    """Set the pixels of the components ``which`` (label numbers) of ``labels`` to
    ``value`` in ``m`` (in place when few; a look-up table when many)."""
    if which.size > 32:
        lut = np.arange(labels.max() + 1) < 0
        lut[which] = True
        m[lut[labels]] = value
        return m
    for i in which:
        x, y, w, h = stats[i, :4]
        box = (slice(y, y + h), slice(x, x + w))
        m[box][labels[box] == i] = value
    return m


def _keep_components(m: np.ndarray, cfg: SilhouetteConfig):
    """The 0/1 uint8 mask with only the components that matter, or None if none does."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    largest = int(areas.max())
    if largest < cfg.min_component_area:
        return None
    keep = areas >= max(cfg.min_component_area, cfg.min_component_fraction * largest)
    if keep.all():
        return m
    return _relabel(m, labels, stats, np.flatnonzero(~keep) + 1, 0)


def _fill_holes(m: np.ndarray, differ_u8: np.ndarray, max_fraction: float, tiny: int
                ) -> np.ndarray:
    """Fill the holes of the 0/1 uint8 mask ``m`` (background regions not connected to
    its border) of at most ``max_fraction`` of its area that are tiny (< ``tiny``
    pixels) or have at least a quarter of their pixels differing from the background
    (noise alone: about 4 %).  A real gap shows the background itself and stays open."""
    outside = cv2.copyMakeBorder(m, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    cv2.floodFill(outside, None, (0, 0), 2)  # 4-connected background from the border
    holes = (outside[1:-1, 1:-1] == 0).view(np.uint8)
    x0, y0, bw, bh = cv2.boundingRect(holes)
    if bw == 0:
        return m
    frame = (slice(y0, y0 + bh), slice(x0, x0 + bw))  # label only where holes are
    n, labels, stats, _ = cv2.connectedComponentsWithStats(holes[frame], connectivity=8)
    areas = stats[:, cv2.CC_STAT_AREA]
    limit = max_fraction * float(cv2.countNonZero(m))
    differ = differ_u8[frame]
    fill = []
    for i in range(1, n):
        if areas[i] > limit:
            continue
        if areas[i] < tiny:
            fill.append(i)
            continue
        x, y, w, h = stats[i, :4]
        box = (slice(y, y + h), slice(x, x + w))
        if np.count_nonzero(differ[box][labels[box] == i]) * 4 >= areas[i]:
            fill.append(i)
    if not fill:
        return m
    out = m.copy()
    _relabel(out[frame], labels, stats, np.array(fill), 1)
    return out


# --------------------------------------------------------------------------------------
# a rig


@dataclass(frozen=True, eq=False)
class CameraSilhouette:
    """One camera's mask and how much to trust it.

    Attributes
    ----------
    camera : str
    mask : (H, W) bool array
    foreground_fraction : float
        Fraction of the image marked foreground.
    gain : float
        Global brightness gain compensated (image / background).
    estimated : bool
        The background came from the take, not from plates.
    warning : str
        Empty when the mask looks plausible; otherwise why not (empty mask, mask
        covering most of the image, brightness change beyond ``max_gain``).
    """

    camera: str
    mask: np.ndarray
    foreground_fraction: float
    gain: float
    estimated: bool
    warning: str = ""

    @property
    def ok(self) -> bool:
        return not self.warning


@dataclass(frozen=True, eq=False)
class SilhouetteResult:
    """Masks of one rig frame with per-camera diagnostics (in the rig's camera order)."""

    cameras: tuple[CameraSilhouette, ...]

    @property
    def masks(self) -> tuple[np.ndarray, ...]:
        """(H, W) bool mask per camera."""
        return tuple(c.mask for c in self.cameras)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.camera for c in self.cameras)

    @property
    def bad_cameras(self) -> tuple[str, ...]:
        """Names of the cameras whose mask carries a warning."""
        return tuple(c.camera for c in self.cameras if c.warning)

    def __len__(self) -> int:
        return len(self.cameras)

    def __getitem__(self, key: int | str) -> CameraSilhouette:
        if isinstance(key, str):
            for c in self.cameras:
                if c.camera == key:
                    return c
            raise KeyError(key)
        return self.cameras[key]


def _diagnose(model: BackgroundModel, mask: np.ndarray, gain: float, raw_gain: float,
              cfg: SilhouetteConfig) -> CameraSilhouette:
    frac = float(np.count_nonzero(mask)) / mask.size
    warn = []
    if frac < cfg.min_foreground_fraction:
        warn.append(f"mask (almost) empty: {frac:.2%} of the image")
    elif frac > cfg.max_foreground_fraction:
        warn.append(f"mask covers {frac:.0%} of the image (lighting change or moved camera?)")
    if not 1.0 / cfg.max_gain <= raw_gain <= cfg.max_gain:
        warn.append(f"brightness gain {raw_gain:.2f} beyond max_gain {cfg.max_gain:g}")
    return CameraSilhouette(model.camera, mask, frac, gain, model.estimated, "; ".join(warn))


def floor_shadow_region(camera, centre_xy, radius_m: float, *, floor_z: float = 0.0,
                        step: int = 4) -> np.ndarray:
    """(H, W) bool: the pixels whose ray meets the floor plane ``z = floor_z`` within
    ``radius_m`` metres of ``centre_xy`` -- the only places where the subject's shadow can
    fall when the light comes from above.  Rays that go up, or meet the floor far away
    (a wall at chest height seen almost horizontally), are outside.  Computed on a grid of
    ``step`` pixels and enlarged (geometry, not a per-pixel hot path)."""
    w, h = camera.size
    xs = np.arange(step // 2, w, step, dtype=np.float64)
    ys = np.arange(step // 2, h, step, dtype=np.float64)
    gx, gy = np.meshgrid(xs, ys)
    origin, d = camera.rays(np.stack([gx.ravel(), gy.ravel()], axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (floor_z - origin[2]) / d[:, 2]
    hit = np.isfinite(s) & (s > 0)
    P = origin[None, :2] + np.where(hit, s, 0.0)[:, None] * d[:, :2]
    near = hit & (np.hypot(P[:, 0] - centre_xy[0], P[:, 1] - centre_xy[1]) <= radius_m)
    small = near.reshape(len(ys), len(xs)).astype(np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)


def segment_frames(models: Sequence[BackgroundModel], images_per_camera,
                   config: SilhouetteConfig | None = None, *, workers: int | None = None
                   ) -> SilhouetteResult:
    """Masks of one synchronised rig frame.

    Parameters
    ----------
    models : sequence of BackgroundModel
        One per camera, in the rig's order.
    images_per_camera : sequence of images (same order), or mapping camera name -> image
    config : SilhouetteConfig, optional
        Defaults to each model's own config.
    workers : int, optional
        Threads segmenting cameras side by side (OpenCV and NumPy release the GIL);
        default one per CPU core, 1 for none.

    Returns
    -------
    SilhouetteResult
    """
    models = list(models)
    if isinstance(images_per_camera, Mapping):
        missing = [m.camera for m in models if m.camera not in images_per_camera]
        if missing:
            raise SilhouetteError(
                f"no image for camera(s) {', '.join(repr(c) for c in missing)}; got "
                f"{', '.join(repr(str(k)) for k in images_per_camera)}")
        images = [images_per_camera[m.camera] for m in models]
    else:
        images = list(images_per_camera)
        if len(images) != len(models):
            raise SilhouetteError(
                f"{len(images)} image(s) for {len(models)} camera(s) "
                f"({', '.join(m.camera for m in models)}); pass one image per camera")

    def one(i):
        cfg = config or models[i].config
        mask, gain, raw = _segment(models[i], images[i], cfg)
        return _diagnose(models[i], mask, gain, raw, cfg)

    n = len(models)
    if workers is None:
        try:
            workers = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            workers = os.cpu_count() or 1
    workers = max(1, int(workers))
    if workers <= 1 or n <= 1:
        out = [one(i) for i in range(n)]
    else:
        with ThreadPoolExecutor(max_workers=min(workers, n)) as pool:
            out = list(pool.map(one, range(n)))
    return SilhouetteResult(tuple(out))


def mask_iou(a, b) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    a = np.asarray(a, bool)
    b = np.asarray(b, bool)
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b)) / union
