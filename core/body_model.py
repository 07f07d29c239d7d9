"""Human body model: tapered super-quadrics in a kinematic tree (paper Section 2.1).

The body is 15 rigid segments.  Each segment has its own frame, and its shape is a
tapered super-quadric (:class:`SuperQuadric`) in that frame.  The trunk is the root of
the kinematic tree (6 DoF: translation and rotation); every other segment hangs from its
parent at a joint (3 rotational DoF)::

    trunk ─┬─ neck ── head
           ├─ r_upper_arm ── r_forearm ── r_hand
           ├─ l_upper_arm ── l_forearm ── l_hand
           ├─ r_thigh ── r_shank ── r_foot
           └─ l_thigh ── l_shank ── l_foot

Conventions
-----------
* World and body frame: Z up, metres; the subject faces -Y, the subject's left is +X
  (Blender's).  ``r_`` is the subject's right side (-X at rest).
* A segment's local z axis runs along the segment from its joint (z = 0) to its far end
  (z = z0).  At rest the arms are in a T-pose (right upper arm z = -X, left = +X), the legs
  hang (thigh z = -Z) and the feet point forward from the ankle (foot z = -Y).  The trunk
  frame's origin lies on its axis a little below the hip joints (where its super-quadric
  starts), its z runs up past the base of the neck.  :data:`REST_ROTATIONS` lists the
  rest frames; the joint angles of :func:`joint_angles_deg` are defined for them.
* ``Segment.offset`` is the joint position in the parent's frame; ``Segment.rest`` is the
  rotation from the parent frame to the child frame at rest: its columns are the child's
  axes written in the parent frame, so ``p_parent = offset + rest @ expm(r) @ p_child``.
* Pose: the world rotation of segment i is ``W_parent @ rest_i @ expm(rotations[i])``
  (``rotations`` are rotation vectors in radians, each in its own segment's frame;
  ``rotations[0]`` is the trunk's global rotation, applied after its rest); the trunk's
  origin is at ``root_translation + trunk.offset``.  The zero pose is the rest pose.

The paper's super-quadric (Section 2.1) is

    (x/x0)^2 + (y/y0)^2 = (1 + s z/z0) (1 - (1 - 2 z/z0)^d),   0 <= z <= z0,

so the cross-section at height z is an ellipse with semi-axes a(z) x0, a(z) y0 where
a(z)^2 is the right-hand side.  We implement exactly this equation (with ``|1 - 2z/z0|^d``
so that non-integer d works, and d = inf allowed).  Note that the paper's own list of
special cases does not all follow from it: d = 2, s = 0 is an ellipsoid and d = inf,
s = 0 a right elliptic cylinder, but d = inf, s = -1 gives a(z)^2 = 1 - z/z0, an elliptic
*paraboloid* (volume pi x0 y0 z0 / 2), not a cone (a cone needs the taper factor
squared).  The taper is linear in the cross-section *area*, not in its radius.
"""
from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, NamedTuple, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import MocapError

__all__ = [
    "ANTHROPOMETRIC_RATIOS",
    "BodyMesh",
    "BodyModel",
    "BodyModelError",
    "JOINTS",
    "JOINT_ANGLES",
    "PARENTS",
    "Pose",
    "REST_ROTATIONS",
    "SEGMENTS",
    "Segment",
    "SuperQuadric",
    "default_model",
    "joint_angles_deg",
    "matrix_to_rotvec",
    "rotvec_to_matrix",
]


class BodyModelError(MocapError):
    """A body model or pose (file, dictionary or parameter) is invalid."""


# --------------------------------------------------------------------------------------
# Tree layout
# --------------------------------------------------------------------------------------

SEGMENTS: tuple[str, ...] = (
    "trunk", "neck", "head",
    "r_upper_arm", "r_forearm", "r_hand",
    "l_upper_arm", "l_forearm", "l_hand",
    "r_thigh", "r_shank", "r_foot",
    "l_thigh", "l_shank", "l_foot",
)
"""Segment names, in model order (index = segment id)."""

PARENTS: tuple[int, ...] = (-1, 0, 1, 0, 3, 4, 0, 6, 7, 0, 9, 10, 0, 12, 13)
"""Parent segment index of each segment (-1 for the trunk, the root)."""

JOINTS: tuple[str, ...] = (
    "pelvis", "neck", "head",
    "r_shoulder", "r_elbow", "r_wrist",
    "l_shoulder", "l_elbow", "l_wrist",
    "r_hip", "r_knee", "r_ankle",
    "l_hip", "l_knee", "l_ankle",
)
"""Joint-centre names returned by :meth:`BodyModel.joints` (the ``joints.csv`` order).

pelvis = midpoint of the hip joints; neck = base of the neck (neck segment origin);
head = centre of the head segment (its origin + z0/2 along its axis); every other joint
is the origin of the segment it moves (shoulder = upper arm, elbow = forearm, wrist =
hand, hip = thigh, knee = shank, ankle = foot)."""

_N = len(SEGMENTS)
_SEG_INDEX = {name: i for i, name in enumerate(SEGMENTS)}


def _rot_y(deg: float) -> np.ndarray:
    return Rotation.from_euler("y", deg, degrees=True).as_matrix()


def _rot_x(deg: float) -> np.ndarray:
    return Rotation.from_euler("x", deg, degrees=True).as_matrix()


def _canonical_rest() -> np.ndarray:
    rest = np.repeat(np.eye(3)[None], _N, axis=0)
    # Arms in T-pose: right upper arm z = -X (local x = +Z, y = +Y), left z = +X
    # (local x = -Z, y = +Y); forearms and hands continue their parent.
    rest[3] = np.round(_rot_y(-90.0), 15)
    rest[6] = np.round(_rot_y(90.0), 15)
    # Legs hanging: thigh z = -Z, x = +X, y = -Y (forward); shank continues the thigh.
    rest[9] = np.round(_rot_x(180.0), 15)
    rest[12] = rest[9].copy()
    # Feet forward from the ankle: in the shank frame the foot z is the shank's +y
    # (world -Y); foot x = +X, foot y = +Z (up) in the world at rest.
    rest[11] = np.round(_rot_x(-90.0), 15)
    rest[14] = rest[11].copy()
    rest[np.abs(rest) < 1e-15] = 0.0
    rest.setflags(write=False)
    return rest


REST_ROTATIONS: np.ndarray = _canonical_rest()
"""(15, 3, 3) canonical rest rotations (parent -> child, see the module docstring) used by
:func:`default_model`; :func:`joint_angles_deg` is defined for these frames.  World axes of
each segment at rest: trunk / neck / head = identity; r arm: x=+Z, y=+Y, z=-X; l arm:
x=-Z, y=+Y, z=+X; thigh / shank: x=+X, y=-Y, z=-Z; foot: x=+X, y=+Z, z=-Y."""


# --------------------------------------------------------------------------------------
# Rotations
# --------------------------------------------------------------------------------------

def rotvec_to_matrix(rotvec) -> np.ndarray:
    """Rotation vectors (radians, axis * angle) -> rotation matrices.

    Parameters
    ----------
    rotvec : (..., 3) array

    Returns
    -------
    (..., 3, 3) array
    """
    r = np.array(rotvec, dtype=np.float64)          # a writable copy (scipy needs one)
    if r.shape[-1:] != (3,):
        raise ValueError(f"rotation vectors must have shape (..., 3), got {r.shape}")
    out = Rotation.from_rotvec(r.reshape(-1, 3)).as_matrix()
    return out.reshape(r.shape[:-1] + (3, 3))


