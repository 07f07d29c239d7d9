"""Visual hull: voxels inside every camera's silhouette (stage 2; paper Section 3).

The paper builds "a voxel representation at each instance of time using the foreground
silhouettes computed at that time instant" (Section 3).  A voxel of the capture volume
survives when its centre falls inside the silhouette in every camera that sees it,
tolerating up to ``k_missing`` cameras that disagree (bad masks).  This runs every frame,
so it is built for speed:

1. **Look-up tables, once per rig.**  Every voxel centre is projected once into every
   camera (:meth:`mocap.core.io.camera.Camera.project`, distortion included) and stored as a
   flat pixel index (int32).  For a hierarchy of coarser cells (2x2x2 fine voxels, then
   4x4x4, ...) the table holds, per cell and camera, the bounding box of the pixel
   windows (see the inside rule below) of all the cell's voxels, as the four flat indices
   of its corners in an integral image.
2. **Coarse-to-fine, per frame.**  One integral image (``cv2.integral``) and one dilated
   mask (``cv2.dilate``: "any foreground in the voxel's window") per camera.  The
   coarsest cells (about 16 cm) are tested first: a cell survives a camera when any
   silhouette pixel lies in its box (four look-ups).  Only the eight children of
   surviving cells are tested at the next level, and at the finest level each candidate
   voxel is one look-up per camera.  Cameras are processed one after another and dead
   candidates are dropped after each (early exit).  At 2 cm, 8 cameras of 648 x 484,
   about 21,000 cells are tested instead of 1.58 M voxels, and half of a frame's time
   is the 16 ``cv2`` calls.

**The inside rule, and why the result is conservative.**  A mask pixel is foreground when
the silhouette covers its centre (how masks are rasterised or thresholded).  A voxel is
inside a camera's silhouette when some foreground pixel's centre lies within Chebyshev
distance ``tolerance_px + 1/2`` of the voxel centre's projection ``p``: that is an
``n x n`` window of pixels, ``n = 2 * tolerance_px + 1``, starting at
``floor(p + 1/2 - tolerance_px)``.

* ``tolerance_px=0``: the pixel that contains ``p``.  *Not* conservative: a voxel whose
  centre is inside the body can project within half a pixel of the silhouette's edge
  into a pixel whose own centre is outside it, and be carved (the tests count thousands
  of such voxels).
* ``tolerance_px=0.5`` (default): the 2 x 2 pixels whose centres surround ``p``.  ``p`` is
  a convex combination of those four centres, so for a silhouette edge that is straight
  at the scale of a pixel one of them is at least as deep inside as ``p``: every voxel
  whose centre is inside the body is kept.  Only an edge curved at the scale of one pixel
  (a limb a few pixels wide) could break this; the tests find no lost voxel over
  resolutions from 160 x 120 to 648 x 484 and voxels of 1-2.5 cm.  Cost: the silhouette
  is in effect grown by half a pixel on average (at most one), about 3 mm at 3.5 m for a
  561 px focal length, which makes the hull about 10 % larger than with the centre pixel
  (the benchmark reports the exact figure).
* ``tolerance_px=1``: the 3 x 3 pixels around the one containing ``p``; one more pixel of
  margin against curved edges and sub-pixel calibration error, about twice the cost.

At the image border the window is moved inward (a superset, so still conservative).

The coarse levels add nothing: a cell's box covers the windows of all its voxels, so a
cell is dropped only when every one of its voxels would fail that camera, and the
coarse-to-fine result equals the single-level reference :func:`carve_reference` voxel
for voxel (a test checks this).

**Cameras that do not see a voxel** (outside the image, or behind the camera) follow
``outside``: ``'ignore'`` (default) -- that camera does not vote; ``'carve'`` -- it counts
as a camera in which the voxel is outside the silhouette.  Voxels seen by fewer than
``min_views`` cameras are removed once, when the tables are built.

**Bad masks.**  A mask of the wrong size raises :class:`SilhouetteError`.  A mask with no
foreground, or with foreground over more than ``max_fill`` of the image, is degenerate:
it counts as one of the ``k_missing`` tolerated views (that camera does not vote in this
frame, and is named in :attr:`HullFrame.missing`); when more cameras are degenerate than
``k_missing`` allows, :class:`SilhouetteError` names them.  An empty result raises
:class:`HullError` unless ``allow_empty=True``: a hull is never silently empty.

**Memory is known before it is allocated.**  A rig needs at least ``k_missing + 2``
cameras (:func:`min_cameras`: two silhouettes bound every kept voxel; one camera carves
nothing along its rays).  The look-up tables cost ``4 C`` bytes per voxel of the padded
grid plus ``16 C`` per coarse cell, and building them about 32 bytes more per voxel
(:func:`table_nbytes`); a grid over ``max_table_mb`` is refused before anything is
allocated.  A frame whose hull has more than ``max_voxels`` voxels (a phantom volume: a
wrong calibration, a camera whose mask is all foreground, too few cameras) is rejected:
:meth:`HullCarver.carve_frame` returns it empty with :attr:`HullFrame.rejected` saying
why, so that the bottom-up stage and tracking treat it as a bad frame.
:func:`check_hull_budget` runs both checks up front for a take's rig and settings.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..io.camera import Camera, Rig
from ..errors import ConfigError, MocapError
from .voxels import Voxels

__all__ = ["HullError", "SilhouetteError", "TooManyMissingViews", "HullConfig", "CaptureVolume", "HullCarver",
           "HullFrame", "carve_reference", "default_min_views", "min_cameras", "table_nbytes",
           "check_hull_budget", "DEFAULT_MAX_TABLE_MB", "DEFAULT_MAX_VOXELS"]

#: points closer than this to a camera's image plane (metres, camera z) count as not seen
NEAR_M = 1e-3
#: coarsest cell edge aimed at by ``levels=None`` (metres)
AUTO_COARSE_CELL_M = 0.16
#: default [visual_hull] max_table_mb: the carver's look-up tables while they are built,
#: MiB (1 cm voxels over 2.4 x 2.4 x 2.2 m and 8 cameras need about 1,010 MiB, of which
#: 620 MiB stay; with max_voxels' ~1.6 GB per frame that leaves the 4 GB goal of a run
#: room for the footage, the models and the tracker)
DEFAULT_MAX_TABLE_MB = 1536.0
#: default [visual_hull] max_voxels: the bottom-up stage (voxel graph, 13 neighbour pairs
#: per voxel, and the eigen-solver) needs about 4 kB per voxel, 1.6 GB at 400,000; a
#: person is about 8-40k voxels at 2 cm and 60-300k at 1 cm
DEFAULT_MAX_VOXELS = 400_000
#: scratch bytes per voxel of the padded grid while the tables are built (measured 24-39)
_BUILD_SCRATCH_BYTES = 32


class HullError(MocapError):
    """The visual hull cannot be computed with these settings, or came out empty."""


class SilhouetteError(HullError):
    """A silhouette mask is unusable: wrong size or type, or too many degenerate masks."""


# ---------------------------------------------------------------------- config
@dataclass(frozen=True)
class HullConfig:
    """[visual_hull]: how the per-frame visual hull is carved."""

    #: voxel edge length, metres
    voxel_size_m: float = 0.02
    #: cameras whose silhouette may disagree with a voxel that is kept (bad masks);
    #: -1 = automatic: 1 with 10 or more cameras (one camouflaged patch must not cut the
    #: body), else 0 (with fewer cameras one forgiven view fattens the hull so much that
    #: the bottom-up stage registers a fraction of the frames: 8-camera sample take,
    #: hull 1.45x the body and 5 of 90 frames registered with 1; 1.19x and 13 with 0)
    k_missing: int = -1
    #: a voxel must be seen by at least this many cameras; 0 = automatic (half the rig, >= 2)
    min_views: int = 0
    #: cameras that do not see a voxel: "ignore" (no vote) or "carve" (count as outside)
    outside: str = "ignore"
    #: inside-test tolerance, multiple of 0.5 pixel: 0 = the centre's pixel (not
    #: conservative), 0.5 = the 2x2 pixels around the projected centre, 1 = 3x3 ...
    tolerance_px: float = 0.5
    #: levels of the coarse-to-fine hierarchy; 0 = automatic (coarsest cells ~16 cm)
    levels: int = 0
    #: a mask with more foreground than this fraction of the image counts as a missing view
    max_fill: float = 0.98
    #: capture volume [xmin, ymin, zmin, xmax, ymax, zmax] metres; empty = from the rig
    volume_m: tuple[float, ...] = ()
    #: floor height (metres) and height of the automatic capture volume above it
    floor_z_m: float = 0.0
    height_m: float = 2.2
    #: keep only the largest 26-connected component of each frame's hull (drops stray
    #: blobs, but also limbs that the hull does not join to the trunk at this voxel size)
    keep_largest_component: bool = False
    #: memory budget of the look-up tables while they are built, MiB (see
    #: DEFAULT_MAX_TABLE_MB); a capture volume too big for the voxel size is refused
    max_table_mb: float = DEFAULT_MAX_TABLE_MB
    #: a frame whose hull has more voxels than this is rejected (bottom-up needs about
    #: 4 kB per voxel; see DEFAULT_MAX_VOXELS)
    max_voxels: int = DEFAULT_MAX_VOXELS

    def __post_init__(self):
        if not (self.voxel_size_m > 0 and math.isfinite(self.voxel_size_m)):
            raise ConfigError(f"[visual_hull] voxel_size_m must be > 0 metres, got {self.voxel_size_m}")
        if self.k_missing < -1:
            raise ConfigError(f"[visual_hull] k_missing must be >= 0, or -1 for automatic, got {self.k_missing}")
        if self.min_views < 0:
            raise ConfigError(f"[visual_hull] min_views must be >= 0 (0 = automatic), got {self.min_views}")
        if self.outside not in ("ignore", "carve"):
            raise ConfigError(f"[visual_hull] outside must be 'ignore' or 'carve', got {self.outside!r}")
        if not (0 <= self.tolerance_px <= 8 and float(2 * self.tolerance_px).is_integer()):
            raise ConfigError(f"[visual_hull] tolerance_px must be a multiple of 0.5 in 0..8 pixels, "
                              f"got {self.tolerance_px}")
        if not 0 <= self.levels <= 8:
            raise ConfigError(f"[visual_hull] levels must be in 0..8 (0 = automatic), got {self.levels}")
        if not 0 < self.max_fill <= 1:
            raise ConfigError(f"[visual_hull] max_fill must be in (0, 1], got {self.max_fill}")
        if len(self.volume_m) not in (0, 6):
            raise ConfigError("[visual_hull] volume_m must be empty (automatic) or "
                              f"[xmin, ymin, zmin, xmax, ymax, zmax] metres, got {list(self.volume_m)}")
        if self.height_m <= 0:
            raise ConfigError(f"[visual_hull] height_m must be > 0 metres, got {self.height_m}")
        if not (self.max_table_mb > 0 and math.isfinite(self.max_table_mb)):
            raise ConfigError(f"[visual_hull] max_table_mb must be > 0 MiB, got {self.max_table_mb}")
        if self.max_voxels < 1:
            raise ConfigError(f"[visual_hull] max_voxels must be >= 1, got {self.max_voxels}")

    def resolved_k_missing(self, n_cameras: int) -> int:
        """``k_missing``, the automatic -1 resolved for a rig of ``n_cameras``."""
        return self.k_missing if self.k_missing >= 0 else (1 if n_cameras >= 10 else 0)


def default_min_views(n_cameras: int) -> int:
    """Default ``min_views``: half the rig (rounded up), at least 2, at most the rig size."""
    return int(min(n_cameras, max(2, math.ceil(n_cameras / 2))))


def min_cameras(k_missing: int = 0) -> int:
    """Fewest cameras a visual hull can be carved from: ``k_missing + 2``.

    A kept voxel must lie inside at least two silhouettes to be bounded in depth (one
    camera keeps its whole viewing cone: millions of voxels), and ``k_missing`` more
    cameras may disagree with it.
    """
    return int(k_missing) + 2


def _check_cameras(rig: Rig, k_missing: int) -> None:
    n, need = len(rig), min_cameras(k_missing)
    if n >= need:
        return
    names = ", ".join(rig.names)
    fix = "give a calibration (calibration.toml) with more cameras and their footage"
    if k_missing > 0:
        fix += f", or lower [visual_hull] k_missing (now {k_missing})"
    raise HullError(f"the rig has {n} camera{'s' if n != 1 else ''} ({names}); a visual hull needs at least "
                    f"{need}: two silhouettes to bound each voxel plus k_missing = {k_missing} that may "
                    f"disagree (one camera keeps its whole viewing cone); {fix}")


def table_nbytes(n_cameras: int, grid_shape, voxel_size: float, levels: int | None = None) -> int:
    """Bytes the carver's look-up tables need while they are built (the peak).

    ``4 C`` bytes per voxel of the grid padded to whole coarsest cells (the fine table),
    ``16 C`` per cell of the coarse levels (their boxes), and about 32 bytes per voxel of
    scratch while the boxes are reduced level by level.
    """
    if levels is None:
        levels = 1 + max(0, int(round(math.log2(AUTO_COARSE_CELL_M / float(voxel_size)))))
    L = max(0, int(levels) - 1)
    coarse = [-(-int(s) // (1 << L)) for s in grid_shape]
    n_pad = int(np.prod(coarse, dtype=np.int64)) * 8 ** L
    return int(4 * n_cameras * n_pad * (1 + 4 / 7) + _BUILD_SCRATCH_BYTES * n_pad)


def _check_tables(n_cameras: int, volume: "CaptureVolume", voxel_size: float, levels, max_table_mb: float):
    _, shape = volume.grid(voxel_size)
    need = table_nbytes(n_cameras, shape, voxel_size, levels)
    if need > max_table_mb * 2 ** 20:
        size = " x ".join(f"{v:.3g}" for v in volume.size)
        raise HullError(f"the capture volume ({size} m) at {voxel_size * 100:.3g} cm voxels is a "
                        f"{'x'.join(map(str, shape))} grid whose look-up tables over {n_cameras} cameras need "
                        f"{need / 2 ** 30:.2f} GiB, over [visual_hull] max_table_mb = {max_table_mb:g} MiB; "
                        "use a larger voxel size ([visual_hull] voxel_size_m), a smaller capture volume "
                        "([visual_hull] volume_m, height_m), or raise max_table_mb")


def check_hull_budget(rig: Rig, config: "HullConfig | None" = None) -> "CaptureVolume":
    """Refuse a rig and ``[visual_hull]`` settings that cannot be carved within budget, up
    front (before a take's footage is read): too few cameras (:func:`min_cameras`), or
    look-up tables over ``max_table_mb``.  Returns the capture volume."""
    cfg = HullConfig() if config is None else config
    _check_cameras(rig, cfg.resolved_k_missing(len(rig)))
    vol = CaptureVolume.from_config(rig, cfg)
    _check_tables(len(rig), vol, cfg.voxel_size_m, cfg.levels or None, cfg.max_table_mb)
    return vol


# -------------------------------------------------------------- capture volume
@dataclass(frozen=True, eq=False)
class CaptureVolume:
    """Axis-aligned box of world space that is carved, metres.

    Attributes
    ----------
    lo, hi : (3,) float arrays
        Minimum and maximum corners, world metres (Z up).
    """

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self):
        lo = np.array(self.lo, dtype=np.float64).reshape(-1)
        hi = np.array(self.hi, dtype=np.float64).reshape(-1)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise HullError(f"capture volume: lo and hi must be 3 finite numbers each (metres), got {self.lo!r}, {self.hi!r}")
        if np.any(hi <= lo):
            raise HullError(f"capture volume: hi {hi.tolist()} must exceed lo {lo.tolist()} on every axis")
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @property
    def size(self) -> np.ndarray:
        """(3,) edge lengths, metres."""
        return self.hi - self.lo

    @classmethod
    def around(cls, centre_xy=(0.0, 0.0), size=(2.4, 2.4, 2.2), floor_z: float = 0.0) -> "CaptureVolume":
        """A box of ``size`` (metres) standing on the floor ``z = floor_z``, centred at ``centre_xy``."""
        c = np.asarray(centre_xy, dtype=np.float64)
        s = np.asarray(size, dtype=np.float64)
        lo = np.array([c[0] - s[0] / 2, c[1] - s[1] / 2, floor_z])
        return cls(lo, lo + s)

    @classmethod
    def from_rig(cls, rig: Rig, floor_z: float = 0.0, height: float = 2.2, *,
                 min_views: int | None = None, levels=(0.0, 0.5, 1.0), step: float = 0.05,
                 margin: float = 0.1, max_size: float = 8.0, max_range: float = 25.0) -> "CaptureVolume":
        """The floor region over which a standing person is seen by ``min_views`` cameras.

        How: rays through a 17 x 17 grid of pixels of each camera are intersected with the
        floor plane ``z = floor_z`` (hits within ``max_range`` metres) to bound where the
        cameras see the floor.  That window is sampled every ``step`` metres (coarser if
        the window is large: at most 300 x 300 samples), and a floor point ``(x, y)`` is
        kept when the points above it at ``z = floor_z + f * height`` for each fraction
        ``f`` in ``levels`` (default floor, mid-height and top) each project inside the
        image, in front of the camera, in at least ``min_views`` cameras.  (The floor
        alone is not enough: a floor point in front of a camera is seen by the cameras
        opposite, but a person standing there is not.)  The box is the kept points'
        bounding box grown by ``margin`` metres, from ``floor_z`` to ``floor_z + height``.
        A side longer than ``max_size`` metres is clipped to ``max_size`` around the
        centroid of the best-seen points (tens of metres would make every frame slow).

        ``min_views`` defaults to three quarters of the rig (at least 2): with half of a
        ring of 8, the box would reach the cameras' feet.

        Raises :class:`HullError` when no point is seen by enough cameras.
        """
        cams = list(rig)
        if min_views is None:
            min_views = min(len(cams), max(2, math.ceil(0.75 * len(cams))))
        mv = int(min_views)
        if not 1 <= mv <= len(cams):
            raise HullError(f"capture volume: min_views must be in 1..{len(cams)}, got {min_views}")
        hits = []
        g = np.linspace(0.0, 1.0, 17)
        for cam in cams:
            w, h = cam.size
            uu, vv = np.meshgrid(g * (w - 1), g * (h - 1))
            o, d = cam.rays(np.stack([uu.ravel(), vv.ravel()], axis=1))
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (floor_z - o[2]) / d[:, 2]
            ok = np.isfinite(t) & (t > 0) & (t <= max_range)
            hits.append(o[:2] + t[ok, None] * d[ok, :2])
        hits = np.concatenate(hits, axis=0)
        if hits.shape[0] == 0:
            raise HullError(f"capture volume: no camera sees the floor z = {floor_z} m within {max_range} m; "
                            "check that the calibration's up axis is +Z and the floor height, "
                            "or give the volume explicitly")
        wlo, whi = hits.min(axis=0), hits.max(axis=0)
        st = max(step, float(np.max(whi - wlo)) / 300.0)
        xs = np.arange(wlo[0], whi[0] + st / 2, st)
        ys = np.arange(wlo[1], whi[1] + st / 2, st)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        worst = np.full(X.size, len(cams), dtype=np.int32)
        for f in levels:
            P = np.stack([X.ravel(), Y.ravel(), np.full(X.size, floor_z + f * height)], axis=1)
            views = np.zeros(P.shape[0], dtype=np.int32)
            for cam in cams:
                views += (cam.depth(P) > NEAR_M) & cam.in_image(cam.project(P))
            worst = np.minimum(worst, views)
        keep = worst >= mv
        if not np.any(keep):
            raise HullError(f"capture volume: no place on the floor z = {floor_z} m is seen by {mv} or more "
                            f"cameras from the floor up to {height} m (best: {int(worst.max())}); lower "
                            "min_views or height, or give the volume explicitly")
        XY = np.stack([X.ravel(), Y.ravel()], axis=1)
        K = XY[keep]
        lo_xy, hi_xy = K.min(axis=0) - margin, K.max(axis=0) + margin
        best = XY[worst == worst.max()].mean(axis=0)
        for a in range(2):
            if hi_xy[a] - lo_xy[a] > max_size:
                c = float(np.clip(best[a], lo_xy[a] + max_size / 2, hi_xy[a] - max_size / 2))
                lo_xy[a], hi_xy[a] = c - max_size / 2, c + max_size / 2
        return cls(np.array([lo_xy[0], lo_xy[1], floor_z]), np.array([hi_xy[0], hi_xy[1], floor_z + height]))

    @classmethod
    def from_config(cls, rig: Rig, config: "HullConfig") -> "CaptureVolume":
        """``config.volume_m`` when given, else :meth:`from_rig` with its floor and height."""
        if config.volume_m:
            return cls(config.volume_m[:3], config.volume_m[3:])
        return cls.from_rig(rig, config.floor_z_m, config.height_m)

    def grid(self, voxel_size: float) -> tuple[np.ndarray, tuple[int, int, int]]:
        """(origin (3,), grid_shape): cell (0, 0, 0)'s centre and the cell counts.

        The grid starts at ``lo``; it covers the box and overshoots ``hi`` by less than one
        voxel where the size is not a multiple of ``voxel_size``.
        """
        s = float(voxel_size)
        if not (s > 0 and np.isfinite(s)):
            raise HullError(f"voxel size must be a positive number of metres, got {voxel_size!r}")
        shape = tuple(int(max(1, math.ceil(v / s - 1e-6))) for v in self.size)
        return self.lo + 0.5 * s, shape

    def __repr__(self) -> str:
        return f"CaptureVolume(lo={np.round(self.lo, 3).tolist()}, hi={np.round(self.hi, 3).tolist()} m)"


# ----------------------------------------------------------------------- masks
class TooManyMissingViews(SilhouetteError):
    """More cameras' masks are degenerate (empty, nearly full) than ``k_missing`` allows."""

    def __init__(self, message: str, missing=(), reasons=()):
        super().__init__(message)
        self.missing = tuple(missing)
        self.reasons = tuple(reasons)


def _prepare_masks(rig: Rig, masks, k_missing: int, max_fill: float):
    """Validate a frame's masks -> (list of C-contiguous uint8 (H, W) or None, missing, reasons).

    ``None`` marks a degenerate camera (empty or nearly all foreground), which is then a
    missing view; raises :class:`SilhouetteError` when there are more than ``k_missing``.
    """
    import cv2

    if isinstance(masks, Mapping):
        absent = [n for n in rig.names if n not in masks]
        if absent:
            raise SilhouetteError(f"no silhouette mask for camera(s) {', '.join(absent)}; "
                                  "give one mask per camera of the rig")
        masks = [masks[n] for n in rig.names]
    elif isinstance(masks, np.ndarray) and masks.ndim == 3:
        masks = list(masks)
    if len(masks) != len(rig):
        raise SilhouetteError(f"{len(masks)} silhouette masks for a rig of {len(rig)} cameras "
                              f"({', '.join(rig.names)}); give one mask per camera, in rig order")
    out, missing, reasons = [], [], []
    for cam, m in zip(rig, masks):
        m = np.asarray(m)
        w, h = cam.size
        if m.shape != (h, w):
            raise SilhouetteError(f"camera '{cam.name}': silhouette mask has shape {m.shape}; expected "
                                  f"({h}, {w}) (height, width) from the calibration; resize the mask or fix "
                                  "the camera's size in the calibration")
        if m.dtype == np.bool_:
            m = m.view(np.uint8)          # 0/1 already
            if not m.flags.c_contiguous:
                m = np.ascontiguousarray(m)
        elif m.dtype == np.uint8:
            # any nonzero value is foreground; the carver wants 0/1
            m = cv2.threshold(np.ascontiguousarray(m), 0, 1, cv2.THRESH_BINARY)[1]
        elif np.issubdtype(m.dtype, np.integer) or np.issubdtype(m.dtype, np.floating):
            m = (m != 0).view(np.uint8)
        else:
            raise SilhouetteError(f"camera '{cam.name}': silhouette mask has dtype {m.dtype}; expected bool or uint8")
        n = cv2.countNonZero(m)
        if n == 0:
            out.append(None)
            missing.append(cam.name)
            reasons.append(f"camera '{cam.name}': empty silhouette mask")
        elif n > max_fill * m.size:
            out.append(None)
            missing.append(cam.name)
            reasons.append(f"camera '{cam.name}': silhouette covers {100.0 * n / m.size:.1f}% of the image "
                           f"(more than max_fill = {100.0 * max_fill:.3g}%)")
        else:
            out.append(m)
    if len(missing) > k_missing:
        if len(missing) == len(rig) and all("empty" in r for r in reasons):
            raise TooManyMissingViews("every silhouette mask is empty: nobody is in view, or background "
                                      "subtraction failed for this frame", missing, reasons)
        raise TooManyMissingViews("; ".join(reasons) + f". {len(missing)} degenerate mask(s) but k_missing = "
                                  f"{k_missing}: fix the silhouettes (background plate, thresholds) or allow "
                                  "more missing views with k_missing", missing, reasons)
    return out, tuple(missing), tuple(reasons)


def _check_settings(rig: Rig, min_views, k_missing: int, outside: str, tolerance_px: float):
    n = len(rig)
    if 0 <= int(k_missing) < n:
        _check_cameras(rig, int(k_missing))
    mv = default_min_views(n) if min_views is None else int(min_views)
    if not 1 <= mv <= n:
        raise HullError(f"min_views must be in 1..{n} (the rig has {n} cameras), got {min_views}")
    k = int(k_missing)
    if not 0 <= k < n:
        raise HullError(f"k_missing must be in 0..{n - 1} (the rig has {n} cameras), got {k_missing}")
    if outside not in ("ignore", "carve"):
        raise HullError(f"outside must be 'ignore' or 'carve', got {outside!r}")
    t = float(tolerance_px)
    if not (t >= 0 and float(2 * t).is_integer() and t <= 8):
        raise HullError(f"tolerance_px must be a multiple of 0.5 pixel in 0..8, got {tolerance_px}")
    n = int(2 * t + 1)
    small = [c.name for c in rig if c.width < n or c.height < n]
    if small:
        raise HullError(f"tolerance_px = {t} needs images of at least {n} x {n} pixels ({', '.join(small)})")
    return mv, k, outside, t


def too_big_reason(n_voxels: int, max_voxels: int, voxel_size: float) -> str:
    """The rejection reason of a frame whose hull has more than ``max_voxels`` voxels."""
    return (f"visual hull over [visual_hull] max_voxels: {n_voxels} voxels of {voxel_size * 100:.3g} cm "
            f"(limit {max_voxels}, about {4 * n_voxels / 1000:.0f} MB for the bottom-up stage); a phantom "
            "volume: check the calibration, the silhouettes (a mask all foreground) and the number of "
            "cameras, or raise [visual_hull] max_voxels")


def _empty_error(rig: Rig, missing) -> HullError:
    note = f" (cameras without a usable mask: {', '.join(missing)})" if missing else ""
    return HullError("the visual hull is empty: no voxel of the capture volume is inside the silhouettes "
                     f"of all cameras{note}. The subject may be outside the capture volume, the calibration "
                     "may not match the videos, or the masks are wrong; check the overlays, enlarge the "
                     "volume or raise k_missing (pass allow_empty=True to accept empty frames)")


# --------------------------------------------------------------------- result
@dataclass(frozen=True)
class HullFrame:
    """One carved frame with its report.

    Attributes
    ----------
    voxels : Voxels
        The visual hull.
    missing : tuple of str
        Cameras whose mask was degenerate (empty or nearly full) and did not vote.
    reasons : tuple of str
        One line per missing camera saying why.
    tested : tuple of int
        Candidates tested per level, coarsest first (for profiling).
    rejected : str
        Why the frame's hull was dropped (it had more than ``max_voxels`` voxels; the
        voxels are then empty), else "".
    """

    voxels: Voxels
    missing: tuple[str, ...] = ()
    reasons: tuple[str, ...] = ()
    tested: tuple[int, ...] = ()
    rejected: str = ""


# --------------------------------------------------------------------- carver
class HullCarver:
    """Coarse-to-fine visual-hull carving with look-up tables built once per rig.

    Parameters
    ----------
    rig : Rig
        The calibrated cameras; masks are given in this order (or by name).
    volume : CaptureVolume
        The box to carve.
    voxel_size : float
        Voxel edge, metres.
    min_views : int, optional
        A voxel must be seen (in the image, in front) by at least this many cameras; the
        others are removed once.  Default :func:`default_min_views`.
    k_missing : int
        A voxel survives when at most ``k_missing`` cameras that see it put it outside
        their silhouette (cameras with a degenerate mask use up this budget first).
    outside : {'ignore', 'carve'}
        Cameras that do not see a voxel: no vote, or a vote against it.
    tolerance_px : float
        Inside rule, a multiple of 0.5 pixel (see the module docstring): 0.5 (default)
        tests the 2 x 2 pixels around the projected voxel centre and keeps every voxel
        whose centre is inside the body; 0 is the plain centre-pixel test; 1 the 3 x 3
        pixels around the centre's pixel.
    levels : int, optional
        Levels of the hierarchy including the finest (1 = one dense level).  Default: the
        coarsest cells are about 16 cm.
    max_fill : float
        Masks with more foreground than this fraction of the image are degenerate.
    max_table_mb : float
        Refuse (:class:`HullError`) a grid whose look-up tables need more MiB than this
        while they are built (:func:`table_nbytes`).
    max_voxels : int
        A frame's hull of more voxels is rejected (see :meth:`carve_frame`).

    Attributes
    ----------
    origin : (3,) array
        Centre of voxel (0, 0, 0), metres (``volume.lo + voxel_size / 2``).
    grid_shape : (int, int, int)
        Voxels along x, y, z (the grid may overshoot ``volume.hi`` by < 1 voxel).
    levels : int
        Levels of the hierarchy in use.
    n_alive : int
        Voxels seen by at least ``min_views`` cameras (the only ones that can survive).
    build_seconds : float
        Time the look-up tables took to build.

    Notes
    -----
    Building the tables projects every voxel into every camera once: about 1.5 s at 2 cm
    and 15 s at 1 cm for 8 cameras and a 2.4 x 2.4 x 2.2 m volume (:attr:`build_seconds`).
    Memory: ``4 * C`` bytes per voxel plus ``16 * C`` per cell of the coarse levels, the
    grid padded to whole coarsest cells (:attr:`nbytes`: 89 MB at 2 cm, 630 MB at 1 cm
    for that volume).  Voxels seen by fewer than ``min_views`` cameras are dropped here.
    A carver holds per-frame scratch buffers: use one carver per thread.

    The table for camera ``c`` holds, per voxel, a flat index into the frame's dilated
    masks (all cameras concatenated, each followed by a "pass" and a "fail" sentinel:
    unseen voxels and the ``outside`` policy are baked in as one of these), and per
    coarse cell the four corners of its box in the concatenated integral images.
    Voxel ids are hierarchical -- ``id = parent_id * 8 + child`` -- so the children of a
    surviving cell are eight consecutive ids and every reduction is a reshape.
    """

    def __init__(self, rig: Rig, volume: CaptureVolume, voxel_size: float, *,
                 min_views: int | None = None, k_missing: int = 0, outside: str = "ignore",
                 tolerance_px: float = 0.5, levels: int | None = None, max_fill: float = 0.98,
                 max_table_mb: float = DEFAULT_MAX_TABLE_MB, max_voxels: int = DEFAULT_MAX_VOXELS):
        import cv2

        t0 = time.perf_counter()
        self.rig = rig
        self.volume = volume
        self.min_views, self.k_missing, self.outside, self.tolerance_px = _check_settings(
            rig, min_views, k_missing, outside, tolerance_px)
        self.max_fill = float(max_fill)
        self.max_voxels = int(max_voxels)
        self.origin, self.grid_shape = volume.grid(voxel_size)
        self.origin.setflags(write=False)
        self.voxel_size = float(voxel_size)
        if levels is None:
            levels = 1 + max(0, int(round(math.log2(AUTO_COARSE_CELL_M / self.voxel_size))))
        levels = int(levels)
        if not 1 <= levels <= 8:
            raise HullError(f"levels must be in 1..8, got {levels}")
        self.levels = levels
        L = self._L = levels - 1
        self._coarse_shape = tuple(-(-s // (1 << L)) for s in self.grid_shape)
        n0 = int(np.prod(self._coarse_shape))
        self._n_pad = n0 * 8 ** L
        _check_tables(len(rig), volume, self.voxel_size, levels, float(max_table_mb))
        self._coarse_ijk = np.indices(self._coarse_shape, dtype=np.int32).reshape(3, -1).T.copy()
        self._morton_ijk = _morton_table(L)

        cams = list(rig)
        C = len(cams)
        # per-frame buffers: camera c's integral image is integ[ioff[c] : ioff[c] + S_c] (row
        # length W+1) followed by two sentinels (pass, fail); its dilated mask is
        # fmask[moff[c] : moff[c] + H*W] followed by the same two sentinels.
        isz = [(c.height + 1) * (c.width + 1) for c in cams]
        msz = [c.height * c.width for c in cams]
        self._ioff = np.concatenate([[0], np.cumsum([s + 2 for s in isz])]).astype(np.int64)
        self._moff = np.concatenate([[0], np.cumsum([s + 2 for s in msz])]).astype(np.int64)
        if self._ioff[-1] >= 2 ** 31:
            raise HullError("the rig's images are too large for 32-bit look-up tables")
        self._integ = np.zeros(int(self._ioff[-1]), dtype=np.int32)
        self._fmask = np.zeros(int(self._moff[-1]), dtype=np.uint8)
        self._integ_views = [self._integ[o:o + s].reshape(c.height + 1, c.width + 1)
                             for o, s, c in zip(self._ioff[:-1], isz, cams)]
        self._fmask_views = [self._fmask[o:o + s].reshape(c.height, c.width)
                             for o, s, c in zip(self._moff[:-1], msz, cams)]
        self._isent = [int(o + s) for o, s in zip(self._ioff[:-1], isz)]   # pass; fail = +1
        self._msent = [int(o + s) for o, s in zip(self._moff[:-1], msz)]
        self._win = n_win = int(2 * self.tolerance_px + 1)      # window edge, pixels
        self._kernel = np.ones((n_win, n_win), dtype=np.uint8)
        self._cv2 = cv2

        # 1. fine table: local flat pixel index, -1 unseen, -2 padding
        local = np.empty((C, self._n_pad), dtype=np.int32)
        chunk = 1 << 18
        for start in range(0, self._n_pad, chunk):
            ids = np.arange(start, min(start + chunk, self._n_pad), dtype=np.int64)
            ijk = self._decode(ids)
            real = np.all(ijk < np.asarray(self.grid_shape, dtype=np.int32), axis=1)
            P = self.origin + ijk * self.voxel_size
            for c, cam in enumerate(cams):
                local[c, start:start + ids.size] = _pixel_index(cam, P, real, self.tolerance_px)
        nseen = np.zeros(self._n_pad, dtype=np.int32)
        for c in range(C):
            nseen += local[c] >= 0
        alive = nseen >= self.min_views
        self.n_alive = int(np.count_nonzero(alive))
        del nseen

        # 2. coarse tables: per level, per camera, the (a, b, c, d) corners of the box of
        #    the pixels of the cell's alive voxels seen by that camera
        nalive_levels = []
        cnt = alive.astype(np.int32)
        for _ in range(L):
            cnt = cnt.reshape(-1, 8).sum(axis=1, dtype=np.int32)
            nalive_levels.append(cnt)
        nalive_levels = nalive_levels[::-1]          # index l = level l (0 coarsest)
        self._root = np.flatnonzero(nalive_levels[0] > 0) if L else np.flatnonzero(alive)
        self._box = [np.empty((C, nalive_levels[l].size, 4), dtype=np.int32) for l in range(L)]
        BIG = np.int32(2 ** 30)
        nw1 = n_win - 1
        for c, cam in enumerate(cams):
            w, h = cam.size
            lc = local[c]
            valid = alive & (lc >= 0)
            u = np.where(valid, lc % w, BIG).astype(np.int32)
            v = np.where(valid, lc // w, BIG).astype(np.int32)
            umin, vmin = u, v
            umax = np.where(valid, u, -1).astype(np.int32)
            vmax = np.where(valid, v, -1).astype(np.int32)
            ns = valid.astype(np.int32)
            off, sent = int(self._ioff[c]), self._isent[c]
            for l in range(L - 1, -1, -1):
                umin = umin.reshape(-1, 8).min(axis=1)
                vmin = vmin.reshape(-1, 8).min(axis=1)
                umax = umax.reshape(-1, 8).max(axis=1)
                vmax = vmax.reshape(-1, 8).max(axis=1)
                ns = ns.reshape(-1, 8).sum(axis=1, dtype=np.int32)
                na = nalive_levels[l]
                # windows start in [0, W - n]: the box of all windows ends at max + n - 1
                u0 = np.minimum(umin, w - 1)
                u1 = np.minimum(umax + nw1, w - 1) + 1
                v0 = np.minimum(vmin, h - 1)
                v1 = np.minimum(vmax + nw1, h - 1) + 1
                box = self._box[l][c]
                box[:, 0] = off + v0 * (w + 1) + u0
                box[:, 1] = off + v0 * (w + 1) + u1
                box[:, 2] = off + v1 * (w + 1) + u0
                box[:, 3] = off + v1 * (w + 1) + u1
                if self.outside == "ignore":
                    no_vote = (ns < na)                 # some alive voxel unseen: no vote
                    box[no_vote] = (off, off, off, sent)
                else:
                    box[ns == 0] = (off, off, off, sent + 1)
                box[na == 0] = (off, off, off, sent + 1)
            del u, v, umin, vmin, umax, vmax, ns, valid

        # 3. fine table -> global indices into the concatenated dilated masks
        for c in range(C):
            lc = local[c]
            ps = self._msent[c]
            unseen = ps if self.outside == "ignore" else ps + 1
            g = np.where(lc >= 0, lc + int(self._moff[c]), unseen)
            g[~alive] = ps + 1
            local[c] = g
        self._fine = local
        self.build_seconds = time.perf_counter() - t0

    @classmethod
    def from_config(cls, rig: Rig, config: "HullConfig | None" = None) -> "HullCarver":
        """A carver for the ``[visual_hull]`` settings; the capture volume is
        ``config.volume_m`` or, when that is empty, :meth:`CaptureVolume.from_rig`."""
        cfg = HullConfig() if config is None else config
        vol = CaptureVolume.from_config(rig, cfg)
        k = cfg.resolved_k_missing(len(rig))
        _check_cameras(rig, k)
        return cls(rig, vol, cfg.voxel_size_m, min_views=cfg.min_views or None, k_missing=k,
                   outside=cfg.outside, tolerance_px=cfg.tolerance_px, levels=cfg.levels or None,
                   max_fill=cfg.max_fill, max_table_mb=cfg.max_table_mb, max_voxels=cfg.max_voxels)

    # --------------------------------------------------------------- helpers
    def _decode(self, ids: np.ndarray) -> np.ndarray:
        """Hierarchical voxel ids (n,) -> grid indices (n, 3) int32."""
        L = self._L
        if L == 0:
            return self._coarse_ijk.take(ids, axis=0)
        ijk = self._coarse_ijk.take(ids >> (3 * L), axis=0) << L
        ijk += self._morton_ijk.take(ids & ((1 << (3 * L)) - 1), axis=0)
        return ijk

    @property
    def nbytes(self) -> int:
        """Bytes held by the look-up tables and frame buffers."""
        return int(self._fine.nbytes + sum(b.nbytes for b in self._box) + self._integ.nbytes
                   + self._fmask.nbytes)

    def pixel_lut(self, camera) -> np.ndarray:
        """One camera's look-up table in grid layout, (X, Y, Z) int32.

        Each voxel's flat pixel index ``v * W + u``: the top-left pixel of its inside-test
        window (for ``tolerance_px=0``, the pixel containing the projected centre); -1
        where the camera does not see the voxel, or the voxel is not seen by
        ``min_views`` cameras.  ``camera`` is an index, a name or a :class:`Camera`.
        """
        c = camera if isinstance(camera, int) else self.rig.names.index(
            camera.name if isinstance(camera, Camera) else camera)
        g = self._fine[c].astype(np.int64) - int(self._moff[c])
        g[(g < 0) | (g >= self.rig[c].width * self.rig[c].height)] = -1
        ijk = self._decode(np.arange(self._n_pad, dtype=np.int64))
        real = np.all(ijk < np.asarray(self.grid_shape), axis=1)
        out = np.full(self.grid_shape, -1, dtype=np.int32)
        out[tuple(ijk[real].T)] = g[real]
        return out

    # ----------------------------------------------------------------- frames
    def _load(self, mlist) -> list[int]:
        """Fill the frame buffers; returns the indices of the cameras that vote."""
        cv2 = self._cv2
        active = []
        for c, m in enumerate(mlist):
            iv, fv = self._integ_views[c], self._fmask_views[c]
            ps, ms = self._isent[c], self._msent[c]
            if m is None:   # missing view: everything passes in this camera
                cv2.integral(np.ones(fv.shape, np.uint8), sum=iv)
                self._integ[ps:ps + 2] = 1
                self._fmask[int(self._moff[c]):ms + 2] = 1
                continue
            active.append(c)
            cv2.integral(m, sum=iv)
            self._integ[ps], self._integ[ps + 1] = 1, 0
            if self._win > 1:   # fv[v, u] = any foreground in m[v:v+n, u:u+n]
                cv2.dilate(m, self._kernel, dst=fv, anchor=(0, 0))
            else:
                fv[...] = m
            self._fmask[ms], self._fmask[ms + 1] = 1, 0
        return active

    def carve_frame(self, masks, *, allow_empty: bool = False) -> HullFrame:
        """Carve one frame -> :class:`HullFrame` (voxels plus the missing-view report).

        Parameters
        ----------
        masks : sequence of (H, W) bool or uint8 arrays, (C, H, W) array, or {name: mask}
            One silhouette per camera (nonzero = foreground), at the camera's image size.
        allow_empty : bool
            Return an empty hull instead of raising :class:`HullError`, also when more
            masks are degenerate than ``k_missing`` allows (``missing`` and ``reasons``
            then say which and why), or when the hull has more than ``max_voxels``
            voxels (``rejected`` says so): a per-frame pipeline marks the frame and goes on.
        """
        try:
            mlist, missing, reasons = _prepare_masks(self.rig, masks, self.k_missing, self.max_fill)
        except TooManyMissingViews as exc:
            if not allow_empty:
                raise
            empty = Voxels._unchecked(self.origin, self.voxel_size, np.zeros((0, 3), np.int32), self.grid_shape)
            return HullFrame(empty, exc.missing, exc.reasons, ())
        active = self._load(mlist)
        k = self.k_missing - len(missing)
        cams = active
        cand = self._root
        tested = []
        for l in range(self._L):
            tested.append(int(cand.size))
            cand = self._test_boxes(self._box[l], cand, cams, k)
            if cand.size == 0:
                break
            cand = (cand[:, None] * 8 + _AR8).ravel()
        if cand.size:
            tested.append(int(cand.size))
            cand = self._test_fine(cand, cams, k)
        if cand.size > self.max_voxels:
            msg = too_big_reason(int(cand.size), self.max_voxels, self.voxel_size)
            if not allow_empty:
                raise HullError(msg)
            empty = Voxels._unchecked(self.origin, self.voxel_size, np.zeros((0, 3), np.int32), self.grid_shape)
            return HullFrame(empty, missing, reasons, tuple(tested), msg)
        ijk = self._decode(cand)
        vox = Voxels._unchecked(self.origin, self.voxel_size, ijk, self.grid_shape)
        if vox.count == 0 and not allow_empty:
            raise _empty_error(self.rig, missing)
        return HullFrame(vox, missing, reasons, tuple(tested))

    def carve(self, masks, *, allow_empty: bool = False) -> Voxels:
        """Carve one frame's masks -> the visual hull :class:`Voxels` (see :meth:`carve_frame`)."""
        return self.carve_frame(masks, allow_empty=allow_empty).voxels

    def _test_boxes(self, B: np.ndarray, cand: np.ndarray, cams, k: int) -> np.ndarray:
        """Keep the cells whose pixel box holds foreground in all but ``k`` voting cameras.

        Box sum = I[d] - I[b] - I[c] + I[a] > 0, i.e. a + d > b + c (integral image I).
        Cameras go one after another; dead candidates are dropped after each.
        """
        integ = self._integ
        if k == 0:
            for c in cams:
                val = integ.take(B[c].take(cand, axis=0))
                cand = cand[(val[:, 0] + val[:, 3]) > (val[:, 1] + val[:, 2])]
                if cand.size == 0:
                    break
            return cand
        fails = np.zeros(cand.size, dtype=np.int16)
        for c in cams:
            val = integ.take(B[c].take(cand, axis=0))
            fails += (val[:, 0] + val[:, 3]) <= (val[:, 1] + val[:, 2])
            keep = fails <= k
            cand, fails = cand[keep], fails[keep]
            if cand.size == 0:
                break
        return cand

    def _test_fine(self, cand: np.ndarray, cams, k: int) -> np.ndarray:
        """Keep the voxels inside the (dilated) silhouette in all but ``k`` voting cameras."""
        fm = self._fmask
        F = self._fine
        if k == 0:
            for c in cams:
                cand = cand[fm.take(F[c].take(cand)).view(np.bool_)]
                if cand.size == 0:
                    break
            return cand
        fails = np.zeros(cand.size, dtype=np.int16)
        for c in cams:
            fails += fm.take(F[c].take(cand)) == 0
            keep = fails <= k
            cand, fails = cand[keep], fails[keep]
            if cand.size == 0:
                break
        return cand

    def __repr__(self) -> str:
        return (f"HullCarver({len(self.rig)} cameras, {'x'.join(map(str, self.grid_shape))} voxels of "
                f"{self.voxel_size * 100:.3g} cm, {self.levels} levels, {self.nbytes / 2 ** 20:.0f} MB)")


_AR8 = np.arange(8, dtype=np.int64)


def _morton_table(L: int) -> np.ndarray:
    """(8**L, 3) int32: offset (i, j, k) within a coarse cell of each child-code sequence."""
    m = np.arange(8 ** L, dtype=np.int64)
    out = np.zeros((m.size, 3), dtype=np.int32)
    for b in range(L):
        code = (m >> (3 * b)) & 7
        out[:, 0] |= (((code >> 2) & 1) << b).astype(np.int32)
        out[:, 1] |= (((code >> 1) & 1) << b).astype(np.int32)
        out[:, 2] |= ((code & 1) << b).astype(np.int32)
    return out


def _pixel_index(cam: Camera, P: np.ndarray, real: np.ndarray | None = None,
                 tolerance_px: float = 0.0) -> np.ndarray:
    """Flat index ``v * W + u`` (int32) of each point's inside-test window, -1 where the
    camera does not see the point (behind it, or its pixel outside the image), -2 where
    ``real`` is False.

    The window is the ``n x n`` pixels (``n = 2 t + 1``) whose centres lie within
    Chebyshev distance ``t + 1/2`` of the projected point; its top-left pixel is
    ``floor(p + 1/2 - t)``, moved inward (never outward) at the image border.  ``t = 0``
    gives the pixel containing the point.
    """
    w, h = cam.size
    n = int(2 * tolerance_px + 1)
    uv = cam.project(P)
    with np.errstate(invalid="ignore", over="ignore"):
        u = uv[:, 0] + 0.5
        v = uv[:, 1] + 0.5
        seen = cam.depth(P) > NEAR_M
        seen &= (u >= 0) & (u < w) & (v >= 0) & (v < h)   # floor(p + 1/2) inside the image
        if tolerance_px:
            u = np.clip(np.floor(u - tolerance_px), 0, w - n)
            v = np.clip(np.floor(v - tolerance_px), 0, h - n)
        else:
            u, v = np.floor(u), np.floor(v)
    flat = np.where(seen, v * w + u, -1.0)
    if real is not None:
        flat[~real] = -2.0
    return flat.astype(np.int32)


# ------------------------------------------------------------------ reference
def _window_any_reference(m: np.ndarray, n: int) -> np.ndarray:
    """out[v, u] = any(m[v:v+n, u:u+n] != 0), plain NumPy (OR of shifted copies)."""
    fg = m != 0
    h, w = fg.shape
    pad = np.zeros((h + n - 1, w + n - 1), dtype=bool)
    pad[:h, :w] = fg
    out = np.zeros_like(fg)
    for dv in range(n):
        for du in range(n):
            out |= pad[dv:dv + h, du:du + w]
    return out


def carve_reference(rig: Rig, volume: CaptureVolume, voxel_size: float, masks, *,
                    min_views: int | None = None, k_missing: int = 0, outside: str = "ignore",
                    tolerance_px: float = 0.5, max_fill: float = 0.98, allow_empty: bool = False) -> Voxels:
    """Plain single-level visual hull: every voxel projected with ``Camera.project``, every frame.

    Same rules and options as :class:`HullCarver` (whose result it equals exactly); kept as
    the readable definition the fast path is tested against, and as the naive baseline of
    the benchmark.  Returns voxels in row-major order.
    """
    mv, k, outside, t = _check_settings(rig, min_views, k_missing, outside, tolerance_px)
    mlist, missing, _ = _prepare_masks(rig, masks, k, max_fill)
    origin, shape = volume.grid(voxel_size)
    ijk = np.indices(shape, dtype=np.int32).reshape(3, -1).T
    P = origin + ijk * float(voxel_size)
    nseen = np.zeros(P.shape[0], dtype=np.int32)
    fails = np.zeros(P.shape[0], dtype=np.int32)
    for cam, m in zip(rig, mlist):
        idx = _pixel_index(cam, P, None, t)
        seen = idx >= 0
        nseen += seen
        if m is None:
            continue
        inside = np.zeros(P.shape[0], dtype=bool)
        inside[seen] = _window_any_reference(m, int(2 * t + 1)).ravel()[idx[seen]]
        fails += (seen & ~inside) if outside == "ignore" else ~inside
    keep = (nseen >= mv) & (fails <= k - len(missing))
    vox = Voxels(origin, float(voxel_size), ijk[keep], shape)
    if vox.count == 0 and not allow_empty:
        raise _empty_error(rig, missing)
    return vox
