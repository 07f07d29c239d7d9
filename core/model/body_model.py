"""Human body model: tapered super-quadrics in a kinematic tree (paper Section 2.1).

The body is 15 rigid segments.  Each segment has its own frame, and its shape is a
tapered super-quadric (:class:`SuperQuadric`) in that frame.  The trunk is the root of
the kinematic tree (6 DoF: translation and rotation); every other segment hangs from its
parent at a joint (3 rotational DoF)::

    trunk ─┬─ neck ── head
           ├─ r_upper_arm ── r_forearm ── r_hand
           ├─ l_upper_arm ── l_forearm ── l_hand
           ├─ r_thigh ── r_shank ── r_foot
           └─ l_thigh ── l_shank ── l_foot

Conventions
-----------
* World and body frame: Z up, metres; the subject faces -Y, the subject's left is +X
  (Blender's).  ``r_`` is the subject's right side (-X at rest).
* A segment's local z axis runs along the segment from its joint (z = 0) to its far end
  (z = z0).  At rest the arms are in a T-pose (right upper arm z = -X, left = +X), the legs
  hang (thigh z = -Z) and the feet point forward from the ankle (foot z = -Y).  The trunk
  frame's origin lies on its axis a little below the hip joints (where its super-quadric
  starts), its z runs up past the base of the neck.  :data:`REST_ROTATIONS` lists the
  rest frames; the joint angles of :func:`joint_angles_deg` are defined for them.
* ``Segment.offset`` is the joint position in the parent's frame; ``Segment.rest`` is the
  rotation from the parent frame to the child frame at rest: its columns are the child's
  axes written in the parent frame, so ``p_parent = offset + rest @ expm(r) @ p_child``.
* Pose: the world rotation of segment i is ``W_parent @ rest_i @ expm(rotations[i])``
  (``rotations`` are rotation vectors in radians, each in its own segment's frame;
  ``rotations[0]`` is the trunk's global rotation, applied after its rest); the trunk's
  origin is at ``root_translation + trunk.offset``.  The zero pose is the rest pose.

The paper's super-quadric (Section 2.1) is

    (x/x0)^2 + (y/y0)^2 = (1 + s z/z0) (1 - (1 - 2 z/z0)^d),   0 <= z <= z0,

so the cross-section at height z is an ellipse with semi-axes a(z) x0, a(z) y0 where
a(z)^2 is the right-hand side.  We implement exactly this equation (with ``|1 - 2z/z0|^d``
so that non-integer d works, and d = inf allowed).  Note that the paper's own list of
special cases does not all follow from it: d = 2, s = 0 is an ellipsoid and d = inf,
s = 0 a right elliptic cylinder, but d = inf, s = -1 gives a(z)^2 = 1 - z/z0, an elliptic
*paraboloid* (volume pi x0 y0 z0 / 2), not a cone (a cone needs the taper factor
squared).  The taper is linear in the cross-section *area*, not in its radius.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, NamedTuple, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from .rotations import rotvec_to_matrix
from .superquadric import BodyModelError, SuperQuadric

__all__ = ['BodyMesh', 'BodyModel', 'JOINTS', 'PARENTS', 'Pose', 'REST_ROTATIONS', 'SEGMENTS', 'SHOULDER_SEGMENTS', 'Segment']


# --------------------------------------------------------------------------------------
# Tree layout
# --------------------------------------------------------------------------------------

SEGMENTS: tuple[str, ...] = (
    "trunk", "neck", "head",
    "r_upper_arm", "r_forearm", "r_hand",
    "l_upper_arm", "l_forearm", "l_hand",
    "r_thigh", "r_shank", "r_foot",
    "l_thigh", "l_shank", "l_foot",
)
"""Segment names, in model order (index = segment id)."""

PARENTS: tuple[int, ...] = (-1, 0, 1, 0, 3, 4, 0, 6, 7, 0, 9, 10, 0, 12, 13)
"""Parent segment index of each segment (-1 for the trunk, the root)."""

JOINTS: tuple[str, ...] = (
    "pelvis", "neck", "head",
    "r_shoulder", "r_elbow", "r_wrist",
    "l_shoulder", "l_elbow", "l_wrist",
    "r_hip", "r_knee", "r_ankle",
    "l_hip", "l_knee", "l_ankle",
)
"""Joint-centre names returned by :meth:`BodyModel.joints` (the ``joints.csv`` order).

