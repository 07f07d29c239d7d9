"""Articulated chains in Laplacian eigenspace, and their registration to the body graph
(stage 4; paper Section 3, Figures 4 (d-f) and 5; Sundaresan & Chellappa, PAMI 2008).

In the 6-D Laplacian eigenspace of a frame's voxels (:mod:`mocap.core.bottomup.eigenspace`) every
long articulated chain -- head, two arms, two legs -- is a smooth 1-D curve leaving the
trunk.  This module finds those curves, one per chain, fits a spline to each, labels the
voxels and registers the result to the body model's graph.

Chain search (:func:`find_chains`)
----------------------------------
1. **Seed.**  The free voxel farthest from the origin of the eigenspace: the far end of the
   most extended chain (limb tips lie far out on their curves, the trunk near the origin).
2. **Slices.**  The free voxels are ordered by their geodesic distance from the seed
   *inside the voxel graph* (Dijkstra, edge length = centre distance) and cut into slices
   one voxel thick: slice k holds the voxels at geodesic distance [k, k + 1) x slice_m.
   Along a limb a slice is a cross-section of the limb.
3. **Spline and fit error.**  A cubic least-squares B-spline ``S(d)`` is fitted to the
   slices' centroids in eigenspace (weights: voxel counts).  The fit error of a slice is
   the RMS eigenspace distance of its voxels from the curve through the centroids, divided
   by the spline's speed ``|S'(d)|``: i.e. expressed in metres along the chain.  On a limb
   a cross-section maps to one point of the curve and the error is a fraction of a voxel;
   where the front of the slices enters the trunk it covers voxels that the eigenspace
   spreads in several directions, and the error rises sharply: the junction (PAMI 2008:
   "the boundary between splines is where the spline fit error rises").
4. **Junction.**  The trunk is the densest part of the eigenspace (limbs leave it along
   their curves): :func:`trunk_blob` finds its centre and radius.  The chain ends at the
   first run of three slices that either lie within ``trunk_blob_factor`` radii of that
   blob, or have a fit error above ``max(junction_error_min_voxels * voxel,
   junction_error_factor * the chain's own median error)`` while within
   ``error_blob_factor`` radii of the blob (a rise of the error far out on a limb -- the
   web a visual hull grows inside a bent elbow -- is no junction).
5. **Cut.**  The boundary is then placed at the most proximal of the thinnest
   cross-sections around the junction (within ``junction_window_m`` before it and two
   thirds of that after it): where a limb joins the trunk it is narrowest, or bridged
   across a gap.
6. The chain's voxels are removed and the search repeats from the next extremity until
   five chains are found; a trace shorter than ``min_chain_length_m`` (a bump) or with no
   junction is not a chain, and its start is not used again.  Whatever is left is the
   trunk, the sixth chain.

Each voxel gets a chain and a position along it: metres from the chain's proximal end
(the junction) towards its tip; trunk positions run from the pelvis end to the neck end.
Nothing in the search depends on an eigenvector's sign or on the order or mixing of
near-degenerate eigenvectors: it uses only norms and distances in eigenspace and spline
fits, which every orthogonal transform of the embedding leaves unchanged.

Registration (:func:`register`)
-------------------------------
Each spline is an edge with two nodes (proximal, distal): 12 nodes, 6 edges (Figure 5 a).
The proximal nodes of the five limb chains are joined to the nearer end node of the trunk
(b) and merged with it (c): the result must be the body graph (d), a trunk whose one end
carries two chains (the legs) and whose other end carries three (head and arms).  Then:

* legs vs the upper group: the attachment groups, cross-checked by length (legs are the
  two longest chains);
* head vs arms: the head is the shortest chain of the upper group and attaches between
  the two arms;
* up = from the pelvis node to the neck node (checked against world +Z); front = where
  the feet point (from the ankle to the toes, across the shank), cross-checked with the
  knees: a knee only flexes, so a bent knee (thigh direction - shank direction, across
  up) points to the front.  Feet and bent knees that disagree reject the frame (a foot
  folded against its shank makes the chain's tip the heel and the foot cue point
  backwards); where the feet show nothing, bent knees that agree give the front;
* left = up x front; the left arm and leg are those whose proximal nodes lie on the left
  (the line across the shoulders and across the hips must run left-right, "the
  arrangement around the trunk");
* with a previous frame, the chains are matched to its chains by 3-D proximity, and the
  labels are kept consistent; a contradiction between that match and the per-frame
  decision is reported, never silently resolved.

A frame whose chains cannot be registered is **rejected with a reason** (wrong number of
chains, implausible lengths for the body graph, asymmetric limbs, a limb touching the
trunk or another limb away from its joint, front/back undecidable or feet and knees
disagreeing, ...): the labels are then not returned.  The thresholds are ratios of chain lengths taken from anthropometry
(:data:`mocap.core.model.anthropometry.ANTHROPOMETRIC_RATIOS`) with generous tolerances.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .eigenspace import Eigenmap

__all__ = ["CHAINS", "SEGMENT_CHAIN", "Chain", "ChainSearch", "Registration",
           "ChainConfig", "find_chains", "register", "trunk_blob", "chain_labels_from_segments"]

CHAINS: tuple[str, ...] = ("trunk", "head", "r_arm", "l_arm", "r_leg", "l_leg")
"""Chain names (index = chain label).  ``head`` is neck + head; ``r_`` = the subject's right."""

