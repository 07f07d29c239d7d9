"""core.vision.plate_residuals: the misregistration of a take's frames against its plates."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocap.core.vision.background_model import BackgroundModel
from mocap.core.vision.plate_residuals import calibrate_to_frames, misregistration_from_frames
from mocap.core.vision.silhouette_config import SilhouetteConfig


def _plate(seed=0, size=(240, 320)):
    """A textured scene: random rectangles of flat colour (sharp edges), smoothed a little."""
    rng = np.random.default_rng(seed)
    img = np.full((*size, 3), 120, np.float32)
    for _ in range(60):
        y, x = rng.integers(0, size[0] - 20), rng.integers(0, size[1] - 20)
        h, w = rng.integers(8, 60, 2)
        img[y:y + h, x:x + w] = rng.uniform(20, 230, 3)
    return cv2.GaussianBlur(img, (0, 0), 0.8)


def _shifted(img, dx, dy):
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


def _frames(plate, shift_px, noise, n=6, seed=1):
    """Frames that differ from the plate by a random sub-pixel shift of up to
    ``shift_px`` (what blur and ringing do at edges) and sensor noise."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        dx, dy = rng.uniform(-shift_px, shift_px, 2)
        f = _shifted(plate, dx, dy) * 1.03 + rng.normal(0, noise, plate.shape)   # a gain change too
        out.append(np.clip(np.rint(f), 0, 255).astype(np.uint8))
    return out


def test_clean_frames_measure_only_the_noise():
    plate = _plate()
    s0, d = misregistration_from_frames(plate, _frames(plate, 0.0, 3.0))
    assert s0 == pytest.approx(3.0, rel=0.15)
    assert d < 0.08


def test_shifted_frames_measure_a_misregistration_of_their_shift():
    """Uniform shifts within +-0.6 px in x and y: the fitted factor grows with the
    shift and lies between the shifts' spread and their largest value."""
    plate = _plate()
    _, d_small = misregistration_from_frames(plate, _frames(plate, 0.2, 2.0))
    _, d_large = misregistration_from_frames(plate, _frames(plate, 0.6, 2.0))
    assert 0.05 < d_small < d_large
    assert 0.25 < d_large < 0.85


def test_calibrate_raises_but_never_lowers_the_configured_factor():
    plate = _plate()
    u8 = np.clip(np.rint(plate), 0, 255).astype(np.uint8)
    a = BackgroundModel.from_plates(u8, camera="a", config=SilhouetteConfig())
    b = BackgroundModel.from_plates(u8, camera="b", config=SilhouetteConfig(misregistration_px=0.9))
    frames = {"a": np.stack(_frames(plate, 0.6, 2.0)), "b": np.stack(_frames(plate, 0.6, 2.0, seed=2))}
    (a2, b2), measured = calibrate_to_frames([a, b], frames)
    assert a2.config.misregistration_px == pytest.approx(min(measured["a"], 1.0), abs=1e-3)
    assert a2.config.misregistration_px > 0.25
    assert b2 is b and b2.config.misregistration_px == 0.9     # already more than measured
    # the widened model calls fewer of the shifted frames' edge pixels foreground (the
    # scene is empty: every foreground pixel is a false one)
    from mocap.core.vision.silhouettes import segment

    before = sum(np.count_nonzero(segment(a, f)) for f in frames["a"])
    after = sum(np.count_nonzero(segment(a2, f)) for f in frames["a"])
    assert before > 200 and after < 0.2 * before
