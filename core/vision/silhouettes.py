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

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import cv2
import numpy as np

from .background_model import BackgroundModel, _TILE, _check_image, _estimate_gain, illumination_field
from .silhouette_config import SilhouetteConfig, SilhouetteError, _TABLE_FIELDS

__all__ = ['CameraSilhouette', 'SilhouetteResult', 'segment', 'floor_shadow_region', 'segment_frames', 'mask_iou']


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
