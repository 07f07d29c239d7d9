"""Limb hypotheses from the visual hull: where a limb has left the local correction's reach.

The tracker's correction (:mod:`mocap.core.tracking`, silhouettes) is local: a limb that
the prediction lost (a kick faster than the optical flow, an arm folded into the trunk's
silhouette at a poor start) sits in a local minimum where every one of its surface points
projects inside some silhouette, and no gradient pulls it to where it is.  The visual hull,
carved every frame anyway (``subject_masks``), says where in space the body is in all
cameras at once; the part of it that the rest of the model does not explain (the
*residue*) is where the limb must be.

For one limb (upper arm, forearm; or thigh, shank) with the trunk held where the tracker
put it (:func:`limb_candidates`):

1. residue voxels: hull voxels outside every other segment, each widened by
   ``margin_m`` (:func:`covered_by`), those within twice that counting half (the hull's
   excess volume round the body, which a limb folded against the trunk would claim);
2. upper segment: its far joint (elbow, knee) on a sphere of the bone's length about the
   near joint (shoulder, hip), at ``directions`` near-uniform directions; a direction is
   allowed where the bone's axis lies inside the (one voxel dilated) hull; scored by the
   residue voxels its capsule (the segment's mean radius) covers;
3. the best few upper segments (at least ``min_angle_deg`` apart), each with its lower
   segment's far joint (wrist, ankle) on the same kind of sphere: the pair's score is the
   residue its two capsules cover together;
4. the best few pairs that cover more than the limb where it is become poses
   (:func:`pose_with_limb`: the smallest rotations that turn each bone onto its
   hypothesis; hand and foot keep their local rotation).

Candidates are scored on the 3-D hull, i.e. on all cameras' silhouettes together; the
tracker (:meth:`mocap.core.tracking.tracker.Tracker.step`, ``[tracking] hull_limb_search``, every
frame; and for a first pose) makes them from its prediction, refines each with the
correction's terms and keeps the first that explains the silhouettes better (a higher
confidence): :func:`improve_limbs`.  :func:`turn_limbs` is the older local search
(``limb_search_deg``: each limb turned by a fixed angle), off by default.

On the shared takes (true bone lengths) the guard of the kick takes started with an
upper arm folded back into the trunk's silhouette and lost the kicking leg: S1_kick 118 ->
38 mm MPJPE (98 -> 0 % of frames lost), S2_kick 87 -> 47 mm (90 -> 11 %), the wave takes
unchanged (32, 36 mm).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..model.body_model import JOINTS, SEGMENTS, BodyModel, Pose
from ..model.superquadric import SuperQuadric

__all__ = ["LIMBS", "fibonacci_directions", "covered_by", "HullGrid", "limb_candidates", "pose_with_limb",
           "residue_voxels", "improve_limbs", "improve_first_pose", "turn_limbs", "pose_with_trunk_turned",
           "turn_trunk"]

#: (upper, lower, end) segment indices of each limb
LIMBS = {name: tuple(SEGMENTS.index(f"{side}_{part}") for part in parts)
         for name, side, parts in (("r_arm", "r", ("upper_arm", "forearm", "hand")),
                                   ("l_arm", "l", ("upper_arm", "forearm", "hand")),
                                   ("r_leg", "r", ("thigh", "shank", "foot")),
                                   ("l_leg", "l", ("thigh", "shank", "foot")))}


def fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) near-uniform unit vectors on the sphere (Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _inflated(shape: SuperQuadric, margin: float) -> tuple[SuperQuadric, float]:
    """The shape widened by ``margin`` metres all round and the local z shift of its base."""
    return SuperQuadric(shape.x0 + margin, shape.y0 + margin, shape.z0 + 2 * margin, shape.d, shape.s), margin


def covered_by(model: BodyModel, T: np.ndarray, points_n3, segments, margin_m: float) -> np.ndarray:
    """(N,) bool: the point lies inside one of ``segments`` widened by ``margin_m``.

    T: (15, 4, 4) segment -> world transforms (:meth:`BodyModel.forward_kinematics`)."""
    pts = np.asarray(points_n3, dtype=np.float64)
    out = np.zeros(len(pts), dtype=bool)
    for i in segments:
        shape, dz = _inflated(model.segments[i].shape, margin_m)
        reach = shape.z0 + max(shape.x0, shape.y0) * 2.0
        d = pts - T[i, :3, 3]
        near = np.flatnonzero(~out & (np.einsum("ni,ni->n", d, d) <= reach * reach))
        if near.size == 0:
            continue
        loc = d[near] @ T[i, :3, :3]
        loc[:, 2] += dz
        out[near[shape.implicit(loc) < 0.0]] = True
    return out


class HullGrid:
    """Occupancy look-up of one frame's visual hull, dilated by ``dilate`` voxels."""

    def __init__(self, voxels, dilate: int = 1):
        from scipy.ndimage import binary_dilation

        self.origin = np.asarray(voxels.origin, dtype=np.float64)
        self.size = float(voxels.voxel_size)
        ijk = np.asarray(voxels.indices, dtype=np.int64)
        self.lo = ijk.min(axis=0) - dilate - 1
        shape = ijk.max(axis=0) - self.lo + dilate + 2
        grid = np.zeros(shape, dtype=bool)
        grid[tuple((ijk - self.lo).T)] = True
        self.grid = binary_dilation(grid, iterations=dilate) if dilate > 0 else grid

    def contains(self, points) -> np.ndarray:
        """(...) bool for (..., 3) world points."""
        p = np.asarray(points, dtype=np.float64)
        ijk = np.rint((p - self.origin) / self.size).astype(np.int64) - self.lo   # origin: cell (0,0,0)'s centre
        ok = np.all((ijk >= 0) & (ijk < np.array(self.grid.shape)), axis=-1)
        out = np.zeros(p.shape[:-1], dtype=bool)
        out[ok] = self.grid[tuple(ijk[ok].T)]
        return out


