"""Skeleton from registered voxels: a 3-D curve per chain and the joints along it
(paper Section 3, Figure 6).

Each registered limb chain (:mod:`mocap.core.bottomup.chains`) comes with its slices: cross-sections
one voxel thick, ordered from the junction with the trunk to the tip, each with its voxel
count and 3-D centroid.  The centroids, lightly smoothed, are the chain's **skeleton
curve** (a polyline in world metres).  The trunk's curve is made the same way from slices
across the pelvis -> neck axis.

Joints along a curve are placed where the body says a joint is:

* the proximal joint (shoulder, hip, base of the neck) is the curve extrapolated past the
  junction (position 0) into the body by :data:`JOINT_DEPTH` times the chain's radius
  there: a joint centre lies inside the body, about a limb radius from where the limb
  leaves the trunk;
* an interior joint (elbow, wrist, knee, ankle) is searched in a window around its
  anthropometric position (fraction of the chain's length, from
  :data:`mocap.core.model.anthropometry.ANTHROPOMETRIC_RATIOS`) and put where the chain is
  thinnest (segments narrow towards their joints) and bends most, with a mild pull
  towards the anthropometric position; where the chain shows neither (a straight limb of
  uniform thickness) the anthropometric position itself is used;
* at a clearly bent elbow or knee, the joint is where the axes of its two segments meet:
  lines fitted to the curve on either side, leaving out a joint zone of
  :data:`JOINT_ZONE` limb radii around the joint (where the two segments' voxels mix and
  the curve rounds the corner), refined a few times (:func:`_axes_joint`); at an elbow
  the upper arm's line is moved sideways onto the axis where its voxels' chords across
  the plane of the bend are longest (:func:`_chord_line`): a visual hull's phantom volume
  in that plane (the crook filled, a heavy arm merged with the trunk in some views) pulls
  the slices' centroids towards the crook, and the elbow down the arm;
* at a located ("axes") elbow, the wrist is :data:`WRIST_FROM_ELBOW` of the way from the
  elbow to the chain's tip (method "tip"), replacing a chain-fraction or pinch estimate:
  the hand always ends the chain while the trunk hides 10-25 cm of a hanging upper arm
  (a fraction of the whole chain put the wrist 2-3 cm down the hand), and at 2 cm voxels
  the narrowest slice of forearm + hand lay 2-4 cm past the wrist on the benchmark's
  bodies;
* the head centre is the centroid of the head chain's voxels beyond the neck (the neck /
  head boundary found the same way as an interior joint);
* the pelvis is the midpoint of the two hips (as in ``joints.csv``).

These are the key-frame skeletons that model acquisition (stage 5) fits the body model
to; their joints are estimates from one frame's voxels, not the final joint centres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model.anthropometry import ANTHROPOMETRIC_RATIOS as _AR
from ..model.body_model import JOINTS
from .chains import CHAINS, Chain, Registration

__all__ = ["Skeleton", "skeleton_from_registration", "JOINT_FRACTIONS", "proximal_joint"]

JOINT_DEPTH = 0.8
#: half-width of the joint zone left out of the segments' axis fits, in limb radii
JOINT_ZONE = 1.5
NECK_FROM_TRUNK = False
#: a bent limb's proximal segment axis is put where its voxels' chords across the bend
#: plane are longest, each column of voxels weighted by its chord to this power
#: (:func:`_chord_line`)
CHORD_POWER = 8.0

_ARM = _AR["upper_arm_length"] + _AR["forearm_length"] + _AR["hand_length"]
_LEG = _AR["thigh_length"] + _AR["shank_length"] + _AR["foot_length"]
_NECK = _AR["chin_height"] - _AR["neck_base_height"]
_HEADC = _NECK + _AR["head_height"]

JOINT_FRACTIONS: dict[str, float] = {
    "elbow": _AR["upper_arm_length"] / _ARM,
    "wrist": (_AR["upper_arm_length"] + _AR["forearm_length"]) / _ARM,
    "knee": _AR["thigh_length"] / _LEG,
    "ankle": (_AR["thigh_length"] + _AR["shank_length"]) / _LEG,
    "chin": _NECK / _HEADC,
}
"""Anthropometric position of each interior joint as a fraction of its chain's length
(shoulder -> fingertip, hip -> toe, base of the neck -> top of the head)."""

#: the wrist's anthropometric position between the elbow and the fingertips (forearm /
#: (forearm + hand)): where the wrist shows no pinch, it is placed this fraction of the
#: way from a located elbow to the chain's tip.  The fraction of the whole chain is biased:
#: the trunk hides the first 10-25 cm of a hanging upper arm (the chain starts where the
#: arm leaves the trunk's voxels), while the hand's tip always ends the chain.
WRIST_FROM_ELBOW = _AR["forearm_length"] / (_AR["forearm_length"] + _AR["hand_length"])


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A frame's bottom-up skeleton.

    Attributes
    ----------
    curves : dict
        Chain name (:data:`mocap.core.bottomup.chains.CHAINS`) -> (K, 3) skeleton curve, world
        metres, from the proximal end (trunk: the pelvis end) to the distal end.
    joints : (15, 3) float array
        Joint estimates in :data:`mocap.core.model.body_model.JOINTS` order, world metres.
    methods : dict
        Joint name -> how it was placed: "end", "pinch", "bend", "ratio", "axes" (where
        the fitted axes of the two segments meet), "centroid", "midpoint".
    """

    curves: dict
    joints: np.ndarray
    methods: dict = field(default_factory=dict)

    def joint(self, name: str) -> np.ndarray:
        """(3,) position of one joint by name."""
        return self.joints[JOINTS.index(name)]


