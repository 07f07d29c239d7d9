"""Anthropometric priors: the ratios of long-bone lengths to stature and the average
body at a given stature and build (:func:`default_model`).
"""
from __future__ import annotations

import numpy as np

from .body_model import BodyModel, REST_ROTATIONS, Segment
from .superquadric import BodyModelError, SuperQuadric

__all__ = ['ANTHROPOMETRIC_RATIOS', 'HEEL_FRACTION', 'default_model']


# --------------------------------------------------------------------------------------
# Default model
# --------------------------------------------------------------------------------------

ANTHROPOMETRIC_RATIOS: dict[str, float] = {
    # Lengths and heights as fractions of stature H: Drillis & Contini (1966), as given in
    # Winter, "Biomechanics and Motor Control of Human Movement", Fig. 4.1.
    "upper_arm_length": 0.186,
    "forearm_length": 0.146,
    "hand_length": 0.108,
    "thigh_length": 0.245,
    "shank_length": 0.246,
    "foot_length": 0.152,
    "foot_width": 0.055,
    "ankle_height": 0.039,
    "knee_height": 0.285,
    "hip_height": 0.530,
    "shoulder_height": 0.818,
    "chin_height": 0.870,
    "head_height": 0.130,
    "shoulder_width": 0.259,        # between the shoulder joints
    "hip_width": 0.191,             # between the hip joints
    # Our choice (not Drillis & Contini): base of the neck (about C7 / suprasternal level).
    "neck_base_height": 0.840,
    # Cross-section scales (x0, y0 of the super-quadric) for an average build; our
    # choices, of the order of anthropometric breadths and depths.
    "trunk_x0": 0.092, "trunk_y0": 0.060,
    "neck_x0": 0.031, "neck_y0": 0.031,
    "head_x0": 0.045, "head_y0": 0.055,
    "upper_arm_x0": 0.027, "upper_arm_y0": 0.027,
    "forearm_x0": 0.023, "forearm_y0": 0.021,
    "hand_x0": 0.009, "hand_y0": 0.026,     # x = thickness (vertical), y = width
    "thigh_x0": 0.040, "thigh_y0": 0.041,
    "shank_x0": 0.028, "shank_y0": 0.030,
}
"""Anthropometric ratios (fraction of stature) used by :func:`default_model`."""

#: The part of the foot's length (heel to toe) behind the ankle joint: the heel.
HEEL_FRACTION = 0.2

# Shape exponents and tapers (d, s) of the default model.
_DEFAULT_DS: dict[str, tuple[float, float]] = {
    "trunk": (6.0, 0.6), "neck": (4.0, 0.0), "head": (2.2, 0.0),
    "upper_arm": (4.0, -0.35), "forearm": (4.0, -0.5), "hand": (3.0, -0.2),
    "thigh": (4.0, -0.5), "shank": (4.0, -0.45), "foot": (3.0, -0.6),
}


