"""Calibrating a rig from synchronised footage of a board waved through the volume.

``calibrate(FOOTAGE, board, OUT.toml)`` takes a folder laid out like a take
(``videos/<camera>.mp4`` or ``images/<camera>/000000.png``, no calibration needed) and
gives the Pose2Sim / anipose ``calibration.toml`` the rest of the pipeline reads.  Stages:

1. **Detection** (:func:`detect_footage`): every frame of every camera, the board's inner
   corners (ChArUco: ``cv2.aruco.CharucoDetector``; checkerboard:
   ``cv2.findChessboardCorners`` + ``cornerSubPix``).  OpenCV 4.11's ChArUco corners lie
   up to half a pixel right of and below the pixel-centre convention the project uses, by
   an amount that depends on the square's size on screen (measured on rendered boards
   against their ground truth, see the tests); 0.5 px is taken off and every corner is
   refined again with a window inside the chessboard X (:func:`refine_charuco_corners`).
   A view needs ``min_corners`` non-collinear corners.
2. **Intrinsics** per camera (:func:`calibrate_intrinsics`): ``cv2.calibrateCamera`` on up
   to ``max_intrinsic_views`` views spread over the take; OpenCV distortion k1 k2 p1 p2
   (plus k3 with ``k3=True``).  Then every view's board pose by planar PnP (IPPE); views
   seen more obliquely than ``max_view_angle_deg`` are dropped (their corners are poor).
3. **Initial extrinsics**: the camera graph (edge weight = frames in which both cameras see
   the board) must be connected, else the error names the separate groups.  A maximum
   spanning tree from the best-linked camera chains robustly averaged relative poses
   (chordal rotation mean and median translation over the shared frames, 5-degree
   outliers dropped).
4. **Bundle adjustment** (:func:`~.bundle_adjustment.bundle_adjust`): every view (a frame one
   camera saw pins that camera's lens, as in its own ``calibrateCamera``; frames two or
   more cameras saw link them); parameters: each camera's rvec, tvec (the best-linked
   camera is the gauge, fixed), optionally its intrinsics (fx fy cx cy + distortion), and
   each frame's board pose.  Sparse Levenberg-Marquardt with the frames eliminated
   (Schur complement, exact reduced solve), ``soft_l1`` loss whose scale is twice the
   first pass's median residual, 0.25-1 px; observations off by more than max(3 px,
   4 x median) are dropped and it runs again.  Optionally (``principal_sd``) a Gaussian
   prior holds the principal point near the image centre.  The covariance of the
   solution at the measured corner noise gives each camera's focal-length and centre
   standard deviations, and a camera whose corners cover less than ``min_coverage`` of
   its image (convex hull) gets a warning: its distortion is poorly determined.
5. **World frame**: ``floor_frame=N`` (a frame in which the board lies on the floor,
   printed side up): origin at inner corner ``origin_corner``, X along the board's x,
   Y = -board y, Z up, metres (the board's own scale).  ``floor_frame=[N1, N2, ...]``: the
   board laid at several places on the floor; Z is the normal of the plane fitted through
   all their adjusted corners (:func:`floor_plane`), the origin and X the first one's
   projected into it (one board's tilt, seen at grazing angles, is its weakest figure).
   Else ``world_from_camera=NAME``: that camera's frame (OpenCV axes), the first camera by
   default.
6. **Writing**: :func:`~.calibration.write_toml`, and a report folder: ``summary.json`` /
   ``summary.txt`` (reprojection error per camera: median, 95th percentile, RMS, in
   pixels; coverage, uncertainty, warnings), ``rig.png`` (the rig from above and from the
   side with the board poses), ``coverage.png`` (where in each image corners were seen) and
   ``detections/`` (a few frames with detected corners in green and the calibrated
   reprojection in red).

Problems a user can fix raise :class:`~.errors.CalibrateError` (one line, naming the
camera / file): footage that cannot be read or is not in sync (frame counts differ), a
camera that never sees the board, a board file that does not match the printed board,
cameras that share too few views to be linked.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .board import Board, aruco_dictionaries
from .bundle_adjustment import BAProblem as _Problem, bundle_adjust, rodrigues_batch  # noqa: F401 (re-exported)
from ..io.calibration import natural_key, write_toml
from ..io.camera import Camera, Rig
from ..errors import CalibrateError, MocapError

__all__ = ["calibrate", "solve_calibration", "coverage", "open_footage", "detect_footage", "calibrate_intrinsics", "bundle_adjust",
           "Footage", "Detections", "CalibrationResult", "rodrigues_batch"]

MIN_COVERAGE = 0.25  # below this fraction of the image covered by corners, warn (distortion poorly determined)
CHARUCO_OFFSET_PX = 0.5  # OpenCV's ChArUco corners minus the pixel-centre convention (the start of our refinement)
MARGIN_PX = 1.0  # refinement window: this far inside the chessboard X (gradient stencil, blur)
# the robust loss's scale: this many times the first pass's median corner residual, within
# this range (pixels).  Below the corners' own noise the loss weighs good corners down too
# (soft_l1 gives a corner at the median a weight of 1 / sqrt(1 + 1 / 4) = 0.89 at 2 medians,
# 0.65 at the former cap of 1 px with 1 px of corner noise); the outliers are dropped by the
# rounds of rejection.  3 medians weighed the rendered corners' tail (oblique views) too much:
# 648x484 protocol footage 1.55 -> 1.94 mm.
LOSS_SCALE_MEDIANS, LOSS_SCALE_RANGE_PX = 2.0, (0.25, 3.0)


# ---------------------------------------------------------------------- footage
@dataclass(frozen=True)
class Footage:
    """Synchronised board footage: one frame source per camera (names sorted naturally)."""

    path: Path
    names: list
    sources: tuple
    frame_count: int

    @property
    def sizes(self) -> list:
        return [s.size for s in self.sources]


def open_footage(path) -> Footage:
    """Open a folder of board footage (``videos/<camera>.<ext>``, ``images/<camera>/``, or
    video files directly in the folder), headers only; the frame counts must agree."""
    from ..io.take import VIDEO_EXTENSIONS, _probe_images, _probe_video

    root = Path(path)
    if not root.is_dir():
        raise CalibrateError(f"{root}: board footage folder not found (expected a folder with "
                             f"videos/<camera>.mp4 or images/<camera>/000000.png)")
    found: dict = {}
    for folder in (root / "videos", root):
        if folder.is_dir():
            for p in sorted(folder.iterdir()):
                if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS:
                    if p.stem in found:
                        raise CalibrateError(f"{p}: camera '{p.stem}' has several videos; keep one")
                    found[p.stem] = ("video", p)
        if found:
            break
    if not found and (root / "images").is_dir():
        for p in sorted((root / "images").iterdir()):
            if p.is_dir():
                found[p.name] = ("images", p)
    if not found:
        raise CalibrateError(f"{root}: no board footage: expected videos/<camera>.mp4 "
                             f"(.mp4 .avi .mov .mkv) or images/<camera>/000000.png")
    names = sorted(found, key=natural_key)
    if len(names) < 2:
        raise CalibrateError(f"{root}: only camera '{names[0]}' has footage; a rig needs two or more")
    warnings: list = []
    try:
        sources = tuple(_probe_video(found[n][1], warnings) if found[n][0] == "video"
                        else _probe_images(found[n][1]) for n in names)
    except MocapError as exc:
        raise CalibrateError(str(exc)) from None
    counts = {n: s.frame_count for n, s in zip(names, sources)}
    if len(set(counts.values())) > 1:
        listing = ", ".join(f"{k}: {v}" for k, v in counts.items())
        raise CalibrateError(f"{root}: the cameras' footage is not synchronised: frame counts differ "
                             f"({listing}); trim every recording to the same synchronised range")
    return Footage(root, names, sources, int(next(iter(counts.values()))))


# ---------------------------------------------------------------------- detection
@dataclass
class Detections:
    """Board corners found in the footage, one row per (camera, frame, corner).

    ``cam``, ``frame``, ``corner`` : (M,) int; ``uv`` : (M, 2) pixels (pixel-centre
    convention).  ``markers`` : per camera, board markers seen over all frames;
    ``foreign`` : per camera, markers of the dictionary whose ids are not on the board.
    """

    names: list
    sizes: list
    n_frames: int
    cam: np.ndarray
    frame: np.ndarray
    corner: np.ndarray
    uv: np.ndarray
    markers: list = field(default_factory=list)
    foreign: list = field(default_factory=list)
    foreign_ids: set = field(default_factory=set)

    def views(self, c: int) -> dict:
        """``{frame: (corner ids (n,), uv (n, 2))}`` of camera ``c``."""
        sel = np.nonzero(self.cam == c)[0]
        out = {}
        if not sel.size:
            return out
        fr = self.frame[sel]
        cuts = np.nonzero(np.diff(fr))[0] + 1
        for part in np.split(sel, cuts):
            out[int(self.frame[part[0]])] = (self.corner[part], self.uv[part])
        return out


def refine_charuco_corners(gray, board: Board, ids, uv, *, margin_px: float = MARGIN_PX) -> np.ndarray:
    """ChArUco corners ``uv`` (n, 2) refined by ``cv2.cornerSubPix`` with a window that
    stays inside the clean chessboard X around each corner.

    ``CharucoDetector.detectBoard`` (OpenCV 4.11) interpolates the corners from the marker
    corners (which lie on the boundary pixels, half a pixel inside the markers) and its
    own refinement does not take that out fully on small squares: minus the 0.5 px shift
    its corners still lay 0.10 px up and left of the truth on the benchmark's 648x484
    footage, 0.10-0.23 px on squares under 24 px (measured against the rendered ground
    truth, see the tests).  Here each corner is refined again from that start.  The window
    is sized from the board: with ``m = (square_m - marker_m) / 2`` (the margin between a
    square's edge and its marker) and ``J`` the local board -> image Jacobian (from the
    homography of the view's corners), half-width ``sqrt(2) m / ||J^-1||_inf - margin_px``,
    2-10 px: for a board seen square-on, the distance to the nearest marker corner less a
    pixel (OpenCV's own choice is that distance less 2 px), and smaller for a board rolled
    or seen obliquely, whose image-aligned window would otherwise reach into the markers.
    On rendered 648x484 footage (squares of 12-35 px) this takes the bias out (-0.06 ->
    0.00 px) and the median error of views within 45 degrees of face-on from 0.089 to
    0.066 px; on 1920x1080 (squares of 30-100 px), where OpenCV's corners lie only 0.01 px
    off, it keeps their median error face-on (0.028 px) but not at 45-60 degrees (0.045
    against 0.037 px: the smaller window).  ``uv`` in the
    pixel-centre convention, as returned.
    """
    import cv2

    if len(ids) < 4:
        return uv
    obj = board.object_points[ids, :2]
    H, _ = cv2.findHomography(obj, uv)
    if H is None:
        return uv
    q = np.c_[obj, np.ones(len(obj))] @ H.T  # (n, 3)
    # d(u, v)/d(x, y) of u = q0/q2, v = q1/q2
    J = (H[None, :2, :2] * q[:, 2, None, None] - q[:, :2, None] * H[None, 2, None, :2]) / q[:, 2, None, None] ** 2
    Jinv = np.linalg.inv(J)
    m = (board.square_m - board.marker_m) / 2.0
    half = np.clip(np.floor(np.sqrt(2.0) * m / np.abs(Jinv).sum(axis=2).max(axis=1) - margin_px), 2, 10).astype(int)
    out = uv.copy()
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)
    for w in np.unique(half):
        sel = half == w
        out[sel] = cv2.cornerSubPix(gray, uv[sel].astype(np.float32).reshape(-1, 1, 2), (int(w), int(w)),
                                    (-1, -1), crit).reshape(-1, 2)
    return out


class _Detector:
    def __init__(self, board: Board, min_corners: int):
        import cv2

        self.board, self.min_corners = board, min_corners
        if board.type == "charuco":
            p = cv2.aruco.DetectorParameters()
            self.det = cv2.aruco.CharucoDetector(board.cv_board(), cv2.aruco.CharucoParameters(), p)
            self.ids = set(int(i) for i in board.cv_board().getIds().ravel())

    def __call__(self, gray):
        """(corner ids, uv, board markers, foreign marker ids) of one grey frame."""
        import cv2

        b = self.board
        if b.type == "charuco":
            cc, ci, _, mi = self.det.detectBoard(gray)
            mids = [] if mi is None else [int(i) for i in mi.ravel()]
            foreign = [i for i in mids if i not in self.ids]
            if ci is None or len(ci) < self.min_corners:
                return None, None, len(mids) - len(foreign), foreign
            ids = ci.ravel().astype(np.int64)
            if b.cv_board().checkCharucoCornersCollinear(ci):
                return None, None, len(mids) - len(foreign), foreign
            uv = refine_charuco_corners(gray, b, ids, cc.reshape(-1, 2).astype(np.float64) - CHARUCO_OFFSET_PX)
            return ids, uv, len(mids) - len(foreign), foreign
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
        ok, c = cv2.findChessboardCorners(gray, b.inner, flags=flags)
        if not ok:
            return None, None, 0, []
        side = np.linalg.norm(c[1, 0] - c[0, 0])
        w = int(np.clip(0.3 * side, 2, 10))
        c = cv2.cornerSubPix(gray, c, (w, w), (-1, -1),
                             (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3))
        return np.arange(b.n_corners), c.reshape(-1, 2).astype(np.float64), 0, []


def detect_footage(footage: Footage, board: Board, *, step: int = 1, min_corners: int = 6,
                   workers: int = 2, progress: Callable | None = None) -> Detections:
    """Board corners in every ``step``-th frame of every camera (cameras on ``workers``
    threads; OpenCV releases the GIL while decoding and detecting)."""
    from concurrent.futures import ThreadPoolExecutor

    from ..io.take import to_gray

    frames = list(range(0, footage.frame_count, max(1, int(step))))
    done = [0]

    def one(k):
        det = _Detector(board, min_corners)
        reader = footage.sources[k].reader()
        rows, markers, foreign, fids = [], 0, 0, set()
        try:
            for f in frames:
                ids, uv, nm, fr = det(to_gray(reader.read(f)))
                markers += nm
                foreign += len(fr)
                fids.update(fr)
                if ids is not None:
                    rows.append((np.full(len(ids), f), ids, uv))
                done[0] += 1
                if progress is not None and k == 0:
                    progress(done[0], len(frames) * len(footage.names))
        except MocapError as exc:
            raise CalibrateError(str(exc)) from None
        finally:
            reader.close()
        return rows, markers, foreign, fids

    with ThreadPoolExecutor(max(1, workers)) as ex:
        results = list(ex.map(one, range(len(footage.names))))
    cam, fr, co, uv = [], [], [], []
    for k, (rows, _, _, _) in enumerate(results):
        for f, ids, p in rows:
            cam.append(np.full(len(ids), k))
            fr.append(f)
            co.append(ids)
            uv.append(p)
    cat = (lambda a, dt: np.concatenate(a).astype(dt) if a else np.zeros(0, dt))
    return Detections(list(footage.names), footage.sizes, footage.frame_count, cat(cam, np.int64),
                      cat(fr, np.int64), cat(co, np.int64),
                      np.concatenate(uv) if uv else np.zeros((0, 2)),
                      [r[1] for r in results], [r[2] for r in results],
                      set().union(*[r[3] for r in results]))


def _check_detections(det: Detections, footage: Footage, board: Board, where: str) -> None:
    """Turn 'nothing found' into the error that says why (board file, camera, footage)."""
    seen = [int(np.unique(det.frame[det.cam == k]).size) for k in range(len(det.names))]
    if not any(seen):
        if board.type == "checkerboard":
            raise CalibrateError(f"{where}: no camera found the {board.inner[0]}x{board.inner[1]} inner "
                                 f"corners of the checkerboard in any frame; check squares_x / squares_y "
                                 f"(squares, not inner corners) and that the whole board is in view")
        if det.foreign_ids and not sum(det.markers):
            ids = sorted(det.foreign_ids)
            raise CalibrateError(f"{where}: the footage shows {board.dictionary} markers with ids "
                                 f"{ids[0]}..{ids[-1]} but the board file's {board.squares_x}x{board.squares_y} "
                                 f"board has ids 0..{board.squares_x * board.squares_y // 2 - 1}: the board file "
                                 f"does not match the printed board (squares_x, squares_y)")
        if sum(det.markers):
            raise CalibrateError(f"{where}: markers of the board were found but no chessboard corners "
                                 f"between them: the board file does not match the printed board (check "
                                 f"squares_x / squares_y and legacy = true for boards from OpenCV < 4.6)")
        other = _sniff_dictionary(footage, board)
        hint = (f"the footage shows markers of {other}: set dictionary = \"{other}\" in the board file"
                if other else "is the board in view, lit, sharp, and its file right?")
        raise CalibrateError(f"{where}: no marker of {board.dictionary} found in any frame of any "
                             f"camera; {hint}")
    for k, n in enumerate(seen):
        if n == 0:
            src = footage.sources[k].path
            raise CalibrateError(f"camera '{det.names[k]}' ({src}) never sees the board "
                                 f"(no frame with enough corners); film the board "
                                 f"where this camera sees it too, or leave its footage out")


def _sniff_dictionary(footage: Footage, board: Board) -> str | None:
    """The first predefined dictionary whose markers show in a few frames, if any."""
    import cv2

    from ..io.take import to_gray

    names = sorted((n for n in aruco_dictionaries() if n != board.dictionary and "APRILTAG" not in n),
                   key=natural_key)  # the smallest dictionary of a family first (they nest)
    frames = np.linspace(0, footage.frame_count - 1, min(5, footage.frame_count)).astype(int)
    for src in footage.sources[:2]:
        r = src.reader()
        try:
            imgs = [to_gray(r.read(int(f))) for f in frames]
        finally:
            r.close()
        for n in names:
            d = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, n)))
            if any(d.detectMarkers(im)[1] is not None and len(d.detectMarkers(im)[1]) >= 2 for im in imgs):
                return n
    return None


# ---------------------------------------------------------------------- rotations
def _rvec(R) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.asarray(R, np.float64))[0].ravel()


def _angle_deg(Ra, Rb) -> float:
    c = (np.trace(np.asarray(Ra).T @ Rb) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


# ---------------------------------------------------------------------- intrinsics
def calibrate_intrinsics(board: Board, views: dict, size, *, k3: bool = False, tangential: bool = True,
                         max_views: int = 50) -> tuple[np.ndarray, np.ndarray, float, list]:
    """``cv2.calibrateCamera`` on up to ``max_views`` of ``views`` ({frame: (ids, uv)}),
    spread evenly over the take.  Returns ``(K (3, 3), dist (4 or 5,), rms px, frames used)``.

    Views showing at least half of the board's corners are preferred where there are 10 or
    more of them (a view of six corners in a row or two pins little and, with noisy corners,
    can throw Zhang's closed-form start far off).  Two stages: the focal lengths alone (the
    principal point at the image centre, no distortion), then everything from there; the
    first stage's lens is kept where the second lands far from it (more than 10 % in focal
    length or a worse RMS): with 1 px of corner noise on 1920x1080 footage the single-stage
    fit gave one camera in two of five noise draws f = 150-270 px (true 1806) at an RMS of
    7-10 px, from which the bundle adjustment did not recover.
    """
    import cv2

    frames = sorted(f for f, (ids, _) in views.items() if len(ids) >= 6)
    if len(frames) < 3:
        raise CalibrateError(f"only {len(frames)} frames show the board well enough for the lens "
                             f"calibration (3 or more needed, better 20+ at varied angles)")
    full = [f for f in frames if len(views[f][0]) >= max(6, board.n_corners // 2)]
    if len(full) >= 10:
        frames = full
    pick = [frames[int(i)] for i in np.unique(np.linspace(0, len(frames) - 1, min(max_views, len(frames))).round())]
    obj = [board.object_points[views[f][0]].astype(np.float32) for f in pick]
    img = [views[f][1].astype(np.float32) for f in pick]
    lens_only = (cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1
                 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
    rms1, K1, d1, _, _ = cv2.calibrateCamera(obj, img, tuple(size), None, None, flags=lens_only)
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | (0 if k3 else cv2.CALIB_FIX_K3)
             | (0 if tangential else cv2.CALIB_ZERO_TANGENT_DIST))
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, tuple(size), K1.copy(), np.zeros(5), flags=flags)
    if not (np.isfinite(rms) and rms <= rms1 and abs(K[0, 0] / K1[0, 0] - 1) < 0.1):
        rms, K, dist = rms1, K1, np.zeros(5)
    dist = np.asarray(dist, np.float64).ravel()[: 5 if k3 else 4]
    return K, dist, float(rms), pick


def _board_poses(board: Board, views: dict, K, dist, max_angle_deg: float) -> dict:
    """{frame: (R board->camera, t, rms px)} by planar PnP (IPPE), oblique views dropped."""
    import cv2

    out = {}
    for f, (ids, uv) in views.items():
        obj = board.object_points[ids]
        ok, rv, tv = cv2.solvePnP(obj, uv, K, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        R = cv2.Rodrigues(rv)[0]
        t = tv.ravel()
        pc = R @ board.centre_m + t
        if pc[2] <= 0 or np.degrees(np.arccos(np.clip(R[:, 2] @ pc / np.linalg.norm(pc), -1, 1))) > max_angle_deg:
            continue
        proj = cv2.projectPoints(obj, rv, tv, K, dist)[0].reshape(-1, 2)
        out[f] = (R, t, float(np.sqrt(np.mean(np.sum((proj - uv) ** 2, axis=1)))))
    return out


# ---------------------------------------------------------------------- camera graph
def _mean_rotation(Rs) -> np.ndarray:
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return R


def _relative_pose(pa: dict, pb: dict, shared) -> tuple[np.ndarray, np.ndarray]:
    """Camera a -> camera b ``(R, t)`` from the board poses in shared frames (robust mean)."""
    Rs, ts = [], []
    for f in shared:
        Ra, ta, _ = pa[f]
        Rb, tb, _ = pb[f]
        R = Rb @ Ra.T
        Rs.append(R)
        ts.append(tb - R @ ta)
    Rs, ts = np.array(Rs), np.array(ts)
    R0 = _mean_rotation(Rs)
    for _ in range(2):
        good = np.array([_angle_deg(R0, R) < 5.0 for R in Rs])
        if good.sum() >= 1:
            R0 = _mean_rotation(Rs[good])
    return R0, np.median(ts[good] if good.any() else ts, axis=0)


def _link_cameras(names, poses: list, min_shared: int):
    """Maximum spanning tree of the camera graph; returns (root, parent order, weights)."""
    C = len(names)
    W = np.zeros((C, C), int)
    for a in range(C):
        for b in range(a + 1, C):
            W[a, b] = W[b, a] = len(set(poses[a]) & set(poses[b]))
    A = np.where(W >= min_shared, W, 0)
    # components (for the error message)
    comp = list(range(C))

    def find(i):
        while comp[i] != i:
            comp[i] = comp[comp[i]]
            i = comp[i]
        return i
    for a in range(C):
        for b in range(C):
            if A[a, b]:
                comp[find(a)] = find(b)
    groups: dict = {}
    for i in range(C):
        groups.setdefault(find(i), []).append(names[i])
    if len(groups) > 1:
        listing = " | ".join("{" + ", ".join(g) + "}" for g in groups.values())
        raise CalibrateError(f"the cameras cannot all be linked: they form separate groups {listing} "
                             f"with fewer than {min_shared} frames in which a camera of one group and a "
                             f"camera of another both see the board; wave the board where cameras of "
                             f"different groups see it at the same time")
    root = int(np.argmax(A.sum(axis=1)))
    order, parent, inside = [root], {root: -1}, {root}
    while len(inside) < C:
        best = max(((A[a, b], a, b) for a in inside for b in range(C) if b not in inside), key=lambda x: x[0])
        _, a, b = best
        parent[b] = a
        inside.add(b)
        order.append(b)
    return root, order, parent, W


# ---------------------------------------------------------------------- the entry point
@dataclass
class CalibrationResult:
    """What :func:`calibrate` found.  Pixel errors are corner reprojection distances.

    ``per_camera``: name -> {frames_seen, intrinsic_views, intrinsic_rms_px, coverage (fraction
    of the image inside the hull of its corners), observations, rejected, median_px, p95_px,
    rms_px, focal_sd_frac, centre_sd_rig_mm (the rig as a whole: after a rigid alignment of
    all centres), centre_sd_mm (one standard deviation from the adjustment's
    covariance at the measured corner noise, centres relative to camera ``gauge``)};
    ``warnings``: cameras whose lens is poorly determined; ``board_R`` / ``board_t``: board -> world poses
    (F, 3, 3) / (F, 3) metres of the adjusted ``frames``; ``tree``: (parent, child, shared
    frames) links of the spanning tree.
    """

    rig: Rig
    path: Path | None
    report_dir: Path | None
    per_camera: dict
    rms_px: float
    median_px: float
    p95_px: float
    frames: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    world: str
    tree: list
    seconds: float
    board: Board | None = None
    shared_frames: int = 0
    warnings: list = field(default_factory=list)
    gauge: str = ""
    detections: Detections | None = None

    def to_dict(self) -> dict:
        return {"cameras": self.per_camera, "rms_px": self.rms_px, "median_px": self.median_px,
                "p95_px": self.p95_px, "frames_adjusted": int(len(self.frames)), "world": self.world,
                "tree": [{"parent": a, "child": b, "shared_frames": n} for a, b, n in self.tree],
                "seconds": self.seconds, "board": self.board.describe() if self.board else None,
                "calibration": str(self.path) if self.path else None,
                "frames_shared": self.shared_frames, "warnings": list(self.warnings),
                "uncertainty_relative_to": self.gauge}

    def summary(self) -> str:
        lines = [f"calibrated {len(self.rig)} cameras from {len(self.frames)} frames ({self.shared_frames} seen "
                 f"by two or more cameras) in {self.seconds:.1f} s; reprojection error median "
                 f"{self.median_px:.3f} px, 95th percentile {self.p95_px:.3f} px, RMS {self.rms_px:.3f} px",
                 f"world frame: {self.world}",
                 f"{'camera':>10} {'frames':>6} {'cover':>6} {'f (px)':>9} {'+-f %':>6} {'+-centre':>8} "
                 f"{'median':>7} {'p95':>7} {'rms':>7} {'dropped':>7}"]
        for cam in self.rig:
            s = self.per_camera[cam.name]
            lines.append(f"{cam.name:>10} {s['frames_seen']:>6} {100 * s['coverage']:>5.0f}% {cam.K[0, 0]:>9.1f} "
                         f"{100 * s['focal_sd_frac']:>6.2f} {s['centre_sd_rig_mm']:>6.1f}mm {s['median_px']:>7.3f} "
                         f"{s['p95_px']:>7.3f} {s['rms_px']:>7.3f} {s['rejected']:>7}")
        lines.append("(+-: one standard deviation from the adjustment at the measured corner noise; centres "
                     "relative to the rest of the rig, its rigid motion taken out)")
        lines += ["warning: " + w for w in self.warnings]
        return "\n".join(lines)


def _floor_frames(floor_frame) -> list:
    """``floor_frame`` (None, a frame, or several) -> a list of distinct frame numbers."""
    if floor_frame is None:
        return []
    frames = [int(floor_frame)] if np.ndim(floor_frame) == 0 else [int(f) for f in floor_frame]
    return list(dict.fromkeys(frames))


def floor_plane(board: Board, floor_poses, origin_corner: int = 0):
    """The world frame from board poses on the floor: ``(A, b)`` with X_current = A @ X_world + b.

    ``floor_poses``: ``[(R board -> current (3, 3), t (3,)), ...]``, the first one naming
    the origin (its inner corner ``origin_corner``) and the X axis (its board x).  One pose:
    that board's plane (Z = -board z, up from a board lying printed side up).  Several: Z
    is the normal of the plane fitted to all their corners (least squares, the boards at
    different places on the floor give it a lever arm that one board's tilt does not have),
    the origin and the X axis those of the first board projected into that plane.
    """
    R0, t0 = floor_poses[0]
    origin = R0 @ board.object_points[origin_corner] + t0
    up = -R0[:, 2]
    if len(floor_poses) > 1:
        pts = np.concatenate([board.object_points @ R.T + t for R, t in floor_poses])
        centroid = pts.mean(axis=0)
        n = np.linalg.svd(pts - centroid, full_matrices=False)[2][2]
        up = n if n @ np.mean([-R[:, 2] for R, _ in floor_poses], axis=0) > 0 else -n
        origin = origin - ((origin - centroid) @ up) * up
    x = R0[:, 0] - (R0[:, 0] @ up) * up
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(up, x), up]), origin


def _world_transform(board: Board, names, cams_R, cams_t, *, floor_frames, origin_corner,
                     world_from_camera, floor_poses=None):
    """(A, b, description): X_current = A @ X_world + b for the chosen world frame;
    ``floor_poses``: {frame: (R, t) board -> current} of the ``floor_frames`` seen."""
    if floor_frames:
        if not 0 <= origin_corner < board.n_corners:
            raise CalibrateError(f"origin corner {origin_corner} is not on the board (inner corners "
                                 f"0..{board.n_corners - 1})")
        missing = [f for f in floor_frames if f not in (floor_poses or {})]
        if missing:
            raise CalibrateError(f"frame {missing[0]}: no camera sees the board well enough to take "
                                 f"the floor from it; pick a frame in which the board lies on the floor "
                                 f"in view of one or more cameras")
        A, b = floor_plane(board, [floor_poses[f] for f in floor_frames], origin_corner)
        if len(floor_frames) == 1:
            return A, b, (f"the board on the floor in frame {floor_frames[0]}: origin at inner corner "
                          f"{origin_corner}, X along the board's x, Z up, metres")
        listing = ", ".join(str(f) for f in floor_frames)
        return A, b, (f"the floor plane through the board's corners in frames {listing}: origin at inner "
                      f"corner {origin_corner} of frame {floor_frames[0]}, X along that board's x, Z up, metres")
    name = world_from_camera if world_from_camera is not None else names[0]
    if name not in names:
        raise CalibrateError(f"--world-from-camera: no camera named '{name}'; cameras: {', '.join(names)}")
    k = names.index(name)
    return cams_R[k].T, -cams_R[k].T @ cams_t[k], (f"camera '{name}' (its optical centre at the origin, "
                                                   f"OpenCV axes: x right, y down, z forward)")


def calibrate(footage_dir, board: Board, out=None, *, report_dir=None, floor_frame=None,
              origin_corner: int = 0, world_from_camera: str | None = None, step: int = 1,
              refine_intrinsics: bool = True, k3: bool = False, tangential: bool = False,
              min_corners: int = 6, min_shared: int = 3, max_view_angle_deg: float = 75.0,
              max_intrinsic_views: int = 20, min_coverage: float = MIN_COVERAGE,
              principal_sd: float | None = None, workers: int = 2,
              log: Callable[[str], None] | None = None,
              progress: Callable[[float, str], None] | None = None) -> CalibrationResult:
    """Calibrate the rig filmed in ``footage_dir`` from the ``board`` (stages in the module
    docstring); write ``out`` (calibration.toml) and ``report_dir`` when given.

    ``floor_frame`` (a frame or a list of frames with the board on the floor) and
    ``world_from_camera`` choose the world frame (not both); ``step``
    uses every step-th frame; ``min_shared`` frames link two cameras; a camera whose
    detected corners cover less than ``min_coverage`` of its image gets a warning;
    ``principal_sd`` (a fraction of the image diagonal) holds each principal point near the
    image centre with that standard deviation (off by default).
    ``progress(fraction, message)`` is called along the way (detection is most of it).
    """
    t0 = time.perf_counter()
    say = log or (lambda s: None)
    tell = progress or (lambda f, m: None)
    floors = _floor_frames(floor_frame)
    if floors and world_from_camera is not None:
        raise CalibrateError("choose one world frame: --floor-frame or --world-from-camera, not both")
    footage = open_footage(footage_dir)
    for f in floors:
        if not 0 <= f < footage.frame_count:
            raise CalibrateError(f"--floor-frame {f} is outside the footage (frames 0.."
                                 f"{footage.frame_count - 1})")
        if f % max(1, step):
            raise CalibrateError(f"--floor-frame {f} is skipped by --step {step}; pick a multiple of the step")
    say(f"detecting the board ({board.describe()}) in {footage.frame_count} frames of {len(footage.names)} cameras")
    tell(0.0, "detecting the board")
    det = detect_footage(footage, board, step=step, min_corners=min_corners, workers=workers,
                         progress=lambda i, n: tell(0.85 * i / max(n, 1), f"detecting the board: {i}/{n} images"))
    _check_detections(det, footage, board, str(footage.path))
    tell(0.85, "lenses and bundle adjustment")
    result = solve_calibration(det, board, floor_frame=floors or None, origin_corner=origin_corner,
                               world_from_camera=world_from_camera, refine_intrinsics=refine_intrinsics,
                               k3=k3, tangential=tangential, min_shared=min_shared,
                               max_view_angle_deg=max_view_angle_deg, max_intrinsic_views=max_intrinsic_views,
                               min_coverage=min_coverage, principal_sd=principal_sd,
                               where=[str(s.path) for s in footage.sources], log=log)
    result.detections = det
    tell(0.9, "writing the calibration")         # (a cancel stops here, before anything is written)
    if out is not None:
        result.path = write_toml(result.rig, out)
    if report_dir is not None:
        from .report import write_report

        tell(0.95, "writing the report")
        result.report_dir = write_report(result, footage, det, report_dir)
    result.seconds = time.perf_counter() - t0
    tell(1.0, "calibrated")
    return result


def coverage(det: Detections, k: int) -> float:
    """Fraction of camera ``k``'s image inside the convex hull of all its detected corners."""
    import cv2

    uv = det.uv[det.cam == k]
    if len(uv) < 3:
        return 0.0
    w, h = det.sizes[k]
    return float(cv2.contourArea(cv2.convexHull(uv.astype(np.float32)))) / float(w * h)


def _centre_jacobian(p6) -> np.ndarray:
    """d c / d (rvec, tvec) (3, 6) of a camera centre c = -R^T t, by central differences."""
    def centre(p):
        R = rodrigues_batch(p[:3])[0]
        return -R.T @ p[3:6]
    J = np.zeros((3, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = 1e-6
        J[:, j] = (centre(p6 + d) - centre(p6 - d)) / 2e-6
    return J


def _centre_sd_mm(cams, cov, k) -> float:
    """RMS (over the axes) standard deviation of camera ``k``'s centre from the (rvec, tvec)
    covariance block, by a numerical Jacobian of c = -R^T t; millimetres."""
    J = _centre_jacobian(cams[k, :6])
    return float(1000 * np.sqrt(np.trace(J @ cov[:6, :6] @ J.T)))


def _rig_centre_sd_mm(cams, cov_full, pc: int) -> np.ndarray:
    """(C,) the cameras' centre standard deviations (RMS over the axes, mm, unit pixel noise)
    of the rig as a whole: the centres' covariance (relative to the gauge camera) with the
    rigid motions of the whole rig projected out, i.e. the errors left after aligning the
    calibrated centres rigidly (least squares) onto the true ones, as the benchmark scores
    them; the gauge camera gets its share too."""
    C = len(cams)
    J = np.zeros((3 * C, C * pc))
    for k in range(C):
        J[3 * k:3 * k + 3, k * pc:k * pc + 6] = _centre_jacobian(cams[k, :6])
    S = J @ cov_full @ J.T
    centres = np.array([-rodrigues_batch(c[:3])[0].T @ c[3:6] for c in cams])
    d = centres - centres.mean(axis=0)
    B = np.zeros((3 * C, 6))  # linearised rigid motion: c_k -> c_k + tau + omega x d_k
    for k in range(C):
        B[3 * k:3 * k + 3, :3] = np.eye(3)
        B[3 * k:3 * k + 3, 3:] = -np.array([[0, -d[k, 2], d[k, 1]], [d[k, 2], 0, -d[k, 0]], [-d[k, 1], d[k, 0], 0]])
    P = np.eye(3 * C) - B @ np.linalg.pinv(B)
    Sa = P @ S @ P.T
    return 1000 * np.sqrt(np.array([np.trace(Sa[3 * k:3 * k + 3, 3 * k:3 * k + 3]) for k in range(C)]))


def solve_calibration(det: Detections, board: Board, *, floor_frame=None, origin_corner: int = 0,
                      world_from_camera: str | None = None, refine_intrinsics: bool = True, k3: bool = False,
                      tangential: bool = False, min_shared: int = 3, max_view_angle_deg: float = 75.0,
                      max_intrinsic_views: int = 20, min_coverage: float = MIN_COVERAGE,
                      principal_sd: float | None = None, where=None, log: Callable[[str], None] | None = None) -> CalibrationResult:
    """The rig from board detections (stages 2-5 of the module docstring); ``where``: a
    label per camera for the error messages (its footage path).  Nothing is written."""
    t0 = time.perf_counter()
    say = log or (lambda s: None)
    names, C = list(det.names), len(det.names)
    where = list(where) if where is not None else list(names)

    # -- intrinsics and board poses per camera
    intr0, stats, poses, views_all = [], {}, [], []
    for k, name in enumerate(names):
        views = det.views(k)
        views_all.append(views)
        try:
            K, dist, rms, used = calibrate_intrinsics(board, views, det.sizes[k], k3=k3,
                                                      tangential=tangential, max_views=max_intrinsic_views)
        except CalibrateError as exc:
            raise CalibrateError(f"camera '{name}' ({where[k]}): {exc}") from None
        p = _board_poses(board, views, K, dist, max_view_angle_deg)
        if not p:
            raise CalibrateError(f"camera '{name}' ({where[k]}) sees the board only edge-on "
                                 f"(more than {max_view_angle_deg:g} degrees from face-on)")
        poses.append(p)
        intr0.append(np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist]))
        stats[name] = {"frames_seen": len(views), "intrinsic_views": len(used), "intrinsic_rms_px": rms,
                       "coverage": coverage(det, k)}
        say(f"  {name}: board in {len(views)} frames, lens from {len(used)}: f = {K[0, 0]:.1f} px, "
            f"RMS {rms:.3f} px")
    intr0 = np.array(intr0)
    n_dist = intr0.shape[1] - 4
    free = tuple(i for i in range(4 + n_dist) if tangential or i not in (6, 7))
    prior = None
    if principal_sd is not None and principal_sd > 0:  # the principal point near the image centre
        p_val, p_sd = np.zeros_like(intr0), np.full_like(intr0, np.inf)
        for k, (w, h) in enumerate(det.sizes):
            p_val[k, 2:4] = ((w - 1) / 2, (h - 1) / 2)
            p_sd[k, 2:4] = principal_sd * np.hypot(w, h)
        prior = (p_val, p_sd)

    # -- initial extrinsics along the spanning tree (root camera frame)
    root, order, parent, W = _link_cameras(names, poses, min_shared)
    Rc, tc = np.zeros((C, 3, 3)), np.zeros((C, 3))
    Rc[root] = np.eye(3)
    tree = []
    for b in order[1:]:
        a = parent[b]
        shared = sorted(set(poses[a]) & set(poses[b]))
        R_ab, t_ab = _relative_pose(poses[a], poses[b], shared)
        Rc[b], tc[b] = R_ab @ Rc[a], R_ab @ tc[a] + t_ab
        tree.append((names[a], names[b], len(shared)))

    # -- observations: every view, also those of frames one camera saw (they pin its lens,
    #    as in its own calibrateCamera, with the frame's board pose free)
    count: dict = {}
    for p in poses:
        for f in p:
            count[f] = count.get(f, 0) + 1
    frames = np.array(sorted(count), int)
    n_shared = sum(1 for n in count.values() if n >= 2)
    fpos = {int(f): i for i, f in enumerate(frames)}
    frames0 = np.zeros((len(frames), 6))
    for i, f in enumerate(frames):
        k = min((k for k in range(C) if f in poses[k]), key=lambda k: poses[k][f][2])
        R_cb, t_cb, _ = poses[k][f]
        frames0[i, :3] = _rvec(Rc[k].T @ R_cb)
        frames0[i, 3:] = Rc[k].T @ (t_cb - tc[k])
    obj, uv, cam, fidx = [], [], [], []
    for k in range(C):
        for f in poses[k]:
            ids, p = views_all[k][f]
            obj.append(board.object_points[ids])
            uv.append(p)
            cam.append(np.full(len(ids), k))
            fidx.append(np.full(len(ids), fpos[f]))
    obj, uv, cam, fidx = (np.concatenate(a) for a in (obj, uv, cam, fidx))
    cams0 = np.concatenate([np.array([_rvec(R) for R in Rc]), tc], axis=1)
    say(f"bundle adjustment: {C} cameras, {len(frames)} frames ({n_shared} seen by two or more cameras), "
        f"{len(cam)} corner observations")

    # -- bundle adjustment: poses first, then with the lenses, then without outliers
    prob = _Problem(obj, uv, cam, fidx, C, len(frames), root, n_dist, False)
    cams_x, _, frames_x, r0 = bundle_adjust(prob, cams0, intr0, frames0, max_iter=30)
    # the loss scale follows the corners' accuracy (LOSS_SCALE_MEDIANS)
    f_scale = float(np.clip(LOSS_SCALE_MEDIANS * np.median(np.linalg.norm(r0, axis=1)), *LOSS_SCALE_RANGE_PX))
    intr = intr0
    keep = np.ones(len(cam), bool)
    full = _Problem(obj, uv, cam, fidx, C, len(frames), root, n_dist, False)
    for rnd in range(3):
        prob = _Problem(obj[keep], uv[keep], cam[keep], fidx[keep], C, len(frames), root, n_dist,
                        refine_intrinsics, free)
        info: dict = {}
        cams_x, intr, frames_x, _ = bundle_adjust(prob, cams_x, intr, frames_x, f_scale=f_scale, info=info,
                                                  intr_prior=prior, covariance=True)
        say(f"  bundle adjustment: {info['iterations']} iterations, robust cost {info['cost']:.2f}")
        err = np.linalg.norm(full.errors(cams_x, intr, frames_x), axis=1)
        new_keep = err <= max(3.0, 4.0 * float(np.median(err)))
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    cov = info["camera_covariance"]
    warnings = []
    if not info["converged"]:
        warnings.append(f"the bundle adjustment stopped after {info['iterations']} iterations without "
                        f"converging; check the report's reprojection errors")
    sigma = float(np.sqrt(np.mean(err[keep] ** 2) / 2))  # per-axis pixel noise of the inliers

    # -- world frame
    Rc, tc = rodrigues_batch(cams_x[:, :3]), cams_x[:, 3:].copy()
    Rf, tf = rodrigues_batch(frames_x[:, :3]), frames_x[:, 3:].copy()
    floor_poses = {}
    for ff in _floor_frames(floor_frame):
        if ff in fpos:
            floor_poses[ff] = (Rf[fpos[ff]], tf[fpos[ff]])
        else:  # seen only edge-on: the best camera's PnP, whatever the angle
            seen = [k for k in range(C) if ff in views_all[k]]
            if seen:
                k = max(seen, key=lambda k: len(views_all[k][ff][0]))
                Kk = np.array([[intr[k, 0], 0, intr[k, 2]], [0, intr[k, 1], intr[k, 3]], [0, 0, 1]])
                p = _board_poses(board, {ff: views_all[k][ff]}, Kk, intr[k, 4:], 89.9)
                if p:
                    R_cb, t_cb, _ = p[ff]
                    floor_poses[ff] = (Rc[k].T @ R_cb, Rc[k].T @ (t_cb - tc[k]))
    A, bvec, world = _world_transform(board, names, Rc, tc, floor_frames=_floor_frames(floor_frame),
                                      origin_corner=origin_corner, world_from_camera=world_from_camera,
                                      floor_poses=floor_poses)
    cameras = []
    for k, name in enumerate(names):
        K = np.array([[intr[k, 0], 0.0, intr[k, 2]], [0.0, intr[k, 1], intr[k, 3]], [0.0, 0.0, 1.0]])
        cameras.append(Camera(name=name, size=tuple(det.sizes[k]), K=K, dist=intr[k, 4:],
                              R=Rc[k] @ A, t=Rc[k] @ bvec + tc[k]))
    rig = Rig(tuple(cameras))
    board_R = np.einsum("ji,fjk->fik", A, Rf)
    board_t = (tf - bvec) @ A

    # -- statistics, uncertainty (the adjustment's covariance at the measured pixel noise), warnings
    fx_col = 6 + list(free).index(0) if refine_intrinsics and 0 in free else None
    rig_sd = _rig_centre_sd_mm(cams_x, info["covariance"], cov.shape[1])
    for k, name in enumerate(names):
        e = err[(cam == k) & keep]
        s = stats[name]
        s.update({"observations": int(e.size), "rejected": int(((cam == k) & ~keep).sum()),
                  "median_px": float(np.median(e)) if e.size else float("nan"),
                  "p95_px": float(np.percentile(e, 95)) if e.size else float("nan"),
                  "rms_px": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
                  "focal_sd_frac": (float(sigma * np.sqrt(cov[k, fx_col, fx_col]) / intr[k, 0])
                                    if fx_col is not None else 0.0),
                  "centre_sd_mm": sigma * _centre_sd_mm(cams_x, cov[k], k) if k != root else 0.0,
                  "centre_sd_rig_mm": float(sigma * rig_sd[k])})
        if s["coverage"] < min_coverage:
            warnings.append(f"camera '{name}': the board covered only {100 * s['coverage']:.1f} % of its image "
                            f"(under {100 * min_coverage:.0f} %): its lens distortion and focal length are "
                            f"poorly determined (focal length +-{100 * s['focal_sd_frac']:.2f} %, centre "
                            f"+-{s['centre_sd_rig_mm']:.0f} mm); hold the board near this camera and sweep it over "
                            f"its whole image, edges and corners too (the capture protocol's step 2), or "
                            f"hold the principal points near the image centres (--principal-prior 0.01)")
    e = err[keep]
    return CalibrationResult(rig, None, None, stats, float(np.sqrt(np.mean(e ** 2))), float(np.median(e)),
                             float(np.percentile(e, 95)), frames, board_R, board_t, world, tree,
                             time.perf_counter() - t0, board, n_shared, warnings, names[root])