def _smooth_curve(pts: np.ndarray, w: np.ndarray, radius: int = 1) -> np.ndarray:
    """Count-weighted moving average along the curve (window 2 * radius + 1)."""
    n = len(pts)
    out = np.empty_like(pts)
    for i in range(n):
        lo, hi = max(0, i - radius), min(n, i + radius + 1)
        ww = w[lo:hi]
        out[i] = (pts[lo:hi] * ww[:, None]).sum(axis=0) / max(ww.sum(), 1e-12)
    return out


def _at(s: np.ndarray, curve: np.ndarray, x: float) -> np.ndarray:
    return np.array([np.interp(x, s, curve[:, j]) for j in range(3)])


def _proximal_end(ch: Chain, curve: np.ndarray, beyond: float) -> np.ndarray:
    """The curve extrapolated past its proximal end by ``beyond`` metres (a line through
    its first few centroids): a segment's voxels stop short of its joint, where the
    segment is thinner than a voxel or hidden in the trunk."""
    s = ch.slice_position
    m = s <= max(0.06, 3.5 * (s[1] - s[0] if s.size > 1 else 0.02))
    if m.sum() < 3:
        return curve[0].copy()
    A = np.stack([np.ones(m.sum()), s[m]], axis=1)
    coef, *_ = np.linalg.lstsq(A, curve[m], rcond=None)
    return coef[0] - beyond * coef[1] / max(float(np.linalg.norm(coef[1])), 1e-12)


def proximal_joint(ch: Chain, curve: np.ndarray, depth_m: float) -> np.ndarray:
    """(3,) the chain's skeleton curve extrapolated ``depth_m`` metres past its proximal
    end (where the limb leaves the trunk's voxels) into the body: the proximal joint at
    a chosen depth (the skeleton's own is :data:`JOINT_DEPTH` limb radii; model
    acquisition places the hips from the stature instead)."""
    return _proximal_end(ch, curve, beyond=float(depth_m))


def _line_fit(ch: Chain, curve: np.ndarray, f0: float, f1: float):
    """(point, unit direction) of a line fitted to the curve between two fractions."""
    s = ch.slice_position
    m = (s >= f0 * ch.length) & (s <= f1 * ch.length)
    if m.sum() < 3:
        return None
    c = curve[m].mean(axis=0)
    _, _, Vt = np.linalg.svd(curve[m] - c, full_matrices=False)
    return c, Vt[0]


