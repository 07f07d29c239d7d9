"""Retargeting: the mocap armature's motion onto another armature, by a bone map.

Pure arrays (no bpy): the add-on reads the rest and posed bone matrices and writes the
result (``addon/retarget_ops.py``).  All matrices are 4 x 4, in **one common frame** (the
add-on uses the target armature's object space); rotation parts may carry a uniform
scale (an armature object scaled 0.01, as FBX imports are): it is removed.

For every mapped pair (source bone s -> target bone t), the target bone's posed world
rotation is

    W_t = D_s @ C_t @ R_t,    D_s = P_s @ R_s^T  (the source bone's world rotation from rest),

where R are rest rotations, P posed ones, and C_t is the smallest rotation that turns
the target bone's rest direction (its Y axis, head -> tail) onto the source bone's rest
direction.  So rest poses may differ (T-pose source, A-pose target), bone rolls may
differ (a roll only renames the bone's X/Z axes; ``W_t R_t^T = D_s C_t`` does not depend
on it) and the posed target bone points where the posed source bone points.  The root
pair is the exception: ``C_t = I`` (its world rotation changes as the source root's
does), because both rigs stand upright in their rests and a root's direction is often
not the trunk's (Rigify's ``torso`` control points backwards, a pelvis may lean).
Target bones not in the map keep their rest orientation relative to their parent (extra
spine bones, twist bones, fingers).  The root pair's target head moves by the source root
head's displacement from rest times ``scale`` (the target's leg length over the
source's, :func:`leg_length`); every other bone's head follows its parent.

Bone maps: TOML files with a ``[bones]`` table, mocap bone name (``core.animation.blender_convert
.BONE_NAMES`` values: ``spine``, ``upper_arm.L`` ...) = target bone name, and an optional
``[properties]`` table of custom properties set on target pose bones before retargeting
(``"upper_arm_parent.L" = { IK_FK = 1.0 }``: a Rigify limb switched to FK).  Shipped:
:data:`BUILTIN_MAPS` in ``core/animation/retarget_maps/``; :func:`save_map` writes one.
"""
from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import MocapError

__all__ = ["BUILTIN_MAPS", "MAPS_DIR", "RetargetError", "BoneMap", "load_map", "save_map", "map_to_toml",
           "check_map", "guess_map", "map_from_dict", "retarget_matrices", "basis_matrices", "leg_length",
           "matrices_to_loc_quat"]

MAPS_DIR = Path(__file__).resolve().parent / "retarget_maps"
BUILTIN_MAPS = ("mixamo", "unreal", "rigify", "rigify_metarig", "rigify_def")
ROOT_BONE = "spine"
LEGS = (("thigh.L", "shin.L", "foot.L"), ("thigh.R", "shin.R", "foot.R"))


class RetargetError(MocapError):
    """A bone map or a retargeting input is invalid."""


@dataclass(frozen=True)
class BoneMap:
    """Source (mocap) bone name -> target bone name; ``name`` says where it came from;
    ``properties``: target pose bone -> {custom property: value} to set first."""

    bones: dict
    name: str = ""
    properties: dict = field(default_factory=dict)

    @property
    def root(self) -> str:
        return ROOT_BONE


def load_map(name_or_path) -> BoneMap:
    """A shipped map by name (:data:`BUILTIN_MAPS`) or a TOML file's path."""
    p = Path(str(name_or_path))
    if str(name_or_path) in BUILTIN_MAPS:
        p = MAPS_DIR / f"{name_or_path}.toml"
    elif not p.is_file():
        raise RetargetError(f"bone map {name_or_path!r}: neither a shipped map "
                            f"({', '.join(BUILTIN_MAPS)}) nor an existing file")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise RetargetError(f"bone map {p}: cannot read it ({exc})") from None
    return map_from_dict(data, str(p), str(name_or_path))


