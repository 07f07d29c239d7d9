"""A small Levenberg-Marquardt whose forward-difference Jacobian is one batched call of
the residual function (all n+1 parameter vectors at once, on whole arrays): the solver of
every fit in acquisition.  It stays beside SciPy's ``least_squares`` because it is faster
on these small problems, where SciPy's per-call overhead dominates: ``bench_acquisition``
times both on the paper's protocol (``acq_lm_speedup_vs_scipy``); :func:`levenberg_marquardt_scipy` is the
reference.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

def levenberg_marquardt(fun_batch: Callable[[np.ndarray], np.ndarray], p0: np.ndarray, *, iterations: int = 40,
        eps: float = 1e-6, tol: float = 1e-10, lam0: float = 1e-3) -> tuple[np.ndarray, float]:
    """Minimise ``|r(p)|^2`` by Levenberg-Marquardt with a forward-difference Jacobian
    evaluated in one batch.

    ``fun_batch`` maps (B, n) parameter vectors to (B, m) residuals.  Returns (p, cost)
    with cost = sum of squared residuals.
    """
    p = np.array(p0, dtype=np.float64)
    n = p.size
    lam = lam0
    r = fun_batch(p[None])[0]
    cost = float(r @ r)
    E = np.eye(n) * eps
    for _ in range(iterations):
        R = fun_batch(np.vstack([p[None], p[None] + E]))
        r = R[0]
        Jm = (R[1:] - r[None]).T / eps                   # (m, n)
        g = Jm.T @ r
        H = Jm.T @ Jm
        dia = np.diag(H).copy()
        improved = False
        for _t in range(8):
            A = H + lam * (np.diag(np.maximum(dia, 1e-9)) + 1e-12 * np.eye(n))
            try:
                step = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            q = p + step
            rq = fun_batch(q[None])[0]
            cq = float(rq @ rq)
            if cq < cost:
                improved = True
                rel = (cost - cq) / max(cost, 1e-300)
                p, cost = q, cq
                lam = max(lam / 3, 1e-9)
                break
            lam *= 10
        if not improved or rel < tol:
            break
    return p, cost


def levenberg_marquardt_scipy(fun_batch: Callable[[np.ndarray], np.ndarray], p0: np.ndarray, *, iterations: int = 40,
              eps: float = 1e-6, tol: float = 1e-10, lam0: float = 1e-3) -> tuple[np.ndarray, float]:
    """The same problem through SciPy's ``least_squares`` (MINPACK's Levenberg-Marquardt,
    or the trust-region method where there are fewer residuals than parameters), with the
    same batched forward-difference Jacobian: the reference that the tests compare
    :func:`levenberg_marquardt` with and that ``bench_acquisition`` times (``acq_lm_speedup_vs_scipy``).
    ``lam0`` is unused (MINPACK chooses its own damping)."""
    from scipy.optimize import least_squares

    p0 = np.array(p0, dtype=np.float64)
    E = np.eye(p0.size) * eps

    def fun(p):
        return fun_batch(p[None])[0]

    def jac(p):
        R = fun_batch(np.vstack([p[None], p[None] + E]))
        return (R[1:] - R[0][None]).T / eps

    m = fun(p0).size
    res = least_squares(fun, p0, jac=jac, method="lm" if m >= p0.size else "trf", ftol=tol, xtol=tol,
                        max_nfev=4 * iterations)
    return res.x, float(2.0 * res.cost)