def _line_fit_s(ch: Chain, curve: np.ndarray, s0: float, s1: float):
    """(point, unit direction) of a line fitted to the curve between two chain
    positions (metres); None with fewer than 3 slices there."""
    s = ch.slice_position
    m = (s >= s0) & (s <= s1)
    if m.sum() < 3:
        return None
    c = curve[m].mean(axis=0)
    _, _, Vt = np.linalg.svd(curve[m] - c, full_matrices=False)
    return c, Vt[0]


def _slice_radius(ch: Chain, voxel_size: float) -> np.ndarray:
    """Equivalent radius (metres) of each slice (one voxel thick) from its voxel count."""
    return np.sqrt(ch.counts.astype(float) * voxel_size ** 2 / math.pi)


def _chord_line(P: np.ndarray, line, normal: np.ndarray, voxel_size: float):
    """A bent limb's proximal segment axis from its voxels' chords across the bend
    plane: ``line`` (point, unit direction; the segment's centroid line) moved sideways
    onto the chord-weighted axis, its direction kept.  None with fewer than 3 slabs.

    The visual hull of a bent limb holds phantom volume in the plane of the bend (the
    crook between the segments is filled, and a heavy upper arm near the trunk merges
    with it in the views along that plane), so the slices' centroids, and a line fitted
    to them, lie off the segment's axis towards the crook (1-2 cm on the benchmark's
    heaviest arms); the point where the two segments' lines meet then slides along the
    forearm, the elbow 2-3 cm down the arm.  Across the bend plane (along its normal) the
    cameras bound the limb well, and the hull's chord that way is longest through the
    limb's axis (a round cross-section's widest chord is its diameter; the phantom wedges
    thin out away from the limb).  So in slabs one voxel thick along the line the voxels
    are binned in columns one voxel wide across it in the bend plane, each column
    weighted by its chord along the normal to the power :data:`CHORD_POWER`: the weighted
    mean column and chord midpoint are the slab's axis point.  Only the line's offset is
    taken from them (their mean, slabs weighted by voxels): lines fitted through them
    tilted by the partial slabs at the segment's ends and put thin arms' elbows 1-2 cm
    up the arm (paper Section 3: the skeleton from registered voxels).
    """
    c, a = line
    n = normal - a * float(normal @ a)
    nn = float(np.linalg.norm(n))
    if nn < 1e-9 or len(P) < 9:
        return None
    n = n / nn
    e = np.cross(n, a)
    Q = P - c
    x, y, z = Q @ a, Q @ e, Q @ n
    ix = np.floor(x / voxel_size).astype(np.int64)
    iy = np.round(y / voxel_size).astype(np.int64)
    key = (ix - ix.min()) * (int(iy.max() - iy.min()) + 1) + (iy - iy.min())
    uk, inv = np.unique(key, return_inverse=True)
    zmin = np.full(uk.size, np.inf)
    zmax = np.full(uk.size, -np.inf)
    np.minimum.at(zmin, inv, z)
    np.maximum.at(zmax, inv, z)
    cnt = np.bincount(inv, minlength=uk.size).astype(float)
    ymean = np.bincount(inv, weights=y, minlength=uk.size) / cnt
    col_ix = np.zeros(uk.size, dtype=np.int64)
    col_ix[inv] = ix
    w = (zmax - zmin + voxel_size) ** CHORD_POWER
    zmid = 0.5 * (zmin + zmax)
    slabs, sinv = np.unique(col_ix, return_inverse=True)
    W = np.bincount(sinv, weights=w)
    ya = np.bincount(sinv, weights=w * ymean) / W
    za = np.bincount(sinv, weights=w * zmid) / W
    # the end slabs are partial cross-sections (the segment's voxels are cut off by
    # chain position, not by planes across the line): only slabs holding at least half
    # the median slab's voxels, weighted by their voxels
    ns = np.bincount(sinv, weights=cnt)
    keep = ns >= 0.5 * float(np.median(ns))
    if keep.sum() < 3:
        return None
    sw = ns[keep] / ns[keep].sum()
    off = float(sw @ ya[keep]) * e + float(sw @ za[keep]) * n
    return c + off, a


