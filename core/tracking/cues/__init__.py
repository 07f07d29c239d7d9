"""Tracking cues: one small interface and a registry (paper Section 4, Figure 8).

The tracker (:mod:`mocap.core.tracking`) estimates the pose at t+1 from the pose at t in
two stages: a *prediction* from the motion between the images at t and t+1 (the pixel
displacement of every segment's mask), and a *correction* from the spatial cues at t+1
(silhouettes and the per-segment motion residue).  Both stages minimise a sum of
squared residuals over the 54 pose increments (root translation, 15 rotation vectors, the
two shoulders' shifts) by
Gauss-Newton, so a cue is anything that, for one frame, turns a posed model into
residuals and their Jacobians:

* a :class:`Cue` subclass, registered with :func:`register_cue`, names its ``stage``
  (``"predict"`` or ``"correct"``) and builds, once per frame, a :class:`CueTerm` from
  the :class:`FrameData` (images, masks, the pixels registered to segments at t, ...);
* :meth:`CueTerm.residuals` maps a :class:`PosedModel` to ``(r (M,), J (M, 54))``,
  already divided by the cue's noise scale, so terms of different cues add up; robust
  (Huber) weighting is the solver's, with the term's ``huber`` threshold.

A new cue (an edge cue, say) is one new module in this package that subclasses
:class:`Cue` and calls :func:`register_cue`; the config's ``[tracking] cues`` list picks
the cues a run uses.

Pose increments: ``delta[0:3]`` moves the root in world metres; ``delta[3 + 3 i: 6 + 3 i]``
rotates segment i about its own axes at its joint (the local rotation becomes
``expm(r_i) expm(delta_i)``); ``delta[48:51]`` and ``delta[51:54]`` add to the right and
left :attr:`~mocap.core.model.body_model.Pose.shoulder_shift` (trunk frame, metres).  The
derivative of a world point X on segment s with respect to segment j's increment (j an
ancestor of s, or s itself) is ``(W_j e_k) x (X - o_j)``, with ``W_j`` the segment's world
rotation and ``o_j`` its joint; with respect to a shoulder's shift it is the trunk's
rotation ``W_0`` for every point of that arm.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from ...model.body_model import PARENTS, SEGMENTS, SHOULDER_SEGMENTS, BodyModel, Pose

__all__ = [
    "N_PARAMS", "N_ROT_END", "Cue", "CueTerm", "FrameData", "CameraRegistration", "SurfaceSamples",
    "PosedModel", "project_jacobian", "RigProjector", "apply_increment", "register_cue", "make_cue",
    "available_cues", "CHAINS_OF",
]

#: Number of pose parameters the solver works on: root translation (3) + 15 x 3 rotations
#: + the two shoulders' shifts (2 x 3).
N_ROT_END = 3 + 3 * len(SEGMENTS)
N_PARAMS = N_ROT_END + 3 * len(SHOULDER_SEGMENTS)


def _chains() -> tuple[tuple[int, ...], ...]:
    out = []
    for s in range(len(SEGMENTS)):
        c, j = [], s
        while j >= 0:
            c.append(j)
            j = PARENTS[j]
        out.append(tuple(reversed(c)))
    return tuple(out)


#: For each segment, the segments from the root down to it (those whose rotation moves it).
CHAINS_OF: tuple[tuple[int, ...], ...] = _chains()
#: For each segment, the shoulder (0 right, 1 left) whose shift moves it, or -1.
_SHOULDER_OF = np.array([next((k for k, sh in enumerate(SHOULDER_SEGMENTS) if sh in c), -1)
                         for c in CHAINS_OF], dtype=np.int64)


def _add_shoulder_columns(dX, s, W0):
    """Write the shoulder-shift columns of ``dX`` (N, 3, P): the trunk's rotation ``W0``
    for each point of an arm."""
    side = _SHOULDER_OF[s]
    for k in range(len(SHOULDER_SEGMENTS)):
        rows = np.flatnonzero(side == k)
        if rows.size:
            dX[rows, :, N_ROT_END + 3 * k:N_ROT_END + 3 * k + 3] = W0
# chains padded by repeating the segment itself (a repeated column is written twice with
# the same value)
_CHAIN_TABLE = np.array([list(c) + [c[-1]] * (max(map(len, CHAINS_OF)) - len(c)) for c in CHAINS_OF],
                        dtype=np.int64)
_CHAIN_DEPTH = np.array([len(c) for c in CHAINS_OF], dtype=np.int64)


#: from this many points on, :meth:`PosedModel.world_jacobian` writes the columns chain
#: position by chain position (the padded scatter's temporaries cost more than NumPy's
#: per-call overhead: 5x faster at 5,000 points, 1.4x slower at 200, identical values)
_GROUPED_MIN_POINTS = 800


def _rows_by_depth(segment_n):
    """[(depth, row indices)] of the points whose segment's chain has that many segments."""
    depth = _CHAIN_DEPTH[segment_n]
    return [(int(k), np.flatnonzero(depth == k)) for k in np.unique(depth)]