def residue_voxels(model: BodyModel, T: np.ndarray, centres_n3, limb: tuple,
                   margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The hull voxel centres that no segment but the limb's explains (widened by
    ``margin_m``), and their weights: 1 beyond twice the margin from the other segments,
    0.5 nearer (the visual hull's excess volume round the body lies there)."""
    others = [i for i in range(len(SEGMENTS)) if i not in limb]
    c = np.asarray(centres_n3)
    q = c[~covered_by(model, T, c, others, margin_m)]
    w = np.where(covered_by(model, T, q, others, 2 * margin_m), 0.5, 1.0)
    return q, w


def _radius(shape: SuperQuadric) -> float:
    """A segment's mean radius (metres): the mean of its cross-section's semi-axes times
    its mean profile."""
    z = np.linspace(0.05, 0.95, 10) * shape.z0
    return float(0.5 * (shape.x0 + shape.y0) * np.mean(shape.profile(z)))


def _capsule_cover(a_h3, b_h3, q_r3, radius) -> np.ndarray:
    """(H, R) bool: residue point r within ``radius`` of the segment a_h -> b_h."""
    ab = b_h3 - a_h3                                              # (H, 3)
    L2 = np.maximum(np.einsum("hi,hi->h", ab, ab), 1e-12)
    aq = q_r3[None, :, :] - a_h3[:, None, :]                      # (H, R, 3)
    t = np.clip(np.einsum("hri,hi->hr", aq, ab) / L2[:, None], 0.0, 1.0)
    d = aq - t[..., None] * ab[:, None, :]
    return np.einsum("hri,hri->hr", d, d) <= radius * radius


def _capsules_from(a_3, b_h3, q_r3, radius) -> np.ndarray:
    """``_capsule_cover(a repeated, b_h3, q_r3, radius)`` for segments that all start at
    ``a_3``: the same (H, R) bools, the formula evaluated only for the points that one of
    them can reach (within the longest segment + ``radius`` of ``a_3``, with a margin far
    beyond rounding); the others are farther than ``radius`` from every segment."""
    H, R = len(b_h3), len(q_r3)
    out = np.zeros((H, R), dtype=bool)
    if H == 0 or R == 0:
        return out
    ab = b_h3 - a_3
    reach = float(np.sqrt(np.einsum("hi,hi->h", ab, ab).max())) + radius
    d = q_r3 - a_3
    near = np.flatnonzero(np.einsum("ri,ri->r", d, d) <= (reach * (1.0 + 1e-6) + 1e-9) ** 2)
    if near.size:
        out[:, near] = _capsule_cover(np.repeat(a_3[None], H, 0), b_h3, q_r3[near], radius)
    return out


def _axis_inside(grid: HullGrid, a_h3, b_h3, n: int = 6) -> np.ndarray:
    """(H,) int: how many of ``n`` points along each axis a -> b (past its near end) lie
    outside the hull."""
    t = np.linspace(0.2, 1.0, n)
    P = a_h3[:, None, :] + t[None, :, None] * (b_h3 - a_h3)[:, None, :]
    return np.count_nonzero(~grid.contains(P), axis=1)


def _pick_diverse(order, dirs, k: int, min_cos: float) -> list[int]:
    out: list[int] = []
    for i in order:
        if all(dirs[i] @ dirs[j] < min_cos for j in out):
            out.append(int(i))
            if len(out) == k:
                break
    return out


def limb_candidates(model: BodyModel, pose: Pose, voxels, limb: tuple, *, grid: HullGrid | None = None,
                    directions: int = 200, keep_upper: int = 8, keep: int = 3, margin_m: float = 0.03,
                    min_angle_deg: float = 20.0, max_residue: int = 600) -> list[tuple[Pose, float]]:
    """Poses with the limb (upper, lower, end segment indices, :data:`LIMBS`) moved to
    where the hull's residue is, best first, with their gains: how many more residue
    voxels they cover than the limb where ``pose`` has it.  Only hypotheses that cover
    more are returned; empty when the residue is empty or nothing beats the current
    limb."""
    up, lo_seg, end = limb
    T = model.forward_kinematics(pose)
    centres = np.asarray(voxels.centres)
    if len(centres) == 0:
        return []
    grid = grid or HullGrid(voxels)
    A = T[up, :3, 3]
    L1 = float(np.linalg.norm(model.segments[lo_seg].offset))
    L2 = float(np.linalg.norm(model.segments[end].offset))
    r1 = _radius(model.segments[up].shape) + 0.5 * grid.size
    r2 = _radius(model.segments[lo_seg].shape) + 0.5 * grid.size
    # only the voxels within the limb's reach can be covered by it
    d = centres - A
    centres = centres[np.einsum("ni,ni->n", d, d) <= (L1 + L2 + max(r1, r2)) ** 2]
    q, wq = residue_voxels(model, T, centres, limb, margin_m)
    if len(q) == 0:
        return []
    per = 1.0                                  # residue voxels per kept one
    if len(q) > max_residue:
        # an even subsample (the scores are sums over it, scaled back)
        per = len(q) / max_residue
        keep_idx = np.linspace(0, len(q) - 1, max_residue).astype(np.int64)
        q, wq = q[keep_idx], wq[keep_idx]
    # the current limb's own score
    E0, W0 = T[lo_seg, :3, 3], T[end, :3, 3]
    cur = _capsule_cover(A[None], E0[None], q, r1)[0] | _capsule_cover(E0[None], W0[None], q, r2)[0]
    cur_score = float(cur @ wq)
    dirs = fibonacci_directions(directions)
    E = A + L1 * dirs                                             # (D, 3)
    ok1 = _axis_inside(grid, np.repeat(A[None], len(E), 0), E) <= 1
    if not ok1.any():
        return []
    c1 = np.zeros((len(E), len(q)), dtype=bool)
    c1[ok1] = _capsules_from(A, E[ok1], q, r1)                   # (D, R)
    s1 = np.where(ok1, c1 @ wq, -1.0)
    upper = _pick_diverse(np.argsort(-s1, kind="stable"), dirs, keep_upper, np.cos(np.deg2rad(min_angle_deg)))
    upper = [i for i in upper if s1[i] >= 0]
    hyps = []
    for i in upper:
        Wp = E[i] + L2 * dirs
        ok2 = _axis_inside(grid, np.repeat(E[i][None], len(Wp), 0), Wp) <= 1
        s2 = np.full(len(Wp), -1.0)
        if ok2.any():
            c2 = _capsules_from(E[i], Wp[ok2], q, r2) | c1[i][None]
            s2[ok2] = c2 @ wq
        j = int(np.argmax(s2))
        if s2[j] >= 0:
            hyps.append((float(s2[j]), E[i], Wp[j]))
    hyps.sort(key=lambda h: -h[0])
    out = []
    for score, e, w in hyps[:keep]:
        if score > cur_score:
            out.append((pose_with_limb(model, pose, limb, e, w), per * float(score - cur_score)))
    return out


def _turn(a, b) -> Rotation:
    """The smallest rotation taking unit vector a onto unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    ax = np.cross(a, b)
    s = np.linalg.norm(ax)
    c = float(np.clip(a @ b, -1.0, 1.0))
    if s < 1e-9:
        if c > 0:
            return Rotation.identity()
        perp = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0.0, 1.0, 0.0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp))
    return Rotation.from_rotvec(ax / s * np.arctan2(s, c))


def pose_with_limb(model: BodyModel, pose: Pose, limb: tuple, elbow_w3, wrist_w3) -> Pose:
    """``pose`` with the limb's upper segment turned (smallest world rotation) so that its
    far joint lies towards ``elbow_w3`` and its lower segment so that its far joint lies
    towards ``wrist_w3``; the end segment (hand, foot) keeps its local rotation."""
    up, lo_seg, end = limb
    rot = np.array(pose.rotations, dtype=np.float64, copy=True)
    T = model.forward_kinematics(pose)
    for seg, child, target in ((up, lo_seg, elbow_w3), (lo_seg, end, wrist_w3)):
        W = T[seg, :3, :3]
        o = T[seg, :3, 3]
        bone = W @ np.asarray(model.segments[child].offset, dtype=np.float64)
        W_new = _turn(bone, np.asarray(target) - o).as_matrix() @ W
        parent = model.segments[seg].parent
        Wp = T[parent, :3, :3]
        local = (Wp @ model.segments[seg].rest).T @ W_new
        rot[seg] = Rotation.from_matrix(local).as_rotvec()
        T = model.forward_kinematics(pose.with_rotations(rot))
    return pose.with_rotations(rot)


def improve_limbs(tracker, pose: Pose, conf: float, reg, mm, terms, masks, frame: int, voxels, *,
                  base: Pose | None = None, iterations: int | None = None):
    """The tracker's ``pose`` with limbs moved to their hull hypotheses where that
    explains the silhouettes better.

    Each limb's hypotheses (:func:`limb_candidates`) are made from ``base`` (default
    ``pose``; the tracker passes its prediction, whose trunk a lost limb has not yet
    pulled aside in the correction), refined with the correction's ``terms``
    (``iterations`` Gauss-Newton steps, default ``limb_search_iterations``, the prior at
    the candidate), and the first that raises the confidence above ``conf``, in the order
    of their hull scores, is kept and becomes the base of the next limb's hypotheses.
    Returns (pose, confidence, registration, model masks)."""
    from .cues import PosedModel
    from .solver import pose_confidence, registrations, render_model, solve_pose

    cfg = tracker.config
    model = tracker.model
    if voxels is None or getattr(voxels, "count", 0) == 0:
        return pose, conf, reg, mm
    base = pose if base is None else base
    n_iter = cfg.limb_search_iterations if iterations is None else iterations
    grid = HullGrid(voxels)
    vol = grid.size ** 3
    for limb in LIMBS.values():
        # worth refining only when the hypothesis explains a good part of a limb more
        limb_vox = sum(model.segments[s].shape.volume() for s in limb[:2]) / vol
        cands = limb_candidates(model, base, voxels, limb, grid=grid, directions=cfg.hull_limb_directions,
                                margin_m=cfg.hull_limb_margin_m)
        for cand, gain in cands:
            if gain < cfg.hull_limb_min_gain * limb_vox:
                continue
            for t in terms:
                t.restart()      # the outline matched again, to the candidate's rim
            cand = solve_pose(model, cand, terms, cand, cfg, n_iter)
            # rendered for the confidence; its pixels registered only if it wins
            rendered = render_model(model, tracker.rig, cand, cfg)
            m2 = rendered.masks
            c2 = pose_confidence(m2, masks, tracker.projector, PosedModel.of(model, cand), tracker.samples)
            if c2 > conf + 0.005:
                # the first that explains the silhouettes better wins: hypotheses come best
                # explained hull first, and confidences differ less than hull scores do
                # between an arm held out and one folded back
                r2 = registrations(rendered, tracker.rig, cfg, seed=frame)
                pose, conf, reg, mm = cand, c2, r2, m2
                base = cand
                break
    return pose, conf, reg, mm


def improve_first_pose(tracker, pose: Pose, conf: float, images, masks, voxels, frame: int = 0):
    """:func:`improve_limbs` for a first pose or a re-initialisation (no prediction: the
    silhouette term of this frame alone).  Returns (pose, confidence)."""
    from .cues import FrameData
    from .cues.silhouette import SilhouetteCue
    from .solver import register_pixels

    masks = tracker._usable(masks)
    fd = FrameData(tracker.rig, tracker.model, tracker.config, pose, None, tracker._images(images), None, None,
                   masks, None, tracker.samples, frame, tracker.projector)
    term = SilhouetteCue(tracker.config).prepare(fd)
    if term is None:
        return pose, conf
    reg, mm = register_pixels(tracker.model, tracker.rig, pose, tracker.config, seed=frame)
    pose, conf, _, _ = improve_limbs(tracker, pose, conf, reg, mm, [term], masks, frame, voxels)
    return pose, conf


#: segments whose turn moves a whole limb: upper arms and thighs
_LIMB_ROOTS = tuple(LIMBS[n][0] for n in ("r_arm", "l_arm", "r_leg", "l_leg"))


def _better_candidate(tracker, cand: Pose, conf: float, best, terms, masks, iterations: int):
    """``cand`` refined with ``terms`` (restarted; the prior at the candidate itself) and
    scored: (pose, confidence, rendered) where it beats both ``conf`` by 0.005 and
    ``best``'s confidence, else ``best`` (None or such a triple)."""
    from .cues import PosedModel
    from .solver import pose_confidence, render_model, solve_pose

    cfg = tracker.config
    for t in terms:
        t.restart()
    cand = solve_pose(tracker.model, cand, terms, cand, cfg, iterations)
    rendered = render_model(tracker.model, tracker.rig, cand, cfg)
    c2 = pose_confidence(rendered.masks, masks, tracker.projector, PosedModel.of(tracker.model, cand),
                         tracker.samples)
    if c2 > conf + 0.005 and (best is None or c2 > best[1]):
        return cand, c2, rendered
    return best