def map_from_dict(data: dict, where: str, name: str) -> BoneMap:
    """A BoneMap from a map file's parsed TOML ``data`` (validated; ``where`` names it in errors)."""
    bones = data.get("bones")
    unknown = sorted(set(data) - {"bones", "properties"})
    if unknown:
        raise RetargetError(f"bone map {where}: unknown table(s) {unknown}; a map has [bones] and "
                            "optionally [properties]")
    if not isinstance(bones, dict) or not bones or not all(isinstance(v, str) and v for v in bones.values()):
        raise RetargetError(f"bone map {where}: needs a [bones] table of mocap bone = \"target bone\" strings")
    if ROOT_BONE not in bones:
        raise RetargetError(f"bone map {where}: the root '{ROOT_BONE}' (the trunk) must be mapped")
    if len(set(bones.values())) != len(bones):
        dup = sorted({v for v in bones.values() if list(bones.values()).count(v) > 1})
        raise RetargetError(f"bone map {where}: target bone(s) {dup} named twice")
    props = data.get("properties", {})
    ok = isinstance(props, dict) and all(
        isinstance(v, dict) and all(isinstance(x, (bool, int, float, str)) for x in v.values())
        for v in props.values())
    if not ok:
        raise RetargetError(f"bone map {where}: [properties] must hold \"pose bone\" = {{ property = value }} "
                            "tables (numbers, booleans or strings)")
    return BoneMap(dict(bones), name, {k: dict(v) for k, v in props.items()})


def map_to_toml(bmap: BoneMap, comment: str = "") -> str:
    """The TOML text of ``bmap`` (what :func:`load_map` reads back)."""
    q = json.dumps                   # a JSON string is a TOML basic string
    lines = [f"# {ln}" for ln in (comment or f"Bone map {bmap.name}").splitlines()]
    lines += ["# [bones]: mocap bone = target bone ('spine', the trunk, carries the root translation).",
              "", "[bones]"]
    lines += [f"{q(s)} = {q(t)}" for s, t in bmap.bones.items()]
    if bmap.properties:
        lines += ["", "[properties]"]
        for b, kv in bmap.properties.items():
            vals = ", ".join(f"{q(k)} = {_toml_value(v)}" for k, v in kv.items())
            lines.append(f"{q(b)} = {{ {vals} }}")
    return "\n".join(lines) + "\n"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(float(v)) if isinstance(v, float) else str(int(v))


def save_map(bmap: BoneMap, path, comment: str = "") -> Path:
    """Write ``bmap`` as a TOML bone map to ``path`` (checked by reading it back)."""
    from ..io.joints import atomic_write_text

    p = Path(path)
    if p.suffix.lower() != ".toml":
        raise RetargetError(f"bone map file {p}: name it .toml")
    map_from_dict(tomllib.loads(map_to_toml(bmap, comment)), str(p), bmap.name)      # valid before writing
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(p, map_to_toml(bmap, comment))
    except OSError as exc:
        raise RetargetError(f"cannot write the bone map {p}: {exc.strerror or exc}") from None
    return p


def check_map(bmap: BoneMap, target_names, target: str = "the target", *, source_names=None,
              allow_missing: bool = False) -> list:
    """The (mocap bone, target bone) pairs of ``bmap`` that both rigs have.

    Raises :class:`RetargetError` naming every target bone the map names that
    ``target_names`` lacks (unless ``allow_missing``; the root must exist anyway), and
    every mocap bone that ``source_names`` lacks."""
    have = set(target_names)
    missing = [t for t in bmap.bones.values() if t not in have]
    if source_names is not None:
        bad = [s for s in bmap.bones if s not in set(source_names)]
        if bad:
            raise RetargetError(f"bone map {bmap.name}: {', '.join(bad)} are not bones of the mocap armature "
                                "(its bones: spine, neck, head, upper_arm.L ...)")
    root_missing = bmap.bones[ROOT_BONE] in missing
    if missing and (root_missing or not allow_missing):
        shown = ", ".join(f"'{t}'" for t in missing[:8]) + (f" and {len(missing) - 8} more" if len(missing) > 8 else "")
        lead = (f"{target} lacks the map's root bone '{bmap.bones[ROOT_BONE]}'" if root_missing
                else f"{target} lacks {len(missing)} bone(s) that the map '{bmap.name}' names")
        raise RetargetError(f"{lead} (missing: {shown}); choose another map ({', '.join(BUILTIN_MAPS)}), "
                            "or edit the map's [bones] lines to the armature's names (or remove them) "
                            "and save it as your own .toml")
    return [(s, t) for s, t in bmap.bones.items() if t in have]