# ------------------------------------------------------------------------ geometry
@dataclass(frozen=True, eq=False)
class SurfaceSamples:
    """Points fixed to the body segments (for the silhouette cues).

    Attributes
    ----------
    segment : (N,) int array
        Segment index of each point.
    local : (N, 3) array
        Position in the segment's frame, metres.
    normal : (N, 3) array
        Outward unit surface normal in the segment's frame.
    """

    segment: np.ndarray
    local: np.ndarray
    normal: np.ndarray

    def __len__(self) -> int:
        return int(self.segment.size)

    def subset(self, idx) -> "SurfaceSamples":
        return SurfaceSamples(self.segment[idx], self.local[idx], self.normal[idx])


@dataclass(frozen=True, eq=False)
class PosedModel:
    """A body model at one pose, with world points and their Jacobians.

    Attributes
    ----------
    model : BodyModel
    pose : Pose
    T : (15, 4, 4) array
        Segment frame -> world transforms.
    n_params : int
        Columns of the Jacobians (:data:`N_PARAMS`, or :data:`N_ROT_END` without the
        shoulder shifts).
    """

    model: BodyModel
    pose: Pose
    T: np.ndarray
    n_params: int = N_PARAMS

    @classmethod
    def of(cls, model: BodyModel, pose: Pose, n_params: int = N_PARAMS) -> "PosedModel":
        """``n_params``: the Jacobians' columns, :data:`N_PARAMS`, or :data:`N_ROT_END`
        to leave out the shoulder shifts (a solve without the girdle)."""
        return cls(model, pose, model.forward_kinematics(pose), int(n_params))

    def world(self, segment_n, local_n3) -> np.ndarray:
        """(N, 3) world positions (metres) of points given in their segments' frames."""
        s = np.asarray(segment_n, dtype=np.int64)
        R = self.T[s, :3, :3]
        return np.einsum("nij,nj->ni", R, local_n3) + self.T[s, :3, 3]

    def world_normals(self, segment_n, normal_n3) -> np.ndarray:
        """(N, 3) world directions of vectors given in their segments' frames."""
        s = np.asarray(segment_n, dtype=np.int64)
        return np.einsum("nij,nj->ni", self.T[s, :3, :3], normal_n3)

    def world_jacobian(self, segment_n, local_n3) -> tuple[np.ndarray, np.ndarray]:
        """World points and their derivatives with respect to the pose increments.

        Returns
        -------
        X : (N, 3) array, metres
        dX : (N, 3, n_params) array: metres per metre (translation, shoulder shifts) or
            per radian (rotations).
        """
        s = np.asarray(segment_n, dtype=np.int64)
        N = len(s)
        if N < _GROUPED_MIN_POINTS:
            return self.world_jacobian_reference(s, local_n3)
        X = self.world(s, local_n3)
        dX = np.zeros((N, 3, self.n_params))
        dX[:, 0, 0] = dX[:, 1, 1] = dX[:, 2, 2] = 1.0
        # the chain's segments, grouped by how many distinct ones it has: (segment, joint)
        # pairs of the padded table write the same column twice (same value), so only the
        # distinct depth-first prefix is computed, all points of one depth at a time
        W = self.T[:, :3, :3]
        o = self.T[:, :3, 3]
        for depth, rows in _rows_by_depth(s):
            cj = _CHAIN_TABLE[s[rows], :depth]                # (n, c) segments
            d = X[rows, None, :] - o[cj]                      # (n, c, 3)
            Wc = W[cj]                                        # (n, c, 3 coords, 3 axes)
            # cross(axis_k, d): axis_k = Wc[..., :, k]
            ax, ay, az = Wc[..., 0, :], Wc[..., 1, :], Wc[..., 2, :]   # (n, c, 3 k)
            dx, dy, dz = d[..., 0:1], d[..., 1:2], d[..., 2:3]
            r = rows[:, None]
            for c in range(depth):
                col = 3 + 3 * cj[:, c, None] + np.arange(3)   # (n, 3 k)
                dX[r, 0, col] = ay[:, c] * dz[:, c] - az[:, c] * dy[:, c]
                dX[r, 1, col] = az[:, c] * dx[:, c] - ax[:, c] * dz[:, c]
                dX[r, 2, col] = ax[:, c] * dy[:, c] - ay[:, c] * dx[:, c]
        if self.n_params > N_ROT_END:
            _add_shoulder_columns(dX, s, W[0])
        return X, dX

    def world_jacobian_reference(self, segment_n, local_n3) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`world_jacobian` as first written (one scatter over the padded chain
        table); kept as the reference that the faster version is tested against."""
        s = np.asarray(segment_n, dtype=np.int64)
        X = self.world(s, local_n3)
        N = len(s)
        dX = np.zeros((N, 3, self.n_params))
        dX[:, 0, 0] = dX[:, 1, 1] = dX[:, 2, 2] = 1.0
        if N == 0:
            return X, dX
        W = self.T[:, :3, :3]
        o = self.T[:, :3, 3]
        cj = _CHAIN_TABLE[s]                                 # (N, C) segments
        d = X[:, None, :] - o[cj]                            # (N, C, 3)
        Wc = W[cj]                                           # (N, C, 3 coords, 3 axes)
        # cross(axis_k, d): axis_k = Wc[..., :, k]
        ax, ay, az = Wc[..., 0, :], Wc[..., 1, :], Wc[..., 2, :]   # (N, C, 3 k)
        dx, dy, dz = d[..., 0:1], d[..., 1:2], d[..., 2:3]
        cr = np.stack([ay * dz - az * dy, az * dx - ax * dz, ax * dy - ay * dx], axis=2)  # (N, C, 3 coords, 3 k)
        cols = 3 + 3 * cj[:, :, None] + np.arange(3)        # (N, C, 3 k)
        # flat index of (n, coord, col) in dX, for every (n, C, coord, k)
        flat = ((np.arange(N)[:, None, None, None] * 3 + np.arange(3)[None, None, :, None]) * self.n_params
                + cols[:, :, None, :])
        dX.reshape(-1)[flat.reshape(-1)] = cr.reshape(-1)
        if self.n_params > N_ROT_END:
            _add_shoulder_columns(dX, s, W[0])
        return X, dX


def _fast_project(camera, Pc):
    """Camera-frame points (N, 3) -> pixels (N, 2): :meth:`Camera.project`'s model
    (pinhole, OpenCV radial-tangential distortion) with fewer temporaries; fisheye
    cameras go through the camera's own method."""
    z = Pc[:, 2]
    zs = np.where(np.abs(z) < 1e-12, 1e-12, z)
    x = Pc[:, 0] / zs
    y = Pc[:, 1] / zs
    d = camera.dist
    if d.size and np.any(d != 0):
        k = np.zeros(8)
        k[: d.size] = d
        k1, k2, p1, p2, k3, k4, k5, k6 = k
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        if k4 or k5 or k6:
            radial = radial / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xy = x * y
        xd = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy
    else:
        xd, yd = x, y
    K = camera.K
    out = np.empty((len(Pc), 2))
    out[:, 0] = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    out[:, 1] = K[1, 1] * yd + K[1, 2]
    return out


