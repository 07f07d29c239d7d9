"""Foot contacts: detected from the joints, then the feet locked where they touch.

Detection (:func:`detect_contacts`), per foot, from the ankle's joint centre: the floor
under the ankles is ``floor_percentile`` of both ankles' heights over the take (the
height of an ankle standing on it); a foot *enters* contact when its ankle is within
``enter_height_m`` of that height and moves slower than ``enter_speed_mps`` (central
difference), and *stays* in contact until it rises above ``exit_height_m`` or moves
faster than ``exit_speed_mps`` (hysteresis: the looser exit thresholds stop a noisy foot
from flickering in and out).  Contacts shorter than ``min_frames`` are dropped.  Frames
without joints (NaN: failed) are never in contact.

Locking (:func:`lock_feet`), on the pose parameters: during each contact the ankle is
held on its anchor (its path over the contact low-passed at ``lock_cutoff_hz``, or its
mean position) by an IK of that leg (:func:`two_bone_ik`: with ``knee_bend`` the knee
bends in the plane of the leg to give the hip-ankle distance; the thigh swings the
ankle onto the target; the foot keeps its world orientation), blended in over
``blend_frames`` frames before the contact and out over as many after it, so that
every output (joints.csv, poses.json, the Blender action and its exports) has the same
planted feet.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..model.body_model import JOINTS
from ..model.rotations import matrix_to_rotvec
from ..errors import ConfigError

__all__ = ["ContactsConfig", "FEET", "detect_contacts", "contact_intervals", "lock_feet", "two_bone_ik"]

#: the feet, in the order of the contact arrays' last axis
FEET = ("r_foot", "l_foot")
_ANKLE = (JOINTS.index("r_ankle"), JOINTS.index("l_ankle"))
_LEG = ((9, 10, 11), (12, 13, 14))          # thigh, shank, foot segment indices per foot


@dataclass(frozen=True)
class ContactsConfig:
    """[contacts]: foot contacts, detected after smoothing and stored in poses.json."""

    #: detect foot contacts and store them in poses.json (and the summary)
    enabled: bool = True
    #: hold each foot still during its contacts (two-bone IK of the leg)
    lock_feet: bool = True
    #: the floor under the ankles: this percentile of both ankles' heights over the take
    floor_percentile: float = 5.0
    #: enter a contact within this height above it (m) and below this speed (m/s)
    enter_height_m: float = 0.04
    enter_speed_mps: float = 0.3
    #: leave it above this height (m) or this speed (m/s)
    exit_height_m: float = 0.07
    exit_speed_mps: float = 0.6
    #: contacts shorter than this many frames are dropped
    min_frames: int = 3
    #: frames over which the lock is blended in before a contact and out after it
    blend_frames: int = 4
    #: the locked ankle follows its path low-passed at this cutoff (Hz; a slow pivot of
    #: the supporting foot is kept, jitter is not); 0 = held at its mean position
    lock_cutoff_hz: float = 1.0
    #: also bend the knee so the hip-ankle distance reaches the target (the full two-bone
    #: IK); false: the leg only swings about the hip, keeping that distance (with noisy,
    #: nearly straight legs a few mm of distance cost centimetres of knee motion)
    knee_bend: bool = False

    def __post_init__(self):
        if not (0.0 <= self.floor_percentile <= 50.0):
            raise ConfigError(f"[contacts] floor_percentile must be in [0, 50], got {self.floor_percentile}")
        for k in ("enter_height_m", "enter_speed_mps", "exit_height_m", "exit_speed_mps"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"[contacts] {k} must be > 0, got {v}")
        if self.exit_height_m < self.enter_height_m or self.exit_speed_mps < self.enter_speed_mps:
            raise ConfigError("[contacts] exit thresholds must be at least the enter thresholds")
        if self.min_frames < 1:
            raise ConfigError(f"[contacts] min_frames must be >= 1, got {self.min_frames}")
        if not (math.isfinite(self.lock_cutoff_hz) and self.lock_cutoff_hz >= 0):
            raise ConfigError(f"[contacts] lock_cutoff_hz must be >= 0, got {self.lock_cutoff_hz}")
        if self.blend_frames < 0:
            raise ConfigError(f"[contacts] blend_frames must be >= 0, got {self.blend_frames}")


def detect_contacts(joints_fj3, fps: float, config: ContactsConfig = ContactsConfig(), *,
                    up_axis: int = 2) -> np.ndarray:
    """(F, 2) bool foot contacts (:data:`FEET` order) from joint centres (F, 15, 3),
    world metres, ``up_axis`` the world's up (2 = Z)."""
    J = np.asarray(joints_fj3, dtype=np.float64)
    n = len(J)
    out = np.zeros((n, 2), bool)
    if n < 2:
        return out
    ank = J[:, list(_ANKLE)]                                   # (F, 2, 3)
    h = ank[..., up_axis]
    if not np.isfinite(h).any():
        return out
    floor = np.nanpercentile(h, config.floor_percentile)
    v = np.full((n, 2), np.inf)
    d = np.linalg.norm(np.gradient(ank, axis=0), axis=-1) * fps   # central differences
    v[np.isfinite(d)] = d[np.isfinite(d)]
    rel = np.where(np.isfinite(h), h - floor, np.inf)
    for f in range(2):
        on = False
        for t in range(n):
            if on:
                on = rel[t, f] <= config.exit_height_m and v[t, f] <= config.exit_speed_mps
            else:
                on = rel[t, f] <= config.enter_height_m and v[t, f] <= config.enter_speed_mps
            out[t, f] = on
        for a, b in contact_intervals(out[:, f]):
            if b - a < config.min_frames:
                out[a:b, f] = False
    return out


