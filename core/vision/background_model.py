"""The per-pixel background model of one camera (paper Section 4: silhouettes by
background subtraction): mean and noise per pixel, gain and illumination changes, the
look-up tables the segmentation uses.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from .silhouette_config import SilhouetteConfig, SilhouetteError

__all__ = ['BackgroundModel', 'estimate_noise_sigma', 'estimate_gain']

# OpenCV's BGR -> grey weights (ITU-R BT.601), used for every luminance in this module.
_LUM_BGR = np.array([0.114, 0.587, 0.299], np.float32)
_TILE = 16        # pixels; side of the tiles of the gate's activity map
_GAIN_STEP = 12   # pixels; spacing of the grid the gain is estimated on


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
