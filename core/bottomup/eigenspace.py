"""Voxel neighbourhood graph and its Laplacian eigenmap (stage 3; paper Section 3).

The paper transforms the voxels of one frame "into the Laplacian Eigenspace of six
dimensions" (Section 3, Figure 4), following Belkin & Niyogi: the voxels are the nodes of a
graph whose edges join neighbouring voxels, and the embedding of voxel i is
``(y_2[i], ..., y_7[i])`` where ``y_1 .. y_7`` are the eigenvectors of the generalised
problem

    L y = lambda D y,    L = D - W,   D = diag(W 1),

for the seven smallest eigenvalues (``y_1`` is the constant vector, eigenvalue 0).  In
this space each long articulated chain (head, arms, legs, trunk) becomes a smooth 1-D
curve (Sundaresan & Chellappa, PAMI 2008): that is what :mod:`mocap.core.bottomup.chains` fits.

The graph (:func:`voxel_graph`)
-------------------------------
Voxels are joined to their 26 (or 6 / 18) grid neighbours, with binary weights or a heat
kernel ``exp(-d^2 / (2 h^2))`` of the centre distance ``d``.  The eigenproblem needs one
connected body (a separate piece would get a zero eigenvalue of its own), but a hull often
falls apart: a limb cut by a bad mask, a wrist or a knee thinner than a voxel, and the
project's super-quadric body, whose segments taper to a point at every joint (its arms
start some 8 cm from the trunk).  So the largest piece is kept and every other piece of at
least ``min_component`` voxels within ``max_gap_m`` of it is joined to it, nearest first
(Prim's order), by *bridge* edges from the piece's end facing the body to the body voxels
across the gap; smaller or farther pieces are dropped (``VoxelGraph.bridges`` reports
what was joined).

The solver (:func:`laplacian_eigenmap`)
---------------------------------------
The low eigenvalues of a voxel body are tiny (about 1e-4 .. 1e-3: the limbs are 30 - 60
voxels long) and clustered, which makes the problem stiff.  Three solvers are provided:

* ``"amg"`` (default): block LOBPCG (Knyazev 2001; our implementation, generalised form
  with ``B = D``, the constant vector deflated, only the k wanted vectors tested for
  convergence) preconditioned by one V-cycle of our own *geometric* aggregation multigrid:
  the aggregates are the 2 x 2 x 2 blocks of the voxel grid, level after level, the
  Galerkin operators are the Laplacians of the aggregate graphs (two sparse products per
  level), damped Jacobi smoothing with an over-corrected coarse-grid correction, a dense
  Cholesky solve at the coarsest level (a few hundred unknowns).  The cycle runs on the
  whole block of vectors at once (a sparse matrix times a dense block), which is what
  makes it fast in NumPy; no extra package is needed.  Cold start ("cascade"): the
  eigenproblem is solved densely at the coarsest level and refined level by level up to
  the voxels; warm start: the previous frame's eigenvectors, carried over voxel by voxel.
* ``"pyamg"``: the same LOBPCG preconditioned by a pyamg smoothed-aggregation V-cycle
  (needs the optional ``pyamg`` package; random start when cold).  For comparison.
* ``"shift_invert"``: ``scipy.sparse.linalg.eigsh`` in shift-invert mode (a sparse LU of
  ``L - sigma D``); exact to machine precision, slow at 20k voxels (about 1.5 s here), the
  reference the tests compare with.

The tolerance is relative to the eigenvalues: LOBPCG stops when every residual
``|L y - lambda D y| / |D y|`` of the wanted vectors is below ``tol * lambda_7``; the
default 0.1 gives subspace angles of about 0.1 degree against the exact solution.

The embedding as a subspace
---------------------------
Symmetric limbs give near-equal eigenvalue pairs, so an individual eigenvector's sign, and
the order and mixing within a near-degenerate pair, are arbitrary: only the 6-D subspace is
defined.  :class:`Eigenmap` therefore exposes the embedding, and everything downstream
(:mod:`mocap.core.bottomup.chains`) uses only quantities that are invariant under any orthogonal
transform of the embedding (distances, principal directions); the tests flip signs and
rotate within pairs and require the same labels.  The embedding is scaled by
``sqrt(sum(D))`` so that its coordinates have a mean square of 1 whatever the voxel
count (an isotropic scale: it changes no distance ratio).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import MocapError
from ..vision.voxels import Voxels

__all__ = ["EigenmapError", "blas_limit", "VoxelGraph", "Eigenmap", "voxel_graph", "laplacian_eigenmap",
           "SOLVERS", "subspace_angles_deg", "MAX_GRAPH_VOXELS"]

SOLVERS = ("amg", "pyamg", "shift_invert")

#: default voxel limit of :func:`voxel_graph` (the same as ``[visual_hull] max_voxels``):
#: the graph holds up to 13 neighbour pairs per voxel (26-neighbourhood), and with the
#: eigen-solver the stage needs about 4 kB per voxel (1.6 GB at this count)
MAX_GRAPH_VOXELS = 400_000


class EigenmapError(MocapError):
    """The voxels cannot be embedded (too few voxels, or the solver failed)."""


# --------------------------------------------------------------------------- graph
def _offsets(neighbourhood: int) -> np.ndarray:
    """Half of the neighbour offsets (one of each +/- pair), (K, 3) int."""
    offs = []
    for d in np.ndindex(3, 3, 3):
        o = np.array(d) - 1
        n1 = int(np.abs(o).sum())
        if n1 == 0:
            continue
        if neighbourhood == 6 and n1 > 1 or neighbourhood == 18 and n1 > 2:
            continue
        if tuple(o) > (0, 0, 0):              # lexicographically positive half
            offs.append(o)
    return np.array(offs, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class VoxelGraph:
    """Neighbourhood graph of a frame's voxels (its largest connected component).

    Attributes
    ----------
    voxels : Voxels
        The voxels that are nodes of the graph (N of them): the largest connected
        component of the input, in the input's order.
    keep : (N,) int array
        Index of each node in the input voxels.
    weights : (N, N) scipy.sparse.csr_matrix
        Symmetric edge weights W (no self loops).
    degree : (N,) float array
        D = row sums of W.
    neighbourhood : int
        6, 18 or 26.
    bridges : tuple of (int, float, int)
        One entry per component joined across a gap: (its voxel count, the gap in metres,
        the number of bridge edges).
    lengths : (N, N) scipy.sparse.csr_matrix
        Edge lengths (centre distances, metres) with the sparsity of ``weights``.
    """

    voxels: Voxels
    keep: np.ndarray
    weights: sp.csr_matrix
    degree: np.ndarray
    neighbourhood: int
    bridges: tuple = ()
    lengths: sp.csr_matrix | None = None

    @property
    def n(self) -> int:
        return int(self.degree.shape[0])

    def laplacian(self) -> sp.csr_matrix:
        """L = D - W, (N, N) csr."""
        return (sp.diags(self.degree) - self.weights).tocsr()


def voxel_graph(voxels: Voxels, *, neighbourhood: int = 26, weights: str = "binary",
                keep_largest: bool = True, max_gap_m: float = 0.10,
                min_component: int = 20, bridge_weight: float = 1.0,
                max_voxels: int | None = MAX_GRAPH_VOXELS, cut=None) -> VoxelGraph:
    """Join neighbouring voxels into a weighted graph (paper Section 3; PAMI 2008 Sec. 3).

    Parameters
    ----------
    voxels : Voxels
        One frame's occupied voxels (N0 of them).
    neighbourhood : {26, 18, 6}
        Grid neighbours that are joined.
    weights : {"binary", "heat"}
        ``binary``: every edge weighs 1; ``heat``: ``exp(-d^2 / (2 h^2))`` with d the
        centre distance and h the voxel size (1, 0.61, 0.37 for face, edge and corner
        neighbours).
    keep_largest : bool
        Keep only the largest connected component (in the graph's own connectivity).
    max_voxels : int or None
        Raise :class:`EigenmapError` before anything is allocated when there are more
        voxels (None: no limit); the pairs are ``voxels x neighbourhood / 2``.
    cut : (point (3,), normal (3,), up (3,), height_m) or None
        No edge crosses the plane through ``point`` with ``normal`` below ``height_m``
        along ``up`` (metres): two limbs pressed together become two branches of the
        graph (see :func:`mocap.core.bottomup.registration.leg_split_plane`).

    Returns
    -------
    VoxelGraph
    """
    if neighbourhood not in (6, 18, 26):
        raise ValueError(f"neighbourhood must be 6, 18 or 26, got {neighbourhood!r}")
    if weights not in ("binary", "heat"):
        raise ValueError(f"weights must be 'binary' or 'heat', got {weights!r}")
    n0 = int(voxels.count)
    if max_voxels is not None and n0 > max_voxels:     # before anything is allocated
        pairs = n0 * (neighbourhood // 2)
        raise EigenmapError(f"visual hull over [visual_hull] max_voxels: {n0} voxels (limit {max_voxels}) would "
                            f"make a voxel graph of up to {pairs / 1e6:.1f} million pairs, about "
                            f"{4 * n0 / 1000:.0f} MB with the eigen-solver; a phantom volume: check the "
                            "calibration and the silhouettes, or raise [visual_hull] max_voxels")
    idx = voxels.indices.astype(np.int64)
    if n0 == 0:
        raise EigenmapError("the frame has no voxels: there is nothing to embed "
                            "(check the silhouettes and the capture volume)")
    lo = idx.min(axis=0) - 1                        # one cell of margin: no wrap-around
    local = idx - lo
    dims = local.max(axis=0) + 2
    strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
    key = local @ strides
    cells = int(np.prod(dims))
    if cells <= 32_000_000:
        # dense look-up table over the bounding box: node index or -1
        lut = np.full(cells, -1, dtype=np.int32)
        lut[key] = np.arange(n0, dtype=np.int32)
        find = lambda nk: lut[nk]
    else:
        order = np.argsort(key, kind="stable")
        skey = key[order]

        def find(nk):
            pos = np.searchsorted(skey, nk)
            pos[pos >= n0] = 0
            return np.where(skey[pos] == nk, order[pos], -1)
    if cut is not None:
        c_pt, c_n, c_up, c_h = (np.asarray(cut[0], float), np.asarray(cut[1], float),
                                np.asarray(cut[2], float), float(cut[3]))
        C0 = voxels.centres
        side = (C0 - c_pt) @ c_n >= 0.0
        low = C0 @ c_up < c_h
    rows, cols, vals = [], [], []
    for o in _offsets(neighbourhood):
        nb = find(key + int(o @ strides))
        src = np.flatnonzero(nb >= 0)
        dst = nb[src].astype(np.int64)
        if cut is not None:
            ok = ~((side[src] != side[dst]) & (low[src] | low[dst]))
            src, dst = src[ok], dst[ok]
        rows.append(src)
        cols.append(dst)
        if weights == "binary":
            vals.append(np.ones(src.size))
        else:
            vals.append(np.full(src.size, math.exp(-0.5 * float(o @ o))))
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    v = np.concatenate(vals)
    W = sp.coo_matrix((np.concatenate([v, v]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                      shape=(n0, n0)).tocsr()
    keep = np.arange(n0)
    bridges: list = []
    if keep_largest and n0 > 1:
        ncomp, lab = connected_components(W, directed=False)
        if ncomp > 1:
            keep, W, bridges = _bridge_components(voxels, W, lab, ncomp, max_gap_m=max_gap_m,
                                                  min_component=min_component,
                                                  bridge_weight=bridge_weight)
    deg = np.asarray(W.sum(axis=1)).ravel()
    sub = voxels if keep.size == n0 else voxels.subset(keep)
    W.sort_indices()
    rr = np.repeat(np.arange(W.shape[0]), np.diff(W.indptr))
    P = sub.centres
    lens = np.linalg.norm(P[rr] - P[W.indices], axis=1)
    E = sp.csr_matrix((lens, W.indices.copy(), W.indptr.copy()), shape=W.shape)
    return VoxelGraph(sub, keep, W, deg, neighbourhood, tuple(bridges), E)


def _bridge_components(voxels: Voxels, W: sp.csr_matrix, lab: np.ndarray, ncomp: int, *,
                       max_gap_m: float, min_component: int, bridge_weight: float = 1.0):
    """Keep the largest component and join the others to it across small gaps.

    A component of at least ``min_component`` voxels whose nearest voxel is at most
    ``max_gap_m`` from the body kept so far is joined to it (nearest first) by *bridge*
    edges: every voxel of its end facing the body (within one voxel of the closest
    distance) is joined to its nearest body voxels, so the bridge conducts about as well as
    the limb's own cross-section and the limb stays a smooth continuation of the body in
    the eigenspace.  Returns (kept node indices, their weight matrix, bridge reports).
    """
    from scipy.spatial import cKDTree

    h = voxels.voxel_size
    P = voxels.centres
    sizes = np.bincount(lab, minlength=ncomp)
    main = int(np.argmax(sizes))
    cand = [main] + [c for c in range(ncomp) if c != main and sizes[c] >= min_component]
    idx = {c: np.flatnonzero(lab == c) for c in cand}
    trees = {c: cKDTree(P[idx[c]]) for c in cand}
    # gaps between every pair of pieces (the smaller queried against the larger)
    nc = len(cand)
    gap = np.full((nc, nc), np.inf)
    for a in range(nc):
        for b in range(a + 1, nc):
            ca, cb = cand[a], cand[b]
            small, big = (ca, cb) if sizes[ca] <= sizes[cb] else (cb, ca)
            d, _ = trees[big].query(P[idx[small]], k=1, distance_upper_bound=max_gap_m + 1e-9)
            gap[a, b] = gap[b, a] = float(d.min())
    # Prim's tree from the largest piece: nearest piece first
    attached = [0]
    rows, cols = [], []
    reports = []
    while len(attached) < nc:
        rest = [i for i in range(nc) if i not in attached]
        sub = gap[np.ix_(attached, rest)]
        ia, ir = np.unravel_index(int(np.argmin(sub)), sub.shape)
        g = float(sub[ia, ir])
        if not np.isfinite(g) or g > max_gap_m + 1e-9:
            break
        partner, new = cand[attached[ia]], cand[rest[ir]]
        d, _ = trees[partner].query(P[idx[new]], k=1)
        cap = idx[new][d <= g + 1.01 * h]
        # each cap voxel to the partner's voxels within two voxels of the closest distance
        dd, nn = trees[partner].query(P[cap], k=6, distance_upper_bound=g + 2.01 * h)
        ok = np.isfinite(dd)
        src_ = np.repeat(cap, 6).reshape(-1, 6)[ok]
        dst_ = idx[partner][nn[ok]]
        rows.append(src_)
        cols.append(dst_)
        reports.append((int(sizes[new]), g, int(src_.size)))
        attached.append(rest[ir])
    body_idx = np.concatenate([idx[cand[i]] for i in attached])
    keep = np.sort(body_idx)
    if rows:
        r = np.concatenate(rows)
        cc = np.concatenate(cols)
        B = sp.coo_matrix((np.ones(2 * r.size), (np.concatenate([r, cc]), np.concatenate([cc, r]))),
                          shape=W.shape).tocsr()
        B.data[:] = bridge_weight              # duplicates count once
        W = W + B
    W = W[keep][:, keep].tocsr()
    return keep, W, reports


# ----------------------------------------------------------------------- multigrid
@dataclass(frozen=True, eq=False)
class _Level:
    """One level of the geometric aggregation hierarchy."""

    A: sp.csr_matrix            # L + shift diag(M), L the Galerkin P^T L P (a graph Laplacian)
    M: np.ndarray               # lumped mass (diagonal of P^T D P), (n,)
    dinv: np.ndarray            # omega / diag(A)
    agg: np.ndarray | None      # (n,) aggregate (index at the next coarser level) of each node
    nc: int                     # nodes at the next coarser level (0 at the coarsest)


class _Hierarchy:
    """Geometric aggregation multigrid on the voxel grid (see the module docstring).

    Aggregates are the 2 x 2 x 2 blocks of the (coarsened) grid; the prolongation is
    piecewise constant, so the Galerkin operators P^T L P are graph Laplacians of the
    aggregate graph (edge weight = the sum of the fine edges between two aggregates) and
    cost one relabelling of the edge list per level.  The V-cycle uses damped Jacobi
    smoothing and an over-correction of the coarse-grid correction (the classic remedy for
    the too-stiff coarse operators of plain aggregation), and works on a whole block of
    vectors at once.
    """

    def __init__(self, ijk: np.ndarray, W: sp.csr_matrix, D: np.ndarray, *, shift: float,
                 max_coarse: int = 500, max_levels: int = 8, omega: float = 0.7,
                 overcorrect: float = 1.7, sweeps: int = 1, dtype=np.float64):
        self.shift = shift
        self.omega = omega
        self.overcorrect = overcorrect
        self.sweeps = sweeps
        self.dtype = dtype
        levels = []
        prolongs = []
        Wl = sp.csr_matrix(W, dtype=np.float64)
        M = np.asarray(D, dtype=np.float64)
        cur = np.asarray(ijk, dtype=np.int64)
        n = M.shape[0]
        while True:
            deg = np.asarray(Wl.sum(axis=1)).ravel()
            diag = deg + shift * M
            A = (sp.diags(diag) - Wl).tocsr().astype(dtype)
            dinv = (omega / diag).astype(dtype)
            coarsest = n <= max_coarse or len(levels) + 1 >= max_levels
            if not coarsest:
                half = cur // 2
                span = half.max(axis=0) + 1
                key = (half[:, 0] * span[1] + half[:, 1]) * span[2] + half[:, 2]
                ukey, agg = np.unique(key, return_inverse=True)
                agg = agg.ravel()
                nc = ukey.size
                coarsest = nc >= n
            if coarsest:
                levels.append(_Level(A, M, dinv, None, 0))
                break
            levels.append(_Level(A, M, dinv, agg, nc))
            P = sp.csr_matrix((np.ones(n), (np.arange(n), agg)), shape=(n, nc))
            prolongs.append(P)
            # Galerkin coarse graph: edge weights summed between aggregates, no self loops
            Wl = (P.T.tocsr() @ Wl @ P).tocsr()
            Wl.setdiag(0.0)
            Wl.eliminate_zeros()
            M = np.bincount(agg, weights=M, minlength=nc)
            cur = np.stack([ukey // (span[1] * span[2]), (ukey // span[2]) % span[1], ukey % span[2]], 1)
            n = nc
        self.levels = tuple(levels)
        self._prolong = [P.astype(dtype) for P in prolongs]
        self._restrict = [P.T.tocsr() for P in self._prolong]
        last = levels[-1]
        from scipy.linalg import cho_factor

        Ad = last.A.toarray().astype(np.float64)
        c = cho_factor(0.5 * (Ad + Ad.T), lower=False, check_finite=False)
        from scipy.linalg import cho_solve

        self._coarse_inv = cho_solve(c, np.eye(Ad.shape[0])).astype(dtype)

    @property
    def sizes(self) -> list[int]:
        return [lev.A.shape[0] for lev in self.levels]

    def vcycle(self, B: np.ndarray, level: int = 0) -> np.ndarray:
        """Apply one V-cycle (an approximation of (L + shift M)^-1) to a block (n, k)."""
        lev = self.levels[level]
        if level == len(self.levels) - 1:
            return (self._coarse_inv @ B).astype(self.dtype, copy=False)
        B = np.asarray(B, dtype=self.dtype)
        dinv = lev.dinv[:, None]
        X = dinv * B
        for _ in range(self.sweeps - 1):
            X += dinv * (B - lev.A @ X)
        Rr = B - lev.A @ X
        Xc = self.vcycle(self._restrict[level] @ Rr, level + 1)
        X += self.overcorrect * Xc[lev.agg]                  # piecewise-constant prolongation
        for _ in range(self.sweeps):
            X += dinv * (B - lev.A @ X)
        return X

    def prolong(self, X: np.ndarray, level: int) -> np.ndarray:
        """Vectors at ``level`` -> the next finer level (piecewise constant)."""
        return self._prolong[level - 1] @ X


# ------------------------------------------------------------------------ eigenmap
@dataclass(frozen=True, eq=False)
class Eigenmap:
    """The Laplacian eigenmap of a frame's voxel graph.

    Attributes
    ----------
    graph : VoxelGraph
        The graph that was embedded (its ``voxels`` are the embedded voxels).
    vectors : (N, k) float array
        Generalised eigenvectors y_2 .. y_{k+1} of ``L y = lambda D y``, D-orthonormal
        (``Y.T D Y = I``), ascending eigenvalue.  Sign and order within near-degenerate
        groups are arbitrary.
    values : (k,) float array
        Their eigenvalues (dimensionless, in (0, 2]).
    solver : str
        Which solver produced them (see :data:`SOLVERS`).
    iterations : int
        LOBPCG iterations (0 for shift-invert).
    seconds : float
        Wall time of the solve, graph construction excluded.
    residual : float
        Largest relative residual ``|L y - lambda D y| / |D y|`` of the k vectors.
    warm : bool
        Whether the solve was warm-started from a previous frame.
    block, block_values : (N, m) and (m,) arrays or None
        All m >= k Ritz vectors and values of the solver's block (the next frame's warm
        start; the extra values tell the spectral gap).
    """

    graph: VoxelGraph
    vectors: np.ndarray
    values: np.ndarray
    solver: str
    iterations: int
    seconds: float
    residual: float
    warm: bool = False
    block: np.ndarray | None = None
    block_values: np.ndarray | None = None

    @property
    def dims(self) -> int:
        return int(self.vectors.shape[1])

    @property
    def embedding(self) -> np.ndarray:
        """(N, k) embedding scaled by sqrt(sum D) (coordinates of mean square 1)."""
        return self.vectors * math.sqrt(float(self.graph.degree.sum()))

    @property
    def gap_ratio(self) -> float:
        """lambda_{k+2} / lambda_{k+1} from the solver's extra Ritz values (NaN if none):
        how well the k-D subspace is separated from the next eigenvector (1 = not at all)."""
        if self.block_values is None or len(self.block_values) <= self.dims:
            return float("nan")
        return float(self.block_values[self.dims] / self.values[-1])


def _residuals(L, D, Y, lam):
    R = L @ Y - (D[:, None] * Y) * lam[None, :]
    return np.linalg.norm(R, axis=0) / np.maximum(np.linalg.norm(D[:, None] * Y, axis=0), 1e-300)


def _d_orthonormalise(Y: np.ndarray, D: np.ndarray, ones: np.ndarray) -> np.ndarray:
    """Remove the constant component and D-orthonormalise the columns of Y."""
    Y = Y - ones[:, None] * ((D @ Y) / float(D.sum()))[None, :]
    G = Y.T @ (D[:, None] * Y)
    w, V = np.linalg.eigh(G)
    w = np.maximum(w, 1e-300)
    return Y @ (V / np.sqrt(w)[None, :])


def _rayleigh_ritz(L, D, Y):
    """Ritz vectors and values of (L, D) on span(Y) (Y D-orthonormal)."""
    H = Y.T @ (L @ Y)
    H = 0.5 * (H + H.T)
    lam, V = np.linalg.eigh(H)
    return lam, Y @ V


def _transfer_warm(prev: "Eigenmap", graph: VoxelGraph, k: int) -> np.ndarray | None:
    """Previous eigenvectors carried to this frame's voxels (nearest previous voxel)."""
    from scipy.spatial import cKDTree

    pv = prev.graph.voxels
    basis = prev.block if prev.block is not None else prev.vectors
    k = min(k, basis.shape[1])
    cur = graph.voxels
    if (pv.voxel_size == cur.voxel_size and np.array_equal(pv.origin, cur.origin)
            and pv.grid_shape == cur.grid_shape):
        # same grid: exact look-up of shared cells, nearest neighbour for the rest
        shape = np.asarray(cur.grid_shape, dtype=np.int64)
        strides = np.array([shape[1] * shape[2], shape[2], 1])
        pk = pv.indices.astype(np.int64) @ strides
        ck = cur.indices.astype(np.int64) @ strides
        order = np.argsort(pk)
        pos = np.searchsorted(pk[order], ck)
        pos[pos >= pk.size] = 0
        hit = pk[order][pos] == ck
        src = np.empty(ck.size, dtype=np.int64)
        src[hit] = order[pos[hit]]
        if not np.all(hit):
            tree = cKDTree(pv.indices)
            _, nn = tree.query(cur.indices[~hit])
            src[~hit] = nn
    else:
        tree = cKDTree(pv.centres)
        _, src = tree.query(cur.centres)
    return np.array(basis[src, :k])