SEGMENT_CHAIN: tuple[int, ...] = (0, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4, 5, 5, 5)
"""Chain of each body-model segment (:data:`mocap.core.model.body_model.SEGMENTS` order)."""

TRUNK, HEAD, R_ARM, L_ARM, R_LEG, L_LEG = range(6)


def chain_labels_from_segments(segment_index) -> np.ndarray:
    """Map body-model segment indices (-1 = outside) to chain labels (-1 kept)."""
    s = np.asarray(segment_index)
    lut = np.array(SEGMENT_CHAIN + (-1,))
    return lut[np.where(s < 0, len(SEGMENT_CHAIN), s)]


@dataclass(frozen=True)
class ChainConfig:
    """Settings of the chain search and registration (built from ``BottomUpConfig``)."""

    #: slice thickness along the chains, metres; 0 = the voxel size
    slice_m: float = 0.0
    #: longest chain followed from its tip, metres
    max_chain_length_m: float = 1.6
    #: chains shorter than this are spurious bumps, metres
    min_chain_length_m: float = 0.10
    #: junction: fit error above this many voxels ...
    junction_error_min_voxels: float = 2.0
    #: ... and above this multiple of the chain's own median error
    junction_error_factor: float = 4.0
    #: ... or where the slices fall within this many trunk radii of the trunk's blob
    trunk_blob_factor: float = 2.0
    #: the error criterion applies within this many trunk radii of the trunk's blob
    error_blob_factor: float = 6.0
    #: the boundary is the thinnest cross-section this far before the junction, metres
    junction_window_m: float = 0.15
    #: spacing of the spline knots along a chain, metres
    knot_spacing_m: float = 0.05
    #: accepted ranges of the chain length ratios arm / leg, head / leg and trunk / leg
    arm_leg_ratio_min: float = 0.50
    arm_leg_ratio_max: float = 0.92
    head_leg_ratio_min: float = 0.12
    head_leg_ratio_max: float = 0.45
    trunk_leg_ratio_min: float = 0.25
    trunk_leg_ratio_max: float = 0.80
    #: longest / shortest of the two arms (of the two legs) at most
    symmetry_ratio: float = 1.25
    #: a limb may touch other chains only within this fraction of its length from its joint
    contact_fraction: float = 0.30
    #: contact tolerated beyond that fraction (fraction of the limb's voxels)
    contact_tolerance: float = 0.01
    #: the feet must stick out this far in front of the shanks, metres
    min_foot_m: float = 0.05
    #: a knee counts as bent (and must point to the front the feet show) when
    #: |thigh direction - shank direction| is at least this (2 sin(bend / 2); 0.52 = 30 deg)
    min_knee_bend: float = 0.52
    #: cos between a bent knee's direction and the feet's front at least
    min_knee_front_cos: float = 0.3
    #: |cos| between the shoulder (hip) line and the left axis at least
    min_lateral_cos: float = 0.5
    #: with a previous frame: largest mean chain displacement trusted for matching, metres
    max_track_m: float = 0.25

    @property
    def arm_leg_ratio(self):
        return (self.arm_leg_ratio_min, self.arm_leg_ratio_max)

    @property
    def head_leg_ratio(self):
        return (self.head_leg_ratio_min, self.head_leg_ratio_max)

    @property
    def trunk_leg_ratio(self):
        return (self.trunk_leg_ratio_min, self.trunk_leg_ratio_max)


# ------------------------------------------------------------------------ chains
@dataclass(frozen=True, eq=False)
class Chain:
    """One articulated chain found in eigenspace.

    Attributes
    ----------
    nodes : (n,) int array
        Graph nodes (indices into the eigenmap's voxels) of the chain's voxels.
    position : (n,) float array
        Position of each voxel along the chain, metres from the proximal end (the
        junction; 0) towards the tip (``length``).
    slice_position : (K,) float array
        Positions of the K slice centres, proximal to distal, metres.
    spline : (K, k) float array
        The fitted eigenspace spline evaluated at the slice positions.
    centres : (K, 3) float array
        3-D centroid of each slice (the raw skeleton curve), world metres.
    counts : (K,) int array
        Voxels per slice.
    fit_error : (K,) float array
        Spline fit error per slice, metres along the chain (see the module docstring).
    length : float
        Geodesic length from the junction to the tip, metres.
    base, tip : (3,) float arrays
        3-D positions of the proximal and distal nodes, world metres.
    radius : float
        Median cross-section radius, metres (from the slice voxel counts).
    seed : int
        Graph node the search started from (the eigenspace extremity).
    """

    nodes: np.ndarray
    position: np.ndarray
    slice_position: np.ndarray
    spline: np.ndarray
    centres: np.ndarray
    counts: np.ndarray
    fit_error: np.ndarray
    length: float
    base: np.ndarray
    tip: np.ndarray
    radius: float
    seed: int

    @property
    def size(self) -> int:
        return int(self.nodes.size)


@dataclass(frozen=True, eq=False)
class ChainSearch:
    """Result of :func:`find_chains`: limb chains in the order found, and the trunk.

    Attributes
    ----------
    chains : tuple of Chain
        The limb chains (at most five), in the order the search found them.
    trunk_nodes : (m,) int array
        Graph nodes left for the trunk.
    rejected : tuple of (float, int)
        Spurious short chains met on the way: (length in metres, voxel count).
    segment : (N,) int array
        Per graph node: index into ``chains``, or -1 (trunk).
    complete : bool
        Whether five chains were found.
    note : str
        Why the search stopped early (empty when complete).
    """

    chains: tuple
    trunk_nodes: np.ndarray
    rejected: tuple
    segment: np.ndarray
    complete: bool
    note: str = ""