def turn_limbs(tracker, pose: Pose, conf: float, reg, mm, terms, masks, frame: int):
    """The local limb search (``[tracking] limb_search_deg``): each upper arm and thigh
    turned about its two axes across the limb (local x and y) by +-``limb_search_deg``,
    refined with the correction's terms (prior at the candidate itself), kept when the
    confidence rises.  Returns (pose, confidence, registration, model masks)."""
    from .solver import registrations

    cfg = tracker.config
    ang = np.deg2rad(cfg.limb_search_deg)
    turns = [Rotation.from_rotvec(v) for v in
             (np.array([ang, 0, 0]), np.array([-ang, 0, 0]), np.array([0, ang, 0]), np.array([0, -ang, 0]))]
    for seg in _LIMB_ROOTS:
        best = None
        base = Rotation.from_rotvec(np.array(pose.rotations[seg], float))
        for turn in turns:
            rot = np.array(pose.rotations, float, copy=True)
            rot[seg] = (base * turn).as_rotvec()
            cand = pose.with_rotations(rot)
            best = _better_candidate(tracker, cand, conf, best, terms, masks, cfg.limb_search_iterations)
        if best is not None:
            pose, conf, rendered = best
            reg, mm = registrations(rendered, tracker.rig, cfg, seed=frame), rendered.masks
    return pose, conf, reg, mm