def _axes_joint(ch: Chain, curve: np.ndarray, joint: np.ndarray, s_lo: float, s_hi: float,
                voxel_size: float, rounds: int = 3, voxel_centres: np.ndarray | None = None):
    """A bent limb's interior joint where the axes of its two segments meet, the axes
    fitted to the curve on either side of the joint with the joint zone left out.

    Around a bent joint the two segments' voxels mix (they overlap there, and the visual
    hull fills the crook of the bend), so the curve rounds the corner over about a limb
    radius on each side; a line fitted into that zone is turned towards the other segment
    and the meeting point moves along the limb.  The zone (``JOINT_ZONE`` x the limb's
    radius at the joint, at least two voxels) is left out on both sides, and the joint
    estimate and the zone are refined a few times.  Fixed windows in fractions of the
    chain's length would not do: how much of a limb the trunk hides (where the chain
    starts) depends on the build.

    Returns the joint (3,) or None (the limb is nearly straight, or too short a part of a
    segment is left).
    """
    s = ch.slice_position
    rad = _slice_radius(ch, voxel_size)
    p = None
    near = joint
    for _ in range(rounds):
        sj = float(s[int(np.argmin(np.linalg.norm(curve - near, axis=1)))])
        win = np.abs(s - sj) < 0.1
        r = float(np.median(rad[win])) if win.any() else float(np.median(rad))
        m = max(2.0 * voxel_size, JOINT_ZONE * r)
        l1, l2 = _line_fit_s(ch, curve, s_lo, sj - m), _line_fit_s(ch, curve, sj + m, s_hi)
        if voxel_centres is not None and l1 is not None and l2 is not None:
            # the proximal segment's axis from its chords across the bend plane
            sel = (ch.position >= s_lo) & (ch.position <= sj - m)
            l1c = _chord_line(voxel_centres[ch.nodes[sel]], l1, np.cross(l1[1], l2[1]), voxel_size)
            l1 = l1 if l1c is None else l1c
        q = _line_meet(l1, l2, joint)
        if q is None:
            break
        p = q
        near = q
    return p


def _bent_joint(ch: Chain, curve: np.ndarray, joint: np.ndarray, distal: np.ndarray, mid: str,
                end: str, length: float, r_base: float, voxel_size: float,
                voxel_centres: np.ndarray | None = None):
    """Elbow or knee (``mid``) where the axes of the limb's two segments meet: lines fitted
    at fixed fractions of the chain first, then refined with the joint zone left out of
    both (:func:`_axes_joint`); None when the limb is too straight to tell."""
    fm, fe = JOINT_FRACTIONS[mid], JOINT_FRACTIONS[end]
    p = _line_meet(_line_fit(ch, curve, 0.08, fm - 0.06), _line_fit(ch, curve, fm + 0.06, fe - 0.04), joint)
    if p is None:
        return None
    q = _axes_joint(ch, curve, p, 0.05 * length, _end_s(ch, curve, distal, r_base), voxel_size,
                    voxel_centres=voxel_centres)
    return p if q is None else q


def _end_s(ch: Chain, curve: np.ndarray, joint: np.ndarray, margin: float) -> float:
    """Chain position (metres) ``margin`` before the slice nearest to a distal joint."""
    s = ch.slice_position
    return float(s[int(np.argmin(np.linalg.norm(curve - joint, axis=1)))]) - margin


def _from_tip(ch: Chain, curve: np.ndarray, joint: np.ndarray, frac: float) -> np.ndarray:
    """The point ``frac`` of the way along the chain from the slice nearest to a located
    joint to the chain's tip (metres along the curve)."""
    s = ch.slice_position
    sj = float(s[int(np.argmin(np.linalg.norm(curve - joint, axis=1)))])
    return _at(s, curve, sj + frac * (ch.length - sj))