def _lsq_spline(x: np.ndarray, Y: np.ndarray, w: np.ndarray, spacing: float):
    """Weighted cubic least-squares B-spline through points (x_i, Y_i), knots ~``spacing``
    apart (at quantiles of x so that every knot span holds data).  Returns a BSpline, or
    None when there are too few points (then callers use the points themselves)."""
    from scipy.interpolate import make_lsq_spline

    n = x.size
    if n < 6:
        return None
    span = float(x[-1] - x[0])
    n_int = int(min(max(span / max(spacing, 1e-6) - 1, 0), n - 5))
    if n_int > 0:
        q = np.linspace(0, 1, n_int + 2)[1:-1]
        interior = np.quantile(x, q)
        interior = np.unique(interior[(interior > x[0]) & (interior < x[-1])])
    else:
        interior = np.zeros(0)
    t = np.concatenate([[x[0]] * 4, interior, [x[-1]] * 4])
    try:
        return make_lsq_spline(x, Y, t, k=3, w=np.sqrt(np.maximum(w, 1e-12)))
    except (ValueError, np.linalg.LinAlgError):
        return None


def _slices(dist: np.ndarray, step: float):
    k = np.floor(dist / step).astype(np.int64)
    nb = int(k.max()) + 1
    cnt = np.bincount(k, minlength=nb)
    return k, nb, cnt


def _means(k, nb, cnt, V):
    out = np.empty((nb, V.shape[1]))
    for j in range(V.shape[1]):
        out[:, j] = np.bincount(k, weights=V[:, j], minlength=nb)
    return out / np.maximum(cnt, 1)[:, None]


