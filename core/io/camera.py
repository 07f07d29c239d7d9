"""Pinhole cameras with OpenCV lens distortion, and rigs of them.

Conventions (OpenCV's, as in the Pose2Sim / anipose ``calibration.toml``):

* world -> camera: ``x_cam = R @ X + t``; camera axes x right, y down, z forward;
  world units are metres.
* pixel coordinates: the centre of the top-left pixel is (0, 0).
* distortion: OpenCV's ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])`` on normalised
  coordinates, or the fisheye model ``(k1, k2, k3, k4)`` when ``fisheye`` is set.

Projection is plain NumPy so that whole arrays of points go through at once; the tests
compare it with ``cv2.projectPoints`` (agreement to 1e-6 px).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Iterator, Sequence

import numpy as np

from ..errors import CalibrationError

__all__ = ["Camera", "Rig", "look_at"]


def _as_float_array(value, shape, what: str, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"camera '{name}': {what} is not numeric ({exc})") from None
    if shape is not None and arr.shape != shape:
        arr = arr.reshape(-1) if arr.size == int(np.prod(shape)) else arr
        if arr.size != int(np.prod(shape)):
            raise CalibrationError(
                f"camera '{name}': {what} must have shape {shape}, got {np.shape(value)}")
        arr = arr.reshape(shape)
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"camera '{name}': {what} contains NaN or infinite values")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Attributes
    ----------
    name : str
        Camera name (as in the calibration file; also names its video / image folder).
    size : (int, int)
        Image ``(width, height)`` in pixels.
    K : (3, 3) array
        Intrinsic matrix in pixels.
    dist : (n,) array
        Distortion coefficients, n in {0, 4, 5, 8} (or 4 for fisheye).
    R : (3, 3) array
        World -> camera rotation.
    t : (3,) array
        World -> camera translation in metres.
    fisheye : bool
        Use OpenCV's fisheye model for ``dist``.
    """

    name: str
    size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))
    fisheye: bool = False

    def __post_init__(self):
        name = str(self.name)
        object.__setattr__(self, "name", name)
        try:
            w, h = (int(round(float(v))) for v in self.size)
        except (TypeError, ValueError):
            raise CalibrationError(
                f"camera '{name}': size must be [width, height], got {self.size!r}") from None
        if w <= 0 or h <= 0:
            raise CalibrationError(f"camera '{name}': image size {w}x{h} is not positive")
        object.__setattr__(self, "size", (w, h))
        K = _as_float_array(self.K, (3, 3), "intrinsic matrix K", name)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(np.linalg.det(K)) < 1e-12:
            raise CalibrationError(
                f"camera '{name}': intrinsic matrix K is singular or has a non-positive "
                f"focal length (fx={K[0, 0]}, fy={K[1, 1]})")
        if abs(K[2, 2] - 1.0) > 1e-9 or abs(K[2, 0]) > 1e-12 or abs(K[2, 1]) > 1e-12:
            raise CalibrationError(f"camera '{name}': last row of K must be [0, 0, 1], got {K[2]}")
        object.__setattr__(self, "K", K)
        dist = _as_float_array(self.dist, None, "distortion", name).reshape(-1)
        allowed = (4,) if self.fisheye else (0, 4, 5, 8)
        if dist.size not in allowed:
            raise CalibrationError(
                f"camera '{name}': {dist.size} distortion coefficients; expected one of "
                f"{allowed} ({'fisheye k1..k4' if self.fisheye else 'OpenCV k1 k2 p1 p2 [k3 [k4 k5 k6]]'})")
        dist.setflags(write=False)
        object.__setattr__(self, "dist", dist)
        R = _as_float_array(self.R, None, "rotation", name)
        if R.shape == (3,):  # Rodrigues vector
            R = rodrigues_to_matrix(R)
        R = _as_float_array(R, (3, 3), "rotation R", name)
        if (np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or abs(np.linalg.det(R) - 1.0) > 1e-6):
            raise CalibrationError(
                f"camera '{name}': rotation R is not a proper rotation matrix "
                f"(R R^T differs from I by {np.abs(R @ R.T - np.eye(3)).max():.2g}, det {np.linalg.det(R):.6g})")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", _as_float_array(self.t, (3,), "translation t", name))

    # ------------------------------------------------------------------ geometry
    @property
    def width(self) -> int:
        return self.size[0]

    @property
    def height(self) -> int:
        return self.size[1]

    @property
    def center(self) -> np.ndarray:
        """Optical centre in world metres, ``-R^T t``."""
        return -self.R.T @ self.t

    @property
    def axis(self) -> np.ndarray:
        """Unit viewing direction (camera +z) in world coordinates."""
        return self.R[2].copy()

    @property
    def has_distortion(self) -> bool:
        return self.dist.size > 0 and bool(np.any(self.dist != 0))

    def world_to_camera(self, points_n3) -> np.ndarray:
        """World points (N, 3) -> camera-frame points (N, 3), metres."""
        P = np.asarray(points_n3, dtype=np.float64)
        return P @ self.R.T + self.t

    def depth(self, points_n3) -> np.ndarray:
        """Camera-frame z (metres along the optical axis) of world points (N,)."""
        P = np.asarray(points_n3, dtype=np.float64)
        return P @ self.R[2] + self.t[2]

    def distort(self, xy_n2) -> np.ndarray:
        """Normalised undistorted image coordinates -> distorted ones (N, 2)."""
        xy = np.asarray(xy_n2, dtype=np.float64)
        if not self.has_distortion:
            return xy.copy()
        x, y = xy[..., 0], xy[..., 1]
        d = self.dist
        if self.fisheye:
            r = np.hypot(x, y)
            th = np.arctan(r)
            th2 = th * th
            thd = th * (1 + th2 * (d[0] + th2 * (d[1] + th2 * (d[2] + th2 * d[3]))))
            scale = np.where(r > 1e-12, thd / np.maximum(r, 1e-300), 1.0)
            return np.stack([x * scale, y * scale], axis=-1)
        k = np.zeros(8)
        k[: d.size] = d
        k1, k2, p1, p2, k3, k4, k5, k6 = k
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def project(self, points_n3) -> np.ndarray:
        """World points (N, 3) metres -> pixel coordinates (N, 2) with distortion.

        Points behind the camera still get coordinates (as cv2.projectPoints does); use
        :meth:`depth` to tell which are in front.
        """
        Pc = self.world_to_camera(points_n3)
        z = Pc[..., 2]
        zs = np.where(np.abs(z) < 1e-12, 1e-12, z)
        xy = Pc[..., :2] / zs[..., None]
        xy = self.distort(xy)
        K = self.K
        u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
        v = K[1, 1] * xy[..., 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def undistort_pixels(self, uv_n2) -> np.ndarray:
        """Pixel coordinates (N, 2) -> normalised undistorted coordinates (N, 2)."""
        import cv2

        uv = np.asarray(uv_n2, dtype=np.float64).reshape(-1, 1, 2)
        if self.fisheye:
            xy = cv2.fisheye.undistortPoints(uv, self.K, self.dist)
        elif self.has_distortion:
            xy = cv2.undistortPointsIter(
                uv, self.K, self.dist, None, None,
                (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
        else:
            Kinv = np.linalg.inv(self.K)
            h = np.concatenate([uv.reshape(-1, 2), np.ones((uv.shape[0], 1))], axis=1) @ Kinv.T
            return h[:, :2] / h[:, 2:3]
        return xy.reshape(-1, 2)

    def rays(self, uv_n2) -> tuple[np.ndarray, np.ndarray]:
        """Back-project pixels: (origin (3,), unit directions (N, 3)) in world frame."""
        xy = self.undistort_pixels(uv_n2)
        d_cam = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
        d = d_cam @ self.R  # R^T applied to each row
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return self.center, d

    def in_image(self, uv_n2, margin: float = 0.0) -> np.ndarray:
        """Boolean mask of pixel coordinates inside the image (pixel centres convention)."""
        uv = np.asarray(uv_n2)
        w, h = self.size
        return ((uv[..., 0] >= -0.5 + margin) & (uv[..., 0] < w - 0.5 - margin)
                & (uv[..., 1] >= -0.5 + margin) & (uv[..., 1] < h - 0.5 - margin))

    def with_size(self, size) -> "Camera":
        """The same camera with another image size (e.g. decoder cropping); K unchanged."""
        return replace(self, size=tuple(size))

    def scaled(self, factor: float) -> "Camera":
        """The camera for images resized by ``factor`` (pixel centres kept consistent)."""
        K = self.K.copy()
        K[0, 0] *= factor
        K[1, 1] *= factor
        K[0, 1] *= factor
        K[0, 2] = (K[0, 2] + 0.5) * factor - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * factor - 0.5
        w, h = self.size
        return replace(self, K=K, size=(int(round(w * factor)), int(round(h * factor))))

    @property
    def rvec(self) -> np.ndarray:
        """Rotation as a Rodrigues vector (3,)."""
        return matrix_to_rodrigues(self.R)

    def __repr__(self) -> str:
        c = self.center
        return (f"Camera({self.name!r}, {self.size[0]}x{self.size[1]}, f=({self.K[0, 0]:.1f}, "
                f"{self.K[1, 1]:.1f}), centre=({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m)")


@dataclass(frozen=True, eq=False)
class Rig:
    """An ordered set of cameras with unique names."""

    cameras: tuple[Camera, ...]

    def __post_init__(self):
        cams = tuple(self.cameras)
        if not cams:
            raise CalibrationError("a rig needs at least one camera; the calibration lists none")
        names = [c.name for c in cams]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise CalibrationError(f"camera names must be unique; repeated: {', '.join(dup)}")
        object.__setattr__(self, "cameras", cams)

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __getitem__(self, key) -> Camera:
        if isinstance(key, str):
            for c in self.cameras:
                if c.name == key:
                    return c
            raise KeyError(f"no camera named {key!r}; the rig has {', '.join(self.names)}")
        return self.cameras[key]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @property
    def centers(self) -> np.ndarray:
        """(C, 3) optical centres in world metres."""
        return np.array([c.center for c in self.cameras])

    def replace_cameras(self, cameras: Sequence[Camera]) -> "Rig":
        return Rig(tuple(cameras))

    def __repr__(self) -> str:
        return f"Rig({len(self)} cameras: {', '.join(self.names)})"


# ---------------------------------------------------------------------- rotations
def rodrigues_to_matrix(rvec) -> np.ndarray:
    """Rodrigues (axis * angle, radians) vector (3,) -> rotation matrix (3, 3)."""
    r = np.asarray(rvec, dtype=np.float64).reshape(3)
    th = np.linalg.norm(r)
    if th < 1e-15:
        return np.eye(3)
    k = r / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * (Kx @ Kx)


def matrix_to_rodrigues(R) -> np.ndarray:
    """Rotation matrix (3, 3) -> Rodrigues vector (3,), angle in [0, pi]."""
    import cv2

    rvec, _ = cv2.Rodrigues(np.asarray(R, dtype=np.float64))
    return rvec.reshape(3)


def look_at(name: str, eye, target, size=(648, 484), fov_x_deg: float = 60.0,
            up=(0.0, 0.0, 1.0), dist=()) -> Camera:
    """A camera at ``eye`` (metres) looking at ``target``, world ``up`` = +Z by default.

    ``fov_x_deg`` is the horizontal field of view; the principal point is the image
    centre ((W-1)/2, (H-1)/2) in the pixel-centre convention.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    w, h = size
    f = (w / 2.0) / np.tan(np.radians(fov_x_deg) / 2.0)
    K = np.array([[f, 0, (w - 1) / 2.0], [0, f, (h - 1) / 2.0], [0, 0, 1.0]])
    return Camera(name=name, size=(w, h), K=K, dist=np.asarray(dist, dtype=float), R=R, t=-R @ eye)