def project_jacobian(camera, X_n3, dX_n3p=None):
    """Project world points into ``camera`` and chain the pose Jacobian through it.

    The projection is the camera's own (distortion included); its derivative is the
    pinhole one (the small radial distortion of the rigs changes it by a few percent,
    which only slows Gauss-Newton a little).

    Returns
    -------
    uv : (N, 2) pixels
    duv : (N, 2, P) pixels per parameter, or None when ``dX_n3p`` is None
    ok : (N,) bool, in front of the camera (depth > 0.1 m)
    """
    X = np.asarray(X_n3, dtype=np.float64)
    Pc = X @ camera.R.T + camera.t
    z = Pc[:, 2]
    ok = z > 0.1
    uv = camera.project(X) if camera.fisheye else _fast_project(camera, Pc)
    if dX_n3p is None:
        return uv, None, ok
    zs = np.where(ok, z, 1.0)
    fx, fy = camera.K[0, 0], camera.K[1, 1]
    skew = camera.K[0, 1]
    A = np.zeros((len(X), 2, 3))
    A[:, 0, 0] = fx / zs
    A[:, 0, 1] = skew / zs
    A[:, 0, 2] = -(fx * Pc[:, 0] + skew * Pc[:, 1]) / zs ** 2
    A[:, 1, 1] = fy / zs
    A[:, 1, 2] = -fy * Pc[:, 1] / zs ** 2
    A = A @ camera.R                                     # d uv / d X (world)
    duv = (A[:, :, 0, None] * dX_n3p[:, None, 0, :] + A[:, :, 1, None] * dX_n3p[:, None, 1, :]
           + A[:, :, 2, None] * dX_n3p[:, None, 2, :])
    return uv, duv, ok


