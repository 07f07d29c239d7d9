"""OpenCV <-> Blender conventions, all in one place (pure NumPy, never imports bpy).

The add-on (``addon/``) only sets Blender properties from the numbers computed here, so
every convention below is tested numerically without Blender
(``tests/core/test_blender_convert.py``) and once more against Blender itself
(``tests/addon/``).

Cameras
-------
OpenCV: ``x_cam = R X + t``, camera axes x right, y down, z forward; pixel centres at
integer coordinates, the centre of the top-left pixel is (0, 0), so the image centre is
``((W - 1) / 2, (H - 1) / 2)``.  Blender: the camera looks down its local -Z with +Y up;
``world_to_camera_view`` returns normalised view coordinates with (0, 0) at the
bottom-left *corner* of the frame and (1, 1) at the top-right corner.

Blender's view plane (``BKE_camera_params_compute_viewplane``) for a perspective camera
with resolution (W, H) at 100 %, pixel aspect (ax, ay), ``ycor = ay / ax``:

* sensor fit: AUTO becomes HORIZONTAL when ``W ax >= H ay``, else VERTICAL; the sensor
  size used is ``sensor_height`` only for an explicit VERTICAL fit (AUTO always uses
  ``sensor_width``, whichever dimension it fits);
* ``viewfac = W`` (horizontal fit) or ``ycor H`` (vertical fit);
* ``fx = lens viewfac / sensor``; ``fy = fx / ycor``;
* ``cx = (W - 1) / 2 - shift_x viewfac``; ``cy = (H - 1) / 2 + shift_y viewfac / ycor``.

:func:`camera_to_blender` inverts this with ``sensor_fit = 'HORIZONTAL'`` (the fit that
does not depend on the image orientation): ``lens = fx sensor_width / W``,
``shift_x = ((W - 1) / 2 - cx) / W``, ``shift_y = (cy - (H - 1) / 2) ycor / W`` and
pixel aspect ``(1, fx / fy)`` when ``fx >= fy``, else ``(fy / fx, 1)`` (Blender's pixel
aspect values must be >= 1).  Skew (``K[0, 1]``) and lens distortion have no Blender
equivalent; they are reported, not converted.

Extrinsics: ``C = -R^T t``, ``R_blender = R^T diag(1, -1, -1)``,
``matrix_world = [[R_blender, C], [0, 0, 0, 1]]``.

Bones
-----
A body segment's frame (``core.model.body_model``) has its z axis along the segment; a Blender
bone's y axis runs from head to tail.  We map bone (X, Y, Z) = segment (x, z, -y)
(:data:`BONE_FROM_SEGMENT`), so a bone's rest matrix in armature space is
``T_segment @ BONE_FROM_SEGMENT`` and flexion about the segment's x is flexion about the
bone's X.  With the armature object at the world origin, a pose bone's quaternion is the
segment's rotation vector written in bone axes, ``q = quat(B^T expm(r) B)`` with
``B = BONE_FROM_SEGMENT`` (independent of the rest pose); the root bone's location is
``B^T rest_trunk^T (root_translation - rest_root_translation)`` in its rest frame.
Bone roll follows Blender's ``vec_roll_to_mat3_normalized`` / ``mat3_vec_to_roll``
exactly (:func:`vec_roll_to_matrix`, :func:`matrix_to_vec_roll`).

Quaternions are ``(w, x, y, z)`` (Blender's order).  Keyed quaternions are made
hemisphere-continuous (``dot(q_t, q_{t-1}) >= 0``) before they are written, so that
interpolation between keys never takes the long way round.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from ..io.camera import Camera
from ..errors import MocapError
from ..model.body_model import SHOULDER_SEGMENTS

__all__ = [
    "BLENDER_SENSOR_WIDTH_MM",
    "BONE_FROM_SEGMENT",
    "BONE_NAMES",
    "BlenderCamera",
    "BoneRest",
    "PoseChannels",
    "SEGMENT_OF_BONE",
    "blender_to_intrinsics",
    "blender_view",
    "bone_name",
    "bone_rest",
    "bvh_z_up_to_y_up",
    "camera_from_blender",
    "camera_to_blender",
    "fps_to_blender",
    "make_continuous",
    "matrix_to_vec_roll",
    "matrix_world_from_opencv",
    "matrix_world_to_opencv",
    "matrices_to_quaternions",
    "pixels_to_view",
    "pose_channels",
    "quaternions_to_matrices",
    "rotvecs_to_quaternions",
    "vec_roll_to_matrix",
    "view_to_pixels",
]

BLENDER_SENSOR_WIDTH_MM = 36.0
"""Sensor width given to imported cameras (Blender's default; only ``lens / sensor``
matters for the projection)."""

_FLIP_YZ = np.diag([1.0, -1.0, -1.0])


class BlenderConvertError(MocapError):
    """A value cannot be represented in Blender (e.g. a malformed BVH file)."""


# --------------------------------------------------------------------------------------
# Cameras
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BlenderCamera:
    """Blender camera settings equivalent to one OpenCV :class:`~.camera.Camera`.

    Attributes
    ----------
    name : str
    lens_mm, sensor_width_mm, sensor_height_mm : float
        Focal length and sensor size, millimetres (``sensor_height_mm`` is only for
        display: the fit is horizontal).
    sensor_fit : str
        Always ``'HORIZONTAL'``.
    shift_x, shift_y : float
        Lens shift, in units of the fitted sensor dimension (Blender's convention).
    resolution : (int, int)
        Render resolution ``(W, H)`` pixels, to be used at 100 %.
    pixel_aspect : (float, float)
        ``(pixel_aspect_x, pixel_aspect_y)``, both >= 1.
    matrix_world : (4, 4) array
        Camera object -> world (Blender camera axes: -Z forward, +Y up), metres.
    skew : float
        ``K[0, 1]`` in pixels, which Blender cannot represent (0 for most cameras).
    distortion : (n,) array
        The OpenCV distortion coefficients, which Blender cameras do not apply.
    """

    name: str
    lens_mm: float
    sensor_width_mm: float
    sensor_height_mm: float
    sensor_fit: str
    shift_x: float
    shift_y: float
    resolution: tuple[int, int]
    pixel_aspect: tuple[float, float]
    matrix_world: np.ndarray
    skew: float = 0.0
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def skew_error_px(self) -> float:
        """Largest pixel error from ignoring the skew: ``|skew| * max |y_normalised|``."""
        w, h = self.resolution
        fy = self.fy
        return abs(self.skew) * (h / 2.0) / fy if fy > 0 else 0.0

    @property
    def fx(self) -> float:
        return self.lens_mm * self.resolution[0] / self.sensor_width_mm

    @property
    def fy(self) -> float:
        ax, ay = self.pixel_aspect
        return self.fx * ax / ay


def matrix_world_from_opencv(R, t) -> np.ndarray:
    """OpenCV extrinsics (world -> camera ``R`` (3, 3), ``t`` (3,) metres) -> Blender
    camera ``matrix_world`` (4, 4)."""
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    M = np.eye(4)
    M[:3, :3] = R.T @ _FLIP_YZ
    M[:3, 3] = -R.T @ t
    return M


def matrix_world_to_opencv(matrix_world) -> tuple[np.ndarray, np.ndarray]:
    """Blender camera ``matrix_world`` (4, 4) -> OpenCV ``(R, t)``.

    Object scale is removed (each rotation column normalised); the remaining rotation
    is orthonormalised with an SVD.
    """
    M = np.asarray(matrix_world, dtype=np.float64).reshape(4, 4)
    A = M[:3, :3] / np.linalg.norm(M[:3, :3], axis=0, keepdims=True)
    u, _, vt = np.linalg.svd(A)
    Rb = u @ vt
    R = (Rb @ _FLIP_YZ).T
    return R, -R @ M[:3, 3]


def camera_to_blender(camera: Camera, sensor_width_mm: float = BLENDER_SENSOR_WIDTH_MM) -> BlenderCamera:
    """Blender camera settings that reproduce ``camera``'s pinhole projection exactly.

    Parameters
    ----------
    camera : Camera
    sensor_width_mm : float
        Sensor width to use (the ratio ``lens / sensor`` is what matters).

    Returns
    -------
    BlenderCamera
    """
    K = camera.K
    W, H = camera.size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if fx >= fy:
        aspect = (1.0, float(fx / fy))
    else:
        aspect = (float(fy / fx), 1.0)
    ycor = aspect[1] / aspect[0]
    sw = float(sensor_width_mm)
    return BlenderCamera(
        name=camera.name,
        lens_mm=float(fx * sw / W),
        sensor_width_mm=sw,
        sensor_height_mm=float(sw * H / W),
        sensor_fit="HORIZONTAL",
        shift_x=float(((W - 1) / 2.0 - cx) / W),
        shift_y=float((cy - (H - 1) / 2.0) * ycor / W),
        resolution=(int(W), int(H)),
        pixel_aspect=aspect,
        matrix_world=matrix_world_from_opencv(camera.R, camera.t),
        skew=float(K[0, 1]),
        distortion=np.array(camera.dist),
    )


def blender_to_intrinsics(lens_mm: float, sensor_width_mm: float, sensor_height_mm: float,
                          sensor_fit: str, shift_x: float, shift_y: float, resolution,
                          pixel_aspect=(1.0, 1.0)) -> np.ndarray:
    """Intrinsic matrix K (3, 3), pixels, of a Blender perspective camera.

    Follows Blender's view-plane computation (module docstring) for every sensor fit
    (``'AUTO'``, ``'HORIZONTAL'``, ``'VERTICAL'``); resolution at 100 %.
    """
    W, H = (float(v) for v in resolution)
    ax, ay = (float(v) for v in pixel_aspect)
    ycor = ay / ax
    fit = sensor_fit.upper()
    if fit not in ("AUTO", "HORIZONTAL", "VERTICAL"):
        raise ValueError(f"sensor_fit must be AUTO, HORIZONTAL or VERTICAL, got {sensor_fit!r}")
    sensor = sensor_height_mm if fit == "VERTICAL" else sensor_width_mm
    if fit == "AUTO":
        fit = "HORIZONTAL" if W * ax >= H * ay else "VERTICAL"
    viewfac = W if fit == "HORIZONTAL" else ycor * H
    fx = lens_mm * viewfac / sensor
    fy = fx / ycor
    cx = (W - 1) / 2.0 - shift_x * viewfac
    cy = (H - 1) / 2.0 + shift_y * viewfac / ycor
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def camera_from_blender(bc: BlenderCamera) -> Camera:
    """The pinhole :class:`Camera` (no distortion, no skew) a :class:`BlenderCamera` shows."""
    K = blender_to_intrinsics(bc.lens_mm, bc.sensor_width_mm, bc.sensor_height_mm, bc.sensor_fit,
                              bc.shift_x, bc.shift_y, bc.resolution, bc.pixel_aspect)
    R, t = matrix_world_to_opencv(bc.matrix_world)
    return Camera(bc.name, bc.resolution, K, np.zeros(0), R, t)


def view_to_pixels(view_n2, size) -> np.ndarray:
    """Blender normalised view coordinates (N, 2) -> OpenCV pixels (N, 2).

    ``u = x W - 0.5``, ``v = (1 - y) H - 0.5`` (view (0, 0) is the bottom-left frame
    corner; pixel (0, 0) the centre of the top-left pixel).
    """
    xy = np.asarray(view_n2, dtype=np.float64)
    W, H = size
    return np.stack([xy[..., 0] * W - 0.5, (1.0 - xy[..., 1]) * H - 0.5], axis=-1)


def pixels_to_view(uv_n2, size) -> np.ndarray:
    """OpenCV pixels (N, 2) -> Blender normalised view coordinates (N, 2)."""
    uv = np.asarray(uv_n2, dtype=np.float64)
    W, H = size
    return np.stack([(uv[..., 0] + 0.5) / W, 1.0 - (uv[..., 1] + 0.5) / H], axis=-1)


def blender_view(bc: BlenderCamera, points_n3) -> np.ndarray:
    """What ``bpy_extras.object_utils.world_to_camera_view`` returns, in NumPy.

    Parameters
    ----------
    bc : BlenderCamera
    points_n3 : (N, 3) world points, metres

    Returns
    -------
    (N, 3) array: normalised view x, y and the depth in front of the camera (metres).
    """
    P = np.asarray(points_n3, dtype=np.float64).reshape(-1, 3)
    M = np.asarray(bc.matrix_world)
    local = (P - M[:3, 3]) @ M[:3, :3]          # world -> camera object frame (orthonormal)
    depth = -local[:, 2]
    K = blender_to_intrinsics(bc.lens_mm, bc.sensor_width_mm, bc.sensor_height_mm, bc.sensor_fit,
                              bc.shift_x, bc.shift_y, bc.resolution, bc.pixel_aspect)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * local[:, 0] / depth + K[0, 2]
        v = K[1, 1] * (-local[:, 1]) / depth + K[1, 2]
    xy = pixels_to_view(np.stack([u, v], axis=1), bc.resolution)
    return np.concatenate([xy, depth[:, None]], axis=1)


def fps_to_blender(fps: float) -> tuple[int, float]:
    """Frame rate -> Blender's ``(render.fps, render.fps_base)``, ``fps = fps / fps_base``.

    Integer rates give ``(fps, 1.0)``; NTSC-style rates such as 29.97 give
    ``(30, 1.001)``; any other rate ``(ceil(fps), ceil(fps) / fps)``.
    """
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise BlenderConvertError(f"frame rate must be a positive number, got {fps!r}")
    r = round(fps)
    if r >= 1 and abs(fps - r) < 1e-6:
        return int(r), 1.0
    n = math.ceil(fps)
    if abs(n / 1.001 - fps) < 1e-3 * fps / n:
        return int(n), 1.001
    return int(n), n / fps


# --------------------------------------------------------------------------------------
# Quaternions
# --------------------------------------------------------------------------------------

def rotvecs_to_quaternions(rotvec) -> np.ndarray:
    """Rotation vectors (..., 3), radians -> unit quaternions (..., 4) ``(w, x, y, z)``."""
    r = np.asarray(rotvec, dtype=np.float64)
    th = np.linalg.norm(r, axis=-1)
    half = 0.5 * th
    # sin(th/2)/th, with its series near 0
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(th > 1e-8, np.sin(half) / np.where(th > 1e-8, th, 1.0), 0.5 - th * th / 48.0)
    return np.concatenate([np.cos(half)[..., None], r * k[..., None]], axis=-1)


def matrices_to_quaternions(matrix) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) ``(w, x, y, z)``, w >= 0.

    Shepperd's method (the largest of the four candidate denominators), vectorised.
    """
    m = np.asarray(matrix, dtype=np.float64)
    shp = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    q = np.empty((len(m), 4))
    i = k == 0
    s = np.sqrt(np.maximum(1.0 + tr[i], 0.0)) * 2.0
    q[i] = np.stack([0.25 * s, (m[i, 2, 1] - m[i, 1, 2]) / s, (m[i, 0, 2] - m[i, 2, 0]) / s,
                     (m[i, 1, 0] - m[i, 0, 1]) / s], axis=1)
    i = k == 1
    s = np.sqrt(np.maximum(1.0 + m[i, 0, 0] - m[i, 1, 1] - m[i, 2, 2], 0.0)) * 2.0
    q[i] = np.stack([(m[i, 2, 1] - m[i, 1, 2]) / s, 0.25 * s, (m[i, 0, 1] + m[i, 1, 0]) / s,
                     (m[i, 0, 2] + m[i, 2, 0]) / s], axis=1)
    i = k == 2
    s = np.sqrt(np.maximum(1.0 + m[i, 1, 1] - m[i, 0, 0] - m[i, 2, 2], 0.0)) * 2.0
    q[i] = np.stack([(m[i, 0, 2] - m[i, 2, 0]) / s, (m[i, 0, 1] + m[i, 1, 0]) / s, 0.25 * s,
                     (m[i, 1, 2] + m[i, 2, 1]) / s], axis=1)
    i = k == 3
    s = np.sqrt(np.maximum(1.0 + m[i, 2, 2] - m[i, 0, 0] - m[i, 1, 1], 0.0)) * 2.0
    q[i] = np.stack([(m[i, 1, 0] - m[i, 0, 1]) / s, (m[i, 0, 2] + m[i, 2, 0]) / s,
                     (m[i, 1, 2] + m[i, 2, 1]) / s, 0.25 * s], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(shp + (4,))


def quaternions_to_matrices(quat) -> np.ndarray:
    """Quaternions (..., 4) ``(w, x, y, z)`` (normalised here) -> rotation matrices (..., 3, 3)."""
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def make_continuous(quat_f4, axis: int = 0) -> np.ndarray:
    """Flip quaternion signs along ``axis`` (frames) so that consecutive ones have a
    non-negative dot product (the same rotations, interpolated the short way).

    Parameters
    ----------
    quat_f4 : (F, ..., 4) array ``(w, x, y, z)`` with frames along ``axis``

    Returns
    -------
    New array of the same shape; the first frame keeps its sign.
    """
    q = np.moveaxis(np.array(quat_f4, dtype=np.float64), axis, 0)
    if len(q) > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.where(dots < 0, -1.0, 1.0)
        sign = np.concatenate([np.ones((1,) + flips.shape[1:]), np.cumprod(flips, axis=0)])
        q = q * sign[..., None]
    return np.moveaxis(q, 0, axis)


# --------------------------------------------------------------------------------------
# Bones
# --------------------------------------------------------------------------------------

BONE_NAMES: dict[str, str] = {
    "trunk": "spine",
    "neck": "neck",
    "head": "head",
    "r_upper_arm": "upper_arm.R",
    "r_forearm": "forearm.R",
    "r_hand": "hand.R",
    "l_upper_arm": "upper_arm.L",
    "l_forearm": "forearm.L",
    "l_hand": "hand.L",
    "r_thigh": "thigh.R",
    "r_shank": "shin.R",
    "r_foot": "foot.R",
    "l_thigh": "thigh.L",
    "l_shank": "shin.L",
    "l_foot": "foot.L",
}
"""Segment name -> Rigify-compatible bone name (``.R`` = the subject's right, -X)."""

SEGMENT_OF_BONE: dict[str, str] = {v: k for k, v in BONE_NAMES.items()}

BONE_FROM_SEGMENT = np.array([[1.0, 0.0, 0.0],
                              [0.0, 0.0, -1.0],
                              [0.0, 1.0, 0.0]])
"""Columns: the bone's X, Y, Z axes written in the segment frame (X = x, Y = z, Z = -y)."""


def bone_name(segment: str) -> str:
    """Bone name of a segment (the segment's own name when it has no Rigify equivalent)."""
    return BONE_NAMES.get(segment, segment)


def vec_roll_to_matrix(vec, roll) -> np.ndarray:
    """Blender's ``vec_roll_to_mat3``: bone direction (..., 3) and roll (...) radians ->
    bone rotation (..., 3, 3) whose Y column is the normalised direction."""
    v = np.asarray(vec, dtype=np.float64)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    roll = np.broadcast_to(np.asarray(roll, dtype=np.float64), v.shape[:-1])
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    SAFE, CRIT2 = 6.1e-3, 2.5e-4 ** 2
    theta = 1.0 + y
    theta_alt = x * x + z * z
    regular = (theta > SAFE) | (theta_alt > CRIT2)
    theta = np.where(theta <= SAFE, theta_alt * 0.5 + theta_alt * theta_alt * 0.125, theta)
    theta = np.where(regular, theta, 1.0)
    B = np.empty(v.shape[:-1] + (3, 3))
    # Blender stores matrices column-major: B[..., :, j] is column j.
    B[..., 0, 0] = 1 - x * x / theta
    B[..., 1, 0] = -x
    B[..., 2, 0] = -x * z / theta
    B[..., 0, 1] = x
    B[..., 1, 1] = y
    B[..., 2, 1] = z
    B[..., 0, 2] = -x * z / theta
    B[..., 1, 2] = -z
    B[..., 2, 2] = 1 - z * z / theta
    flip = np.diag([-1.0, -1.0, 1.0])
    B = np.where(regular[..., None, None], B, flip)
    # roll about the bone's own Y axis: B @ RotY(roll)
    c, s = np.cos(roll), np.sin(roll)
    Ry = np.zeros(v.shape[:-1] + (3, 3))
    Ry[..., 0, 0] = c
    Ry[..., 0, 2] = s
    Ry[..., 1, 1] = 1.0
    Ry[..., 2, 0] = -s
    Ry[..., 2, 2] = c
    return B @ Ry


def matrix_to_vec_roll(matrix) -> tuple[np.ndarray, np.ndarray]:
    """Blender's ``mat3_to_vec_roll``: bone rotations (..., 3, 3) -> (direction (..., 3),
    roll (...) radians), the inverse of :func:`vec_roll_to_matrix`."""
    M = np.asarray(matrix, dtype=np.float64)
    vec = M[..., :, 1]
    B0 = vec_roll_to_matrix(vec, 0.0)
    R = np.swapaxes(B0, -1, -2) @ M          # a rotation about Y by the roll
    # contiguous operands: NumPy's AVX-512 arctan2 picks its SIMD or scalar path (a last
    # bit apart) by an address-range test that strided columns can fail by chance
    return vec.copy(), np.arctan2(np.ascontiguousarray(R[..., 0, 2]), np.ascontiguousarray(R[..., 0, 0]))


@dataclass(frozen=True)
class BoneRest:
    """Rest (edit-mode) bones of an armature built from a body model.

    Attributes
    ----------
    names : tuple of str
        Bone names (:data:`BONE_NAMES`), in model segment order.
    parents : tuple of int
        Parent bone index (-1 for the root).
    heads, tails : (B, 3) arrays
        Armature-space positions, metres (armature object at the world origin).
    rolls : (B,) array
        Blender bone roll, radians.
    connected : (B,) bool array
        Whether the bone's head is its parent's tail (``use_connect``).
    matrices : (B, 4, 4) arrays
        Bone rest matrices (``bone.matrix_local``): segment frame @ BONE_FROM_SEGMENT.
    root_translation : (3,) array
        The pose root translation of the rest pose, metres.
    """

    names: tuple
    parents: tuple
    heads: np.ndarray
    tails: np.ndarray
    rolls: np.ndarray
    connected: np.ndarray
    matrices: np.ndarray
    root_translation: np.ndarray


def _on_z_axis(offset) -> bool:
    off = np.asarray(offset, dtype=np.float64)
    return bool(off[2] > 1e-6 and np.hypot(off[0], off[1]) <= 1e-9 * max(1.0, off[2]))


def bone_rest(model, rest_root_translation=(0.0, 0.0, 0.0)) -> BoneRest:
    """Rest bones of ``model`` (a :class:`~.body_model.BodyModel`) in its zero pose.

    A bone's head is its segment's joint; its tail is the joint of the one child that
    sits on the segment's +z axis (that child is then ``connected``: the trunk's tail is
    the base of the neck, an upper arm's the elbow), else the far end of the segment's
    super-quadric (``z0`` along +z: hands, feet, the head, whose joint centre is then
    the bone's midpoint).

    Parameters
    ----------
    model : BodyModel
    rest_root_translation : (3,) metres
        Root translation of the rest pose (e.g. ``model.standing_pose().root_translation``
        so that the rest mesh stands on the floor).
    """
    segs = model.segments
    n = len(segs)
    rest_root = np.asarray(rest_root_translation, dtype=np.float64).reshape(3)
    T = model.forward_kinematics_batch(rest_root[None], np.zeros((1, n, 3)))[0]
    heads = T[:, :3, 3].copy()
    tails = np.empty_like(heads)
    connected = np.zeros(n, dtype=bool)
    for i, s in enumerate(segs):
        on_axis = [j for j in range(n) if segs[j].parent == i and _on_z_axis(segs[j].offset)]
        tail_local = None
        if len(on_axis) == 1:
            tail_local = np.asarray(segs[on_axis[0]].offset, dtype=np.float64)
            connected[on_axis[0]] = True
        if tail_local is None:
            tail_local = np.array([0.0, 0.0, s.shape.z0])
        tails[i] = T[i, :3, :3] @ tail_local + heads[i]
    mats = T.copy()
    mats[:, :3, :3] = T[:, :3, :3] @ BONE_FROM_SEGMENT
    _, rolls = matrix_to_vec_roll(mats[:, :3, :3])
    return BoneRest(names=tuple(bone_name(s.name) for s in segs),
                    parents=tuple(int(s.parent) for s in segs),
                    heads=heads, tails=tails, rolls=rolls, connected=connected, matrices=mats,
                    root_translation=rest_root)


@dataclass(frozen=True)
class PoseChannels:
    """Per-frame pose-bone channels to key.

    Attributes
    ----------
    location : (F, 3) array
        Root bone ``location`` (in its rest frame), metres.
    quaternion : (F, B, 4) array
        ``rotation_quaternion`` ``(w, x, y, z)`` of every bone, hemisphere-continuous
        along the frames.
    bone_location : (F, B, 3) array
        ``location`` of every bone in its rest frame, metres: the root's is
        ``location``, the upper arms' carry the shoulder girdle's shift
        (:attr:`~.body_model.Pose.shoulder_shift`), every other bone's is zero.
    """

    location: np.ndarray
    quaternion: np.ndarray
    bone_location: np.ndarray = None


def pose_channels(model, root_translation_f3, rotations_fb3,
                  rest_root_translation=(0.0, 0.0, 0.0), shoulder_shift_f23=None) -> PoseChannels:
    """Pose-bone channels that reproduce the model's poses on its :func:`bone_rest` armature.

    Parameters
    ----------
    model : BodyModel
    root_translation_f3 : (F, 3) metres
    rotations_fb3 : (F, B, 3) rotation vectors, radians (``Pose.rotations`` per frame)
    rest_root_translation : (3,) metres, as given to :func:`bone_rest`
    shoulder_shift_f23 : (F, 2, 3) metres, optional
        ``Pose.shoulder_shift`` per frame (trunk frame); it becomes the upper arms'
        ``location`` (their bones are not connected to the spine, so Blender moves
        them).

    Returns
    -------
    PoseChannels
    """
    tr = np.asarray(root_translation_f3, dtype=np.float64).reshape(-1, 3)
    rv = np.asarray(rotations_fb3, dtype=np.float64)
    if rv.ndim != 3 or rv.shape[2] != 3 or rv.shape[0] != tr.shape[0]:
        raise BlenderConvertError(f"rotations must be (frames={tr.shape[0]}, bones, 3), got {rv.shape}")
    rest0 = np.asarray(model.segments[0].rest)
    loc = (tr - np.asarray(rest_root_translation, dtype=np.float64)) @ (rest0 @ BONE_FROM_SEGMENT)
    q = rotvecs_to_quaternions(rv @ BONE_FROM_SEGMENT)      # rotation vectors in bone axes
    if len(q):
        first = q[0]
        first[first[:, 0] < 0] *= -1.0                        # start in the w >= 0 hemisphere
    bone_loc = np.zeros(rv.shape[:2] + (3,))
    bone_loc[:, 0] = loc
    if shoulder_shift_f23 is not None:
        sh = np.asarray(shoulder_shift_f23, dtype=np.float64)
        if sh.shape != (tr.shape[0], 2, 3):
            raise BlenderConvertError(f"shoulder shifts must be (frames={tr.shape[0]}, 2, 3), got {sh.shape}")
        # a bone's location is in its rest frame; the shift is in the trunk's (its
        # parent segment's) frame: location = B^T W_arm_rest^T W_trunk_rest shift
        Tr = model.forward_kinematics_batch(np.asarray(rest_root_translation, dtype=np.float64).reshape(1, 3),
                                            np.zeros((1, rv.shape[1], 3)))[0]
        for k, seg in enumerate(SHOULDER_SEGMENTS):
            A = BONE_FROM_SEGMENT.T @ Tr[seg, :3, :3].T @ Tr[model.segments[seg].parent, :3, :3]
            bone_loc[:, seg] = sh[:, k] @ A.T
    return PoseChannels(location=loc, quaternion=make_continuous(q, axis=0), bone_location=bone_loc)


# --------------------------------------------------------------------------------------
# BVH axes
# --------------------------------------------------------------------------------------

# Blender (Z up, -Y forward) -> BVH (Y up, +Z forward): (x, y, z) -> (x, z, -y); a rotation
# about Blender's X, Y, Z by a becomes one about BVH's X, -Z, Y by a.
_BVH_AXIS = {"X": ("X", 1.0), "Y": ("Z", -1.0), "Z": ("Y", 1.0)}


def bvh_z_up_to_y_up(text: str) -> str:
    """Rewrite a Z-up BVH (as Blender's exporter writes it) as the usual Y-up BVH.

    Offsets and positions ``(x, y, z)`` become ``(x, z, -y)``; each rotation channel is
    relabelled (X -> X, Y -> Z with its angle negated, Z -> Y), which conjugates every
    rotation exactly, so the channel order stays valid.  Blender's BVH importer reads
    the result with its default axes (forward -Z, up Y).

    Parameters
    ----------
    text : str
        The BVH file's contents.

    Returns
    -------
    str
    """
    lines = text.splitlines()
    out: list[str] = []
    ops: list[tuple[int, float]] = []     # per motion value: (source column, sign)
    n_values = 0
    i = 0
    in_motion = False
    num = r"[-+0-9.eE]+"
    while i < len(lines):
        line = lines[i]
        s = line.strip()
        if not in_motion:
            if s.startswith("OFFSET"):
                m = re.match(rf"(\s*OFFSET\s+)({num})\s+({num})\s+({num})\s*$", line)
                if not m:
                    raise BlenderConvertError(f"BVH line {i + 1}: cannot read OFFSET: {s!r}")
                x, y, z = (float(m.group(k)) for k in (2, 3, 4))
                out.append(f"{m.group(1)}{x:.6f} {z:.6f} {-y + 0.0:.6f}")
            elif s.startswith("CHANNELS"):
                parts = s.split()
                count = int(parts[1])
                names = parts[2:2 + count]
                if len(names) != count:
                    raise BlenderConvertError(f"BVH line {i + 1}: CHANNELS lists {len(names)} "
                                              f"names, expected {count}")
                new_names = []
                base = n_values
                pos_cols = {}
                for k, nm in enumerate(names):
                    axis, kind = nm[0].upper(), nm[1:].lower()
                    if axis not in _BVH_AXIS or kind not in ("position", "rotation"):
                        raise BlenderConvertError(f"BVH line {i + 1}: unknown channel {nm!r}")
                    if kind == "position":
                        pos_cols[axis] = base + k
                for k, nm in enumerate(names):
                    axis, kind = nm[0].upper(), nm[1:].lower()
                    if kind == "rotation":
                        new_axis, sign = _BVH_AXIS[axis]
                        new_names.append(f"{new_axis}rotation")
                        ops.append((base + k, sign))
                    else:
                        # position channel k now holds the new axis `axis`:
                        # new X = old X, new Y = old Z, new Z = -old Y
                        new_names.append(f"{axis}position")
                        src = {"X": ("X", 1.0), "Y": ("Z", 1.0), "Z": ("Y", -1.0)}[axis]
                        if src[0] not in pos_cols:
                            raise BlenderConvertError(f"BVH line {i + 1}: position channels "
                                                      f"must come as a full X, Y, Z set")
                        ops.append((pos_cols[src[0]], src[1]))
                n_values += count
                indent = line[: len(line) - len(line.lstrip())]
                out.append(f"{indent}CHANNELS {count} " + " ".join(new_names))
            elif s == "MOTION":
                in_motion = True
                out.append(line)
            else:
                out.append(line)
        else:
            if s.startswith("Frames") or s.startswith("Frame Time") or not s:
                out.append(line)
            else:
                vals = s.split()
                if len(vals) != n_values:
                    raise BlenderConvertError(f"BVH line {i + 1}: {len(vals)} values, the "
                                              f"hierarchy declares {n_values} channels")
                v = np.array(vals, dtype=np.float64)
                new = np.array([sign * v[src] for src, sign in ops]) + 0.0
                out.append(" ".join(f"{x:.6f}" for x in new))
        i += 1
    return "\n".join(out) + "\n"
