"""core.io.undistort: maps, images and the pinhole camera of undistorted footage."""
import numpy as np
import pytest

from mocap.core.io.camera import Camera, Rig, look_at
from mocap.core.io.undistort import (UndistortError, Undistorter, pinhole_camera, undistort_image,
                                     undistort_maps)


def _camera(dist=(-0.25, 0.08, 0.0015, -0.001, 0.0)):
    cam = look_at("c0", eye=(3.0, -2.0, 1.5), target=(0.0, 0.0, 1.0), size=(320, 240), fov_x_deg=70)
    return Camera(cam.name, cam.size, cam.K, np.array(dist, float), cam.R, cam.t)


def _points(cam, n, seed):
    """World points whose pinhole projections spread over the whole image."""
    rng = np.random.default_rng(seed)
    pin = pinhole_camera(cam)
    w, h = cam.size
    uv0 = rng.uniform([12, 12], [w - 12, h - 12], size=(n, 2))
    o, d = pin.rays(uv0)
    P = o + d * rng.uniform(2.0, 4.0, size=(n, 1))
    uv = pin.project(P)
    ok = np.all((uv > 12) & (uv < np.array(cam.size) - 12), axis=1) & cam.in_image(cam.project(P), 12)
    return P[ok]


def test_pinhole_camera_keeps_everything_but_distortion():
    cam = _camera()
    pin = pinhole_camera(cam)
    assert not pin.has_distortion
    np.testing.assert_array_equal(pin.K, cam.K)
    np.testing.assert_array_equal(pin.R, cam.R)
    assert pin.size == cam.size and pin.name == cam.name


def test_maps_send_pinhole_pixels_to_distorted_projections():
    """For every undistorted pixel, the map names the source pixel where the distorted
    camera sees the same ray (within the fixed-point map's 1/32 pixel)."""
    import cv2

    cam = _camera()
    m1, m2 = undistort_maps(cam, cv2.CV_32FC1)
    P = _points(cam, 400, 0)
    pin = pinhole_camera(cam)
    uv_pin = pin.project(P)
    uv_dist = cam.project(P)
    # sample the float map bilinearly at the pinhole projection
    src = np.stack([cv2.remap(m, uv_pin[:, :1].astype(np.float32), uv_pin[:, 1:].astype(np.float32),
                              cv2.INTER_LINEAR)[:, 0] for m in (m1, m2)], axis=1)
    err = np.linalg.norm(src - uv_dist, axis=1)
    assert err.max() < 0.1, err.max()
    # and the distortion is not negligible here (the test would be empty otherwise)
    assert np.linalg.norm(uv_pin - uv_dist, axis=1).max() > 5.0


def test_undistorted_image_dots_land_on_pinhole_projection():
    """Gaussian dots drawn at the distorted projections are found, after undistortion, at
    the pinhole projections within 0.1 pixel."""
    cam = _camera()
    P = _points(cam, 60, 1)
    uv_d = cam.project(P)
    uv_p = pinhole_camera(cam).project(P)
    keep = np.ones(len(P), bool)  # dots far enough apart to be measured alone
    for i in range(len(P)):
        if keep[i]:
            close = np.linalg.norm(uv_p - uv_p[i], axis=1) < 14
            close[i] = False
            keep &= ~close
    uv_d, uv_p = uv_d[keep], uv_p[keep]
    w, h = cam.size
    # supersampled rendering of the dots in the distorted image, sigma 1.5 px
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.zeros((h, w))
    for u, v in uv_d:
        img += np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 1.5 ** 2))
    img16 = np.clip(img * 60000, 0, 65535).astype(np.uint16)
    und = undistort_image(cam, img16).astype(np.float64)
    errs = []
    for u, v in uv_p:
        x0, y0 = int(round(u)), int(round(v))
        win = und[y0 - 5:y0 + 6, x0 - 5:x0 + 6]
        gy, gx = np.mgrid[y0 - 5:y0 + 6, x0 - 5:x0 + 6]
        wsum = win.sum()
        errs.append(np.hypot((win * gx).sum() / wsum - u, (win * gy).sum() / wsum - v))
    assert len(errs) >= 15
    assert max(errs) < 0.1, max(errs)


def test_undistorter_caches_and_handles_masks_and_errors():
    cam = _camera()
    rig = Rig([cam])
    und = Undistorter(rig)
    img = np.full((240, 320, 3), 200, np.uint8)
    a = und("c0", img)
    b = und(0, img)
    assert len(und._maps) == 1
    np.testing.assert_array_equal(a, b)
    # the centre of a uniform image stays uniform
    assert (a[120, 160] == 200).all()
    mask = np.zeros((240, 320), bool)
    mask[100:140, 140:180] = True
    m = undistort_image(cam, mask)
    assert m.dtype == bool and 0.8 < m.sum() / mask.sum() < 1.25
    with pytest.raises(UndistortError, match="320x240"):
        undistort_image(cam, np.zeros((100, 100), np.uint8))
    plain = Camera("p", cam.size, cam.K, np.zeros(4), cam.R, cam.t)
    np.testing.assert_array_equal(undistort_image(plain, img), img)


class _FakeTake:
    """What write_undistorted_take reads from a core.io.take.Take."""

    def __init__(self, rig, n):
        self.rig, self.frame_count, self.fps = rig, n, 60.0
        self.camera_names = rig.names

    def frame(self, i):
        return [np.full((c.size[1] + 8, c.size[0] + 8, 3), 40 * (i + 1), np.uint8) for c in self.rig]


def test_write_undistorted_take_writes_an_image_sequence(tmp_path):
    import cv2

    from mocap.core.io.undistort import write_undistorted_take

    rig = Rig([_camera()])
    out = write_undistorted_take(_FakeTake(rig, 3), tmp_path / "bg", ext="png")
    files = sorted((tmp_path / "bg" / "c0").glob("*.png"))
    assert out == {"c0": tmp_path / "bg" / "c0"} and [f.name for f in files] == ["000000.png", "000001.png", "000002.png"]
    img = cv2.imread(str(files[2]))
    assert img.shape == (240, 320, 3)          # cropped to the calibration (padding dropped)
    assert (img[120, 160] == 120).all()        # frame 2's grey level at the centre
    # barrel distortion (k1 < 0): the pinhole image's corner comes from inside the frame
    assert (img[0, 0] == 120).all()
