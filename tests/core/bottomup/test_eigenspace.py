"""Voxel graph and Laplacian eigenmap: degrees, bridging, analytic spectra, solvers agree."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mocap.core.bottomup.eigenspace import EigenmapError, laplacian_eigenmap, subspace_angles_deg, voxel_graph
from mocap.core.vision.voxels import Voxels


def _vox(ijk, h=0.02, shape=None):
    ijk = np.asarray(ijk, dtype=np.int32)
    shape = shape or tuple(int(s) for s in ijk.max(axis=0) + 3)
    return Voxels(np.zeros(3), h, ijk, shape)


def _box(nx, ny, nz, off=(0, 0, 0)):
    return np.argwhere(np.ones((nx, ny, nz), dtype=bool)) + np.asarray(off)


def test_graph_degrees_26_18_6():
    v = _vox(_box(3, 3, 3) + 1)
    centre = int(np.flatnonzero((v.indices == 2).all(axis=1))[0])
    corner = int(np.flatnonzero((v.indices == 1).all(axis=1))[0])
    for nb, c_deg, k_deg in ((26, 26, 7), (18, 18, 6), (6, 6, 3)):
        g = voxel_graph(v, neighbourhood=nb)
        assert g.degree[centre] == c_deg and g.degree[corner] == k_deg
        assert (g.weights != g.weights.T).nnz == 0          # symmetric
        assert g.weights.diagonal().max() == 0              # no self loops


def test_heat_weights_and_lengths():
    v = _vox([[1, 1, 1], [2, 1, 1], [2, 2, 1], [3, 2, 2]])
    g = voxel_graph(v, weights="heat", max_gap_m=0.0)
    W = g.weights.toarray()
    assert W[0, 1] == pytest.approx(math.exp(-0.5))          # face neighbour (d = 1 voxel)
    assert W[0, 2] == pytest.approx(math.exp(-1.0))          # edge neighbour (d^2 = 2)
    assert W[1, 3] == pytest.approx(math.exp(-1.5))          # corner neighbour (d^2 = 3)
    L = g.lengths.toarray()
    assert L[0, 2] == pytest.approx(0.02 * math.sqrt(2))
    assert L[1, 3] == pytest.approx(0.02 * math.sqrt(3))


def test_components_bridged_across_small_gaps_and_dropped_beyond():
    a = _box(6, 6, 6, (1, 1, 1))
    b = _box(4, 4, 4, (10, 2, 2))           # 3 empty cells between: a 4-voxel (8 cm) gap
    far = _box(3, 3, 3, (30, 2, 2))         # 40 cm away
    speck = np.array([[1, 20, 20]])         # one stray voxel
    v = _vox(np.concatenate([a, b, far, speck]), h=0.02)
    g = voxel_graph(v, max_gap_m=0.10, min_component=4)
    assert g.n == len(a) + len(b)
    assert len(g.bridges) == 1 and g.bridges[0][0] == len(b)
    assert g.bridges[0][1] == pytest.approx(0.08)
    from scipy.sparse.csgraph import connected_components
    assert connected_components(g.weights, directed=False)[0] == 1
    # no bridging at all: only the largest piece
    g0 = voxel_graph(v, max_gap_m=0.0)
    assert g0.n == len(a)
    assert np.array_equal(np.sort(g0.keep), np.arange(len(a)))


def _path(n):
    return _vox(np.stack([np.arange(n) + 1, np.ones(n, int), np.ones(n, int)], 1))


@pytest.mark.parametrize("solver", ["shift_invert", "amg", "pyamg"])
def test_path_graph_spectrum_is_analytic(solver):
    if solver == "pyamg":
        pytest.importorskip("pyamg")
    # a straight 1-voxel line is a path graph: L y = lambda D y has
    # lambda_k = 1 - cos(pi k / (n - 1)) and y_k(i) = cos(pi k i / (n - 1))
    n = 240
    e = laplacian_eigenmap(_path(n), dims=6, solver=solver, tol=1e-5)
    k = np.arange(1, 7)
    assert np.allclose(e.values, 1 - np.cos(np.pi * k / (n - 1)), rtol=2e-3)
    i = np.arange(n)
    Y = np.cos(np.pi * k[None, :] * i[:, None] / (n - 1))
    assert subspace_angles_deg(e.vectors, Y, e.graph.degree).max() < 1.0
    # D-orthonormal and D-orthogonal to the constant vector
    D = e.graph.degree
    assert np.allclose(e.vectors.T @ (D[:, None] * e.vectors), np.eye(6), atol=1e-8)
    assert np.allclose(D @ e.vectors, 0.0, atol=1e-8)


def _limbed_body():
    """A trunk-like block with four tubes: a small articulated shape, ~3000 voxels."""
    trunk = _box(8, 5, 14, (20, 20, 20))
    tubes = [_box(18, 2, 2, (2, 21, 31)), _box(18, 2, 2, (28, 21, 31)),
             _box(2, 2, 19, (21, 21, 1)), _box(2, 2, 19, (25, 21, 1)), _box(3, 3, 5, (22, 21, 34))]
    return _vox(np.unique(np.concatenate([trunk] + tubes), axis=0), h=0.02)


@pytest.fixture(scope="module")
def body_reference():
    v = _limbed_body()
    return v, laplacian_eigenmap(v, dims=6, solver="shift_invert")


@pytest.mark.parametrize("solver", ["amg", "pyamg"])
def test_lobpcg_solvers_match_shift_invert(body_reference, solver):
    if solver == "pyamg":
        pytest.importorskip("pyamg")
    v, ref = body_reference
    e = laplacian_eigenmap(v, dims=6, solver=solver, tol=1e-4)
    assert np.allclose(e.values, ref.values, rtol=2e-3)
    assert subspace_angles_deg(e.vectors, ref.vectors, ref.graph.degree).max() < 1.5
    assert e.residual < 1e-3
    assert e.iterations >= 1
    # the block's extra Ritz values tell how well the 6-D subspace is separated
    assert e.block.shape[1] == 8 and e.gap_ratio > 1.0
    assert np.isnan(ref.gap_ratio)


def test_warm_start_from_previous_frame(body_reference):
    v, ref = body_reference
    cold = laplacian_eigenmap(v, dims=6, solver="amg", tol=1e-4)
    # the next frame: the same body with a couple of voxels added and removed
    ijk = v.indices
    moved = _vox(np.concatenate([ijk[5:], [[1, 21, 31], [1, 22, 31]]]), h=0.02, shape=v.grid_shape)
    ref2 = laplacian_eigenmap(moved, dims=6, solver="shift_invert")
    warm = laplacian_eigenmap(moved, dims=6, solver="amg", tol=1e-4, previous=cold)
    assert warm.warm and not cold.warm
    assert subspace_angles_deg(warm.vectors, ref2.vectors, ref2.graph.degree).max() < 1.5
    assert warm.iterations <= cold.iterations


def test_embedding_scale_is_voxel_count_free(body_reference):
    _, ref = body_reference
    Y = ref.embedding
    D = ref.graph.degree
    # D-weighted mean square of each coordinate is 1
    assert np.allclose((D[:, None] * Y ** 2).sum(axis=0) / D.sum(), 1.0)


def test_subspace_angles_ignore_signs_and_rotations(body_reference):
    _, ref = body_reference
    Y = ref.vectors
    c, s = math.cos(0.7), math.sin(0.7)
    R = np.eye(6)
    R[2:4, 2:4] = [[c, -s], [s, c]]
    R[0, 0] = -1
    assert subspace_angles_deg(Y @ R, Y).max() < 1e-5
    assert subspace_angles_deg(Y[:, :3], Y[:, 3:], ref.graph.degree).min() > 89.9


def test_too_few_voxels_and_bad_arguments():
    with pytest.raises(EigenmapError, match="no voxels"):
        voxel_graph(Voxels(np.zeros(3), 0.02, np.zeros((0, 3), int), (4, 4, 4)))
    with pytest.raises(EigenmapError, match="too few"):
        laplacian_eigenmap(_vox(_box(2, 2, 2) + 1), dims=6)
    with pytest.raises(ValueError):
        voxel_graph(_path(10), neighbourhood=8)
    with pytest.raises(ValueError):
        laplacian_eigenmap(_path(100), solver="magic")