def laplacian_eigenmap(voxels, *, dims: int = 6, solver: str = "amg", neighbourhood: int = 26,
                       weights: str = "binary", tol: float = 0.1, maxiter: int = 60,
                       extra: int = 2, previous: Eigenmap | None = None,
                       blas_threads: int = 1) -> Eigenmap:
    """The Laplacian eigenmap of a frame's voxels (paper Section 3, Figure 4 (b-c)).

    Parameters
    ----------
    voxels : Voxels or VoxelGraph
        The frame's voxels (the graph is built with :func:`voxel_graph`) or a graph.
    dims : int
        Dimension k of the embedding (the paper: 6, eigenvectors 2..7).
    solver : {"amg", "pyamg", "shift_invert"}
        See the module docstring.
    neighbourhood, weights
        Passed to :func:`voxel_graph` when ``voxels`` is a :class:`Voxels`.
    tol : float
        LOBPCG stops when every residual ``|L y - lambda D y| / |D y|`` of the k wanted
        vectors is below ``tol * lambda_{k+1}`` (relative to the eigenvalues themselves,
        which are tiny: 1e-4 .. 1e-3).  0.1 gives subspace angles of about 0.1 degree
        against the exact solution on a 20k-voxel body.
    maxiter : int
        LOBPCG iteration limit.
    extra : int
        Extra vectors in the LOBPCG block (faster, surer convergence of the last ones).
    previous : Eigenmap, optional
        A previous frame's eigenmap to warm-start from (``amg`` and ``pyamg``).
    blas_threads : int
        BLAS threads during the solve (0 = leave them as they are).  The dense products
        of the solver are small (N x 24): on a busy machine threads cost more than they
        give (measured here: 0.15 s with one thread, 0.36 s median with OpenBLAS's two
        threads at load ~2).  Applied with ``threadpoolctl`` when it is installed,
        otherwise ignored.

    Returns
    -------
    Eigenmap
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    graph = voxels if isinstance(voxels, VoxelGraph) else voxel_graph(
        voxels, neighbourhood=neighbourhood, weights=weights)
    n = graph.n
    k = int(dims)
    if n < 8 * (k + 2):
        raise EigenmapError(f"only {n} connected voxels: too few to embed in {k} dimensions "
                            "(is the voxel size too coarse or the hull nearly empty?)")
    with blas_limit(blas_threads):
        return _eigenmap(graph, k, solver, tol, maxiter, extra, previous)


def blas_limit(threads: int):
    """Context limiting BLAS threads (threadpoolctl; nothing when ``threads`` <= 0).

    Small dense solves (the eigen-solver's blocks, the tracker's 48x48 normal equations,
    acquisition's fits) are many times faster on one BLAS thread on a busy 2-core machine."""
    import contextlib

    if threads <= 0:
        return contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(limits=int(threads), user_api="blas")


def _eigenmap(graph, k, solver, tol, maxiter, extra, previous):
    t0 = time.perf_counter()
    L = graph.laplacian()
    D = graph.degree
    if solver == "shift_invert":
        vec, val, iters = _solve_shift_invert(L, D, k)
        warm = False
        full, full_val = vec, val
    else:
        vec, val, iters, warm, full, full_val = _solve_lobpcg(graph, L, D, k, solver, tol, maxiter,
                                                              extra, previous)
    seconds = time.perf_counter() - t0
    res = float(np.max(_residuals(L, D, vec, val)))
    return Eigenmap(graph, vec, val, solver, iters, seconds, res, warm, full, full_val)


def _solve_shift_invert(L, D, k):
    from scipy.sparse.linalg import eigsh

    Dm = sp.diags(D).tocsc()
    # sigma slightly below 0 keeps L - sigma D positive definite (L is singular)
    sigma = -1e-6
    val, vec = eigsh(L.tocsc(), k=k + 1, M=Dm, sigma=sigma, which="LM", tol=1e-10)
    order = np.argsort(val)
    val, vec = val[order], vec[:, order]
    vec = vec[:, 1:k + 1]
    val = val[1:k + 1]
    ones = np.ones(L.shape[0])
    vec = _d_orthonormalise(vec, D, ones)
    val, vec = _rayleigh_ritz(L, D, vec)
    return vec, val, 0


def _svqb(S: np.ndarray, AS: np.ndarray, Mdiag: np.ndarray, drop: float = 1e-10):
    """M-orthonormalise the columns of S (eigen-decomposition of the Gram matrix, dropping
    near-dependent directions); AS is transformed alike."""
    G = S.T @ (Mdiag[:, None] * S)
    G = 0.5 * (G + G.T)
    d = np.sqrt(np.maximum(np.diag(G), 1e-300))
    w, V = np.linalg.eigh(G / d[:, None] / d[None, :])
    keep = w > drop * max(float(w.max()), 1e-300)
    C = (V[:, keep] / np.sqrt(w[keep])[None, :]) / d[:, None]
    return S @ C, AS @ C


def _rayleigh_ritz_small(S: np.ndarray, AS: np.ndarray, Mdiag: np.ndarray, cond: float = 1e10):
    """Ritz pairs on span(S) from the small pencil (S^T A S, S^T M S), or (None, None) when
    the basis is too close to dependent for that (then the caller orthonormalises)."""
    from scipy.linalg import LinAlgError, eigh

    p = S.shape[1]
    T = S.T @ np.concatenate([Mdiag[:, None] * S, AS], axis=1)
    G, H = T[:, :p], T[:, p:]
    d = 1.0 / np.sqrt(np.maximum(np.diag(G), 1e-300))
    Gs = (G * d[:, None]) * d[None, :]
    Hs = (H * d[:, None]) * d[None, :]
    ev = np.linalg.eigvalsh(0.5 * (Gs + Gs.T))
    if ev[0] <= ev[-1] / cond:
        return None, None
    try:
        w, C = eigh(0.5 * (Hs + Hs.T), 0.5 * (Gs + Gs.T), check_finite=False)
    except LinAlgError:
        return None, None
    return w, C * d[:, None]


def _lobpcg(L, Mdiag, X0, precond, tol, maxiter, k=None, min_iter=0):
    """Block LOBPCG (Knyazev 2001) for the smallest eigenpairs of ``L x = lambda M x``
    (M = diag(Mdiag)) orthogonal to the constant vector.

    Only the first ``k`` vectors must converge (the rest of the block speeds them up), to a
    residual ``|L x - lambda M x| <= tol * lambda_k * |M x|``; the preconditioner is applied
    to the unconverged residuals only.  Returns (values (m,), vectors (n, m), iterations).
    """
    n, m = X0.shape
    k = m if k is None else min(k, m)
    msum = float(Mdiag.sum())
    Mc = Mdiag[:, None]

    def deflate(V):
        return V - ((Mc * V).sum(axis=0) / msum)[None, :]

    X = deflate(np.asarray(X0, dtype=np.float64))
    X, AX = _svqb(X, L @ X, Mdiag)
    if X.shape[1] < m:
        # a warm start (or cascade) with near-dependent columns: refill the block with
        # random directions so that m Ritz pairs exist (seeded: results stay reproducible)
        fill = deflate(np.random.default_rng(m).standard_normal((n, m - X.shape[1])))
        X = np.concatenate([X, fill], axis=1)
        X, AX = _svqb(X, L @ X, Mdiag)
        if X.shape[1] < k:
            raise EigenmapError(f"the eigen-solver's start block collapsed to {X.shape[1]} of {k} "
                                "independent vectors (a degenerate voxel graph)")
    m = X.shape[1]
    H = X.T @ AX
    lam, C = np.linalg.eigh(0.5 * (H + H.T))
    X, AX = X @ C, AX @ C
    P = AP = None
    scale = math.sqrt(float(np.mean(Mdiag)))
    it = 0
    for it in range(1, maxiter + 1):
        R = AX - (Mc * X) * lam[None, :]
        rn = np.linalg.norm(R, axis=0) / scale
        thresh = tol * max(float(lam[k - 1]), 1e-300)
        active = np.flatnonzero(rn[:k] > thresh)
        if active.size == 0 and it > min_iter:
            it -= 1
            break
        # precondition the unconverged residuals (and those of the extra vectors)
        act = np.concatenate([active, np.arange(k, m)]) if active.size else np.arange(m)
        W = deflate(np.asarray(precond(R[:, act]) if precond is not None else R[:, act],
                               dtype=np.float64))
        AW = L @ W
        if P is not None:
            S, AS = np.concatenate([X, W, P], axis=1), np.concatenate([AX, AW, AP], axis=1)
        else:
            S, AS = np.concatenate([X, W], axis=1), np.concatenate([AX, AW], axis=1)
        w, C = _rayleigh_ritz_small(S, AS, Mdiag)
        if w is None:                      # ill-conditioned basis: orthonormalise it first
            S, AS = _svqb(S, AS, Mdiag)
            H = S.T @ AS
            w, C = np.linalg.eigh(0.5 * (H + H.T))
        if C.shape[1] < m:
            raise EigenmapError(f"the eigen-solver's search space collapsed to {C.shape[1]} of {m} "
                                "independent vectors (a degenerate voxel graph)")
        C = C[:, :m]
        p = S.shape[1]
        # one product for the new X and L X (few large BLAS calls: cheaper when threaded)
        B2 = np.zeros((2 * p, 2 * m))
        B2[:p, :m] = C
        B2[p:, m:] = C
        XA = np.concatenate([S, AS], axis=1) @ B2
        Xn, AXn = XA[:, :m], XA[:, m:]
        # the new search directions: the part of the update outside the old X
        Cx = X.T @ (Mc * Xn)
        B3 = np.zeros((2 * m, 2 * m))
        B3[:m, :m] = Cx
        B3[m:, m:] = Cx
        PA = XA - np.concatenate([X, AX], axis=1) @ B3
        P, AP = PA[:, :m], PA[:, m:]
        X, AX, lam = Xn, AXn, w[:m]
    return lam, X, it


def _solve_lobpcg(graph, L, D, k, solver, tol, maxiter, extra, previous):
    n = graph.n
    m = k + max(int(extra), 0)
    shift = 1e-5
    X0 = None
    warm = False
    if previous is not None:
        X0 = _transfer_warm(previous, graph, m)
        warm = X0 is not None
    if solver == "amg":
        hier = _Hierarchy(graph.voxels.indices, graph.weights, D, shift=shift)
        if X0 is None:
            X0 = _cascade_start(hier, m, tol)
        precond = hier.vcycle
    else:
        try:
            import pyamg
        except ImportError:  # pragma: no cover - optional package
            raise EigenmapError("solver 'pyamg' needs the pyamg package "
                                "(pip install pyamg==5.4.1); use solver 'amg'") from None
        Ash = (L + shift * sp.diags(D)).tocsr()
        ml = pyamg.smoothed_aggregation_solver(Ash, max_coarse=400)
        precond = ml.aspreconditioner(cycle="V")
        if X0 is None:
            X0 = np.random.default_rng(0).standard_normal((n, m))
    if X0.shape[1] < m:
        X0 = np.concatenate([X0, np.random.default_rng(1).standard_normal((n, m - X0.shape[1]))], axis=1)
    val, vec, iters = _lobpcg(L, D, X0, _as_function(precond), tol, maxiter, k,
                              min_iter=0 if (warm or solver == "amg") else 3)
    return vec[:, :k], val[:k], iters, warm, vec, val


def _as_function(op):
    if op is None or callable(op) and not hasattr(op, "matmat"):
        return op
    return lambda R: op.matmat(R) if R.shape[1] > 1 else op.matvec(R[:, 0])[:, None]


def _cascade_start(hier: _Hierarchy, m: int, tol: float) -> np.ndarray:
    """Initial vectors: a dense solve at the coarsest level, refined level by level."""
    lev = hier.levels[-1]
    Ld = lev.A.toarray()
    s = 1.0 / np.sqrt(lev.M)
    w, V = np.linalg.eigh(s[:, None] * Ld * s[None, :])
    X = s[:, None] * V[:, 1:m + 1]
    for l in range(len(hier.levels) - 2, -1, -1):
        X = hier.prolong(X, l + 1)
        if l > 0:
            lv = hier.levels[l]
            _, X, _ = _lobpcg(lv.A, lv.M, X, (lambda R, _l=l: hier.vcycle(R, _l)), tol, 4)
    return X


def subspace_angles_deg(A: np.ndarray, B: np.ndarray, D: np.ndarray | None = None) -> np.ndarray:
    """Principal angles (degrees) between span(A) and span(B), in the D inner product."""
    if D is not None:
        s = np.sqrt(D)[:, None]
        A, B = A * s, B * s
    qa, _ = np.linalg.qr(A)
    qb, _ = np.linalg.qr(B)
    sv = np.linalg.svd(qa.T @ qb, compute_uv=False)
    return np.degrees(np.arccos(np.clip(sv, -1.0, 1.0)))[::-1]
