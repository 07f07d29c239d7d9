import cv2
import numpy as np
import pytest

from mocap.core.io.camera import Camera, Rig, look_at, matrix_to_rodrigues, rodrigues_to_matrix
from mocap.core.errors import CalibrationError


def _rig(rng, n=8):
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = [4 * np.cos(a), 4 * np.sin(a), 1.5 + 0.3 * rng.standard_normal()]
        dist = rng.normal(0, [0.1, 0.03, 0.002, 0.002, 0.01])
        cams.append(look_at(f"cam{i}", eye, [0, 0, 1.0], dist=dist))
    return Rig(tuple(cams))


@pytest.mark.parametrize("ncoef", [0, 4, 5, 8])
def test_projection_matches_opencv(ncoef):
    rng = np.random.default_rng(1)
    for cam in _rig(rng, 4):
        dist = rng.normal(0, 0.05, ncoef) if ncoef else np.zeros(0)
        c = Camera(cam.name, cam.size, cam.K, dist, cam.R, cam.t)
        P = rng.uniform([-1, -1, 0], [1, 1, 2], (2000, 3))
        ours = c.project(P)
        ref, _ = cv2.projectPoints(P, c.rvec, c.t, c.K, c.dist if ncoef else None)
        assert np.abs(ours - ref.reshape(-1, 2)).max() < 1e-6


def test_skew_enters_the_projection():
    # cv2.projectPoints ignores K[0, 1]; we honour it: u = fx x + skew y + cx
    K = np.array([[500.0, 2.0, 320], [0, 480, 240], [0, 0, 1]])
    c = Camera("s", (640, 480), K)
    uv = c.project(np.array([[0.2, -0.1, 2.0]]))[0]
    assert np.allclose(uv, [500 * 0.1 + 2.0 * -0.05 + 320, 480 * -0.05 + 240])


def test_fisheye_projection_matches_opencv():
    rng = np.random.default_rng(2)
    cam = look_at("f", [3, 0, 1], [0, 0, 1], fov_x_deg=100)
    c = Camera("f", cam.size, cam.K, [0.05, -0.01, 0.002, -0.0005], cam.R, cam.t, fisheye=True)
    P = rng.uniform([-1, -1, 0], [1, 1, 2], (500, 3))
    ref, _ = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), c.rvec, c.t, c.K, c.dist)
    assert np.abs(c.project(P) - ref.reshape(-1, 2)).max() < 1e-6


def test_centre_axis_and_rays_round_trip():
    rng = np.random.default_rng(3)
    for cam in _rig(rng):
        assert np.allclose(cam.R @ cam.center + cam.t, 0, atol=1e-12)
        # the rig looks at the target (0, 0, 1): it projects near the principal point
        uv = cam.project(np.array([[0, 0, 1.0]]))[0]
        assert np.allclose(uv, cam.K[:2, 2], atol=1e-6)
        P = rng.uniform([-0.5, -0.5, 0.2], [0.5, 0.5, 1.8], (200, 3))
        o, d = cam.rays(cam.project(P))
        v = P - o
        # every back-projected ray passes through its 3-D point
        perp = np.linalg.norm(np.cross(d, v), axis=1)
        assert perp.max() < 1e-7
        assert np.all(cam.depth(P) > 0)


def test_scaled_camera_keeps_pixel_centre_convention():
    cam = look_at("a", [3, 1, 1.5], [0, 0, 1], size=(640, 480))
    P = np.array([[0.1, 0.2, 1.1], [-0.3, 0.1, 0.7]])
    half = cam.scaled(0.5)
    assert half.size == (320, 240)
    assert np.allclose(half.project(P), (cam.project(P) + 0.5) * 0.5 - 0.5)


def test_rodrigues_round_trip():
    rng = np.random.default_rng(4)
    for _ in range(20):
        r = rng.normal(size=3)
        r *= rng.uniform(0, np.pi) / np.linalg.norm(r)
        R = rodrigues_to_matrix(r)
        assert np.allclose(R, cv2.Rodrigues(r)[0], atol=1e-12)
        assert np.allclose(matrix_to_rodrigues(R), r, atol=1e-9)


@pytest.mark.parametrize("kwargs,needle", [
    (dict(K=np.diag([0.0, 500, 1])), "singular"),
    (dict(K=np.array([[500, 0, 320], [0, np.nan, 240], [0, 0, 1]])), "NaN"),
    (dict(R=np.diag([1.0, 1.0, 2.0])), "rotation"),
    (dict(R=np.diag([1.0, 1.0, -1.0])), "rotation"),
    (dict(t=[0, 0]), "translation"),
    (dict(dist=[0.1, 0.2, 0.3]), "distortion"),
    (dict(size=(0, 480)), "size"),
])
def test_bad_camera_values_rejected(kwargs, needle):
    base = dict(name="camX", size=(640, 480), K=np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]),
                dist=np.zeros(4), R=np.eye(3), t=np.zeros(3))
    base.update(kwargs)
    with pytest.raises(CalibrationError) as e:
        Camera(**base)
    assert "camX" in str(e.value) and needle in str(e.value)


def test_rig_lookup_and_duplicates():
    rng = np.random.default_rng(5)
    rig = _rig(rng, 3)
    assert rig["cam1"] is rig[1] and len(rig) == 3 and rig.centers.shape == (3, 3)
    with pytest.raises(KeyError, match="cam0, cam1, cam2"):
        rig["nope"]
    with pytest.raises(CalibrationError, match="cam0"):
        Rig((rig[0], rig[0]))
    with pytest.raises(CalibrationError):
        Rig(())
