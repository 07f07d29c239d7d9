"""The tapered super-quadric (paper Section 2): the shape of every body segment, its
surface, inside test and distance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import MocapError

__all__ = ['BodyModelError', 'SuperQuadric']


class BodyModelError(MocapError):
    """A body model or pose (file, dictionary or parameter) is invalid."""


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

    def mean_radius(self) -> float:
        """Radius in metres of the circular cylinder of the same length and volume: one
        girth figure per segment that its taper, squareness and ellipticity do not change
        (the square root of the mean cross-section area over pi)."""
        return math.sqrt(self.volume() / (math.pi * self.z0))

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