def _interior_joint(ch: Chain, curve: np.ndarray, frac: float, half_window: float = 0.12,
                    bend_m: float = 0.06):
    """Place an interior joint near ``frac`` of the chain's length (module docstring).

    Returns (position (3,), method).
    """
    s = ch.slice_position
    L = ch.length
    n = ch.counts.astype(float)
    if s.size < 5:
        return _at(s, curve, frac * L), "ratio"
    win = np.flatnonzero((s >= (frac - half_window) * L) & (s <= (frac + half_window) * L))
    if win.size < 3:
        return _at(s, curve, frac * L), "ratio"
    ref = float(np.median(n[win]))
    # thinness: 1 where the slice is empty or tiny, 0 at the window's median count
    ns = np.convolve(n, np.ones(3) / 3, mode="same")
    thin = np.clip(1.0 - ns[win] / max(ref, 1e-9), 0.0, 1.0)
    # bend: angle between the curve before and after, over bend_m
    bend = np.zeros(win.size)
    for j, i in enumerate(win):
        a = _at(s, curve, s[i] - bend_m)
        b = curve[i]
        c = _at(s, curve, s[i] + bend_m)
        u, v = b - a, c - b
        nu, nv = np.linalg.norm(u), np.linalg.norm(v)
        if nu > 1e-9 and nv > 1e-9:
            bend[j] = math.acos(float(np.clip(u @ v / (nu * nv), -1.0, 1.0)))
    bend_n = np.clip(bend / math.radians(60.0), 0.0, 1.0)
    prior = np.abs(s[win] / L - frac) / half_window
    score = 1.2 * thin + 0.8 * bend_n - 0.35 * prior
    j = int(np.argmax(score))
    if thin[j] < 0.25 and bend[j] < math.radians(15.0):
        return _at(s, curve, frac * L), "ratio"
    method = "pinch" if thin[j] * 1.2 >= bend_n[j] * 0.8 else "bend"
    return curve[win[j]].copy(), method


def _line_meet(l1, l2, near: np.ndarray, min_angle_deg: float = 25.0, max_move_m: float = 0.08):
    """Where two fitted lines (point, unit direction) pass closest (the midpoint of their
    closest points), when they meet at a clear angle and that lies within ``max_move_m``
    of ``near``; else None.  A joint centre lies on the axes of both its segments."""
    if l1 is None or l2 is None:
        return None
    (c1, u), (c2, v) = l1, l2
    uv = float(u @ v)
    if abs(uv) > math.cos(math.radians(min_angle_deg)):
        return None
    w0 = c1 - c2
    den = 1.0 - uv * uv
    t1 = (uv * float(v @ w0) - float(u @ w0)) / den
    t2 = (float(v @ w0) - uv * float(u @ w0)) / den
    p = 0.5 * ((c1 + u * t1) + (c2 + v * t2))
    return p if np.linalg.norm(p - near) < max_move_m else None


def _trunk_curve(P: np.ndarray, pelvis: np.ndarray, up: np.ndarray, step: float) -> np.ndarray:
    x = (P - pelvis) @ up
    k = np.floor((x - x.min()) / step).astype(np.int64)
    nb = int(k.max()) + 1
    cnt = np.bincount(k, minlength=nb)
    cent = np.stack([np.bincount(k, weights=P[:, j], minlength=nb) for j in range(3)], 1)
    ok = cnt > 0
    cent = cent[ok] / cnt[ok, None]
    return _smooth_curve(cent, cnt[ok].astype(float), 2)