class RigProjector:
    """All cameras of a rig stacked, to project many points in many cameras in one go.

    Same model as :meth:`Camera.project` (pinhole, OpenCV radial-tangential distortion);
    the Jacobian is the pinhole one (see :func:`project_jacobian`).  Fisheye rigs are
    handled camera by camera through :func:`project_jacobian`.
    """

    def __init__(self, rig):
        self.cameras = list(rig)
        C = len(self.cameras)
        self.R = np.stack([c.R for c in self.cameras])             # (C, 3, 3)
        self.t = np.stack([c.t for c in self.cameras])             # (C, 3)
        self.K = np.stack([c.K for c in self.cameras])             # (C, 3, 3)
        k = np.zeros((C, 8))
        for i, c in enumerate(self.cameras):
            k[i, :c.dist.size] = c.dist
        self.k = k
        self.centers = np.stack([c.center for c in self.cameras])
        self.fisheye = any(c.fisheye for c in self.cameras)
        #: any camera with a nonzero distortion coefficient (else the pinhole model alone)
        self.distorted = bool(np.any(k != 0))

    def __len__(self) -> int:
        return len(self.cameras)

    def _distort_project(self, Pc, K, k):
        """Camera-frame points (..., 3) with per-point K (..., 3, 3) and k (..., 8)."""
        z = Pc[..., 2]
        zs = np.where(np.abs(z) < 1e-12, 1e-12, z)
        x = Pc[..., 0] / zs
        y = Pc[..., 1] / zs
        r2 = x * x + y * y
        k1, k2, p1, p2, k3, k4, k5, k6 = (k[..., i] for i in range(8))
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xy = x * y
        xd = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy
        return np.stack([K[..., 0, 0] * xd + K[..., 0, 1] * yd + K[..., 0, 2],
                         K[..., 1, 1] * yd + K[..., 1, 2]], axis=-1)

    def _project(self, Pc, K, k):
        """:meth:`_distort_project`, without the distortion's arithmetic when every
        coefficient of the rig is 0: it then multiplies by exactly 1 and adds exactly 0,
        so the pixels are the same (``==``) for finite points."""
        if self.distorted:
            return self._distort_project(Pc, K, k)
        z = Pc[..., 2]
        zs = np.where(np.abs(z) < 1e-12, 1e-12, z)
        x = Pc[..., 0] / zs
        y = Pc[..., 1] / zs
        return np.stack([K[..., 0, 0] * x + K[..., 0, 1] * y + K[..., 0, 2],
                         K[..., 1, 1] * y + K[..., 1, 2]], axis=-1)

    def project_all(self, X_n3) -> tuple[np.ndarray, np.ndarray]:
        """Every point in every camera: uv (C, N, 2) pixels and depth (C, N) metres."""
        X = np.asarray(X_n3, dtype=np.float64)
        if self.fisheye:
            uv = np.stack([c.project(X) for c in self.cameras])
            return uv, np.stack([c.depth(X) for c in self.cameras])
        Pc = np.einsum("cij,nj->cni", self.R, X) + self.t[:, None, :]
        uv = self._project(Pc, self.K[:, None], self.k[:, None])
        return uv, Pc[..., 2]

    def project_rows(self, cam_n, X_n3, dX_n3p=None):
        """Point i in camera ``cam_n[i]``: uv (N, 2), duv (N, 2, P) or None, ok (N,)."""
        c = np.asarray(cam_n, dtype=np.int64)
        X = np.asarray(X_n3, dtype=np.float64)
        if self.fisheye:
            uv = np.empty((len(X), 2))
            ok = np.empty(len(X), bool)
            duv = None if dX_n3p is None else np.empty((len(X), 2, dX_n3p.shape[2]))
            for i in np.unique(c):
                rows = np.flatnonzero(c == i)
                u, d, o = project_jacobian(self.cameras[i], X[rows], None if dX_n3p is None else dX_n3p[rows])
                uv[rows], ok[rows] = u, o
                if duv is not None:
                    duv[rows] = d
            return uv, duv, ok
        R = self.R[c]
        Pc = np.einsum("nij,nj->ni", R, X) + self.t[c]
        K = self.K[c]
        uv = self._project(Pc, K, self.k[c] if self.distorted else None)
        z = Pc[:, 2]
        ok = z > 0.1
        if dX_n3p is None:
            return uv, None, ok
        zs = np.where(ok, z, 1.0)
        fx, fy, sk = K[:, 0, 0], K[:, 1, 1], K[:, 0, 1]
        A = np.zeros((len(X), 2, 3))
        A[:, 0, 0] = fx / zs
        A[:, 0, 1] = sk / zs
        A[:, 0, 2] = -(fx * Pc[:, 0] + sk * Pc[:, 1]) / zs ** 2
        A[:, 1, 1] = fy / zs
        A[:, 1, 2] = -fy * Pc[:, 1] / zs ** 2
        A = np.einsum("nik,nkj->nij", A, R)
        duv = (A[:, :, 0, None] * dX_n3p[:, None, 0, :] + A[:, :, 1, None] * dX_n3p[:, None, 1, :]
               + A[:, :, 2, None] * dX_n3p[:, None, 2, :])
        return uv, duv, ok


