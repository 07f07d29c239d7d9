"""Bundle adjustment of a rig and the board poses it saw: sparse Levenberg-Marquardt.

The unknowns are each camera's pose (Rodrigues vector + translation, world -> camera; the
gauge camera ``root`` is held fixed), optionally its intrinsics (any subset of fx fy cx cy
k1 k2 p1 p2 [k3]), and every adjusted frame's board pose (board -> world).  Each corner
observation depends on one camera and one frame only, so the normal equations have the
classic arrow shape: a small dense camera block (8 cameras x 15 parameters = 120 unknowns)
and a block-diagonal 6x6 frame block.  Each iteration eliminates the frames (Schur
complement, Triggs et al., "Bundle adjustment: a modern synthesis", 2000, section 6.1),
solves the reduced camera system exactly, and back-substitutes; the robust ``soft_l1``
loss of scale ``f_scale`` on each corner's pixel distance is handled by iteratively
reweighted least squares (the weights are the loss's derivative, so the fixed point is a
stationary point of the robust cost).  The Jacobian is built by central differences on all
cameras (or all frames) at once: one perturbed parameter per camera moves only that
camera's observations, so 2 x (6 + free intrinsics + 6) residual evaluations give it whole.

Why not ``scipy.optimize.least_squares``: its TRF solver with a sparse Jacobian solves each
step inexactly (LSMR); on a rig whose lenses are refined with the poses (focal length,
principal point and the cameras' distances nearly trade off when the board is small in the
image) it crept along the valley floor and was still moving focal lengths by 0.5 % after
300 evaluations (648x484 benchmark: 21-37 mm camera centre errors, cost within 0.1 % of
its minimum).  The exact reduced solve converges in a few tens of iterations.

An optional Gaussian prior on the intrinsics (``intr_prior``: the values and their
standard deviations, ``inf`` for none) enters as extra residuals ``(x - x0) / sigma``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["rodrigues_batch", "project", "BAProblem", "bundle_adjust"]


def rodrigues_batch(r_n3) -> np.ndarray:
    """Rodrigues vectors (N, 3) radians -> rotation matrices (N, 3, 3), vectorised."""
    r = np.asarray(r_n3, dtype=np.float64).reshape(-1, 3)
    th = np.linalg.norm(r, axis=1)
    small = th < 1e-12
    k = r / np.where(small, 1.0, th)[:, None]
    Kx = np.zeros((len(r), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx[:, 1, 0], Kx[:, 2, 0], Kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s = np.where(small, 0.0, np.sin(th))[:, None, None]
    c = np.where(small, 0.0, 1 - np.cos(th))[:, None, None]
    return np.eye(3) + s * Kx + c * (Kx @ Kx)


def project(Xc, intr, n_dist):
    """Camera-frame points (M, 3) -> pixels (M, 2) with per-row intrinsics (M, 4 + n_dist)
    (OpenCV's model: fx fy cx cy k1 k2 p1 p2 [k3])."""
    x = Xc[:, 0] / Xc[:, 2]
    y = Xc[:, 1] / Xc[:, 2]
    k1, k2, p1, p2 = intr[:, 4], intr[:, 5], intr[:, 6], intr[:, 7]
    k3 = intr[:, 8] if n_dist == 5 else 0.0
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([intr[:, 0] * xd + intr[:, 2], intr[:, 1] * yd + intr[:, 3]], axis=1)


@dataclass
class BAProblem:
    """The observations of a bundle adjustment.

    ``obj`` (M, 3) board points, ``uv`` (M, 2) their detected pixels, ``cam`` (M,) camera
    index, ``fidx`` (M,) index into the ``F`` adjusted frames; ``C`` cameras, ``root`` the
    fixed one; ``n_dist`` 4 or 5 distortion terms; ``refine``: adjust the intrinsics whose
    indices are in ``free`` (into fx fy cx cy k1 k2 p1 p2 [k3]).
    """

    obj: np.ndarray
    uv: np.ndarray
    cam: np.ndarray
    fidx: np.ndarray
    C: int
    F: int
    root: int
    n_dist: int
    refine: bool
    free: tuple = ()

    @property
    def n_free(self) -> int:
        return len(self.free) if self.refine else 0

    def unpack(self, x, intr0):
        """Parameter vector (other cameras' 6, then [intrinsics], then frames' 6) -> arrays."""
        C, F, nf = self.C, self.F, self.n_free
        others = [c for c in range(C) if c != self.root]
        cams = np.zeros((C, 6))
        cams[others] = x[: 6 * (C - 1)].reshape(-1, 6)
        o = 6 * (C - 1)
        intr = np.array(intr0, dtype=np.float64)
        if nf:
            intr[:, list(self.free)] = x[o: o + C * nf].reshape(C, nf)
            o += C * nf
        return cams, intr, x[o: o + 6 * F].reshape(F, 6)

    def pack(self, cams, intr, frames) -> np.ndarray:
        others = [c for c in range(self.C) if c != self.root]
        parts = [cams[others].ravel()]
        if self.n_free:
            parts.append(intr[:, list(self.free)].ravel())
        return np.concatenate(parts + [frames.ravel()])

    def errors(self, cams, intr, frames) -> np.ndarray:
        """Reprojected minus detected pixels (M, 2)."""
        Rc, Rf = rodrigues_batch(cams[:, :3]), rodrigues_batch(frames[:, :3])
        Xw = np.einsum("mij,mj->mi", Rf[self.fidx], self.obj) + frames[self.fidx, 3:]
        Xc = np.einsum("mij,mj->mi", Rc[self.cam], Xw) + cams[self.cam, 3:]
        return project(Xc, intr[self.cam], self.n_dist) - self.uv

    def residuals(self, x, intr0):
        """Flat residuals (2M,) of the parameter vector ``x`` (see :meth:`unpack`)."""
        return self.errors(*self.unpack(x, intr0)).ravel()


class _Groups:
    """Sums of per-observation arrays by a group key (sorted once, ``np.add.reduceat``),
    computed in chunks of observations so that no (M, p, p) product is ever whole."""

    CHUNK = 32768

    def __init__(self, key, n):
        self.order = np.argsort(key, kind="stable")
        self.key = np.asarray(key)[self.order]
        self.n = n

    def sum(self, fn, shape):
        """Sum over each group of ``fn(idx)`` ((len(idx),) + shape) for observation indices."""
        out = np.zeros((self.n,) + tuple(shape))
        for s in range(0, len(self.order), self.CHUNK):
            idx, k = self.order[s:s + self.CHUNK], self.key[s:s + self.CHUNK]
            starts = np.r_[0, np.nonzero(np.diff(k))[0] + 1]
            out[k[starts]] += np.add.reduceat(fn(idx), starts, axis=0)
        return out


def _normal_equations(Jc, Jf, w, e, by_cam, by_frame, by_pair, F, C, pc):
    """U (C, pc, pc), V (F, 6, 6), W (F, C * pc, 6), gc (C, pc), gf (F, 6) of J^T W J, J^T W e."""
    wc, wf = lambda i: Jc[i] * w[i, None, None], lambda i: Jf[i] * w[i, None, None]
    U = by_cam.sum(lambda i: np.einsum("mri,mrj->mij", wc(i), Jc[i]), (pc, pc))
    V = by_frame.sum(lambda i: np.einsum("mri,mrj->mij", wf(i), Jf[i]), (6, 6))
    W = by_pair.sum(lambda i: np.einsum("mri,mrj->mij", wc(i), Jf[i]), (pc, 6)).reshape(F, C * pc, 6)
    gc = by_cam.sum(lambda i: np.einsum("mri,mr->mi", wc(i), e[i]), (pc,))
    gf = by_frame.sum(lambda i: np.einsum("mri,mr->mi", wf(i), e[i]), (6,))
    return U, V, W, gc, gf


def _soft_l1(e2, s):
    """soft_l1 cost and IRLS weight of squared pixel distances ``e2`` at scale ``s``."""
    z = e2 / (s * s)
    q = np.sqrt(1.0 + z)
    return 2.0 * s * s * (q - 1.0), 1.0 / q


def bundle_adjust(prob: BAProblem, cams0, intr0, frames0, *, max_iter: int = 100, f_scale: float = 1.0,
                  intr_prior=None, tol: float = 1e-10, info: dict | None = None, covariance: bool = False):
    """Solve ``prob`` from the start values (module docstring).

    ``cams0`` (C, 6) rvec + tvec world -> camera (the root's is kept), ``intr0`` (C, 4 +
    n_dist), ``frames0`` (F, 6) board -> world.  ``intr_prior``: ``(values (C, 4 + n_dist),
    sigmas (C, 4 + n_dist))`` or None.  Returns ``(cams, intr, frames, errors (M, 2) px)``;
    ``info`` (a dict) receives ``iterations``, ``cost`` and ``converged``, and with
    ``covariance`` ``covariance``: (C * pc, C * pc) the covariance of all cameras'
    parameters (camera by camera: rvec, tvec, free intrinsics) for unit pixel noise, frames
    marginalised (the inverse of the reduced camera system; the root's pose rows are zero),
    and ``camera_covariance``: its (C, pc, pc) diagonal blocks.
    """
    C, F, M = prob.C, prob.F, len(prob.cam)
    free = list(prob.free) if prob.refine else []
    nf = len(free)
    pc = 6 + nf
    cams = np.array(cams0, dtype=np.float64)
    intr = np.array(intr0, dtype=np.float64)
    frames = np.array(frames0, dtype=np.float64)
    by_cam, by_frame = _Groups(prob.cam, C), _Groups(prob.fidx, F)
    by_pair = _Groups(prob.fidx * C + prob.cam, F * C)
    active = np.ones((C, pc), bool)
    active[prob.root, :6] = False
    active = active.ravel()
    if intr_prior is not None and nf:
        p_val = np.asarray(intr_prior[0], float)[:, free]
        p_w = 1.0 / np.asarray(intr_prior[1], float)[:, free] ** 2  # inf sigma -> 0
    else:
        p_val = p_w = None

    def cost_of(e, cams, intr):
        rho, w = _soft_l1(np.sum(e * e, axis=1), f_scale)
        c = float(rho.sum())
        if p_w is not None:
            c += float(np.sum(p_w * (intr[:, free] - p_val) ** 2))
        return c, w

    def jacobians():
        Jc = np.zeros((M, 2, pc))
        Jf = np.zeros((M, 2, 6))
        h = 1e-6
        for j in range(6):
            a, b = cams.copy(), cams.copy()
            a[:, j] += h
            b[:, j] -= h
            Jc[:, :, j] = (prob.errors(a, intr, frames) - prob.errors(b, intr, frames)) / (2 * h)
            a, b = frames.copy(), frames.copy()
            a[:, j] += h
            b[:, j] -= h
            Jf[:, :, j] = (prob.errors(cams, intr, a) - prob.errors(cams, intr, b)) / (2 * h)
        for jj, j in enumerate(free):
            hs = 1e-6 * np.maximum(1.0, np.abs(intr[:, j]))
            a, b = intr.copy(), intr.copy()
            a[:, j] += hs
            b[:, j] -= hs
            Jc[:, :, 6 + jj] = (prob.errors(cams, a, frames) - prob.errors(cams, b, frames)) / (2 * hs[prob.cam, None])
        return Jc, Jf

    e = prob.errors(cams, intr, frames)
    cost, w = cost_of(e, cams, intr)
    lam, it, converged = 1e-4, 0, False
    while it < max_iter:
        it += 1
        Jc, Jf = jacobians()
        U, V, Wf, gc, gf = _normal_equations(Jc, Jf, w, e, by_cam, by_frame, by_pair, F, C, pc)
        if p_w is not None:
            idx = np.arange(nf)
            U[:, 6 + idx, 6 + idx] += p_w
            gc[:, 6:] += p_w * (intr[:, free] - p_val)
        Ud = np.zeros((C * pc, C * pc))
        for c in range(C):
            Ud[c * pc:(c + 1) * pc, c * pc:(c + 1) * pc] = U[c]
        dU, dV = np.diagonal(Ud).copy(), np.diagonal(V, axis1=1, axis2=2).copy()
        improved = False
        while lam < 1e12:
            Ad = Ud + np.diag(lam * dU + 1e-12)
            Vd = V + (lam * dV + 1e-12)[:, :, None] * np.eye(6)
            Vinv = np.linalg.solve(Vd, np.broadcast_to(np.eye(6), Vd.shape))
            WVi = np.einsum("fai,fij->faj", Wf, Vinv)
            S = Ad - np.einsum("faj,fbj->ab", WVi, Wf)
            rhs = -(gc.ravel() - np.einsum("faj,fj->a", WVi, gf))
            dc = np.zeros(C * pc)
            try:
                dc[active] = np.linalg.solve(S[np.ix_(active, active)], rhs[active])
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            df = -np.einsum("fij,fj->fi", Vinv, gf + np.einsum("fai,a->fi", Wf, dc))
            d = dc.reshape(C, pc)
            cams_n, intr_n, frames_n = cams.copy(), intr.copy(), frames + df
            cams_n[:, :6] += d[:, :6]
            if nf:
                intr_n[:, free] += d[:, 6:]
            e_n = prob.errors(cams_n, intr_n, frames_n)
            cost_n, w_n = cost_of(e_n, cams_n, intr_n)
            if np.isfinite(cost_n) and cost_n <= cost:
                rel = (cost - cost_n) / max(cost, 1e-300)
                step = max(np.abs(d[:, :6]).max(initial=0.0), np.abs(df).max(initial=0.0))
                cams, intr, frames, e, w = cams_n, intr_n, frames_n, e_n, w_n
                cost = cost_n
                lam = max(lam / 3.0, 1e-9)
                improved = True
                if rel < tol or step < 1e-10:
                    converged = True
                break
            lam *= 4.0
        if not improved or converged:
            converged = True
            break
    if info is not None:
        info.update(iterations=it, cost=cost, converged=converged)
        if covariance:
            full = _camera_covariance(prob, jacobians, w, active, p_w, C, F, pc, nf, by_cam, by_frame, by_pair)
            info["covariance"] = full
            info["camera_covariance"] = np.stack([full[c * pc:(c + 1) * pc, c * pc:(c + 1) * pc] for c in range(C)])
    return cams, intr, frames, e


def _camera_covariance(prob, jacobians, w, active, p_w, C, F, pc, nf, by_cam, by_frame, by_pair):
    """(J^T W J)^-1 of all cameras' parameters with the frames eliminated (unit pixel variance),
    (C * pc, C * pc), camera by camera (rvec, tvec, free intrinsics); the root's pose rows zero."""
    Jc, Jf = jacobians()
    U, V, Wf, _, _ = _normal_equations(Jc, Jf, w, np.zeros((len(w), 2)), by_cam, by_frame, by_pair, F, C, pc)
    if p_w is not None:
        idx = np.arange(nf)
        U[:, 6 + idx, 6 + idx] += p_w
    A = np.zeros((C * pc, C * pc))
    for c in range(C):
        A[c * pc:(c + 1) * pc, c * pc:(c + 1) * pc] = U[c]
    # pseudo-inverse: a frame left with a corner or two after the outlier rejection has a
    # singular block (its pose is then not determined; it adds nothing to the cameras)
    Vinv = np.linalg.pinv(V, hermitian=True)
    S = A - np.einsum("fai,fij,fbj->ab", Wf, Vinv, Wf)
    cov = np.zeros_like(S)
    cov[np.ix_(active, active)] = np.linalg.pinv(S[np.ix_(active, active)])
    return cov