def skeleton_from_registration(reg: Registration, voxel_centres: np.ndarray,
                               voxel_size: float) -> Skeleton:
    """The skeleton of a registered frame (paper Figure 6).

    Parameters
    ----------
    reg : Registration
        A successful registration (``reg.ok``).
    voxel_centres : (N, 3) array
        The graph's voxel centres (world metres), indexed like ``reg.labels``.
    voxel_size : float
        Metres.

    Returns
    -------
    Skeleton
    """
    if not reg.ok:
        raise ValueError("skeleton_from_registration needs a registered frame (reg.ok)")
    J = np.full((len(JOINTS), 3), np.nan)
    methods: dict = {}
    curves: dict = {}
    idx = {name: i for i, name in enumerate(JOINTS)}
    for name in CHAINS[1:]:
        ch = reg.chain_of[name]
        curve = _smooth_curve(ch.centres, ch.counts.astype(float), 1)
        curves[name] = curve
        # a joint centre lies about a limb radius inside the body from where the limb
        # leaves the trunk
        r_base = float(np.sqrt(np.median(ch.counts[:4]) * voxel_size ** 2 / np.pi))
        beyond = max(voxel_size, JOINT_DEPTH * r_base)
        base = _proximal_end(ch, curve, beyond=beyond)
        # the chain starts ``beyond`` metres past the proximal joint: a joint at fraction
        # f of the limb (joint to tip) lies at this fraction of the chain
        L = max(ch.length, 1e-9)

        def frac(jn: str) -> float:
            return (JOINT_FRACTIONS[jn] * (L + beyond) - beyond) / L
        if name == "head":
            J[idx["neck"]] = base
            methods["neck"] = "end"
            chin, how = _interior_joint(ch, curve, JOINT_FRACTIONS["chin"], half_window=0.15,
                                        bend_m=0.04)
            # position of the chin along the chain: nearest slice to the chin point
            d = np.linalg.norm(curve - chin, axis=1)
            s_chin = float(ch.slice_position[int(np.argmin(d))])
            sel = ch.nodes[ch.position >= s_chin]
            J[idx["head"]] = (voxel_centres[sel].mean(axis=0) if sel.size
                              else _at(ch.slice_position, curve, 0.6 * ch.length))
            methods["head"] = "centroid"
            continue
        side = name[:2]
        if name.endswith("arm"):
            J[idx[side + "shoulder"]] = base
            methods[side + "shoulder"] = "end"
            for jn in ("elbow", "wrist"):
                J[idx[side + jn]], methods[side + jn] = _interior_joint(ch, curve, frac(jn))
            p = _bent_joint(ch, curve, J[idx[side + "elbow"]], J[idx[side + "wrist"]], "elbow", "wrist",
                            L, r_base, voxel_size, voxel_centres)
            if p is not None:
                J[idx[side + "elbow"]], methods[side + "elbow"] = p, "axes"
                if methods[side + "wrist"] in ("ratio", "pinch"):
                    J[idx[side + "wrist"]], methods[side + "wrist"] = _from_tip(ch, curve, p, WRIST_FROM_ELBOW), "tip"
        else:
            J[idx[side + "hip"]] = base
            methods[side + "hip"] = "end"
            for jn in ("knee", "ankle"):
                J[idx[side + jn]], methods[side + jn] = _interior_joint(ch, curve, frac(jn))
            # (the thigh's centroid line is used as it is: on the benchmark's bodies it
            # passed 2-9 mm from the knee, the chord axis moved the knees no closer)
            p = _bent_joint(ch, curve, J[idx[side + "knee"]], J[idx[side + "ankle"]], "knee", "ankle",
                            L, r_base, voxel_size)
            if p is not None:
                J[idx[side + "knee"]], methods[side + "knee"] = p, "axes"
            # the ankle lies on the shank's axis (the foot's centre line is below and in front)
            shank = _line_fit(ch, curve, JOINT_FRACTIONS["knee"] + 0.08, JOINT_FRACTIONS["ankle"] - 0.04)
            if shank is not None:
                c, u = shank
                a = J[idx[side + "ankle"]]
                J[idx[side + "ankle"]] = c + u * float((a - c) @ u)
                # ... where the foot's centre line meets it (the foot's axis runs forward
                # from the ankle), when the foot is clearly at an angle to the shank
                foot = _line_fit(ch, curve, JOINT_FRACTIONS["ankle"] + 0.06, 1.0)
                if foot is not None:
                    cf, v = foot
                    uv = float(u @ v)
                    if abs(uv) < math.cos(math.radians(40.0)):
                        # the point of the shank's line nearest to the foot's line
                        w0 = c - cf
                        t = (uv * float(v @ w0) - float(u @ w0)) / (1.0 - uv * uv)
                        cand = c + u * t
                        if np.linalg.norm(cand - J[idx[side + "ankle"]]) < 0.08:
                            J[idx[side + "ankle"]] = cand
                            methods[side + "ankle"] = "axes"
    J[idx["pelvis"]] = 0.5 * (J[idx["r_hip"]] + J[idx["l_hip"]])
    methods["pelvis"] = "midpoint"
    tnodes = np.flatnonzero(reg.labels == 0)
    if tnodes.size:
        curves["trunk"] = _trunk_curve(voxel_centres[tnodes], J[idx["pelvis"]], reg.up, voxel_size)
    return Skeleton(curves, J, methods)