def _trace(Y, lengths_csr, free, seed, cfg: ChainConfig, step: float, voxel: float,
           trunk_centre: np.ndarray, trunk_radius: float):
    """Follow one chain from ``seed``: returns a dict describing it (see find_chains)."""
    from scipy.sparse.csgraph import dijkstra

    dist = dijkstra(lengths_csr, directed=True, indices=seed, limit=cfg.max_chain_length_m)
    reach = np.flatnonzero(np.isfinite(dist) & free)
    d = dist[reach]
    k, nb, cnt = _slices(d, step)
    nonempty = np.flatnonzero(cnt > 0)
    mu = _means(k, nb, cnt, Y[reach])
    xs = (nonempty + 0.5) * step
    spl = _lsq_spline(xs, mu[nonempty], cnt[nonempty], cfg.knot_spacing_m)
    if spl is None:
        speed = np.full(nb, np.nan)
    else:
        der = spl.derivative()
        speed = np.linalg.norm(der((np.arange(nb) + 0.5) * step), axis=1)
    # distance from the curve through the slice centroids (an interpolating spline: a
    # step of the eigenspace curve across a bridged gap raises no error), measured in
    # metres along the chain with the smoothing spline's speed
    res2 = ((Y[reach] - mu[k]) ** 2).sum(axis=1)
    rms = np.sqrt(np.bincount(k, weights=res2, minlength=nb) / np.maximum(cnt, 1))
    min_slices = max(3, int(math.ceil(cfg.min_chain_length_m / step / 2)))
    # the spline's speed, floored: at a free end (a tip) the eigenfunctions are flat and
    # the raw ratio would explode
    good = np.isfinite(speed) & (cnt > 0)
    ref_speed = float(np.median(speed[good][:max(min_slices, nb // 4)])) if np.any(good) else 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        err = rms / np.maximum(np.where(np.isfinite(speed), speed, ref_speed), 0.3 * ref_speed)
    err = np.where(cnt > 0, err, np.nan)
    # the junction: three slices whose fit error rises above the chain's own level ...
    head = err[:max(min_slices, nb // 5)]
    base_level = float(np.nanmedian(head)) if np.any(np.isfinite(head)) else 0.0
    tau = max(cfg.junction_error_min_voxels * voxel, cfg.junction_error_factor * base_level)
    high = np.where(np.isfinite(err), err > tau, False)
    # ... or the slices fall into the trunk's blob of the eigenspace
    rho = np.bincount(k, weights=np.linalg.norm(Y[reach] - trunk_centre, axis=1), minlength=nb)
    rho = rho / np.maximum(cnt, 1)
    blob = (cnt > 0) & (rho < cfg.trunk_blob_factor * trunk_radius)
    # a rise of the error far out along a limb (a hull artefact in a bent elbow, two limbs
    # crossing) is no junction with the trunk: the error counts near the trunk's blob only
    near = (cnt > 0) & (rho < cfg.error_blob_factor * trunk_radius)
    flag = (high & near) | blob
    run = flag[:-2] & flag[1:-1] & flag[2:]
    run[:min_slices] = False
    hits = np.flatnonzero(run)
    junction = int(hits[0]) if hits.size else nb
    reached_end = not hits.size
    # the boundary: the most proximal of the thinnest cross-sections around the junction
    w = max(1, int(round(cfg.junction_window_m / step)))
    lo = max(junction // 2, junction - w, 1)
    hi = min(junction + (2 * w) // 3, nb - 1) if not reached_end else nb - 1
    win = np.arange(lo, hi + 1)
    if win.size and not reached_end:
        m = float(cnt[win].min())
        thin = win[cnt[win] <= max(1.5 * m, m + 2)]
        cut = max(int(thin.max()), 1)
    else:
        cut = junction
    inside = k < cut
    return dict(reach=reach, d=d, k=k, cnt=cnt, mu=mu, err=err, cut=cut, junction=junction, speed=speed,
                reached_end=reached_end, inside=inside, spl=spl, tau=tau)


def trunk_blob(Y: np.ndarray, fraction: float = 0.4, iterations: int = 5):
    """Centre and radius of the trunk's blob in eigenspace.

    The trunk is the largest compact part of the body and the limbs leave it along their
    curves, so the trunk is where the embedding is densest: starting from the voxels
    nearest the origin, the centre is the mean of the ``fraction`` of voxels nearest to
    it, iterated; the radius is the 90th percentile of their distances to it.  Both are
    equivariant under orthogonal transforms of the embedding.

    Returns ((k,) centre, radius).
    """
    d = np.linalg.norm(Y, axis=1)
    sel = d <= np.percentile(d, 100 * fraction)
    c = Y[sel].mean(axis=0)
    for _ in range(iterations):
        d = np.linalg.norm(Y - c, axis=1)
        sel = d <= np.percentile(d, 100 * fraction)
        c = Y[sel].mean(axis=0)
    d = np.linalg.norm(Y - c, axis=1)
    return c, float(np.percentile(d[d <= np.percentile(d, 100 * fraction)], 90))


def _farthest(norm: np.ndarray, cand: np.ndarray, rtol: float = 1e-9) -> int:
    """The candidate farthest from the eigenspace's origin: a chain's tip, its seed.

    A limb's tip is often mirror-symmetric on the voxel grid, so two tip voxels have the
    same norm in exact arithmetic and the plain argmax is decided by the last bits of
    the eigensolver (which change with the BLAS kernel and with any orthogonal mixing of
    the eigenvectors).  Norms within ``rtol`` of the largest are taken as a tie, broken
    by the lowest voxel index, so the same hull gives the same seed on every machine.
    """
    v = norm[cand]
    top = float(v.max())
    return int(cand[np.flatnonzero(v >= top - rtol * abs(top))[0]])


def find_chains(eigenmap: Eigenmap, config: ChainConfig = ChainConfig(), *,
                n_chains: int = 5, extra: int = 0) -> ChainSearch:
    """Find the limb chains of a frame in its Laplacian eigenspace (module docstring).

    Parameters
    ----------
    eigenmap : Eigenmap
        The frame's embedding (its graph gives the voxels and their adjacency).
    config : ChainConfig
    n_chains : int
        How many limb chains to look for (5: head, two arms, two legs).
    extra : int
        Look for up to this many more and keep the ``n_chains`` longest (a bump of the
        hull traced before a limb's tip would otherwise take a limb's place); the
        others' voxels go back to the trunk.

    Returns
    -------
    ChainSearch
    """
    g = eigenmap.graph
    Y = eigenmap.embedding
    P = g.voxels.centres
    voxel = g.voxels.voxel_size
    step = config.slice_m if config.slice_m > 0 else voxel
    n = g.n
    E = g.lengths.tocsr()
    rows = np.repeat(np.arange(n), np.diff(E.indptr))
    cols = E.indices
    free = np.ones(n, dtype=bool)
    seedable = np.ones(n, dtype=bool)
    norm = np.linalg.norm(Y, axis=1)
    tc, tr_radius = trunk_blob(Y)
    chains: list[Chain] = []
    rejected: list = []
    segment = np.full(n, -1, dtype=np.int64)
    note = ""
    blocked_len = 1e6
    for attempt in range(n_chains + extra + 6):
        if len(chains) == n_chains + extra:
            break
        cand = np.flatnonzero(free & seedable)
        if cand.size == 0:
            note = "no voxels left to start a chain from"
            break
        seed = _farthest(norm, cand)
        data = E.data.copy()
        data[~(free[rows] & free[cols])] = blocked_len
        Ef = sp.csr_matrix((data, E.indices, E.indptr), shape=E.shape)
        tr = _trace(Y, Ef, free, seed, config, step, voxel, tc, tr_radius)
        length = tr["cut"] * step
        sel = tr["reach"][tr["inside"]]
        if tr["reached_end"] or length < config.min_chain_length_m or sel.size < 4:
            # a bump (or the whole remaining body): not a chain; never seed here again
            rejected.append((float(length), int(sel.size)))
            near = tr["reach"][tr["d"] < max(length, 2 * step)]
            seedable[near] = False
            seedable[seed] = False
            continue
        chains.append(_make_chain(tr, sel, Y, P, step, voxel, config, seed))
        segment[sel] = len(chains) - 1
        free[sel] = False
    if len(chains) > n_chains:
        keep = sorted(np.argsort([-c.length for c in chains], kind="stable")[:n_chains])
        for i in set(range(len(chains))) - set(keep):
            free[chains[i].nodes] = True
        remap = np.full(len(chains) + 1, -1, dtype=np.int64)
        remap[keep] = np.arange(len(keep))
        segment = remap[segment]                  # -1 (trunk) maps to remap[-1] = -1
        chains = [chains[i] for i in keep]
        note = ""
    if len(chains) < n_chains and not note:
        note = "gave up after too many spurious chains"
    trunk = np.flatnonzero(free)
    return ChainSearch(tuple(chains), trunk, tuple(rejected), segment,
                       len(chains) == n_chains, note)


def _make_chain(tr, sel, Y, P, step, voxel, cfg, seed) -> Chain:
    inside = tr["inside"]
    d = tr["d"][inside]
    k = tr["k"][inside]
    cut = tr["cut"]
    length = cut * step
    cnt = tr["cnt"][:cut]
    cent = _means(k, cut, cnt, P[sel])
    nonempty = cnt > 0
    # proximal -> distal order
    order = np.arange(cut)[::-1]
    order = order[nonempty[order]]
    slice_pos = length - (order + 0.5) * step
    centres = cent[order]
    counts = cnt[order]
    # final eigenspace spline of the chain alone
    xs = (order[::-1] + 0.5) * step
    spl = _lsq_spline(xs, tr["mu"][order[::-1]], cnt[order[::-1]], cfg.knot_spacing_m)
    spline = (spl((order + 0.5) * step) if spl is not None else tr["mu"][order])
    err = tr["err"][order]
    position = length - d
    base_sel = d >= length - 2.0 * step
    base = P[sel][base_sel].mean(axis=0) if np.any(base_sel) else centres[0]
    tip_sel = d <= 1.5 * step
    tip = P[sel][tip_sel].mean(axis=0) if np.any(tip_sel) else centres[-1]
    area = counts * voxel ** 3 / step
    radius = float(np.sqrt(np.median(area) / math.pi))
    return Chain(sel, position, slice_pos, spline, centres, counts, err, float(length),
                 base, tip, radius, int(seed))


# ------------------------------------------------------------------ registration
@dataclass(frozen=True, eq=False)
class Registration:
    """Chains registered to the body graph, or the reason why not.

    Attributes
    ----------
    ok : bool
        Whether the frame registered.
    reason : str
        Why it was rejected (empty when ok).
    labels : (N,) int array
        Chain label (:data:`CHAINS` index) per graph node; all -1 when rejected.
    position : (N,) float array
        Position along its chain, metres (trunk: from the pelvis end); NaN when rejected.
    chain_of : dict
        Chain name -> :class:`Chain` (limbs) for a registered frame.
    order : tuple of int
        Label given to each chain of the search, in search order (empty when rejected).
    up, front, left : (3,) arrays
        Body axes found (world frame); NaN when unknown.
    nodes : dict
        The node graph: ``"neck"`` and ``"pelvis"`` (merged junction nodes, world metres),
        ``"<chain>_tip"`` per limb, ``"edges"``: list of (node, node, chain).
    checks : dict
        Measured ratios and margins behind the decision (for reports and tuning).
    temporal : str
        How the previous frame was used: "", "agreed", "overrode" or "none".
    """

    ok: bool
    reason: str
    labels: np.ndarray
    position: np.ndarray
    chain_of: dict = field(default_factory=dict)
    order: tuple = ()
    up: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    front: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    left: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    nodes: dict = field(default_factory=dict)
    checks: dict = field(default_factory=dict)
    temporal: str = ""


def _reject(n: int, reason: str, checks: dict) -> Registration:
    return Registration(False, reason, np.full(n, -1, dtype=np.int64), np.full(n, np.nan),
                        checks=checks)


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    nv = float(np.linalg.norm(v))
    return v / nv if nv > 1e-12 else np.full_like(v, np.nan)


def _curve_at(ch: Chain, frac: float, length: float | None = None) -> np.ndarray:
    """3-D skeleton point at a fraction of the chain's length (or of ``length``, metres
    from its base), by linear interpolation."""
    s = ch.slice_position
    at = frac * (ch.length if length is None else length)
    return np.array([np.interp(at, s, ch.centres[:, j]) for j in range(3)])


def _to_ankle(leg: Chain, up: np.ndarray, foot_m: float = 0.08, long_foot: float = 0.2) -> float:
    """Metres along a leg's chain from its base to where it reaches its foot: the first
    slice within ``foot_m`` of the chain's lowest slice, where that flat end is at least
    ``long_foot`` of the chain (else the whole length).  A real foot (a shoe) is such a
    long horizontal end, a quarter of the chain or more, so fractions of the whole chain
    put the "shank" on the foot; the leg's own fractions are taken of this length."""
    h = leg.centres @ up
    foot = h < h.min() + foot_m
    if not foot.any():
        return leg.length
    at = float(leg.slice_position[foot].min())
    # only a long flat end is a foot on the floor (not a small foot, a leg raised, a
    # foot folded against its shank)
    return at if 0.5 * leg.length <= at <= (1.0 - long_foot) * leg.length else leg.length


def _foot_direction(leg: Chain, up: np.ndarray) -> np.ndarray:
    """Where a leg's foot points: toe minus ankle, across the shank and the up axis."""
    shank = _unit(_curve_at(leg, 0.72) - _curve_at(leg, 0.48))
    ankle = _curve_at(leg, 0.78)
    toe = leg.tip
    f = toe - ankle
    f = f - shank * (f @ shank)
    f = f - up * (f @ up)
    return f


def _direction(ch: Chain, f0: float, f1: float, length: float | None = None) -> np.ndarray:
    """Unit 3-D direction, proximal to distal, of the skeleton curve between two fractions
    of the chain's length (or of ``length`` metres from its base): the least-squares slope
    of the slice centroids against position."""
    s = ch.slice_position
    L = ch.length if length is None else length
    m = (s >= f0 * L) & (s <= f1 * L)
    if m.sum() < 3:
        return _unit(_curve_at(ch, f1, L) - _curve_at(ch, f0, L))
    x = s[m] - s[m].mean()
    slope = (x[:, None] * (ch.centres[m] - ch.centres[m].mean(axis=0))).sum(axis=0)
    return _unit(slope / max(float(x @ x), 1e-12))


def _knee_direction(leg: Chain, up: np.ndarray) -> np.ndarray:
    """Where a bent knee points: thigh direction minus shank direction, across the up axis.

    A knee only flexes (the shank folds backward), so a bent knee bulges to the front.
    The magnitude is about 2 sin(bend / 2) (0 for a straight leg); the foot, whose end
    the chain's tip may be at either heel or toes, takes no part.
    """
    la = _to_ankle(leg, up)
    if la < leg.length:           # a long flat foot: the thigh and shank above it
        thigh = _direction(leg, 0.1, 0.45, la)
        shank = _direction(leg, 0.6, 0.95, la)
    else:
        thigh = _direction(leg, 0.08, 0.38)
        shank = _direction(leg, 0.55, 0.75)
    b = thigh - shank
    return b - up * (b @ up)


def _contacts(g, nodes: np.ndarray, position: np.ndarray, length: float, frac: float) -> float:
    """Fraction of a chain's voxels beyond ``frac`` of its length that touch other chains."""
    W = g.weights
    n = g.n
    member = np.zeros(n, dtype=bool)
    member[nodes] = True
    far = nodes[position > frac * length]
    if far.size == 0:
        return 0.0
    sub = W[far]
    rows = np.repeat(np.arange(far.size), np.diff(sub.indptr))
    outside = ~member[sub.indices]
    touching = np.unique(rows[outside])
    return float(touching.size) / max(nodes.size, 1)


def register(search: ChainSearch, eigenmap: Eigenmap, config: ChainConfig = ChainConfig(), *,
             previous: "Registration | None" = None, previous_chains: dict | None = None,
             up_axis=(0.0, 0.0, 1.0)) -> Registration:
    """Register the chains of :func:`find_chains` to the body graph (module docstring).

    Parameters
    ----------
    search : ChainSearch
    eigenmap : Eigenmap
        The same frame's eigenmap (for the voxel graph and positions).
    config : ChainConfig
    previous : Registration, optional
        The previous frame's registration, to keep the labels consistent over time.
    previous_chains : dict, optional
        Chain name -> (M, 3) skeleton points of the previous frame (world metres); used
        with ``previous`` to match the chains in 3-D.
    up_axis : (3,) array
        World up (+Z).

    Returns
    -------
    Registration
    """
    g = eigenmap.graph
    n = g.n
    P = g.voxels.centres
    checks: dict = {"chains_found": len(search.chains)}
    if not search.complete:
        return _reject(n, f"found {len(search.chains)} of 5 chains ({search.note}): limbs "
                          "touching the trunk or each other, or a limb lost", checks)
    ch = list(search.chains)
    lengths = np.array([c.length for c in ch])
    trunk_nodes = search.trunk_nodes
    if trunk_nodes.size < 20:
        return _reject(n, "no trunk left after the five chains", checks)
    TP = P[trunk_nodes]
    tc = TP.mean(axis=0)
    # trunk's long axis (PCA); its two ends are the trunk's nodes
    _, _, Vt = np.linalg.svd(TP - tc, full_matrices=False)
    axis = Vt[0]
    bases = np.array([c.base for c in ch])
    a = (bases - tc) @ axis
    srt = np.argsort(a)
    span = float(a[srt[-1]] - a[srt[0]])
    gapA = float(a[srt[2]] - a[srt[1]])      # legs = two lowest
    gapB = float(a[srt[3]] - a[srt[2]])      # legs = two highest
    if gapA >= gapB:
        legs, upper, gap = list(srt[:2]), list(srt[2:]), gapA
        spreads = (a[srt[1]] - a[srt[0]], a[srt[4]] - a[srt[2]])
    else:
        legs, upper, gap = list(srt[3:]), list(srt[:3]), gapB
        spreads = (a[srt[4]] - a[srt[3]], a[srt[2]] - a[srt[0]])
    checks.update(attach_gap_m=gap, attach_span_m=span, attach_spread_m=float(max(spreads)))
    if gap < 0.15 or gap < 1.5 * max(spreads):
        # the trunk's axis tells nothing (a limb merged into the trunk moves its chain's
        # base along it: an arm hanging against the side, thighs pressed together):
        # standing subjects have their feet on the floor and nothing else there
        grav = _legs_on_the_floor(ch, P, np.asarray(up_axis, dtype=float), bases)
        if grav is None:
            return _reject(n, "the chains do not attach as two legs at one end of the trunk and "
                              f"head and arms at the other (gap {gap:.2f} m between the groups)", checks)
        legs, upper = grav
        checks["grouping"] = "floor"
    # lengths: the legs are the two longest chains
    by_len = list(np.argsort(-lengths)[:2])
    if set(by_len) != set(legs):
        return _reject(n, "the two chains at the lower end of the trunk are not the two "
                          "longest: cannot tell the legs from the arms", checks)
    # head: the shortest of the upper group, attached between the arms
    up_len = lengths[upper]
    hi = upper[int(np.argmin(up_len))]
    arms = [i for i in upper if i != hi]
    pelvis_node = bases[legs].mean(axis=0)
    neck_node = bases[upper].mean(axis=0)
    up = _unit(neck_node - pelvis_node)
    checks["up_dot_z"] = float(up @ np.asarray(up_axis, dtype=float))
    if checks["up_dot_z"] < -0.3:
        return _reject(n, "the chain attached alone-with-the-arms points down: the subject "
                          "would be upside down; legs and arms are probably confused", checks)
    leg_len = float(lengths[legs].mean())
    arm_len = float(lengths[arms].mean())
    ratios = {"arm_leg": arm_len / leg_len, "head_leg": float(lengths[hi]) / leg_len}
    trunk_len = float(np.linalg.norm(neck_node - pelvis_node))
    ratios["trunk_leg"] = trunk_len / leg_len
    ratios["arm_symmetry"] = float(max(lengths[arms]) / min(lengths[arms]))
    ratios["leg_symmetry"] = float(max(lengths[legs]) / min(lengths[legs]))
    checks.update(ratios)
    for key, rng in (("arm_leg", config.arm_leg_ratio), ("head_leg", config.head_leg_ratio),
                     ("trunk_leg", config.trunk_leg_ratio)):
        if not (rng[0] <= ratios[key] <= rng[1]):
            return _reject(n, f"chain lengths do not fit a body: {key.replace('_', '/')} "
                              f"length ratio {ratios[key]:.2f} outside {rng[0]:.2f}..{rng[1]:.2f}",
                           checks)
    if ratios["arm_symmetry"] > config.symmetry_ratio or ratios["leg_symmetry"] > config.symmetry_ratio:
        return _reject(n, f"left and right limbs differ in length (arms x{ratios['arm_symmetry']:.2f}, "
                          f"legs x{ratios['leg_symmetry']:.2f}): a limb is merged or cut", checks)
    if lengths[hi] > 0.75 * min(lengths[arms]):
        return _reject(n, "the head chain is not clearly shorter than the arms", checks)
    # the head attaches between the arms
    sh_mid = bases[arms].mean(axis=0)
    sh_vec = bases[arms[0]] - bases[arms[1]]
    sh_w = float(np.linalg.norm(sh_vec))
    head_off = float(abs((bases[hi] - sh_mid) @ _unit(sh_vec)))
    checks["head_offset"] = head_off / max(sh_w, 1e-9)
    if head_off > 0.35 * sh_w:
        return _reject(n, "the head chain does not attach between the arms", checks)
    # contacts away from the joints
    for i, c in enumerate(ch):
        f = _contacts(g, c.nodes, c.position, c.length, config.contact_fraction)
        checks[f"contact_{i}"] = f
        if f > config.contact_tolerance:
            return _reject(n, f"a limb touches the trunk or another limb away from its joint "
                              f"({100 * f:.1f}% of its voxels in contact)", checks)
    # front from the feet, left = up x front
    fr = _foot_direction(ch[legs[0]], up)
    fl = _foot_direction(ch[legs[1]], up)
    checks["foot_m"] = (float(np.linalg.norm(fr)), float(np.linalg.norm(fl)))
    checks["feet_cos"] = float(_unit(fr) @ _unit(fl))
    # the feet together (a foot seen end-on counts for little); every foot that clearly
    # sticks out must agree with the result
    fsum = fr + fl
    clear = [f for f in (fr, fl) if np.linalg.norm(f) >= config.min_foot_m]
    frame_ok = (float(np.linalg.norm(fsum)) >= config.min_foot_m and bool(clear)
                and all(float(_unit(f) @ _unit(fsum)) > 0.5 for f in clear))
    # cross-check with the knees: a bent knee points to the front.  The feet can mislead
    # where a foot is folded against its shank (the chain's tip is then the heel, and
    # "toe minus ankle" points backwards): a decisive knee cue that contradicts the feet
    # rejects the frame, never returns it mirrored.
    kn = [_knee_direction(ch[i], up) for i in legs]
    k_bent = [k for k in kn if float(np.linalg.norm(k)) >= config.min_knee_bend]
    checks["knee_bend"] = tuple(float(np.linalg.norm(k)) for k in kn)
    if frame_ok and k_bent:
        f_u = _unit(fsum)
        k_cos = [float(_unit(k) @ f_u) for k in k_bent]
        checks["knee_front_cos"] = tuple(k_cos)
        if min(k_cos) < config.min_knee_front_cos:
            return _reject(n, "cannot tell front from back: the feet and the bent knees "
                              f"disagree on where the front is (cos {min(k_cos):.2f})", checks)
    if not frame_ok and k_bent:
        # the feet show nothing (end-on, folded, merged): bent knees that agree do
        ksum = np.sum(k_bent, axis=0)
        if (len(k_bent) == 1 or float(_unit(k_bent[0]) @ _unit(k_bent[1])) > 0.5) \
                and float(np.linalg.norm(ksum)) >= config.min_knee_bend:
            fsum, frame_ok = ksum, True
            checks["front_from"] = "knees"
    elif frame_ok:
        checks["front_from"] = "feet"
    front = _unit(fsum) if frame_ok else np.full(3, np.nan)
    left = _unit(np.cross(up, front)) if frame_ok else np.full(3, np.nan)
    geo = None
    if frame_ok:
        arm_side = (bases[arms[0]] - bases[arms[1]]) @ left
        leg_side = (bases[legs[0]] - bases[legs[1]]) @ left
        hip_vec = bases[legs[0]] - bases[legs[1]]
        checks["shoulder_lateral_cos"] = float(abs(_unit(sh_vec) @ left))
        checks["hip_lateral_cos"] = float(abs(_unit(hip_vec) @ left))
        if (checks["shoulder_lateral_cos"] >= config.min_lateral_cos
                and checks["hip_lateral_cos"] >= config.min_lateral_cos):
            lab = {hi: HEAD}
            lab[arms[0]], lab[arms[1]] = (L_ARM, R_ARM) if arm_side > 0 else (R_ARM, L_ARM)
            lab[legs[0]], lab[legs[1]] = (L_LEG, R_LEG) if leg_side > 0 else (R_LEG, L_LEG)
            geo = lab
    temporal = ""
    labels_for = geo
    if previous is not None and previous.ok and previous_chains:
        match = _match_previous(ch, previous_chains, hi, arms, legs, config)
        checks["track"] = match[1] if match else None
        if match is None:
            temporal = "none"
        elif geo is None:
            labels_for, temporal = match[0], "overrode"
        elif match[0] == geo:
            temporal = "agreed"
        else:
            return _reject(n, "left/right from the feet contradicts the previous frame "
                              "(the subject turned too fast, or the feet are ambiguous)", checks)
    if labels_for is None:
        why = ("the feet do not show where the front is" if not frame_ok else
               "the shoulders or hips do not line up across the body")
        return _reject(n, f"cannot tell left from right: {why}", checks)
    if geo is None:
        # axes from the previous frame's labels
        lft = labels_for
        inv = {v: k for k, v in lft.items()}
        left = _unit(bases[inv[L_ARM]] - bases[inv[R_ARM]] + bases[inv[L_LEG]] - bases[inv[R_LEG]])
        left = _unit(left - up * (left @ up))
        front = _unit(np.cross(left, up))
    labels = np.zeros(n, dtype=np.int64)           # trunk = 0
    position = np.full(n, np.nan)
    for i, c in enumerate(ch):
        labels[c.nodes] = labels_for[i]
        position[c.nodes] = c.position
    position[trunk_nodes] = (P[trunk_nodes] - pelvis_node) @ up
    chain_of = {CHAINS[labels_for[i]]: c for i, c in enumerate(ch)}
    nodes = {"neck": neck_node, "pelvis": pelvis_node}
    edges = [("pelvis", "neck", "trunk")]
    for i, c in enumerate(ch):
        name = CHAINS[labels_for[i]]
        nodes[f"{name}_tip"] = c.tip
        edges.append(("pelvis" if i in legs else "neck", f"{name}_tip", name))
    nodes["edges"] = edges
    order = tuple(labels_for[i] for i in range(len(ch)))
    return Registration(True, "", labels, position, chain_of, order, up, front, left, nodes,
                        checks, temporal)


def _legs_on_the_floor(ch, P: np.ndarray, up: np.ndarray, bases: np.ndarray,
                       floor_m: float = 0.15, clear_m: float = 0.3):
    """(legs, upper) chain indices by gravity, or None: the two chains whose tips lie
    within ``floor_m`` of the hull's lowest point while every other tip is at least
    ``clear_m`` higher (metres), and whose bases lie below the others' on average."""
    tip_h = np.array([c.tip @ up for c in ch]) - float((P @ up).min())
    srt = np.argsort(tip_h)
    if tip_h[srt[1]] > floor_m or tip_h[srt[2]] < tip_h[srt[1]] + clear_m:
        return None
    legs, upper = [int(i) for i in srt[:2]], [int(i) for i in srt[2:]]
    if (bases[legs] @ up).mean() >= (bases[upper] @ up).mean():
        return None
    return legs, upper


def _match_previous(ch, previous_chains, hi, arms, legs, config):
    """Labels from the previous frame: match chains within each group by 3-D proximity.

    Returns (labels dict, margin) or None when the motion is too large to trust.
    """
    from scipy.spatial import cKDTree

    def cost(c, name):
        pts = previous_chains.get(name)
        if pts is None or len(pts) == 0:
            return np.inf
        d, _ = cKDTree(pts).query(c.centres)
        return float(np.mean(d))

    lab = {hi: HEAD}
    margins = []
    for pair, (ln, rn, lc, rc) in ((arms, ("l_arm", "r_arm", L_ARM, R_ARM)),
                                   (legs, ("l_leg", "r_leg", L_LEG, R_LEG))):
        i, j = pair
        keep = cost(ch[i], ln) + cost(ch[j], rn)
        swap = cost(ch[i], rn) + cost(ch[j], ln)
        if not np.isfinite(min(keep, swap)) or min(keep, swap) / 2 > config.max_track_m:
            return None
        if keep <= swap:
            lab[i], lab[j] = lc, rc
        else:
            lab[i], lab[j] = rc, lc
        margins.append(abs(keep - swap) / 2)
    if min(margins) < 0.02:
        return None
    return lab, float(min(margins))
