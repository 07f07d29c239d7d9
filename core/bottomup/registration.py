"""Bottom-up stage: voxels -> Laplacian eigenspace -> chains -> skeleton, per frame
(paper Section 3, Figures 4 to 6; Sundaresan & Chellappa, PAMI 2008).

One entry function, :func:`bottom_up`, chains the three steps for one frame:

1. :func:`mocap.core.bottomup.eigenspace.laplacian_eigenmap` -- the voxel graph (26-neighbours,
   small gaps bridged) and its 6-D Laplacian eigenmap, warm-started from the previous
   frame when one is given;
2. :func:`mocap.core.bottomup.chains.find_chains` and :func:`mocap.core.bottomup.chains.register` -- one
   spline per articulated chain in eigenspace, the 12-node graph merged and registered to
   the body graph (trunk, head, two arms, two legs), labels kept consistent with the
   previous frame;
3. :func:`mocap.core.bottomup.skeleton.skeleton_from_registration` -- a 3-D curve per chain and the
   joints along it.

A frame that does not register is a result too: ``ok`` is False, ``reason`` says why, and
no labels, positions or joints are returned for it (the paper: "we may not be able to
successfully register the voxels to the articulated chains at all time instances").
:func:`bottom_up_iter` runs a take frame by frame and reports the success rate.

The end of this module makes ground truth for tests and benchmarks: the body model
voxelised in known poses (:func:`voxelize_body`), key poses with the limbs apart from the
trunk (:func:`key_poses`) and poses built to fail (:func:`failure_poses`).
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field, fields
from typing import Iterable, Iterator

import numpy as np

from ..model.body_model import BodyModel, Pose, SEGMENTS
from .chains import (CHAINS, ChainConfig, ChainSearch, Registration, chain_labels_from_segments, find_chains,
                     register)
from .eigenspace import MAX_GRAPH_VOXELS, SOLVERS, Eigenmap, EigenmapError, laplacian_eigenmap, voxel_graph
from ..errors import ConfigError
from .skeleton import Skeleton, skeleton_from_registration
from ..vision.voxels import Voxels

__all__ = ["BottomUpConfig", "BottomUpResult", "TakeProgress", "bottom_up", "bottom_up_iter", "rejected_frame",
           "chain_accuracy", "voxelize_body", "pose_from_angles", "key_poses",
           "failure_poses", "touching_chains"]


@dataclass(frozen=True)
class BottomUpConfig(ChainConfig):
    """[bottom_up]: voxels -> eigenspace -> chains -> skeleton (paper Section 3).

    The voxel-graph and eigen-solver settings are below; the chain search and
    registration settings are inherited from :class:`~mocap.core.bottomup.chains.ChainConfig`.
    """

    #: voxel graph neighbourhood: 26, 18 or 6
    neighbourhood: int = 26
    #: edge weights: "binary" or "heat" (exp(-d^2 / 2 h^2))
    weights: str = "binary"
    #: join pieces of the hull separated by at most this gap, metres (0 = never)
    max_gap_m: float = 0.15
    #: pieces smaller than this many voxels are dropped as noise
    min_component_voxels: int = 4
    #: dimension of the Laplacian eigenspace (the paper: 6)
    dims: int = 6
    #: eigen-solver: "amg" (LOBPCG + our multigrid), "pyamg", "shift_invert"
    solver: str = "amg"
    #: the eigen-solver stops at residuals |L y - lambda D y| <= tol * lambda_7 * |D y|
    tol: float = 0.1
    #: eigen-solver iteration limit
    max_iterations: int = 60
    #: warm-start the eigen-solver from the previous frame
    warm_start: bool = True
    #: BLAS threads during the eigen-solve (0 = as set); needs threadpoolctl, else ignored
    blas_threads: int = 1
    #: world up axis, "z" or "y"
    up_axis: str = "z"
    #: experimental, off: a frame that does not register is tried once more with the legs
    #: split (no graph edge crosses the vertical mid-plane of the lower body: legs pressed
    #: together).  On crossed legs one plane cuts each leg in half (the synthetic
    #: legs-together poses register with half of each leg wrong), so it is not on by default
    split_legs: bool = False
    #: ... from the floor up to this fraction of the hull's height (below the crotch)
    split_legs_below: float = 0.45

    def __post_init__(self):
        if self.neighbourhood not in (6, 18, 26):
            raise ConfigError(f"[bottom_up] neighbourhood must be 6, 18 or 26, got {self.neighbourhood}")
        if self.weights not in ("binary", "heat"):
            raise ConfigError(f"[bottom_up] weights must be 'binary' or 'heat', got {self.weights!r}")
        if self.solver not in SOLVERS:
            raise ConfigError(f"[bottom_up] solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        if not 2 <= self.dims <= 12:
            raise ConfigError(f"[bottom_up] dims must be 2..12 (the paper uses 6), got {self.dims}")
        if not 0 < self.tol < 1:
            raise ConfigError(f"[bottom_up] tol must be in (0, 1), got {self.tol}")
        if self.blas_threads < 0:
            raise ConfigError(f"[bottom_up] blas_threads must be >= 0, got {self.blas_threads}")
        if self.max_iterations < 1:
            raise ConfigError(f"[bottom_up] max_iterations must be >= 1, got {self.max_iterations}")
        for name in ("max_gap_m", "slice_m", "junction_window_m", "min_foot_m"):
            if getattr(self, name) < 0:
                raise ConfigError(f"[bottom_up] {name} must be >= 0, got {getattr(self, name)}")
        if not self.max_chain_length_m > self.min_chain_length_m > 0:
            raise ConfigError("[bottom_up] need max_chain_length_m > min_chain_length_m > 0 metres")
        for a, b in (("arm_leg_ratio_min", "arm_leg_ratio_max"), ("head_leg_ratio_min", "head_leg_ratio_max"),
                     ("trunk_leg_ratio_min", "trunk_leg_ratio_max")):
            if not 0 < getattr(self, a) < getattr(self, b):
                raise ConfigError(f"[bottom_up] need 0 < {a} < {b}")
        if self.symmetry_ratio < 1:
            raise ConfigError(f"[bottom_up] symmetry_ratio must be >= 1, got {self.symmetry_ratio}")
        if self.up_axis not in ("z", "y"):
            raise ConfigError(f"[bottom_up] up_axis must be 'z' or 'y', got {self.up_axis!r}")
        if not 0 < self.split_legs_below < 1:
            raise ConfigError(f"[bottom_up] split_legs_below must be in (0, 1), got {self.split_legs_below}")

    def chain_config(self) -> ChainConfig:
        """The chain search / registration part of these settings (the fields that
        BottomUpConfig inherits from ChainConfig)."""
        return ChainConfig(**{f.name: getattr(self, f.name) for f in fields(ChainConfig)})

    @property
    def up_vector(self) -> np.ndarray:
        return np.array([0.0, 0.0, 1.0]) if self.up_axis == "z" else np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True, eq=False)
class BottomUpResult:
    """One frame of the bottom-up stage.

    Attributes
    ----------
    ok : bool
        Whether the frame registered to the body graph.
    reason : str
        Why not (empty when ok).
    voxels : Voxels
        The frame's input voxels (N0).
    labels : (N0,) int array
        Chain label per input voxel (:data:`mocap.core.bottomup.chains.CHAINS` index); -1 for
        voxels dropped from the graph (specks, far pieces) and for every voxel of a
        rejected frame.
    position : (N0,) float array
        Position along the voxel's chain, metres from its joint with the trunk (trunk: from
        the pelvis along the up axis); NaN where the label is -1.
    eigenmap : Eigenmap or None
        The embedding (None when the frame could not be embedded).
    search : ChainSearch or None
        The unregistered chains (kept for diagnostics and pictures, also when rejected).
    registration : Registration or None
    skeleton : Skeleton or None
        Skeleton curves and joint estimates (None when rejected).
    timings : dict
        Seconds per step: "graph", "eigenmap", "chains", "register", "skeleton", "total".
    last_good : BottomUpResult or None
        The most recent registered frame up to this one (itself when ok): what the next
        frame keeps its labels consistent with.
    """

    ok: bool
    reason: str
    voxels: Voxels
    labels: np.ndarray
    position: np.ndarray
    eigenmap: Eigenmap | None = None
    search: ChainSearch | None = None
    registration: Registration | None = None
    skeleton: Skeleton | None = None
    timings: dict = field(default_factory=dict)
    last_good: "BottomUpResult | None" = None

    @property
    def joints(self) -> np.ndarray:
        """(15, 3) joint estimates (JOINTS order, metres); NaN when rejected."""
        if self.skeleton is None:
            return np.full((len(SEGMENTS), 3), np.nan)
        return self.skeleton.joints

    def chain_voxels(self, name: str) -> Voxels:
        """The voxels labelled with one chain."""
        return self.voxels.subset(self.labels == CHAINS.index(name))

    def __repr__(self) -> str:
        state = "registered" if self.ok else f"rejected: {self.reason}"
        return f"BottomUpResult({self.voxels.count} voxels, {state}, {self.timings.get('total', 0):.3f} s)"


def _rejected(voxels: Voxels, reason: str, *, eigenmap=None, search=None, registration=None,
              timings=None, previous: BottomUpResult | None = None) -> BottomUpResult:
    n0 = voxels.count
    last = previous.last_good if previous is not None else None
    return BottomUpResult(False, reason, voxels, np.full(n0, -1, dtype=np.int64), np.full(n0, np.nan),
                          eigenmap, search, registration, None, timings or {}, last)


def rejected_frame(voxels: Voxels, reason: str, previous: BottomUpResult | None = None) -> BottomUpResult:
    """A frame that did not reach the bottom-up stage (e.g. a hull over ``[visual_hull]
    max_voxels``), rejected with ``reason``; ``previous``'s last registered frame is kept
    for the frames after it."""
    return _rejected(voxels, reason, timings={"total": 0.0}, previous=previous)


def bottom_up(voxels: Voxels, *, config: BottomUpConfig = BottomUpConfig(),
              previous: BottomUpResult | None = None,
              max_voxels: int | None = MAX_GRAPH_VOXELS) -> BottomUpResult:
    """Segment one frame's voxels into articulated chains and compute its skeleton.

    Parameters
    ----------
    voxels : Voxels
        The frame's visual hull (world metres, Z up unless ``config.up_axis`` says "y").
    config : BottomUpConfig
    previous : BottomUpResult, optional
        The previous frame's result: its eigenvectors warm-start the solver and its last
        registered frame keeps the chain labels consistent over time.
    max_voxels : int or None
        A frame of more voxels is rejected before its graph is built (``[visual_hull]
        max_voxels``; the stage needs about 4 kB per voxel).

    Returns
    -------
    BottomUpResult
        ``ok`` False with a ``reason`` when the frame cannot be registered.
    """
    if voxels.count == 0:
        return _rejected(voxels, "the frame has no voxels", timings={"total": 0.0}, previous=previous)
    res = _bottom_up_once(voxels, config, previous, max_voxels, None)
    if res.ok or not config.split_legs or res.search is None:
        return res
    # the paper's segmentation failed: legs pressed together are one thick limb (or a loop
    # joined at the feet) in the eigenspace; cut them apart below the crotch and retry,
    # looking for one chain more than five and keeping the five longest (a bump of the
    # hull, traced before the second leg's foot, took its place).  The first attempt's
    # reason stays when the retry does not register either.
    cut = leg_split_plane(voxels, config.up_vector, config.split_legs_below)
    if cut is None:
        return res
    again = _bottom_up_once(voxels, config, previous, max_voxels, cut, extra_chains=1)
    if not again.ok:
        return res
    again.timings["first_attempt"] = res.timings.get("total", 0.0)
    again.registration.checks["legs_split"] = True
    return again


def leg_split_plane(voxels: Voxels, up: np.ndarray, below: float = 0.45, min_voxels: int = 50):
    """The cut that separates two legs pressed together, for :func:`voxel_graph`.

    The vertical plane through the centroid of the legs' voxels (above the feet, which
    stick out forward, below ``below`` x the hull's height), across their widest
    horizontal direction (two legs side by side, or apart front to back, are widest
    across the gap between them).  Returns (point, normal, up, height_m) or None when
    too few voxels lie there.
    """
    C = voxels.centres
    up = np.asarray(up, dtype=float)
    h = C @ up
    span = float(h.max() - h.min())
    top = float(h.min() + below * span)
    low = C[(h < top) & (h > h.min() + 0.1 * span)]
    if len(low) < min_voxels:
        return None
    X = low - np.outer(low @ up, up)                    # horizontal components
    centre = X.mean(axis=0)
    w, V = np.linalg.eigh(np.cov((X - centre).T))
    normal = V[:, int(np.argmax(w))]
    normal = normal - (normal @ up) * up
    return centre, normal / np.linalg.norm(normal), up, top


def _bottom_up_once(voxels: Voxels, config: BottomUpConfig, previous, max_voxels, cut,
                    extra_chains: int = 0) -> BottomUpResult:
    t_all = time.perf_counter()
    tm: dict = {}
    t0 = time.perf_counter()
    try:
        graph = voxel_graph(voxels, neighbourhood=config.neighbourhood, weights=config.weights,
                            max_gap_m=config.max_gap_m, min_component=config.min_component_voxels,
                            max_voxels=max_voxels, cut=cut)
    except EigenmapError as exc:
        return _rejected(voxels, str(exc), timings={"total": time.perf_counter() - t_all},
                         previous=previous)
    tm["graph"] = time.perf_counter() - t0
    warm = previous.eigenmap if (previous is not None and config.warm_start) else None
    try:
        emap = laplacian_eigenmap(graph, dims=config.dims, solver=config.solver, tol=config.tol,
                                  maxiter=config.max_iterations, previous=warm,
                                  blas_threads=config.blas_threads)
    except EigenmapError as exc:
        tm["total"] = time.perf_counter() - t_all
        return _rejected(voxels, str(exc), timings=tm, previous=previous)
    tm["eigenmap"] = emap.seconds
    ccfg = config.chain_config()
    t0 = time.perf_counter()
    search = find_chains(emap, ccfg, extra=extra_chains)
    tm["chains"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    prev_good = previous.last_good if previous is not None else None
    prev_reg = prev_good.registration if prev_good is not None else None
    prev_curves = prev_good.skeleton.curves if (prev_good is not None and prev_good.skeleton) else None
    reg = register(search, emap, ccfg, previous=prev_reg, previous_chains=prev_curves,
                   up_axis=config.up_vector)
    tm["register"] = time.perf_counter() - t0
    dropped = voxels.count - graph.n
    if not reg.ok:
        tm["total"] = time.perf_counter() - t_all
        return _rejected(voxels, reg.reason, eigenmap=emap, search=search, registration=reg,
                         timings=tm, previous=previous)
    t0 = time.perf_counter()
    skel = skeleton_from_registration(reg, graph.voxels.centres, graph.voxels.voxel_size)
    tm["skeleton"] = time.perf_counter() - t0
    labels = np.full(voxels.count, -1, dtype=np.int64)
    position = np.full(voxels.count, np.nan)
    labels[graph.keep] = reg.labels
    position[graph.keep] = reg.position
    tm["total"] = time.perf_counter() - t_all
    res = BottomUpResult(True, "", voxels, labels, position, emap, search, reg, skel, tm, None)
    object.__setattr__(res, "last_good", res)
    if dropped:
        res.timings["dropped_voxels"] = float(dropped)
    return res


# --------------------------------------------------------------------------- takes
@dataclass(frozen=True, eq=False)
class TakeProgress:
    """One step of :func:`bottom_up_iter`."""

    #: index of the frame in the take
    frame: int
    #: this frame's result
    result: BottomUpResult
    #: frames registered so far
    registered: int
    #: frames done so far
    done: int
    #: rejection reasons so far, reason -> count
    reasons: Counter

    @property
    def success_rate(self) -> float:
        """Fraction of the frames so far that registered."""
        return self.registered / self.done if self.done else 0.0


def bottom_up_iter(frames: Iterable[Voxels], *, config: BottomUpConfig = BottomUpConfig(),
                   track: bool = True) -> Iterator[TakeProgress]:
    """Run :func:`bottom_up` over a take's frames, yielding progress and the success rate.

    Parameters
    ----------
    frames : iterable of Voxels
        One hull per frame, in time order.
    config : BottomUpConfig
    track : bool
        Pass each frame's result to the next (warm start, labels consistent over time).
    """
    prev = None
    ok = 0
    reasons: Counter = Counter()
    for i, vox in enumerate(frames):
        res = bottom_up(vox, config=config, previous=prev if track else None)
        if res.ok:
            ok += 1
        else:
            reasons[res.reason] += 1
        prev = res
        yield TakeProgress(i, res, ok, i + 1, Counter(reasons))


# ------------------------------------------------------------------- ground truth
def chain_accuracy(result: BottomUpResult, truth_labels) -> float:
    """Fraction of the input voxels whose chain label equals ``truth_labels`` (N0,).

    Voxels with a truth label of -1 are not counted; a rejected frame scores 0.
    """
    t = np.asarray(truth_labels)
    m = t >= 0
    if not result.ok or not np.any(m):
        return 0.0
    return float(np.mean(result.labels[m] == t[m]))


def voxelize_body(model: BodyModel, pose: Pose, voxel_size: float):
    """Voxelise the body model in a pose: the cells whose centre is inside the body.

    The grid is aligned to the world lattice ``k * voxel_size`` (so poses share a grid).

    Returns
    -------
    voxels : Voxels
    segment : (N,) int array
        Body-model segment of each voxel (:data:`mocap.core.model.body_model.SEGMENTS` index);
        ``chain_labels_from_segments(segment)`` gives the chain labels.
    """
    h = float(voxel_size)
    mesh = model.mesh(pose, 16, 10)
    lo = np.floor(mesh.vertices.min(axis=0) / h - 2) * h
    hi = np.ceil(mesh.vertices.max(axis=0) / h + 2) * h
    shape = tuple(int(s) for s in np.round((hi - lo) / h).astype(int) + 1)
    ijk = np.indices(shape, dtype=np.int32).reshape(3, -1).T
    seg = model.inside(pose, lo + ijk * h)
    keep = seg >= 0
    return Voxels(lo, h, ijk[keep], shape), seg[keep]


_ROOT_JOINT = {(0, 1): 1, (0, 2): 3, (0, 3): 6, (0, 4): 9, (0, 5): 12}
"""(trunk, chain) pair -> index (JOINTS) of the joint where the chain hangs from the trunk."""


def touching_chains(voxels: Voxels, chain_labels, joints=None, near_m: float = 0.15) -> set:
    """Pairs of chain labels (a < b) with 26-adjacent voxels: which chains touch.

    With ``joints`` ((15, 3), :data:`JOINTS` order), a contact between the trunk and a
    chain whose chain-side voxels all lie within ``near_m`` of the joint where that chain
    hangs from the trunk (shoulder, hip, base of the neck) does not count: that is the
    chain's attachment, not a touch.
    """
    g = voxel_graph(voxels, keep_largest=False)
    lab = np.asarray(chain_labels)
    W = g.weights.tocoo()
    a, b = lab[W.row], lab[W.col]
    m = (a != b) & (a >= 0) & (b >= 0)
    r, c = W.row[m], W.col[m]
    lo, hi = np.minimum(a[m], b[m]), np.maximum(a[m], b[m])
    out = set()
    P = voxels.centres
    J = None if joints is None else np.asarray(joints, dtype=float)
    for pair in set(zip(lo.tolist(), hi.tolist())):
        sel = (lo == pair[0]) & (hi == pair[1])
        if J is not None and pair in _ROOT_JOINT:
            jp = J[_ROOT_JOINT[pair]]
            limb_side = np.where(lab[r[sel]] == pair[1], r[sel], c[sel])
            if not np.any(np.linalg.norm(P[limb_side] - jp, axis=1) > near_m):
                continue
        out.add(pair)
    return out


def _rot(axis: str, deg: float):
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler(axis, deg, degrees=True)


def pose_from_angles(model: BodyModel, angles: dict, *, heading_deg: float = 0.0, xy=(0.0, 0.0)) -> Pose:
    """A pose from anatomical angles in degrees (0 = the model's T-pose standing).

    Keys (all optional): ``trunk_flex`` (+ forward), ``trunk_bend`` (+ to the left),
    ``neck_flex``; per side ``r_`` / ``l_``: ``arm_down`` (abduction from the T-pose: 0 =
    horizontal, 90 = hanging), ``arm_forward`` (about the vertical: + swings a horizontal
    arm forward), ``arm_flex`` (about the left-right axis: + swings a hanging arm forward),
    ``arm_twist`` (about the arm), ``elbow`` (+ bends the forearm forward in the T-pose),
    ``hip_flex`` (+ thigh forward), ``hip_abd`` (+ away from the midline), ``hip_rot``,
    ``knee`` (+ bends), ``ankle`` (+ toes up).  ``heading_deg`` turns the body about +Z
    (0 = facing -Y); the feet stay on the floor z = 0 (the lower ankle at its standing
    height).
    """
    from ..model.body_model import SEGMENTS as names

    standing = model.standing_pose()
    R0 = model.forward_kinematics(standing)[:, :3, :3]
    g = lambda k: float(angles.get(k, 0.0))
    R = {"trunk": _rot("z", heading_deg) * _rot("x", g("trunk_flex")) * _rot("y", -g("trunk_bend")),
         "neck": _rot("x", g("neck_flex"))}
    for side, s in (("r", 1.0), ("l", -1.0)):
        R[f"{side}_upper_arm"] = (_rot("x", -g(f"{side}_arm_flex")) * _rot("z", s * g(f"{side}_arm_forward"))
                                  * _rot("y", -s * g(f"{side}_arm_down")) * _rot("x", s * g(f"{side}_arm_twist")))
        R[f"{side}_forearm"] = _rot("z", s * g(f"{side}_elbow"))
        R[f"{side}_thigh"] = (_rot("x", -g(f"{side}_hip_flex")) * _rot("y", s * g(f"{side}_hip_abd"))
                              * _rot("z", s * g(f"{side}_hip_rot")))
        R[f"{side}_shank"] = _rot("x", g(f"{side}_knee"))
        R[f"{side}_foot"] = _rot("x", -g(f"{side}_ankle"))
    rv = np.zeros((len(names), 3))
    for i, n in enumerate(names):
        if n in R:
            rv[i] = R0[i].T @ R[n].as_rotvec()
    ankle_h = float(min(model.joints(standing)[11, 2], model.joints(standing)[14, 2]))
    z0 = float(standing.root_translation[2])
    pose = Pose(np.array([xy[0], xy[1], z0]), rv)
    J = model.joints(pose)
    dz = ankle_h - float(min(J[11, 2], J[14, 2]))
    return Pose(np.array([xy[0], xy[1], z0 + dz]), rv)


_KEY_RANGES = {
    "trunk_flex": (-5, 20), "trunk_bend": (-8, 8), "neck_flex": (-10, 20),
    "arm_down": (-15, 60), "arm_forward": (-20, 50), "arm_flex": (-20, 30), "arm_twist": (-30, 30),
    "elbow": (0, 90),
    "hip_flex": (-15, 45), "hip_abd": (6, 25), "hip_rot": (-15, 15), "knee": (0, 70),
    "ankle": (-15, 20),
}


def key_poses(model: BodyModel, n: int, *, seed: int = 0, voxel_size: float = 0.025,
              max_tries: int = 40) -> list[Pose]:
    """``n`` random key poses with every limb apart from the trunk and from each other.

    Angles are drawn from ranges where arms and legs are held away from the body
    (``_KEY_RANGES``), headings uniformly over 360 degrees; a candidate is kept only if its
    voxelisation at ``voxel_size`` has no two chains touching, other than where a chain hangs
    from the trunk (:func:`touching_chains` with the pose's joints).
    """
    rng = np.random.default_rng(seed)
    out: list[Pose] = []
    tries = 0
    while len(out) < n:
        tries += 1
        if tries > n * max_tries:
            raise RuntimeError(f"key_poses: found only {len(out)} separable poses in {tries} tries")
        ang = {}
        for k, (lo, hi) in _KEY_RANGES.items():
            if k in ("trunk_flex", "trunk_bend", "neck_flex"):
                ang[k] = rng.uniform(lo, hi)
            else:
                for side in ("r", "l"):
                    ang[f"{side}_{k}"] = rng.uniform(lo, hi)
        pose = pose_from_angles(model, ang, heading_deg=rng.uniform(0, 360),
                                xy=rng.uniform(-0.3, 0.3, 2))
        vox, seg = voxelize_body(model, pose, voxel_size)
        if touching_chains(vox, chain_labels_from_segments(seg), model.joints(pose)):
            continue
        out.append(pose)
    return out


def failure_poses(model: BodyModel, *, headings=(0.0, 135.0)) -> list[tuple[str, Pose]]:
    """Poses built to fail: limbs pressed against the trunk or against each other.

    Returns (name, pose) pairs: both arms against the trunk, one arm against the trunk,
    legs together, hands on the hips, hands together in front (the arms form a loop), a
    hand on the head, arms down and legs together, at each of ``headings`` (degrees).  For
    the default model at statures 1.55 - 1.95 m and builds 0.85 - 1.25 every one of them
    has two chains in contact away from their joints (the tests check it).
    """
    base = {"r_hip_abd": 12, "l_hip_abd": 12, "r_arm_down": 30, "l_arm_down": 30, "r_elbow": 20,
            "l_elbow": 20, "r_knee": 10, "l_knee": 10}
    cases = {
        "arms_against_trunk": {"r_arm_down": 98, "l_arm_down": 98, "r_elbow": 0, "l_elbow": 0},
        "right_arm_against_trunk": {"r_arm_down": 99, "r_elbow": 0},
        "legs_together": {"r_hip_abd": -9, "l_hip_abd": -9, "r_knee": 0, "l_knee": 0},
        "hands_on_hips": {"r_arm_down": 55, "l_arm_down": 55, "r_arm_flex": -25, "l_arm_flex": -25,
                          "r_elbow": 115, "l_elbow": 115, "r_arm_twist": 60, "l_arm_twist": 60},
        "hands_together": {"r_arm_down": 15, "l_arm_down": 15, "r_arm_forward": 90, "l_arm_forward": 90,
                           "r_elbow": 50, "l_elbow": 50},
        "hand_on_head": {"r_arm_down": -55, "r_arm_flex": 20, "r_elbow": 150, "r_arm_twist": -60},
        "arms_down_legs_together": {"r_arm_down": 98, "l_arm_down": 98, "r_elbow": 0, "l_elbow": 0,
                                    "r_hip_abd": -9, "l_hip_abd": -9, "r_knee": 0, "l_knee": 0},
    }
    out = []
    for name, over in cases.items():
        ang = dict(base)
        ang.update(over)
        for hdg in headings:
            out.append((name, pose_from_angles(model, ang, heading_deg=hdg)))
    return out