def guess_map(target_names, target: str = "the target") -> BoneMap:
    """The first shipped map (:data:`BUILTIN_MAPS` order: a generated Rigify rig gets its
    FK controls, not its DEF bones) whose bones ``target_names`` all has."""
    have = set(target_names)
    lacks = {}
    for name in BUILTIN_MAPS:
        m = load_map(name)
        miss = [t for t in m.bones.values() if t not in have]
        if not miss:
            return m
        lacks[name] = miss
    best = min(lacks, key=lambda k: len(lacks[k]))
    raise RetargetError(f"no shipped bone map fits {target}: the closest, '{best}', lacks "
                        f"{', '.join(repr(t) for t in lacks[best][:6])}"
                        + (f" and {len(lacks[best]) - 6} more" if len(lacks[best]) > 6 else "")
                        + "; edit that map to the armature's bone names and save it as your own .toml")


def _rot(M) -> np.ndarray:
    """The rotation part of (..., 4, 4) matrices, scale removed (nearest rotation)."""
    A = np.asarray(M, dtype=np.float64)[..., :3, :3]
    u, _, vt = np.linalg.svd(A)
    R = u @ vt
    return R


def _swing(a, b) -> np.ndarray:
    """(..., 3, 3) smallest rotations turning directions a onto b (..., 3)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    K = np.zeros(a.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    f = np.where(c > -1 + 1e-9, 1.0 / (1.0 + np.maximum(c, -1 + 1e-9)), 0.0)
    R = np.eye(3) + K + (K @ K) * f[..., None, None]
    # opposite directions: half a turn about any axis normal to a
    opp = c <= -1 + 1e-9
    if np.any(opp):
        for i in zip(*np.nonzero(opp)) if a.ndim > 1 else [()]:
            ax = np.cross(a[i], [1.0, 0, 0])
            if np.linalg.norm(ax) < 1e-6:
                ax = np.cross(a[i], [0, 1.0, 0])
            ax /= np.linalg.norm(ax)
            R[i] = 2 * np.outer(ax, ax) - np.eye(3)
    return R


def leg_length(rest_b44, names, chain) -> float:
    """Hip -> knee -> ankle length (the heads of ``chain``'s three bones) in ``rest_b44``
    whose bones are ``names``; NaN when a bone is missing."""
    try:
        idx = [list(names).index(n) for n in chain]
    except ValueError:
        return float("nan")
    h = np.asarray(rest_b44)[idx, :3, 3]
    return float(np.linalg.norm(h[1] - h[0]) + np.linalg.norm(h[2] - h[1]))


def retarget_matrices(src_rest_b44, src_pose_fb44, tgt_rest_b44, tgt_parents, pairs, root_pair,
                      *, scale: float = 1.0, feet=(), up=None) -> np.ndarray:
    """Posed target bone matrices (F, Bt, 4, 4), in the common frame.

    Parameters
    ----------
    src_rest_b44 : (Bs, 4, 4) source rest bone matrices
    src_pose_fb44 : (F, Bs, 4, 4) source posed bone matrices per frame
    tgt_rest_b44 : (Bt, 4, 4) target rest bone matrices
    tgt_parents : (Bt,) parent index per target bone (-1: none), parents first
    pairs : iterable of (target index, source index)
    root_pair : (target index, source index): the pair that carries the translation
    scale : float
        Root displacement scale (target leg length / source leg length).
    feet : iterable of target indices, optional
        The target's foot bones: the root is raised or lowered (along ``up``, the common
        frame's up direction) by the constant that keeps their mean height at the target's
        rest height while the source stands in its rest pose.  A target whose rest legs
        are bent (a metarig's knees) straightens them when the source's legs are straight;
        without this its feet would sink below the floor by the difference.
    """
    Rs = _rot(src_rest_b44)
    Ps = _rot(src_pose_fb44)
    Rt = _rot(tgt_rest_b44)
    ht = np.asarray(tgt_rest_b44, dtype=np.float64)[:, :3, 3]
    hs_rest = np.asarray(src_rest_b44, dtype=np.float64)[:, :3, 3]
    hs = np.asarray(src_pose_fb44, dtype=np.float64)[..., :3, 3]
    parents = [int(p) for p in tgt_parents]
    if any(p >= i for i, p in enumerate(parents)):
        raise RetargetError("target bones must come after their parents")
    F, Bt = Ps.shape[0], Rt.shape[0]
    feet = [int(f) for f in feet]
    if feet and up is not None:
        rest_pose = retarget_matrices(src_rest_b44, np.asarray(src_rest_b44)[None], tgt_rest_b44, tgt_parents,
                                      pairs, root_pair, scale=scale)[0]
        u = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
        lift = float(np.mean([(ht[f] - rest_pose[f, :3, 3]) @ u for f in feet]))
        hs_rest = hs_rest - (lift / scale) * u if scale else hs_rest
    src_of = {int(t): int(s) for t, s in pairs}
    rt, rs = (int(v) for v in root_pair)
    out = np.zeros((F, Bt, 4, 4))
    out[..., 3, 3] = 1.0
    for t in range(Bt):
        p = parents[t]
        if t in src_of:
            s = src_of[t]
            C = np.eye(3) if t == rt else _swing(Rt[t][:, 1], Rs[s][:, 1])
            W = Ps[:, s] @ Rs[s].T @ C @ Rt[t]
        elif p >= 0:
            W = out[:, p, :3, :3] @ (Rt[p].T @ Rt[t])
        else:
            W = np.broadcast_to(Rt[t], (F, 3, 3))
        out[:, t, :3, :3] = W
        if t == rt:
            out[:, t, :3, 3] = ht[t] + scale * (hs[:, rs] - hs_rest[rs])
        elif p >= 0:
            out[:, t, :3, 3] = out[:, p, :3, 3] + np.einsum("fij,j->fi", out[:, p, :3, :3], Rt[p].T @ (ht[t] - ht[p]))
        else:
            out[:, t, :3, 3] = ht[t]
    return out


def basis_matrices(tgt_rest_b44, tgt_parents, pose_fb44) -> np.ndarray:
    """Pose-bone ``matrix_basis`` (F, Bt, 4, 4) that give the posed bone matrices
    ``pose_fb44`` (armature space, the rest matrices' frame): Blender's
    ``pose = parent_pose @ parent_rest^-1 @ rest @ basis``."""
    rest = np.array(tgt_rest_b44, dtype=np.float64)
    rest[:, :3, :3] = _rot(rest)
    pose = np.array(pose_fb44, dtype=np.float64)
    out = np.empty_like(pose)
    for t, p in enumerate(int(v) for v in tgt_parents):
        ref = rest[t] if p < 0 else pose[:, p] @ np.linalg.inv(rest[p]) @ rest[t]
        out[:, t] = np.linalg.inv(ref) @ pose[:, t]
    return out


def matrices_to_loc_quat(basis_fb44):
    """(F, B, 4, 4) basis matrices -> (location (F, B, 3), quaternion (F, B, 4) w-first,
    hemisphere-continuous along the frames)."""
    from .blender_convert import make_continuous, matrices_to_quaternions

    M = np.asarray(basis_fb44, dtype=np.float64)
    q = matrices_to_quaternions(_rot(M))
    if len(q):
        q[0][q[0][:, 0] < 0] *= -1.0
    return M[..., :3, 3].copy(), make_continuous(q, axis=0)