pelvis = midpoint of the hip joints; neck = base of the neck (neck segment origin);
head = centre of the head segment (its origin + z0/2 along its axis); every other joint
is the origin of the segment it moves (shoulder = upper arm, elbow = forearm, wrist =
hand, hip = thigh, knee = shank, ankle = foot)."""

SHOULDER_SEGMENTS: tuple[int, int] = (3, 6)
"""The segments whose joint :attr:`Pose.shoulder_shift` moves (right, left upper arm)."""

_N = len(SEGMENTS)
_SEG_INDEX = {name: i for i, name in enumerate(SEGMENTS)}


def _rot_y(deg: float) -> np.ndarray:
    return Rotation.from_euler("y", deg, degrees=True).as_matrix()


def _rot_x(deg: float) -> np.ndarray:
    return Rotation.from_euler("x", deg, degrees=True).as_matrix()


def _canonical_rest() -> np.ndarray:
    rest = np.repeat(np.eye(3)[None], _N, axis=0)
    # Arms in T-pose: right upper arm z = -X (local x = +Z, y = +Y), left z = +X
    # (local x = -Z, y = +Y); forearms and hands continue their parent.
    rest[3] = np.round(_rot_y(-90.0), 15)
    rest[6] = np.round(_rot_y(90.0), 15)
    # Legs hanging: thigh z = -Z, x = +X, y = -Y (forward); shank continues the thigh.
    rest[9] = np.round(_rot_x(180.0), 15)
    rest[12] = rest[9].copy()
    # Feet forward from the ankle: in the shank frame the foot z is the shank's +y
    # (world -Y); foot x = +X, foot y = +Z (up) in the world at rest.
    rest[11] = np.round(_rot_x(-90.0), 15)
    rest[14] = rest[11].copy()
    rest[np.abs(rest) < 1e-15] = 0.0
    rest.setflags(write=False)
    return rest


REST_ROTATIONS: np.ndarray = _canonical_rest()
"""(15, 3, 3) canonical rest rotations (parent -> child, see the module docstring) used by
:func:`default_model`; :func:`joint_angles_deg` is defined for these frames.  World axes of
each segment at rest: trunk / neck / head = identity; r arm: x=+Z, y=+Y, z=-X; l arm:
x=-Z, y=+Y, z=+X; thigh / shank: x=+X, y=-Y, z=-Z; foot: x=+X, y=+Z, z=-Y."""


# --------------------------------------------------------------------------------------
# Segments, poses, the model
# --------------------------------------------------------------------------------------

def _ro_array(value, shape, what: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise BodyModelError(f"{what} must be numeric, got {value!r}") from None
    if arr.shape != shape:
        raise BodyModelError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise BodyModelError(f"{what} contains NaN or infinite values")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Segment:
    """One rigid body segment.

    Attributes
    ----------
    name : str
    parent : int
        Index of the parent segment, -1 for the root (trunk).
    offset : (3,) array
        Joint position (this segment's origin) in the parent's frame, metres.
    rest : (3, 3) array
        Rotation parent frame -> this frame at rest (columns: this segment's axes in the
        parent frame).
    shape : SuperQuadric
        Shape in this segment's frame (z from the joint, 0, to the far end, z0).
    """

    name: str
    parent: int
    offset: np.ndarray
    rest: np.ndarray
    shape: SuperQuadric

    def __post_init__(self):
        object.__setattr__(self, "name", str(self.name))
        object.__setattr__(self, "parent", int(self.parent))
        object.__setattr__(self, "offset",
                           _ro_array(self.offset, (3,), f"segment '{self.name}' offset"))
        rest = _ro_array(self.rest, (3, 3), f"segment '{self.name}' rest rotation")
        if (not np.allclose(rest @ rest.T, np.eye(3), atol=1e-6)) or np.linalg.det(rest) < 0:
            raise BodyModelError(f"segment '{self.name}': rest must be a rotation matrix "
                                 "(orthonormal, determinant +1)")
        object.__setattr__(self, "rest", rest)
        if not isinstance(self.shape, SuperQuadric):
            raise BodyModelError(f"segment '{self.name}': shape must be a SuperQuadric")

    def __eq__(self, other) -> bool:
        if not isinstance(other, Segment):
            return NotImplemented
        return (self.name == other.name and self.parent == other.parent
                and np.array_equal(self.offset, other.offset)
                and np.array_equal(self.rest, other.rest) and self.shape == other.shape)

    __hash__ = None

    def to_dict(self) -> dict:
        sh = self.shape
        return {
            "name": self.name,
            "parent": self.parent,
            "offset": [float(v) for v in self.offset],
            "rest": [[float(v) for v in row] for row in self.rest],
            "shape": {"x0": sh.x0, "y0": sh.y0, "z0": sh.z0,
                      "d": "inf" if math.isinf(sh.d) else sh.d, "s": sh.s},
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> "Segment":
        try:
            sh = data["shape"]
            d = sh["d"]
            d = math.inf if isinstance(d, str) and d.strip().lower() in ("inf", "infinity") else d
            return cls(name=data["name"], parent=data["parent"], offset=data["offset"],
                       rest=data["rest"],
                       shape=SuperQuadric(sh["x0"], sh["y0"], sh["z0"], d, sh["s"]))
        except KeyError as exc:
            raise BodyModelError(f"body model segment is missing the key {exc}; expected "
                                 "name, parent, offset, rest, shape{x0,y0,z0,d,s}") from None
        except TypeError as exc:
            raise BodyModelError(f"body model segment is malformed: {exc}") from None


@dataclass(frozen=True, eq=False)
class Pose:
    """Pose of the 15-segment body.

    Attributes
    ----------
    root_translation : (3,) array
        World position of the trunk origin minus the trunk's offset, metres (in
        :func:`default_model` the trunk origin lies a little below the pelvis, where the
        trunk's super-quadric starts).
    rotations : (15, 3) array
        Rotation vector per segment (radians), in the segment's own frame, applied after
        its rest rotation; ``rotations[0]`` is the trunk's global rotation.
    shoulder_shift : (2, 3) array
        The shoulder girdle: how far the right (row 0) and left (row 1) shoulder joints
        have moved from their rest offsets, in the trunk's frame, metres (the clavicle
        and scapula raise and draw the shoulders forward as the arms move; a rigid trunk
        cannot).  Zero by default.
    """

    root_translation: np.ndarray
    rotations: np.ndarray
    shoulder_shift: np.ndarray = None

    def __post_init__(self):
        object.__setattr__(self, "root_translation",
                           _ro_array(self.root_translation, (3,), "pose root_translation"))
        object.__setattr__(self, "rotations",
                           _ro_array(self.rotations, (_N, 3), "pose rotations"))
        shift = np.zeros((2, 3)) if self.shoulder_shift is None else self.shoulder_shift
        object.__setattr__(self, "shoulder_shift",
                           _ro_array(shift, (2, 3), "pose shoulder_shift"))

    @classmethod
    def zero(cls, root_translation=(0.0, 0.0, 0.0)) -> "Pose":
        """The rest pose with the trunk origin at ``root_translation`` (metres)."""
        return cls(np.asarray(root_translation, dtype=np.float64), np.zeros((_N, 3)))

    def with_rotation(self, segment, rotvec) -> "Pose":
        """A copy with one segment's rotation vector (radians) replaced.

        ``segment`` is an index or a name from :data:`SEGMENTS`.
        """
        i = _SEG_INDEX[segment] if isinstance(segment, str) else int(segment)
        rot = np.array(self.rotations)
        rot[i] = np.asarray(rotvec, dtype=np.float64)
        return Pose(self.root_translation, rot, self.shoulder_shift)

    def with_translation(self, root_translation) -> "Pose":
        """A copy with the root translation (metres) replaced."""
        return Pose(root_translation, self.rotations, self.shoulder_shift)

    def with_rotations(self, rotations) -> "Pose":
        """A copy with all (15, 3) rotation vectors (radians) replaced."""
        return Pose(self.root_translation, rotations, self.shoulder_shift)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Pose):
            return NotImplemented
        return (np.array_equal(self.root_translation, other.root_translation)
                and np.array_equal(self.rotations, other.rotations)
                and np.array_equal(self.shoulder_shift, other.shoulder_shift))

    __hash__ = None

    def to_dict(self) -> dict:
        return {"root_translation": [float(v) for v in self.root_translation],
                "rotations": {name: [float(v) for v in self.rotations[i]]
                              for i, name in enumerate(SEGMENTS)},
                "shoulder_shift": [[float(v) for v in row] for row in self.shoulder_shift]}

    @classmethod
    def from_dict(cls, data: Mapping) -> "Pose":
        try:
            rots = data["rotations"]
            if isinstance(rots, Mapping):
                missing = [n for n in SEGMENTS if n not in rots]
                if missing:
                    raise BodyModelError(f"pose rotations lack segments {missing}")
                rots = [rots[n] for n in SEGMENTS]
            return cls(data["root_translation"], rots, data.get("shoulder_shift"))
        except KeyError as exc:
            raise BodyModelError(f"pose is missing the key {exc}; expected "
                                 "root_translation and rotations") from None


class BodyMesh(NamedTuple):
    """Triangle mesh of the posed body (unpacks as a tuple).

    vertices : (V, 3) world positions, metres
    faces : (F, 3) int vertex indices, counter-clockwise seen from outside
    face_segment : (F,) int segment index of each face
    vertex_local : (V, 3) vertex positions in their segment's frame, metres (texture
        coordinates that move with the body)
    vertex_segment : (V,) int segment index of each vertex
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_segment: np.ndarray
    vertex_local: np.ndarray
    vertex_segment: np.ndarray