def apply_increment(pose: Pose, delta_p) -> Pose:
    """The pose moved by the increments ``delta`` (see the module docstring)."""
    d = np.asarray(delta_p, dtype=np.float64)
    tr = pose.root_translation + d[:3]
    rot = (Rotation.from_rotvec(np.array(pose.rotations))
           * Rotation.from_rotvec(d[3:N_ROT_END].reshape(-1, 3))).as_rotvec()
    return Pose(tr, rot, pose.shoulder_shift + d[N_ROT_END:N_PARAMS].reshape(-1, 3))


# ---------------------------------------------------------------------- frame data
@dataclass(frozen=True, eq=False)
class CameraRegistration:
    """Pixels of one camera registered to body segments at time t (Section 4, step 1).

    Attributes
    ----------
    segment : (n,) int array
        Segment seen at each sampled pixel.
    local : (n, 3) array
        The pixel's 3-D point in that segment's frame (metres), interpolated inside the
        rendered mesh.
    uv : (n, 2) array
        Its position in the image at t (pixels, processing scale).
    interior : (n,) bool array
        Away from the mask's boundary (displacement and residue are trustworthy there).
    """

    segment: np.ndarray
    local: np.ndarray
    uv: np.ndarray
    interior: np.ndarray

    def __len__(self) -> int:
        return int(self.segment.size)


