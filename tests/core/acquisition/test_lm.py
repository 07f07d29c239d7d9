"""The batched-Jacobian Levenberg-Marquardt (acquisition.lm) against known minima and
against SciPy's least_squares on the same problems."""
from __future__ import annotations

import numpy as np

from mocap.core.acquisition.lm import levenberg_marquardt, levenberg_marquardt_scipy


def _decay_problem(seed: int = 3):
    """y = a exp(-b t) + c with noise: the residuals of (B, 3) parameter vectors at once."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0, 60)
    truth = np.array([2.5, 1.3, 0.4])
    y = truth[0] * np.exp(-truth[1] * t) + truth[2] + rng.normal(0.0, 0.01, t.size)

    def fun(P):
        P = np.atleast_2d(P)
        return P[:, :1] * np.exp(-P[:, 1:2] * t[None]) + P[:, 2:3] - y[None]
    return fun, truth


def test_lm_finds_the_known_minimum_like_scipy():
    fun, truth = _decay_problem()
    p0 = np.array([1.0, 0.5, 0.0])
    p, cost = levenberg_marquardt(fun, p0, iterations=60)
    q, cost_q = levenberg_marquardt_scipy(fun, p0, iterations=60)
    assert np.allclose(p, truth, atol=0.05)
    assert np.allclose(p, q, atol=1e-4)
    assert abs(cost - cost_q) <= 1e-6 * max(cost_q, 1e-12) + 1e-10
    assert np.isclose(cost, float(np.sum(fun(p) ** 2)))


def test_lm_on_the_rosenbrock_valley():
    """Residuals (10 (y - x^2), 1 - x): a curved valley whose minimum is (1, 1), cost 0."""
    def fun(P):
        P = np.atleast_2d(P)
        return np.stack([10.0 * (P[:, 1] - P[:, 0] ** 2), 1.0 - P[:, 0]], axis=1)
    p, cost = levenberg_marquardt(fun, np.array([-1.2, 1.0]), iterations=200)
    q, _ = levenberg_marquardt_scipy(fun, np.array([-1.2, 1.0]), iterations=200)
    assert np.allclose(p, [1.0, 1.0], atol=1e-4) and cost < 1e-8
    assert np.allclose(q, [1.0, 1.0], atol=1e-4)


def test_lm_never_returns_a_worse_point_than_its_start():
    fun, _ = _decay_problem(5)
    p0 = np.array([2.4, 1.2, 0.41])
    _, cost = levenberg_marquardt(fun, p0, iterations=1)
    assert cost <= float(np.sum(fun(p0) ** 2))