_FORMAT = "mocap.body_model"
_VERSION = 1


@dataclass(frozen=True, eq=False)
class BodyModel:
    """The articulated body: 15 :class:`Segment` s in :data:`SEGMENTS` order.

    Attributes
    ----------
    segments : tuple of Segment
        Names and parents must be :data:`SEGMENTS` and :data:`PARENTS`.
    """

    segments: tuple
    _offsets: np.ndarray = field(init=False, repr=False)
    _rests: np.ndarray = field(init=False, repr=False)
    _boxes: np.ndarray = field(init=False, repr=False)
    _local_mesh_cache: dict = field(init=False, repr=False)

    def __post_init__(self):
        segs = tuple(self.segments)
        if len(segs) != _N:
            raise BodyModelError(f"a body model needs {_N} segments ({', '.join(SEGMENTS)}), "
                                 f"got {len(segs)}")
        for i, seg in enumerate(segs):
            if not isinstance(seg, Segment):
                raise BodyModelError(f"segment {i} is not a Segment")
            if seg.name != SEGMENTS[i] or seg.parent != PARENTS[i]:
                raise BodyModelError(
                    f"segment {i} must be '{SEGMENTS[i]}' with parent {PARENTS[i]}, got "
                    f"'{seg.name}' with parent {seg.parent}")
        object.__setattr__(self, "segments", segs)
        object.__setattr__(self, "_local_mesh_cache", {})
        offs = np.stack([s.offset for s in segs])
        rests = np.stack([s.rest for s in segs])
        # local bounding boxes: half-extents in x, y and the z range [0, z0]
        boxes = np.array([[s.shape.max_profile * s.shape.x0, s.shape.max_profile * s.shape.y0,
                           s.shape.z0] for s in segs])
        boxes[:, :2] *= 1.0 + 1e-6
        boxes[:, :2] += 1e-9
        for arr in (offs, rests, boxes):
            arr.setflags(write=False)
        object.__setattr__(self, "_offsets", offs)
        object.__setattr__(self, "_rests", rests)
        object.__setattr__(self, "_boxes", boxes)

    def __eq__(self, other) -> bool:
        if not isinstance(other, BodyModel):
            return NotImplemented
        return all(a == b for a, b in zip(self.segments, other.segments))

    __hash__ = None

    def __repr__(self) -> str:
        return f"BodyModel(stature={self.stature:.4f} m, segments={len(self.segments)})"

    # ---- parameters ------------------------------------------------------------------

    @property
    def shapes(self) -> tuple[SuperQuadric, ...]:
        return tuple(s.shape for s in self.segments)

    @property
    def shape_array(self) -> np.ndarray:
        """(15, 5) array of ``[x0, y0, z0, d, s]`` per segment."""
        return np.stack([s.shape.params for s in self.segments])

    @property
    def offset_array(self) -> np.ndarray:
        """(15, 3) joint offsets (in each parent's frame), metres."""
        return np.array(self._offsets)

    def with_shapes(self, shapes: Sequence[SuperQuadric]) -> "BodyModel":
        """A copy with the 15 super-quadrics replaced."""
        if len(shapes) != _N:
            raise BodyModelError(f"with_shapes needs {_N} shapes, got {len(shapes)}")
        return BodyModel(tuple(Segment(s.name, s.parent, s.offset, s.rest, sh)
                               for s, sh in zip(self.segments, shapes)))

    def with_shape_array(self, params) -> "BodyModel":
        """A copy with shapes from a (15, 5) ``[x0, y0, z0, d, s]`` array."""
        p = np.asarray(params, dtype=np.float64)
        if p.shape != (_N, 5):
            raise BodyModelError(f"shape parameters must have shape ({_N}, 5), got {p.shape}")
        return self.with_shapes([SuperQuadric(*row) for row in p])

    def with_offsets(self, offsets) -> "BodyModel":
        """A copy with the (15, 3) joint offsets (metres, parent frames) replaced."""
        o = np.asarray(offsets, dtype=np.float64)
        if o.shape != (_N, 3):
            raise BodyModelError(f"offsets must have shape ({_N}, 3), got {o.shape}")
        return BodyModel(tuple(Segment(s.name, s.parent, o[i], s.rest, s.shape)
                               for i, s in enumerate(self.segments)))

    @property
    def segment_lengths(self) -> dict[str, float]:
        """Super-quadric length z0 of each segment, metres."""
        return {s.name: s.shape.z0 for s in self.segments}

    @property
    def bone_lengths(self) -> dict[str, float]:
        """Joint-to-joint length of each segment that has a child (trunk: pelvis to neck
        base, neck, upper arms, forearms, thighs, shanks), metres."""
        out = {}
        for i, s in enumerate(self.segments):
            children = [j for j, p in enumerate(PARENTS) if p == i]
            if i == 0:
                children = [1]
            if len(children) == 1:
                out[s.name] = float(np.linalg.norm(self._offsets[children[0]]))
        return out

    def _rest_extents(self) -> tuple[np.ndarray, np.ndarray]:
        """World z of each segment's highest and lowest surface point at rest (root 0)."""
        return self.segment_extents(Pose.zero())

    def segment_extents(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """World z of each segment's highest and lowest surface point in ``pose``
        (metres, exact: the super-quadrics' support functions along the vertical)."""
        T = self.forward_kinematics(pose)
        up = T[:, :3, :3].transpose(0, 2, 1) @ np.array([0.0, 0.0, 1.0])   # (15, 3) local
        top = np.array([T[i, 2, 3] + s.shape.support(up[i]) for i, s in enumerate(self.segments)])
        bot = np.array([T[i, 2, 3] - s.shape.support(-up[i]) for i, s in enumerate(self.segments)])
        return top, bot

    @property
    def stature(self) -> float:
        """Standing height at rest, metres: from the sole (lowest surface point) to the
        top of the head (highest surface point)."""
        top, bot = self._rest_extents()
        return float(top.max() - bot.min())

    def standing_pose(self, xy=(0.0, 0.0), heading_rad: float = 0.0) -> Pose:
        """Rest pose standing on the ground plane z = 0 at ``xy`` (metres), turned by
        ``heading_rad`` about +Z (counter-clockwise seen from above)."""
        _, bot = self._rest_extents()
        rot = np.zeros((_N, 3))
        rot[0] = (0.0, 0.0, float(heading_rad))
        return Pose(np.array([xy[0], xy[1], -bot.min()], dtype=np.float64), rot)

    # ---- kinematics ------------------------------------------------------------------

    def forward_kinematics_batch(self, root_translation, rotations, shoulder_shift=None) -> np.ndarray:
        """World transforms of every segment for a batch of poses.

        Parameters
        ----------
        root_translation : (B, 3) array, metres
        rotations : (B, 15, 3) rotation vectors, radians
        shoulder_shift : (B, 2, 3) array, metres, optional
            :attr:`Pose.shoulder_shift` per pose (zero when not given).

        Returns
        -------
        (B, 15, 4, 4) array: segment frame -> world (rotation columns = segment axes).
        """
        tr = np.asarray(root_translation, dtype=np.float64).reshape(-1, 3)
        rv = np.asarray(rotations, dtype=np.float64).reshape(-1, _N, 3)
        B = len(rv)
        local = self._rests[None] @ rotvec_to_matrix(rv)            # (B, 15, 3, 3)
        W = np.empty((B, _N, 3, 3))
        o = np.empty((B, _N, 3))
        W[:, 0] = local[:, 0]
        o[:, 0] = tr + self._offsets[0]
        shift = None if shoulder_shift is None else \
            np.asarray(shoulder_shift, dtype=np.float64).reshape(-1, 2, 3)
        for i in range(1, _N):
            p = PARENTS[i]
            W[:, i] = W[:, p] @ local[:, i]
            o[:, i] = o[:, p] + W[:, p] @ self._offsets[i]
            if shift is not None and i in SHOULDER_SEGMENTS:   # the girdle moves the shoulder
                o[:, i] += np.einsum("bij,bj->bi", W[:, p], shift[:, SHOULDER_SEGMENTS.index(i)])
        T = np.zeros((B, _N, 4, 4))
        T[:, :, :3, :3] = W
        T[:, :, :3, 3] = o
        T[:, :, 3, 3] = 1.0
        return T

    def forward_kinematics(self, pose: Pose) -> np.ndarray:
        """(15, 4, 4) world transforms (segment frame -> world) for one pose."""
        return self.forward_kinematics_batch(pose.root_translation[None],
                                             pose.rotations[None], pose.shoulder_shift[None])[0]

    def joints_from_transforms(self, T) -> np.ndarray:
        """Joint centres (:data:`JOINTS` order) from (..., 15, 4, 4) transforms.

        Returns (..., 15, 3) world positions, metres.
        """
        T = np.asarray(T)
        o = T[..., :3, 3]
        J = np.array(o)
        J[..., 0, :] = 0.5 * (o[..., 9, :] + o[..., 12, :])
        J[..., 2, :] = o[..., 2, :] + T[..., 2, :3, 2] * (0.5 * self.segments[2].shape.z0)
        return J

    def joints(self, pose: Pose) -> np.ndarray:
        """(15, 3) world joint centres in :data:`JOINTS` order, metres."""
        return self.joints_from_transforms(self.forward_kinematics(pose))

    def joints_batch(self, root_translation, rotations, shoulder_shift=None) -> np.ndarray:
        """(B, 15, 3) joint centres for (B, 3) translations, (B, 15, 3) rotations and
        optional (B, 2, 3) shoulder shifts."""
        return self.joints_from_transforms(
            self.forward_kinematics_batch(root_translation, rotations, shoulder_shift))

    # ---- geometry --------------------------------------------------------------------

    def local_meshes(self, n_around: int = 24, n_along: int = 16):
        """Per-segment local meshes: list of (vertices (V_i, 3), faces (F_i, 3)).

        They do not depend on the pose: made once per resolution and kept (read-only
        arrays; the tracker asks for them at every render)."""
        key = (int(n_around), int(n_along))
        parts = self._local_mesh_cache.get(key)
        if parts is None:
            parts = [s.shape.mesh(n_around, n_along) for s in self.segments]
            for V, F in parts:
                V.setflags(write=False)
                F.setflags(write=False)
            self._local_mesh_cache[key] = parts
        return list(parts)

    def mesh(self, pose: Pose, n_around: int = 24, n_along: int = 16) -> BodyMesh:
        """World triangle mesh of the posed body; see :class:`BodyMesh`."""
        T = self.forward_kinematics(pose)
        parts = self.local_meshes(n_around, n_along)
        nv = np.array([len(v) for v, _ in parts])
        nf = np.array([len(f) for _, f in parts])
        vstart = np.concatenate([[0], np.cumsum(nv)[:-1]])
        local = np.concatenate([v for v, _ in parts])
        vseg = np.repeat(np.arange(_N), nv)
        faces = np.concatenate([f + vstart[i] for i, (_, f) in enumerate(parts)])
        fseg = np.repeat(np.arange(_N), nf)
        R = T[vseg, :3, :3]
        world = np.einsum("vij,vj->vi", R, local) + T[vseg, :3, 3]
        return BodyMesh(world, faces, fseg, local, vseg)

    def _world_boxes(self, T: np.ndarray, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned bounds (lo, hi), each (15, 3), of every segment's local
        bounding box, widened by ``margin`` metres."""
        b = self._boxes
        sx = np.array([-1.0, 1.0])
        corners = np.stack(np.meshgrid(sx, sx, [0.0, 1.0], indexing="ij"), -1).reshape(-1, 3)
        loc = corners[None] * b[:, None, :]                               # (15, 8, 3)
        world = np.einsum("sij,skj->ski", T[:, :3, :3], loc) + T[:, None, :3, 3]
        return world.min(axis=1) - margin, world.max(axis=1) + margin

    @staticmethod
    def _local64(T: np.ndarray, i: int, pts: np.ndarray) -> np.ndarray:
        """(M, 3) world points -> segment i's frame, float64."""
        return (pts - T[i, :3, 3]) @ T[i, :3, :3]

    def inside(self, pose: Pose, points) -> np.ndarray:
        """Segment containing each point, or -1 outside the body.

        Where segments overlap (at joints) the point goes to the segment whose implicit
        function (:meth:`SuperQuadric.implicit`) is most negative, i.e. that it is deepest
        inside in normalised terms.  Points are culled against each segment's world
        bounding box first; only the survivors are transformed and tested.

        Parameters
        ----------
        pose : Pose
        points : (N, 3) world points, metres

        Returns
        -------
        (N,) int array
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        T = self.forward_kinematics(pose)
        lo, hi = self._world_boxes(T, 1e-9)
        cols = [np.ascontiguousarray(pts[:, k]) for k in range(3)]
        best = np.zeros(len(pts))
        seg = np.full(len(pts), -1, dtype=np.int64)
        for i, s in enumerate(self.segments):
            m = (cols[0] >= lo[i, 0]) & (cols[0] <= hi[i, 0])
            m &= (cols[1] >= lo[i, 1]) & (cols[1] <= hi[i, 1])
            m &= (cols[2] >= lo[i, 2]) & (cols[2] <= hi[i, 2])
            idx = np.flatnonzero(m)
            if idx.size == 0:
                continue
            f = s.shape.implicit(self._local64(T, i, pts[idx]))
            better = f < best[idx]
            best[idx[better]] = f[better]
            seg[idx[better]] = i
        return seg

    def surface_distance(self, pose: Pose, points) -> np.ndarray:
        """Approximate signed distance to the body surface (union of segments), metres.

        The minimum over segments of :meth:`SuperQuadric.distance` (exact for the union
        outside; inside it is minus the depth below the nearest segment's surface, which
        under-estimates the depth where segments overlap).  Each point is first measured
        against the segment whose world bounding box is nearest; other segments are only
        evaluated where their box is nearer than that first estimate (the box distance is
        a lower bound, so the pruning changes nothing for points outside).

        Parameters
        ----------
        pose : Pose
        points : (N, 3) world points, metres

        Returns
        -------
        (N,) array, negative inside.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        T = self.forward_kinematics(pose)
        n = len(pts)
        lo, hi = self._world_boxes(T, 1e-9)
        cols = [np.ascontiguousarray(pts[:, k]) for k in range(3)]
        lb = np.zeros((_N, n))                     # distance to each world box: a lower bound
        for i in range(_N):
            acc = np.zeros(n)
            for k in range(3):
                e = np.maximum(np.maximum(lo[i, k] - cols[k], cols[k] - hi[i, k]), 0.0)
                acc += e * e
            lb[i] = np.sqrt(acc)
        first = np.argmin(lb, axis=0)
        best = np.full(n, np.inf)
        for i, s in enumerate(self.segments):
            idx = np.flatnonzero(first == i)
            if idx.size:
                best[idx] = s.shape.distance(self._local64(T, i, pts[idx]))
        bound = np.maximum(best, 0.0)
        for i, s in enumerate(self.segments):
            idx = np.flatnonzero((lb[i] <= bound) & (first != i))
            if idx.size:
                best[idx] = np.minimum(best[idx], s.shape.distance(self._local64(T, i, pts[idx])))
        return best

    # ---- serialisation ---------------------------------------------------------------

    def to_dict(self) -> dict:
        return {"format": _FORMAT, "version": _VERSION,
                "segments": [s.to_dict() for s in self.segments]}

    @classmethod
    def from_dict(cls, data: Mapping) -> "BodyModel":
        if not isinstance(data, Mapping) or "segments" not in data:
            raise BodyModelError("a body model dictionary needs a 'segments' list")
        if data.get("format", _FORMAT) != _FORMAT:
            raise BodyModelError(f"not a body model: format is {data.get('format')!r}, "
                                 f"expected {_FORMAT!r}")
        return cls(tuple(Segment.from_dict(s) for s in data["segments"]))

    def save_json(self, path) -> None:
        """Write the model as JSON (floats round-trip exactly)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n", encoding="utf-8")

    @classmethod
    def load_json(cls, path) -> "BodyModel":
        """Read a model written by :meth:`save_json`."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise BodyModelError(f"body model file {path} does not exist") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise BodyModelError(f"body model file {path} is not valid JSON ({exc}); "
                                 "write it with BodyModel.save_json") from None
        except OSError as exc:
            raise BodyModelError(f"body model file {path} cannot be read ({exc})") from None
        try:
            return cls.from_dict(data)
        except BodyModelError as exc:
            raise BodyModelError(f"body model file {path}: {exc}") from None
        except (TypeError, ValueError, KeyError, IndexError, AttributeError, OverflowError) as exc:
            raise BodyModelError(f"body model file {path}: malformed ({type(exc).__name__}: {exc}); "
                                 "write it with BodyModel.save_json") from None