def matrix_to_rotvec(matrix) -> np.ndarray:
    """Rotation matrices -> rotation vectors (radians, angle in [0, pi]).

    Parameters
    ----------
    matrix : (..., 3, 3) array

    Returns
    -------
    (..., 3) array
    """
    m = np.array(matrix, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {m.shape}")
    out = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_rotvec()
    return out.reshape(m.shape[:-2] + (3,))


# --------------------------------------------------------------------------------------
# Super-quadric
# --------------------------------------------------------------------------------------

_SIGMA_EPS = 1e-7          # keeps Newton away from the exact poles (0/0 derivatives)
_POLY_K = 32               # polyline samples of the side profile used to seed Newton
_NEWTON_ITERS = 3


def _fmt(v: float) -> str:
    return "inf" if math.isinf(v) else f"{v:.6g}"


@dataclass(frozen=True)
class SuperQuadric:
    """Tapered super-quadric of the paper (Section 2.1, Figure 3), in its local frame.

    ``(x/x0)^2 + (y/y0)^2 = a(z)^2 = (1 + s z/z0)(1 - |1 - 2 z/z0|^d)`` for
    ``0 <= z <= z0``: the cross-section at height z is an ellipse with semi-axes
    ``a(z) x0`` and ``a(z) y0``.  For d = inf, ``|1 - 2z/z0|^d`` is taken as 0 on the
    closed interval [0, z0], so the ends are flat elliptic caps.

    Attributes
    ----------
    x0, y0 : float
        Cross-section scale along local x and y, metres (the semi-axes where a = 1).
    z0 : float
        Length along local z, metres; the segment spans z in [0, z0].
    d : float
        Exponent (> 0; ``math.inf`` allowed): curvature of the radius profile.
        d = 2, s = 0 is an ellipsoid; d = inf, s = 0 an elliptic cylinder.
    s : float
        Taper (>= -1): a(z)^2 grows linearly by the factor (1 + s) from z = 0 to z0.
    """

    x0: float
    y0: float
    z0: float
    d: float = 4.0
    s: float = 0.0

    def __post_init__(self):
        vals = {}
        for name in ("x0", "y0", "z0", "d", "s"):
            try:
                v = float(getattr(self, name))
            except (TypeError, ValueError):
                raise BodyModelError(
                    f"super-quadric parameter {name} must be a number, got "
                    f"{getattr(self, name)!r}") from None
            vals[name] = v
            object.__setattr__(self, name, v)
        for name in ("x0", "y0", "z0"):
            if not (math.isfinite(vals[name]) and vals[name] > 0):
                raise BodyModelError(
                    f"super-quadric {name} must be a positive length in metres, got "
                    f"{vals[name]!r}")
        if not (vals["d"] > 0):
            raise BodyModelError(f"super-quadric exponent d must be > 0 (inf allowed), "
                                 f"got {vals['d']!r}")
        if not (math.isfinite(vals["s"]) and vals["s"] >= -1.0):
            raise BodyModelError(f"super-quadric taper s must be >= -1, got {vals['s']!r}")

    def __repr__(self) -> str:
        return (f"SuperQuadric(x0={self.x0:.6g}, y0={self.y0:.6g}, z0={self.z0:.6g}, "
                f"d={_fmt(self.d)}, s={self.s:.6g})")

    # ---- profile ---------------------------------------------------------------------

    @property
    def params(self) -> np.ndarray:
        """(5,) array ``[x0, y0, z0, d, s]``."""
        return np.array([self.x0, self.y0, self.z0, self.d, self.s])

    def _a2_of_t(self, t: np.ndarray) -> np.ndarray:
        """a^2 at normalised heights t = z/z0 (0 outside [0, 1])."""
        t = np.asarray(t, dtype=np.float64)
        inside = (t >= 0.0) & (t <= 1.0)
        tc = np.clip(t, 0.0, 1.0)
        if math.isinf(self.d):
            h = np.ones_like(tc)
        else:
            m = np.minimum(tc, 1.0 - tc)            # |1 - 2t| = 1 - 2m
            with np.errstate(divide="ignore"):
                h = -np.expm1(self.d * np.log1p(-2.0 * m))
        a2 = np.maximum((1.0 + self.s * tc) * h, 0.0)
        return np.where(inside, a2, 0.0)

    def profile(self, z) -> np.ndarray:
        """Cross-section scale a(z) (dimensionless; 0 outside [0, z0]).

        Parameters
        ----------
        z : (...) array
            Local heights in metres.
        """
        return np.sqrt(self._a2_of_t(np.asarray(z, dtype=np.float64) / self.z0))

    def _t_of_sigma(self, sigma: np.ndarray):
        """Height parameter t = z/z0 of the side curve and its first two derivatives.

        Finite d: ``t = (1 - cos(pi sigma)) / 2``, which makes the profile smooth through
        the poles (a ~ sigma there) and samples the ends densely.  d = inf (flat caps, no
        poles): ``t = sigma``, or ``t = 1 - (1 - sigma)^2`` when s = -1 so that the
        profile a = 1 - sigma stays smooth at the apex.
        """
        if not math.isinf(self.d):
            ps = np.pi * sigma
            return 0.5 * (1.0 - np.cos(ps)), 0.5 * np.pi * np.sin(ps), 0.5 * np.pi ** 2 * np.cos(ps)
        if self.s <= -1.0:
            return 1.0 - (1.0 - sigma) ** 2, 2.0 * (1.0 - sigma), np.full_like(sigma, -2.0)
        return np.array(sigma, dtype=np.float64), np.ones_like(sigma), np.zeros_like(sigma)

    def _side(self, sigma: np.ndarray):
        """Side profile a(sigma), da/dsigma, d2a/dsigma2 and t, dt/dsigma, d2t/dsigma2
        (see :meth:`_t_of_sigma` for the parameter)."""
        sg = np.clip(sigma, _SIGMA_EPS, 1.0 - _SIGMA_EPS)
        t, t1, t2 = self._t_of_sigma(sg)
        d = self.d
        if math.isinf(d):
            h, h1, h2 = np.ones_like(sg), np.zeros_like(sg), np.zeros_like(sg)
        else:
            # with t = (1 - cos(pi sigma))/2, the paper's 1 - 2t is c = cos(pi sigma)
            ps = np.pi * sg
            c, sn = np.cos(ps), np.sin(ps)
            w = np.sin(0.5 * np.pi * np.minimum(sg, 1.0 - sg)) ** 2   # |c| = 1 - 2w
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                logac = np.log1p(-2.0 * w)
                h = -np.expm1(d * logac)                            # 1 - |c|^d, accurately
                ac = np.abs(c)
                pdm2 = np.power(ac, d - 2.0)
                h1 = np.pi * d * sn * np.sign(c) * (pdm2 * ac)
                h2 = np.pi ** 2 * d * (pdm2 * ac * ac - (d - 1.0) * sn ** 2 * pdm2)
            h1 = np.nan_to_num(h1, nan=0.0, posinf=1e12, neginf=-1e12)
            h2 = np.nan_to_num(h2, nan=0.0, posinf=1e12, neginf=-1e12)
        s = self.s
        T = 1.0 + s * t
        T1 = s * t1
        T2 = s * t2
        g = np.maximum(T * h, 1e-300)
        g1 = T1 * h + T * h1
        g2 = T2 * h + 2.0 * T1 * h1 + T * h2
        a = np.sqrt(g)
        a1 = g1 / (2.0 * a)
        a2 = (g2 - 2.0 * a1 ** 2) / (2.0 * a)
        return a, a1, a2, t, t1, t2

    def _side_a(self, sigma: np.ndarray) -> np.ndarray:
        """Side profile a(sigma) including the ends (for d = inf: the cap rims)."""
        t = self._t_of_sigma(np.asarray(sigma, dtype=np.float64))[0]
        return np.sqrt(self._a2_of_t(t))

    def _side_t(self, sigma: np.ndarray) -> np.ndarray:
        return self._t_of_sigma(np.asarray(sigma, dtype=np.float64))[0]

    def support(self, v) -> np.ndarray:
        """Support function: max over the surface of ``v . p`` (local frame).

        Parameters
        ----------
        v : (3,) or (M, 3) array
            Directions in the local frame (need not be unit).

        Returns
        -------
        float or (M,) array, metres times |v|.
        """
        v = np.asarray(v, dtype=np.float64)
        single = v.ndim == 1
        v = np.atleast_2d(v)
        sigma = np.linspace(0.0, 1.0, 2049)
        a = self._side_a(sigma)
        t = self._side_t(sigma)
        lat = np.hypot(v[:, 0] * self.x0, v[:, 1] * self.y0)
        vals = a[None, :] * lat[:, None] + (v[:, 2] * self.z0)[:, None] * t[None, :]
        k = np.argmax(vals, axis=1)
        best = vals[np.arange(len(v)), k]
        # parabolic refinement around interior maxima
        ki = np.clip(k, 1, len(sigma) - 2)
        rows = np.arange(len(v))
        f0, f1, f2 = vals[rows, ki - 1], vals[rows, ki], vals[rows, ki + 1]
        den = f0 - 2.0 * f1 + f2
        ok = (k == ki) & (den < 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            off = np.where(ok, 0.5 * (f0 - f2) / np.where(ok, den, 1.0), 0.0)
        sig_ref = sigma[ki] + np.clip(off, -1, 1) * (sigma[1] - sigma[0])
        t_ref = self._side_t(sig_ref)
        ref = self._side_a(sig_ref) * lat + v[:, 2] * self.z0 * t_ref
        best = np.where(ok, np.maximum(best, ref), best)
        return float(best[0]) if single else best

    @property
    def max_profile(self) -> float:
        """max over z of a(z): the cross-section scale at its widest."""
        return float(self.support(np.array([1.0, 0.0, 0.0])) / self.x0)

    # ---- implicit / inside -----------------------------------------------------------

    def implicit(self, points) -> np.ndarray:
        """Implicit function: < 0 inside, 0 on the surface, > 0 outside (dimensionless).

        With ``rho^2 = (x/x0)^2 + (y/y0)^2`` and ``g = (2 z/z0 - 1)^2 - 1`` (negative
        for 0 < z < z0): ``max(rho^2 - a(z)^2, g)`` for 0 <= z <= z0 (the max makes the
        flat caps of d = inf exactly 0) and ``rho^2 + g`` (positive) outside.  For d = 2,
        s = 0 this is the ellipsoid's ``rho^2 + (2z/z0 - 1)^2 - 1`` everywhere.

        Parameters
        ----------
        points : (N, 3) array, local frame, metres.

        Returns
        -------
        (N,) array
        """
        p = np.asarray(points, dtype=np.float64)
        t = p[..., 2] / self.z0
        rho2 = (p[..., 0] / self.x0) ** 2 + (p[..., 1] / self.y0) ** 2
        g = (2.0 * t - 1.0) ** 2 - 1.0
        in_range = (t >= 0.0) & (t <= 1.0)
        return np.where(in_range, np.maximum(rho2 - self._a2_of_t(t), g), rho2 + g)

    def inside(self, points) -> np.ndarray:
        """(N,) bool: strictly inside (``implicit < 0``).  points: (N, 3) local, metres."""
        return self.implicit(points) < 0.0

    def volume(self) -> float:
        """Enclosed volume in m^3: ``pi x0 y0 z0 (1 + s/2) d / (d + 1)``."""
        frac = 1.0 if math.isinf(self.d) else self.d / (self.d + 1.0)
        return math.pi * self.x0 * self.y0 * self.z0 * frac * (1.0 + 0.5 * self.s)

    # ---- distance --------------------------------------------------------------------

    def distance(self, points) -> np.ndarray:
        """Approximate signed distance to the surface (metres; < 0 inside).

        Magnitude: the smallest of several distances from the point to actual surface
        points, so it is never below the true distance and is exact when the search finds
        the nearest point:

        1. In the meridian half-plane through the z axis that contains the point, the
           surface is the curve ``(R a(z'), z')`` (R: the section's radius in that
           direction); the nearest point on it is found by a polyline search (32
           samples, denser at the rounded ends) refined by Newton's method on the smooth
           profile parameter.  This is exact for circular cross-sections (x0 = y0); for
           d = inf the flat caps are exact segments.
        2. From there, Newton's method over the surface's two parameters (angle around,
           position along) moves the foot out of the half-plane, which makes elliptic
           sections exact as well where it converges; points inside get a second start
           on the minor axis (the flat side of a flattened section).
        3. For points inside, the distances along x and along y to the cross-section
           ellipse at the point's height.

        The sign comes from :meth:`implicit`, so it is always right, and points on the
        surface get 0 (to rounding).  Measured against a dense surface sampling (0.5 mm
        spacing), the error within 5 cm of the default model's segments, hand (x0/y0 =
        0.35) and trunk included, is at the sampling's own resolution (< 0.6 mm) inside
        and outside; far away it stays within about 1 mm.  Because every candidate is a
        real surface point, the result never under-estimates the distance (to rounding),
        which lets :meth:`BodyModel.surface_distance` prune segments by bounding boxes.

        Parameters
        ----------
        points : (N, 3) array, local frame, metres.

        Returns
        -------
        (N,) array, metres.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        if n == 0:
            return np.zeros(0)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        u, v = x / self.x0, y / self.y0
        rho = np.hypot(u, v)
        q = np.hypot(x, y)
        with np.errstate(divide="ignore", invalid="ignore"):
            Rr = np.where(rho > 0, q / np.where(rho > 0, rho, 1.0), min(self.x0, self.y0))
        theta0 = np.where(rho > 0, np.arctan2(v, u), 0.0 if self.x0 <= self.y0 else 0.5 * np.pi)

        K = _POLY_K
        sig_k = np.linspace(0.0, 1.0, K + 1)
        a_k = self._side_a(sig_k)
        t_k = self._side_t(sig_k)
        cap = math.isinf(self.d)
        if cap:
            a_k = np.concatenate([[0.0], a_k, [0.0]])
            t_k = np.concatenate([[0.0], t_k, [1.0]])
        z_k = self.z0 * t_k
        # 1. nearest polyline vertex in the half-plane (vertices scale with R): argmin over
        # k of |(q, z) - (R a_k, z_k)|^2 = const + a_k (R^2 a_k - 2 q R) + z_k (z_k - 2 z),
        # one (n, 4) @ (4, V) product
        coef = np.stack([Rr * Rr, -2.0 * q * Rr, -2.0 * z, np.ones(n)], axis=1)
        basis = np.stack([a_k * a_k, a_k, z_k, z_k * z_k])
        kv = np.argmin(coef @ basis, axis=1)
        nseg = len(a_k) - 1
        best_d2 = np.full(n, np.inf)
        kseg = np.zeros(n, dtype=np.int64)
        lam_b = np.zeros(n)
        cands = [np.clip(kv - 1, 0, nseg - 1), np.clip(kv, 0, nseg - 1)]
        if cap:   # the flat caps are single long segments: always test them
            cands += [np.zeros(n, dtype=np.int64), np.full(n, nseg - 1, dtype=np.int64)]
        for ks in cands:
            r0, r1 = Rr * a_k[ks], Rr * a_k[ks + 1]
            z0_, z1_ = z_k[ks], z_k[ks + 1]
            dr, dz = r1 - r0, z1_ - z0_
            wr, wz = q - r0, z - z0_
            den = dr * dr + dz * dz
            lam = np.clip((wr * dr + wz * dz) / np.where(den > 0, den, 1.0), 0.0, 1.0)
            d2 = (wr - lam * dr) ** 2 + (wz - lam * dz) ** 2
            better = d2 < best_d2
            best_d2 = np.where(better, d2, best_d2)
            kseg = np.where(better, ks, kseg)
            lam_b = np.where(better, lam, lam_b)
        # the nearest vertex is a true surface point
        mag = np.hypot(q - Rr * a_k[kv], z - z_k[kv])
        if cap:   # cap segments are exactly the surface
            on_cap = (kseg == 0) | (kseg == nseg - 1)
            mag = np.where(on_cap, np.minimum(mag, np.sqrt(best_d2)), mag)
            si = np.clip(kseg - 1, 0, K - 1)
            sig = np.where(kseg == 0, 0.0, np.where(kseg == nseg - 1, 1.0, (si + lam_b) / K))
        else:
            sig = (kseg + lam_b) / K

        # Newton on the side curve in the half-plane
        step_max = 1.0 / K
        for _ in range(_NEWTON_ITERS):
            a, a1, a2, t, t1, t2 = self._side(sig)
            Rc, R1, R2 = Rr * a, Rr * a1, Rr * a2
            Z, Z1, Z2 = self.z0 * t, self.z0 * t1, self.z0 * t2
            eR, eZ = Rc - q, Z - z
            f1 = eR * R1 + eZ * Z1
            jj = R1 * R1 + Z1 * Z1
            f2 = jj + eR * R2 + eZ * Z2
            use_n = f2 > 1e-3 * jj
            step = -f1 / np.where(use_n, f2, jj + 1e-300)
            step = np.clip(np.nan_to_num(step), -step_max, step_max)
            sig = np.clip(sig + step, 0.0, 1.0)
        a_f = self._side_a(sig)
        mag = np.minimum(mag, np.hypot(Rr * a_f - q, self.z0 * self._side_t(sig) - z))

        # 2. Newton over (theta, sigma) on the surface (only helps elliptic sections)
        f = self.implicit(p)
        ins = f < 0
        if self.x0 != self.y0:
            mag = np.minimum(mag, self._surface_newton(p, theta0, sig))
            if np.any(ins):
                # inside a flattened section the nearest point is often on the flat side:
                # a second start from the minor axis on the point's side
                pi_ = p[ins]
                if self.y0 < self.x0:
                    th_m = np.where(pi_[:, 1] >= 0, 0.5 * np.pi, -0.5 * np.pi)
                else:
                    th_m = np.where(pi_[:, 0] >= 0, 0.0, np.pi)
                sig_m = self._sigma_of_t(np.clip(pi_[:, 2] / self.z0, 0.0, 1.0))
                mag[ins] = np.minimum(mag[ins], self._surface_newton(pi_, th_m, sig_m))

        if np.any(ins):
            # 3. along x and along y to the cross-section ellipse at the point's height
            pi_ = p[ins]
            a_here = self.profile(pi_[:, 2])
            A, B = a_here * self.x0, a_here * self.y0
            with np.errstate(invalid="ignore", divide="ignore"):
                ex = A * np.sqrt(np.clip(1.0 - (pi_[:, 1] / B) ** 2, 0.0, 1.0)) - np.abs(pi_[:, 0])
                ey = B * np.sqrt(np.clip(1.0 - (pi_[:, 0] / A) ** 2, 0.0, 1.0)) - np.abs(pi_[:, 1])
            cap_in = np.minimum(np.nan_to_num(ex, nan=np.inf), np.nan_to_num(ey, nan=np.inf))
            mag[ins] = np.minimum(mag[ins], np.maximum(cap_in, 0.0))
        return np.sign(f) * mag

    def _sigma_of_t(self, t: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`_t_of_sigma` (t in [0, 1])."""
        t = np.clip(t, 0.0, 1.0)
        if not math.isinf(self.d):
            return np.arccos(1.0 - 2.0 * t) / np.pi
        if self.s <= -1.0:
            return 1.0 - np.sqrt(1.0 - t)
        return t

    def _surface_newton(self, p: np.ndarray, th: np.ndarray, sig: np.ndarray) -> np.ndarray:
        """Newton's method for the nearest surface point over (theta, sigma), from the
        given start; returns the smallest distance to a surface point met on the way."""
        n = len(p)
        th = np.array(th, dtype=np.float64)
        sig = np.array(sig, dtype=np.float64)
        best = np.full(n, np.inf)
        x0, y0, z0 = self.x0, self.y0, self.z0
        zero = np.zeros(n)
        dot = lambda u, w: np.einsum("ij,ij->i", u, w)
        for it in range(_NEWTON_ITERS + 1):
            a, a1, a2, t, t1, t2 = self._side(sig)
            c, sn = np.cos(th), np.sin(th)
            a_ex = self._side_a(sig)             # exact at the ends (cap rims for d = inf)
            S = np.stack([a_ex * x0 * c, a_ex * y0 * sn, z0 * self._side_t(sig)], 1)
            best = np.minimum(best, np.linalg.norm(S - p, axis=1))
            if it == _NEWTON_ITERS:
                break
            e = np.stack([a * x0 * c, a * y0 * sn, z0 * t], 1) - p
            St = np.stack([-a * x0 * sn, a * y0 * c, zero], 1)
            Ss = np.stack([a1 * x0 * c, a1 * y0 * sn, z0 * t1], 1)
            Stt = np.stack([-a * x0 * c, -a * y0 * sn, zero], 1)
            Sss = np.stack([a2 * x0 * c, a2 * y0 * sn, z0 * t2], 1)
            Sts = np.stack([-a1 * x0 * sn, a1 * y0 * c, zero], 1)
            gt, gs = dot(e, St), dot(e, Ss)
            htt, hss, hts = dot(St, St), dot(Ss, Ss), dot(St, Ss)
            ftt, fss, fts = htt + dot(e, Stt), hss + dot(e, Sss), hts + dot(e, Sts)
            newton = (ftt > 0) & (fss > 0) & (ftt * fss - fts * fts > 0)
            Htt = np.where(newton, ftt, htt) + 1e-12
            Hss = np.where(newton, fss, hss) + 1e-12
            Hts = np.where(newton, fts, hts)
            with np.errstate(divide="ignore", invalid="ignore"):
                det = Htt * Hss - Hts * Hts
                dth = -(Hss * gt - Hts * gs) / det
                dsg = -(Htt * gs - Hts * gt) / det
            th = th + np.clip(np.nan_to_num(dth), -0.5, 0.5)
            dsg = np.clip(np.nan_to_num(dsg), -1.0 / _POLY_K, 1.0 / _POLY_K)
            sig = np.clip(sig + dsg, 0.0, 1.0)
        return best

    # ---- mesh ------------------------------------------------------------------------

    def mesh(self, n_around: int = 24, n_along: int = 16) -> tuple[np.ndarray, np.ndarray]:
        """Closed, watertight triangle mesh of the surface in the local frame.

        Rings of ``n_around`` vertices (on the surface, at ``theta = 2 pi k / n_around``
        counter-clockwise about +z) at ``sigma = j / n_along``.  Finite d: heights
        ``t = (1 - cos pi sigma) / 2`` (denser near the rounded ends), rings
        j = 1 .. n_along-1 plus a vertex at each pole, ``V = n_around (n_along - 1) + 2``;
        d = inf: heights evenly spaced, rings j = 0 .. n_along (the cap rims) plus a
        cap-centre vertex at each end, ``V = n_around (n_along + 1) + 2``.  Vertex 0 is
        the bottom pole / cap centre, the last vertex the top one.  Faces wind
        counter-clockwise seen from outside (normals point outward).

        Returns
        -------
        vertices : (V, 3) float array, metres
        faces : (F, 3) int array
        """
        n_around, n_along = int(n_around), int(n_along)
        if n_around < 3 or n_along < 2:
            raise ValueError("mesh needs n_around >= 3 and n_along >= 2")
        if math.isinf(self.d):
            sig = np.arange(0, n_along + 1) / n_along
        else:
            sig = np.arange(1, n_along) / n_along
        a = self._side_a(sig)
        t = self._side_t(sig)
        theta = 2.0 * np.pi * np.arange(n_around) / n_around
        ct, st = np.cos(theta), np.sin(theta)
        nr = len(sig)
        ring = np.empty((nr, n_around, 3))
        ring[..., 0] = a[:, None] * self.x0 * ct[None, :]
        ring[..., 1] = a[:, None] * self.y0 * st[None, :]
        ring[..., 2] = (self.z0 * t)[:, None]
        verts = np.concatenate([[[0.0, 0.0, 0.0]], ring.reshape(-1, 3), [[0.0, 0.0, self.z0]]])
        faces = _tube_faces(nr, n_around)
        return verts, faces


def _tube_faces(n_rings: int, n_around: int) -> np.ndarray:
    """Faces of a capped tube: vertex 0 bottom centre, rings 1.., last vertex top centre."""
    k = np.arange(n_around)
    k1 = (k + 1) % n_around
    top = 1 + n_rings * n_around
    bottom = np.stack([np.zeros(n_around, int), 1 + k1, 1 + k], axis=1)
    j = np.arange(n_rings - 1)[:, None]
    v00 = 1 + j * n_around + k[None, :]
    v01 = 1 + j * n_around + k1[None, :]
    v10 = v00 + n_around
    v11 = v01 + n_around
    side = np.concatenate([np.stack([v00, v01, v11], -1).reshape(-1, 3),
                           np.stack([v00, v11, v10], -1).reshape(-1, 3)])
    last = 1 + (n_rings - 1) * n_around
    topf = np.stack([np.full(n_around, top), last + k, last + k1], axis=1)
    return np.concatenate([bottom, side, topf]).astype(np.int64)


# --------------------------------------------------------------------------------------
# Segments, poses, the model
# --------------------------------------------------------------------------------------

def _ro_array(value, shape, what: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise BodyModelError(f"{what} must be numeric, got {value!r}") from None
    if arr.shape != shape:
        raise BodyModelError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise BodyModelError(f"{what} contains NaN or infinite values")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Segment:
    """One rigid body segment.

    Attributes
    ----------
    name : str
    parent : int
        Index of the parent segment, -1 for the root (trunk).
    offset : (3,) array
        Joint position (this segment's origin) in the parent's frame, metres.
    rest : (3, 3) array
        Rotation parent frame -> this frame at rest (columns: this segment's axes in the
        parent frame).
    shape : SuperQuadric
        Shape in this segment's frame (z from the joint, 0, to the far end, z0).
    """

    name: str
    parent: int
    offset: np.ndarray
    rest: np.ndarray
    shape: SuperQuadric

    def __post_init__(self):
        object.__setattr__(self, "name", str(self.name))
        object.__setattr__(self, "parent", int(self.parent))
        object.__setattr__(self, "offset",
                           _ro_array(self.offset, (3,), f"segment '{self.name}' offset"))
        rest = _ro_array(self.rest, (3, 3), f"segment '{self.name}' rest rotation")
        if (not np.allclose(rest @ rest.T, np.eye(3), atol=1e-6)) or np.linalg.det(rest) < 0:
            raise BodyModelError(f"segment '{self.name}': rest must be a rotation matrix "
                                 "(orthonormal, determinant +1)")
        object.__setattr__(self, "rest", rest)
        if not isinstance(self.shape, SuperQuadric):
            raise BodyModelError(f"segment '{self.name}': shape must be a SuperQuadric")

    def __eq__(self, other) -> bool:
        if not isinstance(other, Segment):
            return NotImplemented
        return (self.name == other.name and self.parent == other.parent
                and np.array_equal(self.offset, other.offset)
                and np.array_equal(self.rest, other.rest) and self.shape == other.shape)

    __hash__ = None

    def to_dict(self) -> dict:
        sh = self.shape
        return {
            "name": self.name,
            "parent": self.parent,
            "offset": [float(v) for v in self.offset],
            "rest": [[float(v) for v in row] for row in self.rest],
            "shape": {"x0": sh.x0, "y0": sh.y0, "z0": sh.z0,
                      "d": "inf" if math.isinf(sh.d) else sh.d, "s": sh.s},
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> "Segment":
        try:
            sh = data["shape"]
            d = sh["d"]
            d = math.inf if isinstance(d, str) and d.strip().lower() in ("inf", "infinity") else d
            return cls(name=data["name"], parent=data["parent"], offset=data["offset"],
                       rest=data["rest"],
                       shape=SuperQuadric(sh["x0"], sh["y0"], sh["z0"], d, sh["s"]))
        except KeyError as exc:
            raise BodyModelError(f"body model segment is missing the key {exc}; expected "
                                 "name, parent, offset, rest, shape{x0,y0,z0,d,s}") from None
        except TypeError as exc:
            raise BodyModelError(f"body model segment is malformed: {exc}") from None


@dataclass(frozen=True, eq=False)
class Pose:
    """Pose of the 15-segment body.

    Attributes
    ----------
    root_translation : (3,) array
        World position of the trunk origin minus the trunk's offset, metres (in
        :func:`default_model` the trunk origin lies a little below the pelvis, where the
        trunk's super-quadric starts).
    rotations : (15, 3) array
        Rotation vector per segment (radians), in the segment's own frame, applied after
        its rest rotation; ``rotations[0]`` is the trunk's global rotation.
    """

    root_translation: np.ndarray
    rotations: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "root_translation",
                           _ro_array(self.root_translation, (3,), "pose root_translation"))
        object.__setattr__(self, "rotations",
                           _ro_array(self.rotations, (_N, 3), "pose rotations"))

    @classmethod
    def zero(cls, root_translation=(0.0, 0.0, 0.0)) -> "Pose":
        """The rest pose with the trunk origin at ``root_translation`` (metres)."""
        return cls(np.asarray(root_translation, dtype=np.float64), np.zeros((_N, 3)))

    def with_rotation(self, segment, rotvec) -> "Pose":
        """A copy with one segment's rotation vector (radians) replaced.

        ``segment`` is an index or a name from :data:`SEGMENTS`.
        """
        i = _SEG_INDEX[segment] if isinstance(segment, str) else int(segment)
        rot = np.array(self.rotations)
        rot[i] = np.asarray(rotvec, dtype=np.float64)
        return Pose(self.root_translation, rot)

    def with_translation(self, root_translation) -> "Pose":
        """A copy with the root translation (metres) replaced."""
        return Pose(root_translation, self.rotations)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Pose):
            return NotImplemented
        return (np.array_equal(self.root_translation, other.root_translation)
                and np.array_equal(self.rotations, other.rotations))

    __hash__ = None

    def to_dict(self) -> dict:
        return {"root_translation": [float(v) for v in self.root_translation],
                "rotations": {name: [float(v) for v in self.rotations[i]]
                              for i, name in enumerate(SEGMENTS)}}

    @classmethod
    def from_dict(cls, data: Mapping) -> "Pose":
        try:
            rots = data["rotations"]
            if isinstance(rots, Mapping):
                missing = [n for n in SEGMENTS if n not in rots]
                if missing:
                    raise BodyModelError(f"pose rotations lack segments {missing}")
                rots = [rots[n] for n in SEGMENTS]
            return cls(data["root_translation"], rots)
        except KeyError as exc:
            raise BodyModelError(f"pose is missing the key {exc}; expected "
                                 "root_translation and rotations") from None


class BodyMesh(NamedTuple):
    """Triangle mesh of the posed body (unpacks as a tuple).

    vertices : (V, 3) world positions, metres
    faces : (F, 3) int vertex indices, counter-clockwise seen from outside
    face_segment : (F,) int segment index of each face
    vertex_local : (V, 3) vertex positions in their segment's frame, metres (texture
        coordinates that move with the body)
    vertex_segment : (V,) int segment index of each vertex
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_segment: np.ndarray
    vertex_local: np.ndarray
    vertex_segment: np.ndarray


_FORMAT = "mocap.body_model"
_VERSION = 1


@dataclass(frozen=True, eq=False)
class BodyModel:
    """The articulated body: 15 :class:`Segment` s in :data:`SEGMENTS` order.

    Attributes
    ----------
    segments : tuple of Segment
        Names and parents must be :data:`SEGMENTS` and :data:`PARENTS`.
    """

    segments: tuple
    _offsets: np.ndarray = field(init=False, repr=False)
    _rests: np.ndarray = field(init=False, repr=False)
    _boxes: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        segs = tuple(self.segments)
        if len(segs) != _N:
            raise BodyModelError(f"a body model needs {_N} segments ({', '.join(SEGMENTS)}), "
                                 f"got {len(segs)}")
        for i, seg in enumerate(segs):
            if not isinstance(seg, Segment):
                raise BodyModelError(f"segment {i} is not a Segment")
            if seg.name != SEGMENTS[i] or seg.parent != PARENTS[i]:
                raise BodyModelError(
                    f"segment {i} must be '{SEGMENTS[i]}' with parent {PARENTS[i]}, got "
                    f"'{seg.name}' with parent {seg.parent}")
        object.__setattr__(self, "segments", segs)
        offs = np.stack([s.offset for s in segs])
        rests = np.stack([s.rest for s in segs])
        # local bounding boxes: half-extents in x, y and the z range [0, z0]
        boxes = np.array([[s.shape.max_profile * s.shape.x0, s.shape.max_profile * s.shape.y0,
                           s.shape.z0] for s in segs])
        boxes[:, :2] *= 1.0 + 1e-6
        boxes[:, :2] += 1e-9
        for arr in (offs, rests, boxes):
            arr.setflags(write=False)
        object.__setattr__(self, "_offsets", offs)
        object.__setattr__(self, "_rests", rests)
        object.__setattr__(self, "_boxes", boxes)

    def __eq__(self, other) -> bool:
        if not isinstance(other, BodyModel):
            return NotImplemented
        return all(a == b for a, b in zip(self.segments, other.segments))

    __hash__ = None

    def __repr__(self) -> str:
        return f"BodyModel(stature={self.stature:.4f} m, segments={len(self.segments)})"

    # ---- parameters ------------------------------------------------------------------

    @property
    def shapes(self) -> tuple[SuperQuadric, ...]:
        return tuple(s.shape for s in self.segments)

    @property
    def shape_array(self) -> np.ndarray:
        """(15, 5) array of ``[x0, y0, z0, d, s]`` per segment."""
        return np.stack([s.shape.params for s in self.segments])

    @property
    def offset_array(self) -> np.ndarray:
        """(15, 3) joint offsets (in each parent's frame), metres."""
        return np.array(self._offsets)

    def with_shapes(self, shapes: Sequence[SuperQuadric]) -> "BodyModel":
        """A copy with the 15 super-quadrics replaced."""
        if len(shapes) != _N:
            raise BodyModelError(f"with_shapes needs {_N} shapes, got {len(shapes)}")
        return BodyModel(tuple(Segment(s.name, s.parent, s.offset, s.rest, sh)
                               for s, sh in zip(self.segments, shapes)))

    def with_shape_array(self, params) -> "BodyModel":
        """A copy with shapes from a (15, 5) ``[x0, y0, z0, d, s]`` array."""
        p = np.asarray(params, dtype=np.float64)
        if p.shape != (_N, 5):
            raise BodyModelError(f"shape parameters must have shape ({_N}, 5), got {p.shape}")
        return self.with_shapes([SuperQuadric(*row) for row in p])

    def with_offsets(self, offsets) -> "BodyModel":
        """A copy with the (15, 3) joint offsets (metres, parent frames) replaced."""
        o = np.asarray(offsets, dtype=np.float64)
        if o.shape != (_N, 3):
            raise BodyModelError(f"offsets must have shape ({_N}, 3), got {o.shape}")
        return BodyModel(tuple(Segment(s.name, s.parent, o[i], s.rest, s.shape)
                               for i, s in enumerate(self.segments)))

    @property
    def segment_lengths(self) -> dict[str, float]:
        """Super-quadric length z0 of each segment, metres."""
        return {s.name: s.shape.z0 for s in self.segments}

    @property
    def bone_lengths(self) -> dict[str, float]:
        """Joint-to-joint length of each segment that has a child (trunk: pelvis to neck
        base, neck, upper arms, forearms, thighs, shanks), metres."""
        out = {}
        for i, s in enumerate(self.segments):
            children = [j for j, p in enumerate(PARENTS) if p == i]
            if i == 0:
                children = [1]
            if len(children) == 1:
                out[s.name] = float(np.linalg.norm(self._offsets[children[0]]))
        return out

    def _rest_extents(self) -> tuple[np.ndarray, np.ndarray]:
        """World z of each segment's highest and lowest surface point at rest (root 0)."""
        T = self.forward_kinematics(Pose.zero())
        up = T[:, :3, :3].transpose(0, 2, 1) @ np.array([0.0, 0.0, 1.0])   # (15, 3) local
        top = np.array([T[i, 2, 3] + s.shape.support(up[i]) for i, s in enumerate(self.segments)])
        bot = np.array([T[i, 2, 3] - s.shape.support(-up[i]) for i, s in enumerate(self.segments)])
        return top, bot

    @property
    def stature(self) -> float:
        """Standing height at rest, metres: from the sole (lowest surface point) to the
        top of the head (highest surface point)."""
        top, bot = self._rest_extents()
        return float(top.max() - bot.min())

    def standing_pose(self, xy=(0.0, 0.0), heading_rad: float = 0.0) -> Pose:
        """Rest pose standing on the ground plane z = 0 at ``xy`` (metres), turned by
        ``heading_rad`` about +Z (counter-clockwise seen from above)."""
        _, bot = self._rest_extents()
        rot = np.zeros((_N, 3))
        rot[0] = (0.0, 0.0, float(heading_rad))
        return Pose(np.array([xy[0], xy[1], -bot.min()], dtype=np.float64), rot)

    # ---- kinematics ------------------------------------------------------------------

    def forward_kinematics_batch(self, root_translation, rotations) -> np.ndarray:
        """World transforms of every segment for a batch of poses.

        Parameters
        ----------
        root_translation : (B, 3) array, metres
        rotations : (B, 15, 3) rotation vectors, radians

        Returns
        -------
        (B, 15, 4, 4) array: segment frame -> world (rotation columns = segment axes).
        """
        tr = np.asarray(root_translation, dtype=np.float64).reshape(-1, 3)
        rv = np.asarray(rotations, dtype=np.float64).reshape(-1, _N, 3)
        B = len(rv)
        local = self._rests[None] @ rotvec_to_matrix(rv)            # (B, 15, 3, 3)
        W = np.empty((B, _N, 3, 3))
        o = np.empty((B, _N, 3))
        W[:, 0] = local[:, 0]
        o[:, 0] = tr + self._offsets[0]
        for i in range(1, _N):
            p = PARENTS[i]
            W[:, i] = W[:, p] @ local[:, i]
            o[:, i] = o[:, p] + W[:, p] @ self._offsets[i]
        T = np.zeros((B, _N, 4, 4))
        T[:, :, :3, :3] = W
        T[:, :, :3, 3] = o
        T[:, :, 3, 3] = 1.0
        return T

    def forward_kinematics(self, pose: Pose) -> np.ndarray:
        """(15, 4, 4) world transforms (segment frame -> world) for one pose."""
        return self.forward_kinematics_batch(pose.root_translation[None],
                                             pose.rotations[None])[0]

    def joints_from_transforms(self, T) -> np.ndarray:
        """Joint centres (:data:`JOINTS` order) from (..., 15, 4, 4) transforms.

        Returns (..., 15, 3) world positions, metres.
        """
        T = np.asarray(T)
        o = T[..., :3, 3]
        J = np.array(o)
        J[..., 0, :] = 0.5 * (o[..., 9, :] + o[..., 12, :])
        J[..., 2, :] = o[..., 2, :] + T[..., 2, :3, 2] * (0.5 * self.segments[2].shape.z0)
        return J

    def joints(self, pose: Pose) -> np.ndarray:
        """(15, 3) world joint centres in :data:`JOINTS` order, metres."""
        return self.joints_from_transforms(self.forward_kinematics(pose))

    def joints_batch(self, root_translation, rotations) -> np.ndarray:
        """(B, 15, 3) joint centres for (B, 3) translations and (B, 15, 3) rotations."""
        return self.joints_from_transforms(
            self.forward_kinematics_batch(root_translation, rotations))

    # ---- geometry --------------------------------------------------------------------

    def local_meshes(self, n_around: int = 24, n_along: int = 16):
        """Per-segment local meshes: list of (vertices (V_i, 3), faces (F_i, 3))."""
        return [s.shape.mesh(n_around, n_along) for s in self.segments]

    def mesh(self, pose: Pose, n_around: int = 24, n_along: int = 16) -> BodyMesh:
        """World triangle mesh of the posed body; see :class:`BodyMesh`."""
        T = self.forward_kinematics(pose)
        parts = self.local_meshes(n_around, n_along)
        nv = np.array([len(v) for v, _ in parts])
        nf = np.array([len(f) for _, f in parts])
        vstart = np.concatenate([[0], np.cumsum(nv)[:-1]])
        local = np.concatenate([v for v, _ in parts])
        vseg = np.repeat(np.arange(_N), nv)
        faces = np.concatenate([f + vstart[i] for i, (_, f) in enumerate(parts)])
        fseg = np.repeat(np.arange(_N), nf)
        R = T[vseg, :3, :3]
        world = np.einsum("vij,vj->vi", R, local) + T[vseg, :3, 3]
        return BodyMesh(world, faces, fseg, local, vseg)

    def _world_boxes(self, T: np.ndarray, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned bounds (lo, hi), each (15, 3), of every segment's local
        bounding box, widened by ``margin`` metres."""
        b = self._boxes
        sx = np.array([-1.0, 1.0])
        corners = np.stack(np.meshgrid(sx, sx, [0.0, 1.0], indexing="ij"), -1).reshape(-1, 3)
        loc = corners[None] * b[:, None, :]                               # (15, 8, 3)
        world = np.einsum("sij,skj->ski", T[:, :3, :3], loc) + T[:, None, :3, 3]
        return world.min(axis=1) - margin, world.max(axis=1) + margin

    @staticmethod
    def _local64(T: np.ndarray, i: int, pts: np.ndarray) -> np.ndarray:
        """(M, 3) world points -> segment i's frame, float64."""
        return (pts - T[i, :3, 3]) @ T[i, :3, :3]

    def inside(self, pose: Pose, points) -> np.ndarray:
        """Segment containing each point, or -1 outside the body.

        Where segments overlap (at joints) the point goes to the segment whose implicit
        function (:meth:`SuperQuadric.implicit`) is most negative, i.e. that it is deepest
        inside in normalised terms.  Points are culled against each segment's world
        bounding box first; only the survivors are transformed and tested.

        Parameters
        ----------
        pose : Pose
        points : (N, 3) world points, metres

        Returns
        -------
        (N,) int array
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        T = self.forward_kinematics(pose)
        lo, hi = self._world_boxes(T, 1e-9)
        cols = [np.ascontiguousarray(pts[:, k]) for k in range(3)]
        best = np.zeros(len(pts))
        seg = np.full(len(pts), -1, dtype=np.int64)
        for i, s in enumerate(self.segments):
            m = (cols[0] >= lo[i, 0]) & (cols[0] <= hi[i, 0])
            m &= (cols[1] >= lo[i, 1]) & (cols[1] <= hi[i, 1])
            m &= (cols[2] >= lo[i, 2]) & (cols[2] <= hi[i, 2])
            idx = np.flatnonzero(m)
            if idx.size == 0:
                continue
            f = s.shape.implicit(self._local64(T, i, pts[idx]))
            better = f < best[idx]
            best[idx[better]] = f[better]
            seg[idx[better]] = i
        return seg

    def surface_distance(self, pose: Pose, points) -> np.ndarray:
        """Approximate signed distance to the body surface (union of segments), metres.

        The minimum over segments of :meth:`SuperQuadric.distance` (exact for the union
        outside; inside it is minus the depth below the nearest segment's surface, which
        under-estimates the depth where segments overlap).  Each point is first measured
        against the segment whose world bounding box is nearest; other segments are only
        evaluated where their box is nearer than that first estimate (the box distance is
        a lower bound, so the pruning changes nothing for points outside).

        Parameters
        ----------
        pose : Pose
        points : (N, 3) world points, metres

        Returns
        -------
        (N,) array, negative inside.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        T = self.forward_kinematics(pose)
        n = len(pts)
        lo, hi = self._world_boxes(T, 1e-9)
        cols = [np.ascontiguousarray(pts[:, k]) for k in range(3)]
        lb = np.zeros((_N, n))                     # distance to each world box: a lower bound
        for i in range(_N):
            acc = np.zeros(n)
            for k in range(3):
                e = np.maximum(np.maximum(lo[i, k] - cols[k], cols[k] - hi[i, k]), 0.0)
                acc += e * e
            lb[i] = np.sqrt(acc)
        first = np.argmin(lb, axis=0)
        best = np.full(n, np.inf)
        for i, s in enumerate(self.segments):
            idx = np.flatnonzero(first == i)
            if idx.size:
                best[idx] = s.shape.distance(self._local64(T, i, pts[idx]))
        bound = np.maximum(best, 0.0)
        for i, s in enumerate(self.segments):
            idx = np.flatnonzero((lb[i] <= bound) & (first != i))
            if idx.size:
                best[idx] = np.minimum(best[idx], s.shape.distance(self._local64(T, i, pts[idx])))
        return best

    # ---- serialisation ---------------------------------------------------------------

    def to_dict(self) -> dict:
        return {"format": _FORMAT, "version": _VERSION,
                "segments": [s.to_dict() for s in self.segments]}

    @classmethod
    def from_dict(cls, data: Mapping) -> "BodyModel":
        if not isinstance(data, Mapping) or "segments" not in data:
            raise BodyModelError("a body model dictionary needs a 'segments' list")
        if data.get("format", _FORMAT) != _FORMAT:
            raise BodyModelError(f"not a body model: format is {data.get('format')!r}, "
                                 f"expected {_FORMAT!r}")
        return cls(tuple(Segment.from_dict(s) for s in data["segments"]))

    def save_json(self, path) -> None:
        """Write the model as JSON (floats round-trip exactly)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n", encoding="utf-8")

    @classmethod
    def load_json(cls, path) -> "BodyModel":
        """Read a model written by :meth:`save_json`."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise BodyModelError(f"body model file {path} does not exist") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise BodyModelError(f"body model file {path} is not valid JSON ({exc}); "
                                 "write it with BodyModel.save_json") from None
        except OSError as exc:
            raise BodyModelError(f"body model file {path} cannot be read ({exc})") from None
        try:
            return cls.from_dict(data)
        except BodyModelError as exc:
            raise BodyModelError(f"body model file {path}: {exc}") from None
        except (TypeError, ValueError, KeyError, IndexError, AttributeError, OverflowError) as exc:
            raise BodyModelError(f"body model file {path}: malformed ({type(exc).__name__}: {exc}); "
                                 "write it with BodyModel.save_json") from None


# --------------------------------------------------------------------------------------
# Joint angles
# --------------------------------------------------------------------------------------

# (name, segment, component of the Euler decomposition, sign).  The trunk is decomposed
# intrinsically as Z-X-Y (heading first), every other joint as X-Y-Z, both about the
# segment's own axes (REST_ROTATIONS) relative to its rest.
_ANGLE_SPEC: tuple[tuple[str, int, int, float], ...] = (
    ("trunk_flexion", 0, 1, 1.0),
    ("trunk_lateral_bend", 0, 2, 1.0),
    ("trunk_rotation", 0, 0, 1.0),
    ("neck_flexion", 1, 0, 1.0),
    ("neck_lateral_bend", 1, 1, 1.0),
    ("neck_rotation", 1, 2, 1.0),
    ("r_shoulder_flexion", 3, 0, 1.0),
    ("r_shoulder_abduction", 3, 1, 1.0),
    ("r_shoulder_internal_rotation", 3, 2, -1.0),
    ("r_elbow_flexion", 4, 0, 1.0),
    ("l_shoulder_flexion", 6, 0, 1.0),
    ("l_shoulder_abduction", 6, 1, -1.0),
    ("l_shoulder_internal_rotation", 6, 2, 1.0),
    ("l_elbow_flexion", 7, 0, 1.0),
    ("r_hip_flexion", 9, 0, -1.0),
    ("r_hip_abduction", 9, 1, -1.0),
    ("r_hip_internal_rotation", 9, 2, -1.0),
    ("r_knee_flexion", 10, 0, 1.0),
    ("r_ankle_dorsiflexion", 11, 0, -1.0),
    ("l_hip_flexion", 12, 0, -1.0),
    ("l_hip_abduction", 12, 1, 1.0),
    ("l_hip_internal_rotation", 12, 2, 1.0),
    ("l_knee_flexion", 13, 0, 1.0),
    ("l_ankle_dorsiflexion", 14, 0, -1.0),
)

JOINT_ANGLES: tuple[str, ...] = tuple(s[0] for s in _ANGLE_SPEC)
"""The 24 joint angles of :func:`joint_angles_deg` (the acquisition benchmark's set)."""


def joint_angles_deg(pose: Pose) -> dict[str, float]:
    """24 named joint angles of a pose, degrees, all 0 at the rest pose (T-pose).

    Each angle is a component of an intrinsic Euler decomposition of the segment's
    rotation relative to its rest (``expm(rotations[i])``) about the segment's own axes
    (:data:`REST_ROTATIONS`), with a sign chosen so that left and right mirror:

    * trunk (global, Z-X-Y: heading first): ``trunk_rotation`` (about vertical, + turns
      to the subject's left), ``trunk_flexion`` (+ bends forward), ``trunk_lateral_bend``
      (+ bends to the subject's left).
    * neck (X-Y-Z, relative to the trunk): ``neck_flexion`` (+ forward),
      ``neck_lateral_bend`` (+ to the left), ``neck_rotation`` (+ turns left).
    * shoulders (X-Y-Z, relative to the T-pose): ``*_shoulder_flexion`` (horizontal:
      + swings the arm forward), ``*_shoulder_abduction`` (+ raises the arm above
      horizontal), ``*_shoulder_internal_rotation`` (+ turns a forward-bent forearm
      down).
    * elbows: ``*_elbow_flexion`` (+ bends the forearm forward in the T-pose).
    * hips (X-Y-Z): ``*_hip_flexion`` (+ thigh forward), ``*_hip_abduction`` (+ leg away
      from the midline), ``*_hip_internal_rotation`` (+ toes turn in).
    * knees: ``*_knee_flexion`` (+ shank backward).  ankles: ``*_ankle_dorsiflexion``
      (+ toes up).

    Head-on-neck and the wrists are not included.

    Parameters
    ----------
    pose : Pose

    Returns
    -------
    dict mapping :data:`JOINT_ANGLES` names to degrees.
    """
    rv = np.array(pose.rotations, dtype=np.float64)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)     # gimbal lock at exactly 90 deg
        eul = Rotation.from_rotvec(rv).as_euler("XYZ", degrees=True)
        eul[0] = Rotation.from_rotvec(rv[0]).as_euler("ZXY", degrees=True)
    return {name: float(sign * eul[seg, comp]) + 0.0 for name, seg, comp, sign in _ANGLE_SPEC}


# --------------------------------------------------------------------------------------
# Default model
# --------------------------------------------------------------------------------------

ANTHROPOMETRIC_RATIOS: dict[str, float] = {
    # Lengths and heights as fractions of stature H: Drillis & Contini (1966), as given in
    # Winter, "Biomechanics and Motor Control of Human Movement", Fig. 4.1.
    "upper_arm_length": 0.186,
    "forearm_length": 0.146,
    "hand_length": 0.108,
    "thigh_length": 0.245,
    "shank_length": 0.246,
    "foot_length": 0.152,
    "foot_width": 0.055,
    "ankle_height": 0.039,
    "knee_height": 0.285,
    "hip_height": 0.530,
    "shoulder_height": 0.818,
    "chin_height": 0.870,
    "head_height": 0.130,
    "shoulder_width": 0.259,        # between the shoulder joints
    "hip_width": 0.191,             # between the hip joints
    # Our choice (not Drillis & Contini): base of the neck (about C7 / suprasternal level).
    "neck_base_height": 0.840,
    # Cross-section scales (x0, y0 of the super-quadric) for an average build; our
    # choices, of the order of anthropometric breadths and depths.
    "trunk_x0": 0.092, "trunk_y0": 0.060,
    "neck_x0": 0.031, "neck_y0": 0.031,
    "head_x0": 0.045, "head_y0": 0.055,
    "upper_arm_x0": 0.027, "upper_arm_y0": 0.027,
    "forearm_x0": 0.023, "forearm_y0": 0.021,
    "hand_x0": 0.009, "hand_y0": 0.026,     # x = thickness (vertical), y = width
    "thigh_x0": 0.040, "thigh_y0": 0.041,
    "shank_x0": 0.028, "shank_y0": 0.030,
}
"""Anthropometric ratios (fraction of stature) used by :func:`default_model`."""

# Shape exponents and tapers (d, s) of the default model.
_DEFAULT_DS: dict[str, tuple[float, float]] = {
    "trunk": (6.0, 0.6), "neck": (4.0, 0.0), "head": (2.2, 0.0),
    "upper_arm": (4.0, -0.35), "forearm": (4.0, -0.5), "hand": (3.0, -0.2),
    "thigh": (4.0, -0.5), "shank": (4.0, -0.45), "foot": (3.0, -0.6),
}


def default_model(stature_m: float = 1.75, build: float = 1.0) -> BodyModel:
    """An average body of the given stature, from :data:`ANTHROPOMETRIC_RATIOS`.

    Segment lengths and joint positions scale with the stature; cross-sections of the
    trunk, neck, arms and legs also scale with ``build`` (1.0 average, 0.85 thin, 1.25
    heavy); head, hands and feet do not.  The foot's vertical half-height is set so that
    the sole lies exactly ``ankle_height`` below the ankle, hence ``stature`` equals
    ``stature_m``.

    Parameters
    ----------
    stature_m : float
        Standing height, metres (0.5 .. 2.5).
    build : float
        Girth factor (0.5 .. 2).
    """
    H = float(stature_m)
    b = float(build)
    if not (0.5 <= H <= 2.5):
        raise BodyModelError(f"stature must be between 0.5 and 2.5 m, got {stature_m!r}")
    if not (0.5 <= b <= 2.0):
        raise BodyModelError(f"build must be between 0.5 and 2.0 (1.0 = average), got {build!r}")
    r = {k: v * H for k, v in ANTHROPOMETRIC_RATIOS.items()}
    trunk_len = r["neck_base_height"] - r["hip_height"]
    neck_len = r["chin_height"] - r["neck_base_height"]
    shoulder_z = r["shoulder_height"] - r["hip_height"]

    def sq(kind: str, z0: float, girth: float, x0: float | None = None,
           y0: float | None = None) -> SuperQuadric:
        d, s = _DEFAULT_DS[kind]
        x0 = r[f"{kind}_x0"] * girth if x0 is None else x0
        y0 = r[f"{kind}_y0"] * girth if y0 is None else y0
        return SuperQuadric(x0, y0, z0, d, s)

    foot_d, foot_s = _DEFAULT_DS["foot"]
    foot_unit = SuperQuadric(1.0, 1.0, r["foot_length"], foot_d, foot_s)
    foot = SuperQuadric(0.5 * r["foot_width"], r["ankle_height"] / foot_unit.max_profile,
                        r["foot_length"], foot_d, foot_s)

    # Segments overlap at the joints, as in the paper's Figure 1: a super-quadric pinches
    # to a point at both ends of its z range, so a parent reaches past the joint into its
    # child (by about the child's radius) and every joint centre lies inside the body.
    # Without that the body falls apart into pieces at the joints (in the visual hull
    # too) and the joint centres sit on pinch points outside it.
    rest = REST_ROTATIONS
    crotch = 0.045 * H                 # the trunk starts this far below the hip joints
    trunk = sq("trunk", trunk_len + crotch + 0.025 * H, b)
    shoulder_zt = shoulder_z + crotch  # shoulder height in the trunk frame
    # shoulder joint centres: the table's spacing, but inside the trunk's side there
    # (of an average build, so that joint positions do not depend on the build)
    side = r["trunk_x0"] * float(trunk.profile(np.array([shoulder_zt]))[0])
    half_sw = min(0.5 * r["shoulder_width"], 0.97 * side)
    # hip joint centres are about 55% of the bitrochanteric breadth apart
    half_hw = 0.5 * 0.55 * r["hip_width"]

    def reach(child_x0: float) -> float:
        return 0.9 * child_x0

    fore, hand = sq("forearm", r["forearm_length"], b), sq("hand", r["hand_length"], 1.0)
    shank = sq("shank", r["shank_length"] + min(reach(foot.y0), 0.6 * r["ankle_height"]), b)
    segs = [
        Segment("trunk", -1, np.zeros(3), rest[0], trunk),
        Segment("neck", 0, [0.0, 0.0, trunk_len + crotch], rest[1],
                sq("neck", neck_len + 0.02 * H, b)),
        Segment("head", 1, [0.0, 0.0, neck_len], rest[2], sq("head", r["head_height"], 1.0)),
    ]
    for side, sx in (("r", -1.0), ("l", 1.0)):
        i0 = len(segs)
        segs += [
            Segment(f"{side}_upper_arm", 0, [sx * half_sw, 0.0, shoulder_zt], rest[i0],
                    sq("upper_arm", r["upper_arm_length"] + reach(fore.x0), b)),
            Segment(f"{side}_forearm", i0, [0.0, 0.0, r["upper_arm_length"]], rest[i0 + 1],
                    sq("forearm", r["forearm_length"] + reach(max(hand.x0, hand.y0)), b)),
            Segment(f"{side}_hand", i0 + 1, [0.0, 0.0, r["forearm_length"]], rest[i0 + 2], hand),
        ]
    for side, sx in (("r", -1.0), ("l", 1.0)):
        i0 = len(segs)
        segs += [
            Segment(f"{side}_thigh", 0, [sx * half_hw, 0.0, crotch], rest[i0],
                    sq("thigh", r["thigh_length"] + reach(shank.x0), b)),
            Segment(f"{side}_shank", i0, [0.0, 0.0, r["thigh_length"]], rest[i0 + 1], shank),
            Segment(f"{side}_foot", i0 + 1, [0.0, 0.0, r["shank_length"]], rest[i0 + 2], foot),
        ]
    return BodyModel(tuple(segs))