@dataclass(eq=False)
class FrameData:
    """What the cues of one step t -> t+1 may read.

    Attributes
    ----------
    rig : Rig
        Cameras at the processing scale.
    model : BodyModel
    config : TrackingConfig
    pose_prev : Pose
        The pose at t.
    gray_prev, gray : list of (H, W) uint8 arrays, or None
        Grey images at t and t+1 per camera (``gray_prev`` is None for the first frame).
    smooth_prev, smooth : list of (H, W) float32 arrays, or None
        The same, Gaussian-smoothed (for photometric residuals and their gradients).
    masks : list of (H, W) bool array or None
        Silhouettes at t+1; None for a camera whose mask is unusable this frame.
    registration : list of CameraRegistration, or None
        Pixels registered to segments at t (rendered from ``pose_prev``).
    samples : SurfaceSamples
        Surface points for the silhouette cues.
    frame : int
        Take frame number of t+1 (seeds the cues' subsampling).
    scratch : dict
        Per-frame results cues share (e.g. the displacement cue's flow fields, which the
        report draws).
    """

    rig: object
    model: BodyModel
    config: object
    pose_prev: Pose
    gray_prev: list | None
    gray: list
    smooth_prev: list | None
    smooth: list
    masks: list
    registration: list | None
    samples: SurfaceSamples
    frame: int = 0
    projector: "RigProjector | None" = None
    scratch: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.projector is None:
            self.projector = RigProjector(self.rig)


class CueTerm(abc.ABC):
    """One frame's prepared cue: residuals and Jacobians as a function of the pose.

    Attributes
    ----------
    name : str
    huber : float
        Threshold (in the residuals' whitened units) beyond which the solver weights a
        residual down (Huber).
    """

    name: str = ""
    huber: float = 3.0

    @abc.abstractmethod
    def residuals(self, posed: PosedModel) -> tuple[np.ndarray, np.ndarray]:
        """Return whitened residuals ``r (M,)`` and ``J = dr / d delta (M, 54)``."""

    def restart(self) -> None:
        """Forget what earlier calls left (e.g. correspondences kept between iterations):
        the next :meth:`residuals` starts afresh, from a pose far from the last one."""


class Cue(abc.ABC):
    """A cue: built once per run from the tracking config, prepared once per frame.

    Subclasses set ``name`` (the config's name for it) and ``stage`` (``"predict"``: it
    uses the motion between t and t+1 and moves the pose from t; ``"correct"``: it uses
    the spatial evidence at t+1 to correct the prediction).
    """

    name: ClassVar[str] = ""
    stage: ClassVar[str] = "correct"

    def __init__(self, config):
        self.config = config

    @abc.abstractmethod
    def prepare(self, frame: FrameData) -> CueTerm | None:
        """This frame's term, or None when the cue has no evidence this frame."""


_REGISTRY: dict[str, type] = {}


def register_cue(cls: type) -> type:
    """Class decorator: make a :class:`Cue` subclass selectable by its ``name``."""
    if not (isinstance(cls, type) and issubclass(cls, Cue)) or not cls.name:
        raise TypeError("register_cue needs a Cue subclass with a non-empty name")
    if cls.stage not in ("predict", "correct"):
        raise TypeError(f"cue {cls.name}: stage must be 'predict' or 'correct', got {cls.stage!r}")
    _REGISTRY[cls.name] = cls
    return cls


def _load_builtin() -> None:
    from . import displacement, motion_residue, silhouette  # noqa: F401  (they register)


def available_cues() -> dict[str, str]:
    """Registered cue name -> its stage."""
    _load_builtin()
    return {k: v.stage for k, v in sorted(_REGISTRY.items())}


def make_cue(name: str, config) -> Cue:
    """Instantiate the registered cue ``name`` (raises KeyError listing the valid ones)."""
    _load_builtin()
    try:
        return _REGISTRY[name](config)
    except KeyError:
        raise KeyError(f"unknown cue {name!r}; registered cues: {', '.join(sorted(_REGISTRY))}") from None