def default_model(stature_m: float = 1.75, build: float = 1.0, heel_fraction: float = HEEL_FRACTION) -> BodyModel:
    """An average body of the given stature, from :data:`ANTHROPOMETRIC_RATIOS`.

    Segment lengths and joint positions scale with the stature; cross-sections of the
    trunk, neck, arms and legs also scale with ``build`` (1.0 average, 0.85 thin, 1.25
    heavy); head, hands and feet do not.  The foot's vertical half-height is set so that
    the sole lies exactly ``ankle_height`` below the ankle, hence ``stature`` equals
    ``stature_m``.

    Parameters
    ----------
    stature_m : float
        Standing height, metres (0.5 .. 2.5).
    build : float
        Girth factor (0.5 .. 2).
    heel_fraction : float
        The part of the foot's length behind the ankle (:data:`HEEL_FRACTION`); 0: no
        heel, the foot's whole length in front of the ankle and the shank ending near it
        (the family of the synthetic takes, :mod:`mocap.core.model.synthetic`).
    """
    H = float(stature_m)
    b = float(build)
    if not (0.5 <= H <= 2.5):
        raise BodyModelError(f"stature must be between 0.5 and 2.5 m, got {stature_m!r}")
    if not (0.5 <= b <= 2.0):
        raise BodyModelError(f"build must be between 0.5 and 2.0 (1.0 = average), got {build!r}")
    r = {k: v * H for k, v in ANTHROPOMETRIC_RATIOS.items()}
    trunk_len = r["neck_base_height"] - r["hip_height"]
    neck_len = r["chin_height"] - r["neck_base_height"]
    shoulder_z = r["shoulder_height"] - r["hip_height"]

    def sq(kind: str, z0: float, girth: float, x0: float | None = None,
           y0: float | None = None) -> SuperQuadric:
        d, s = _DEFAULT_DS[kind]
        x0 = r[f"{kind}_x0"] * girth if x0 is None else x0
        y0 = r[f"{kind}_y0"] * girth if y0 is None else y0
        return SuperQuadric(x0, y0, z0, d, s)

    # The foot runs from the ankle forward to the toes; the heel lies behind the ankle
    # (the malleoli stand about a fifth of the foot's length in front of the heel), where
    # the shank's lower end, reaching down to the sole, covers it.  A foot that started at
    # the ankle and held the whole foot's length put the toes too far out, and a real
    # shoe's heel behind the ankle pulled the tracked ankles 2-5 cm back.
    if not 0.0 <= heel_fraction < 0.5:
        raise BodyModelError(f"heel_fraction must be in [0, 0.5), got {heel_fraction!r}")
    foot_d, foot_s = _DEFAULT_DS["foot"]
    toe_len = (1.0 - heel_fraction) * r["foot_length"]
    foot_unit = SuperQuadric(1.0, 1.0, toe_len, foot_d, foot_s)
    foot = SuperQuadric(0.5 * r["foot_width"], r["ankle_height"] / foot_unit.max_profile,
                        toe_len, foot_d, foot_s)

    # Segments overlap at the joints, as in the paper's Figure 1: a super-quadric pinches
    # to a point at both ends of its z range, so a parent reaches past the joint into its
    # child (by about the child's radius) and every joint centre lies inside the body.
    # Without that the body falls apart into pieces at the joints (in the visual hull
    # too) and the joint centres sit on pinch points outside it.
    rest = REST_ROTATIONS
    crotch = 0.045 * H                 # the trunk starts this far below the hip joints
    trunk = sq("trunk", trunk_len + crotch + 0.025 * H, b)
    shoulder_zt = shoulder_z + crotch  # shoulder height in the trunk frame
    # shoulder joint centres: the table's spacing, but inside the trunk's side there
    # (of an average build, so that joint positions do not depend on the build)
    side = r["trunk_x0"] * float(trunk.profile(np.array([shoulder_zt]))[0])
    half_sw = min(0.5 * r["shoulder_width"], 0.97 * side)
    # hip joint centres are about 55% of the bitrochanteric breadth apart
    half_hw = 0.5 * 0.55 * r["hip_width"]

    def reach(child_x0: float) -> float:
        return 0.9 * child_x0

    fore, hand = sq("forearm", r["forearm_length"], b), sq("hand", r["hand_length"], 1.0)
    # with a heel the shank reaches past the ankle down to the sole (its end is the heel);
    # without (heel_fraction 0: the synthetic bodies' family) by about the foot's radius
    shank = sq("shank", r["shank_length"] + (r["ankle_height"] if heel_fraction > 0 else
                                             min(reach(foot.y0), 0.6 * r["ankle_height"])), b)
    segs = [
        Segment("trunk", -1, np.zeros(3), rest[0], trunk),
        Segment("neck", 0, [0.0, 0.0, trunk_len + crotch], rest[1],
                sq("neck", neck_len + 0.02 * H, b)),
        Segment("head", 1, [0.0, 0.0, neck_len], rest[2], sq("head", r["head_height"], 1.0)),
    ]
    for side, sx in (("r", -1.0), ("l", 1.0)):
        i0 = len(segs)
        segs += [
            Segment(f"{side}_upper_arm", 0, [sx * half_sw, 0.0, shoulder_zt], rest[i0],
                    sq("upper_arm", r["upper_arm_length"] + reach(fore.x0), b)),
            Segment(f"{side}_forearm", i0, [0.0, 0.0, r["upper_arm_length"]], rest[i0 + 1],
                    sq("forearm", r["forearm_length"] + reach(max(hand.x0, hand.y0)), b)),
            Segment(f"{side}_hand", i0 + 1, [0.0, 0.0, r["forearm_length"]], rest[i0 + 2], hand),
        ]
    for side, sx in (("r", -1.0), ("l", 1.0)):
        i0 = len(segs)
        segs += [
            Segment(f"{side}_thigh", 0, [sx * half_hw, 0.0, crotch], rest[i0],
                    sq("thigh", r["thigh_length"] + reach(shank.x0), b)),
            Segment(f"{side}_shank", i0, [0.0, 0.0, r["thigh_length"]], rest[i0 + 1], shank),
            Segment(f"{side}_foot", i0 + 1, [0.0, 0.0, r["shank_length"]], rest[i0 + 2], foot),
        ]
    return BodyModel(tuple(segs))