def contact_intervals(contact_f) -> list:
    """[(start, stop)] index ranges (stop exclusive) where ``contact_f`` (F,) is True."""
    c = np.concatenate([[False], np.asarray(contact_f, bool), [False]])
    edges = np.flatnonzero(np.diff(c.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def _axis_angle(axis, angle) -> np.ndarray:
    from ..model.rotations import rotvec_to_matrix

    return rotvec_to_matrix(np.asarray(axis, dtype=np.float64) * float(angle))


def _swing(a, b) -> np.ndarray:
    """The smallest rotation taking direction ``a`` onto direction ``b``."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    c = np.cross(a, b)
    s = np.linalg.norm(c)
    if s < 1e-12:
        return np.eye(3)
    return _axis_angle(c / s, math.atan2(s, float(np.dot(a, b))))


def two_bone_ik(hip, knee, ankle, target, hinge, forward, *, bend: bool = True):
    """Rotations (R_knee, R_hip), both world, that bring ``ankle`` to ``target``: first
    the shank turns by ``R_knee`` about the knee, in the leg's plane (normal ``hinge``
    when the leg is straight; the knee then bends towards ``forward``), so that the
    hip-ankle distance is the hip-target distance (clamped to what the leg reaches),
    then the whole leg turns by ``R_hip`` about the hip.  New shank world rotation =
    ``R_hip @ R_knee @ W_shank``; thigh = ``R_hip @ W_thigh``."""
    hip, knee, ankle, target = (np.asarray(v, dtype=np.float64) for v in (hip, knee, ankle, target))
    u, w = hip - knee, ankle - knee
    l1, l2 = np.linalg.norm(u), np.linalg.norm(w)
    d = np.clip(np.linalg.norm(target - hip), abs(l1 - l2) + 1e-6, l1 + l2 - 1e-6)
    cur = math.acos(np.clip(np.dot(u, w) / (l1 * l2), -1.0, 1.0))
    want = math.acos(np.clip((l1 * l1 + l2 * l2 - d * d) / (2 * l1 * l2), -1.0, 1.0))
    n = np.cross(w, u)
    straight = np.linalg.norm(n) < 1e-3 * l1 * l2
    n = np.asarray(hinge, dtype=np.float64) if straight else n
    n = n / np.linalg.norm(n)
    best = None
    for sgn in (1.0, -1.0):
        R = _axis_angle(n, sgn * (cur - want))
        w2 = R @ w
        ang = math.acos(np.clip(np.dot(u, w2) / (l1 * l2), -1.0, 1.0))
        # straight leg: both signs give the angle; bend so the ankle goes backwards
        score = abs(ang - want) + (1e-3 * float(np.dot(w2, forward)) if straight else 0.0)
        if best is None or score < best[0]:
            best = (score, R)
    Rk = best[1] if bend else np.eye(3)
    a1 = knee + Rk @ w
    Rh = _swing(a1 - hip, target - hip)
    return Rk, Rh


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _anchor(ankle_c3, ok, fps: float, cutoff_hz: float) -> np.ndarray:
    """(C, 3) ankle targets over one contact: the mean ankle position (``cutoff_hz`` 0),
    else the ankle's path low-passed at ``cutoff_hz`` (zero-lag), so that a foot that
    pivots slowly follows its pivot and only the jitter is removed."""
    mean = ankle_c3[ok].mean(axis=0)
    if cutoff_hz <= 0 or len(ankle_c3) < 4:
        return np.repeat(mean[None], len(ankle_c3), axis=0)
    from .smoothing import SmoothingConfig, smooth_array

    x = np.where(ok[:, None], ankle_c3, mean)
    return smooth_array(x, fps, SmoothingConfig(cutoff_hz=cutoff_hz, order=2))


def lock_feet(model, seq, contacts_f2, config: ContactsConfig = ContactsConfig(), *, valid=None):
    """A copy of ``seq`` (PoseSequence of ``model``) whose feet are held still during
    ``contacts_f2`` (F, 2) (see the module docstring).  Frames where ``valid`` is False
    (failed) are left alone."""
    n = len(seq)
    C = np.asarray(contacts_f2, bool)
    valid = np.ones(n, bool) if valid is None else np.asarray(valid, bool)
    tr = np.array(seq.root_translation)
    rot = np.array(seq.rotations)
    T = model.forward_kinematics_batch(tr, rot)
    J = model.joints_from_transforms(T)
    k = int(config.blend_frames)
    rests = [np.asarray(s.rest) for s in model.segments]
    for f, (th, sh, ft) in enumerate(_LEG):
        weight = np.zeros(n)
        target = np.full((n, 3), np.nan)
        for a, b in contact_intervals(C[:, f]):
            ok = valid[a:b]
            if not ok.any():
                continue
            p = _anchor(J[a:b, _ANKLE[f]], ok, seq.fps, config.lock_cutoff_hz)
            for t in range(max(0, a - k), min(n, b + k)):
                w = 1.0 if a <= t < b else _smoothstep(1.0 - ((a - t) if t < a else (t - b + 1)) / (k + 1))
                if w > weight[t]:
                    weight[t], target[t] = w, p[min(max(t - a, 0), b - a - 1)]
        for t in np.flatnonzero((weight > 0) & valid):
            Tt = T[t]
            hip, knee, ankle = Tt[th, :3, 3], Tt[sh, :3, 3], Tt[ft, :3, 3]
            goal = (1 - weight[t]) * ankle + weight[t] * target[t]
            if np.linalg.norm(goal - ankle) < 1e-9:
                continue
            Rk, Rh = two_bone_ik(hip, knee, ankle, goal, Tt[sh, :3, 0], Tt[ft, :3, 2], bend=config.knee_bend)
            Wp = Tt[model.segments[th].parent, :3, :3]
            Wth = Rh @ Tt[th, :3, :3]
            Wsh = Rh @ Rk @ Tt[sh, :3, :3]
            Wft = Tt[ft, :3, :3]
            rot[t, th] = matrix_to_rotvec((Wp @ rests[th]).T @ Wth)
            rot[t, sh] = matrix_to_rotvec((Wth @ rests[sh]).T @ Wsh)
            rot[t, ft] = matrix_to_rotvec((Wsh @ rests[ft]).T @ Wft)
    return replace(seq, rotations=rot)