def pose_with_trunk_turned(model: BodyModel, pose: Pose, angle_rad: float) -> Pose:
    """``pose`` with the trunk turned by ``angle_rad`` about its own long axis (local z,
    through the trunk's origin), neck, head and arms turning with it, and each leg turned
    back (:func:`pose_with_limb`) towards where its knee and ankle were: the upper body
    twisted over legs that stay where the silhouettes had them (the hips move round the
    axis, so the knee and ankle move a little along their bones)."""
    rot = np.array(pose.rotations, dtype=np.float64, copy=True)
    J = model.joints(pose)
    rot[0] = (Rotation.from_rotvec(rot[0]) * Rotation.from_rotvec([0.0, 0.0, float(angle_rad)])).as_rotvec()
    out = pose.with_rotations(rot)
    for leg, side in (("r_leg", "r"), ("l_leg", "l")):
        out = pose_with_limb(model, out, LIMBS[leg], J[JOINTS.index(f"{side}_knee")],
                             J[JOINTS.index(f"{side}_ankle")])
    return out


def turn_trunk(tracker, pose: Pose, conf: float, reg, mm, terms, masks, frame: int):
    """The trunk search (``[tracking] trunk_search_deg``): the trunk turned about its long
    axis over the legs (:func:`pose_with_trunk_turned`) by +-1 and +-2 times
    ``trunk_search_deg``, each refined with the correction's terms (``correct_iterations``,
    the prior at the candidate), the best kept when it raises the confidence.  For a body
    whose hips and shoulders turn apart (a kick): the one rigid trunk follows one of them
    and loses the heading, beyond the local correction's reach.  Returns (pose,
    confidence, registration, model masks)."""
    from .solver import registrations

    cfg = tracker.config
    ang = np.deg2rad(cfg.trunk_search_deg)
    best = None
    for a in (ang, -ang, 2 * ang, -2 * ang):
        cand = pose_with_trunk_turned(tracker.model, pose, a)
        best = _better_candidate(tracker, cand, conf, best, terms, masks, max(cfg.correct_iterations, 1))
    if best is not None:
        pose, conf, rendered = best
        reg, mm = registrations(rendered, tracker.rig, cfg, seed=frame), rendered.masks
    return pose, conf, reg, mm
