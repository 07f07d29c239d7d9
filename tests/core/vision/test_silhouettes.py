"""Background subtraction against rendered ground truth (mocap.core.vision.silhouettes).

The synthetic frames come from ``benchmarks.bench_silhouettes.synthetic_scene``: a
textured colour background with a tiled floor, a body-like figure of blobs with its own
texture (two parts coloured within 12-18 grey levels of the background behind them),
a soft shadow on the floor (a blurred, offset copy of the figure, 30-50 % darker), global
brightness changes of -7..+8 % and Gaussian sensor noise of sigma 2.5.
"""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from benchmarks.bench_silhouettes import synthetic_scene
from mocap.core.errors import ConfigError, MocapError
from mocap.core.vision.background_model import (BackgroundModel, estimate_gain, estimate_noise_sigma,
                                                illumination_field)
from mocap.core.vision.silhouette_config import SilhouetteConfig, SilhouetteError
from mocap.core.vision.silhouettes import mask_iou, segment, segment_frames


@pytest.fixture(scope="module")
def colour_scene():
    return synthetic_scene(11, n_frames=6)


@pytest.fixture(scope="module")
def grey_scene():
    return synthetic_scene(11, n_frames=6, colour=False)


def _shadow_fp(mask, shadow):
    return np.count_nonzero(mask & shadow) / np.count_nonzero(shadow)


def test_colour_plates_iou_shadows_and_gain(colour_scene):
    s = colour_scene
    assert any(abs(g - 1) >= 0.05 for g in s.gains)  # brightness-changed frames exist
    model = BackgroundModel.from_plates(s.plates, camera="cam0")
    assert not model.estimated and model.n_images == 3
    for frame, fg, shadow, gain in zip(s.frames, s.foreground, s.shadow, s.gains):
        assert shadow.sum() > 2000  # a real shadow to get wrong
        mask = segment(model, frame)
        assert mask.dtype == np.bool_ and mask.shape == fg.shape
        assert mask_iou(mask, fg) >= 0.98, f"gain {gain}"
        assert _shadow_fp(mask, shadow) < 0.02, f"gain {gain}"


def test_single_plate_estimates_noise_globally(colour_scene):
    s = colour_scene
    model = BackgroundModel.from_plates(s.plates[0], camera="cam0")
    # noise 2.5 per image; the difference to one plate has sqrt(2) of it (texture
    # inflates the estimate a little)
    assert 2.5 * np.sqrt(2) * 0.95 < np.median(model.sigma) < 2.5 * np.sqrt(2) * 1.25
    ious = [mask_iou(segment(model, f), g) for f, g in zip(s.frames, s.foreground)]
    assert min(ious) >= 0.98


def test_plates_with_different_exposures(colour_scene):
    s = colour_scene
    plates = [np.clip(np.rint(p * g), 0, 255).astype(np.uint8)
              for p, g in zip(s.plates, (1.0, 1.08, 0.94))]
    model = BackgroundModel.from_plates(np.stack(plates), camera="cam0")
    # the exposure differences are divided out, not taken for noise
    assert np.median(model.sigma) < 2.5 * np.sqrt(1 + 1 / 3) * 1.15
    ious = [mask_iou(segment(model, f), g) for f, g in zip(s.frames, s.foreground)]
    assert min(ious) >= 0.98


def test_grey_frames(grey_scene):
    # Grey images have no chromaticity: look-alike parts and shadows are told apart by
    # texture alone, so the bound is lower (0.93 per frame, 0.95 on average).
    s = grey_scene
    model = BackgroundModel.from_plates(s.plates, camera="grey")
    assert model.channels == 1
    ious = []
    for frame, fg, shadow in zip(s.frames, s.foreground, s.shadow):
        mask = segment(model, frame)
        ious.append(mask_iou(mask, fg))
        assert _shadow_fp(mask, shadow) < 0.02
    assert min(ious) >= 0.93 and np.mean(ious) >= 0.95, ious


def test_background_estimated_from_a_walk():
    s = synthetic_scene(23, n_frames=24, moving=True)
    model = BackgroundModel.from_frames(np.stack(s.frames), camera="walk")
    assert model.estimated and model.n_images == 24
    # per-frame gains were divided out: sigma is the noise's, not the exposure changes'
    assert np.median(model.sigma) < 2.5 * 1.3
    ious = [mask_iou(segment(model, f), g) for f, g in zip(s.frames[::3], s.foreground[::3])]
    assert min(ious) >= 0.95, ious
    res = segment_frames([model], [s.frames[5]])
    assert res[0].estimated and res["walk"].ok


def test_background_from_two_takes_where_the_subject_stands():
    a = synthetic_scene(31, n_frames=12, stand_at=0.3)  # same background (same seed),
    b = synthetic_scene(31, n_frames=12, stand_at=0.7)  # subject elsewhere
    one = BackgroundModel.from_frames(a.frames, camera="c")
    both = BackgroundModel.from_frames([a.frames, np.stack(b.frames)], camera="c")
    assert both.n_images == 24
    frames = [(f, g) for s in (a, b) for f, g in zip(s.frames[::3], s.foreground[::3])]
    iou_one = np.mean([mask_iou(segment(one, f), g) for f, g in frames])
    iou_both = [mask_iou(segment(both, f), g) for f, g in frames]
    assert iou_one < 0.8  # one take alone: the standing subject is in the background
    assert np.mean(iou_both) >= 0.95 and min(iou_both) >= 0.9, iou_both


def test_empty_scene_gives_an_empty_mask():
    s = synthetic_scene(5, n_frames=4, subject=False)
    model = BackgroundModel.from_plates(s.plates, camera="empty")
    for frame in s.frames:  # gains 1, 1.06, 0.93, 1
        assert np.count_nonzero(segment(model, frame)) <= 0.0005 * frame.shape[0] * frame.shape[1]
    res = segment_frames([model], [s.frames[1]])
    assert not res[0].ok and "empty" in res[0].warning and res.bad_cameras == ("empty",)


def test_wrong_size_and_empty_plates_are_rejected(colour_scene):
    model = BackgroundModel.from_plates(colour_scene.plates, camera="cam3")
    small = np.zeros((240, 320, 3), np.uint8)
    with pytest.raises(SilhouetteError) as e:
        segment(model, small)
    msg = str(e.value)
    assert "cam3" in msg and "320x240" in msg and "648x484" in msg
    assert isinstance(e.value, MocapError)
    with pytest.raises(SilhouetteError, match="cam3.*no background plates"):
        BackgroundModel.from_plates([], camera="cam3")
    with pytest.raises(SilhouetteError, match="differ in size"):
        BackgroundModel.from_plates([np.zeros((10, 10), np.uint8), np.zeros((10, 12), np.uint8)])
    with pytest.raises(SilhouetteError, match="at least 3 frames"):
        BackgroundModel.from_frames([np.zeros((10, 10), np.uint8)] * 2, camera="x")
    with pytest.raises(SilhouetteError, match="grey but its background model is colour"):
        segment(model, np.zeros((484, 648), np.uint8))
    with pytest.raises(SilhouetteError, match="2 image"):
        segment_frames([model], [small, small])
    with pytest.raises(SilhouetteError, match="no image for camera"):
        segment_frames([model], {"other": small})


def test_grey_model_accepts_colour_frames(grey_scene, colour_scene):
    model = BackgroundModel.from_plates(grey_scene.plates, camera="g")
    mask = segment(model, colour_scene.frames[0])  # converted to grey, not rejected
    assert mask.shape == colour_scene.foreground[0].shape


def test_noise_and_gain_estimates():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:200, 0:300]
    smooth = 90 + 60 * np.sin(xx / 40.0) * np.cos(yy / 55.0)  # content the filter cancels
    img = np.clip(np.rint(smooth + rng.normal(0, 3.0, smooth.shape)), 0, 255).astype(np.uint8)
    assert estimate_noise_sigma(img)[0] == pytest.approx(3.0, rel=0.1)
    model = BackgroundModel.from_plates(img, camera="g")
    brighter = np.clip(np.rint(img * 1.07), 0, 255).astype(np.uint8)
    brighter[50:150, 100:200] = 20  # an "object" covering a sixth of the image
    assert estimate_gain(model, brighter) == pytest.approx(1.07, abs=0.01)


def test_holes_components_and_specks():
    rng = np.random.default_rng(3)
    h, w = 240, 320
    bg = np.full((h, w, 3), (120, 140, 100), np.float32)
    bg += rng.normal(0, 6, (h, w, 1)).astype(np.float32)  # some texture
    plates = [np.clip(bg + rng.normal(0, 2, bg.shape), 0, 255).astype(np.uint8)
              for _ in range(3)]
    model = BackgroundModel.from_plates(plates, camera="c")
    truth = np.zeros((h, w), bool)
    truth[40:200, 60:180] = True            # the subject: 160 x 120 = 19200 px
    truth[100:116, 110:126] = False         # a real gap of 256 px (1.3 %): stays open
    truth[60:64, 80:84] = False             # a 16 px gap: filled (tiny)
    truth[100:125, 220:250] = True          # a second body, 3.9 % of the first: kept
    speck = np.zeros((h, w), bool)
    speck[20:25, 280:285] = True            # 25 px: dropped
    frame = bg.copy()
    frame[truth | speck] = (40, 60, 200)
    frame = np.clip(frame + rng.normal(0, 2, bg.shape), 0, 255).astype(np.uint8)
    mask = segment(model, frame)
    expected = truth.copy()
    expected[60:64, 80:84] = True
    assert mask_iou(mask, expected) > 0.995
    # the closing may round the gap's corners, nothing more
    assert not mask[101:115, 111:125].any() and mask[100:116, 110:126].sum() <= 4
    assert mask[60:64, 80:84].all()
    assert mask[100:125, 220:250].all() and not mask[speck].any()
    # a frame that is all foreground is flagged
    res = segment_frames([model], [np.full_like(frame, 255)], workers=1)
    assert "covers" in res[0].warning


def test_config_validation_and_rebuilt_tables(colour_scene):
    for bad in (dict(shadow_min=1.5), dict(close_px=4), dict(window_px=4),
                dict(noise_floor=0), dict(compensate_gain="yes"), dict(max_gain=0.5),
                dict(min_component_fraction=2.0), dict(texture_threshold=float("nan"))):
        with pytest.raises(ConfigError, match=r"\[silhouettes\] " + next(iter(bad))):
            SilhouetteConfig(**bad)
    s = colour_scene
    cfg = SilhouetteConfig(background_threshold=3.0, texture_threshold=1.6)
    built = BackgroundModel.from_plates(s.plates, camera="c", config=cfg)
    default = BackgroundModel.from_plates(s.plates, camera="c")
    a = segment(built, s.frames[2])
    b = segment(default, s.frames[2], cfg)  # tables rebuilt for cfg on the fly
    assert np.array_equal(a, b)


def test_segment_frames_diagnostics(colour_scene):
    s = colour_scene
    models = [BackgroundModel.from_plates(s.plates, camera=n) for n in ("a", "b")]
    res = segment_frames(models, {"b": s.frames[4], "a": s.frames[1]})
    assert res.names == ("a", "b") and len(res) == 2
    assert res["a"].gain == pytest.approx(s.gains[1], abs=0.01)
    assert res["b"].gain == pytest.approx(s.gains[4], abs=0.01)
    for cam, f in (("a", 1), ("b", 4)):
        frac = s.foreground[f].mean()
        assert res[cam].foreground_fraction == pytest.approx(frac, rel=0.05)
        assert res[cam].ok and not res[cam].estimated
    assert res.bad_cameras == ()
    seq = segment_frames(models, [s.frames[1], s.frames[4]], workers=1)
    assert all(np.array_equal(m1, m2) for m1, m2 in zip(seq.masks, res.masks))


def test_static_background_with_zero_spread_gives_finite_sigma():
    """Video regions that never change have a MAD of exactly 0.  On the Pose2Sim demo's
    cam04 the 7x7 box filter of the variance then left -5e-15 residues whose square root
    was NaN; this small case does not reproduce the rounding itself, it checks the flat
    region stays finite and quiet."""
    rng = np.random.default_rng(3)
    base = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    base[:, :40] = 200  # flat and constant over time
    frames = np.stack([base] * 9)
    frames[::2, :, 40:] = np.clip(frames[::2, :, 40:].astype(int) + rng.integers(-9, 9, (5, 60, 40, 3)), 0, 255)
    model = BackgroundModel.from_frames(frames, camera="flat")
    assert np.all(np.isfinite(model.sigma)) and model.estimated
    assert not segment(model, base).any()


def test_floor_shadow_region_follows_the_calibration():
    from mocap.core.io.camera import look_at
    from mocap.core.vision.silhouettes import floor_shadow_region

    cam = look_at("c", [3.5, 0.0, 1.3], [0.0, 0.0, 0.9], size=(160, 120), fov_x_deg=60)
    region = floor_shadow_region(cam, (0.0, 0.0), 1.5)
    # the floor at the subject's feet is in it, the wall behind the chest is not
    feet = np.rint(cam.project(np.array([[0.3, 0.0, 0.0]]))[0]).astype(int)
    chest = np.rint(cam.project(np.array([[-1.0, 0.0, 1.2]]))[0]).astype(int)
    assert region[feet[1], feet[0]] and not region[chest[1], chest[0]]
    # no pixel above the horizon (rays going up never meet the floor)
    horizon_row = int(np.rint(cam.project(np.array([[-1000.0, 0.0, 1.3]]))[0][1]))
    assert not region[: max(horizon_row - 1, 0)].any()


def test_dark_garment_before_its_hue_is_foreground_outside_the_shadow_region():
    """A garment that is the background's colour at half its brightness looks like a
    shadow to every per-pixel test; where the geometry rules out shadows it is found."""
    rng = np.random.default_rng(4)
    plate = np.full((80, 100, 3), (60, 70, 200), np.uint8)  # a red poster (BGR)
    plate = np.clip(plate + rng.normal(0, 2, plate.shape), 0, 255).astype(np.uint8)
    frame = plate.copy()
    frame[20:60, 30:70] = (plate[20:60, 30:70] * 0.5).astype(np.uint8)  # the dark shirt
    truth = np.zeros((80, 100), bool)
    truth[20:60, 30:70] = True
    everywhere = BackgroundModel.from_plates(plate, camera="c")
    assert mask_iou(segment(everywhere, frame), truth) < 0.5  # taken for a shadow
    nowhere = replace(everywhere, shadow_region=np.zeros((80, 100), bool))
    assert mask_iou(segment(nowhere, frame), truth) > 0.95
    with pytest.raises(SilhouetteError, match="shadow region"):
        replace(everywhere, shadow_region=np.zeros((10, 10), bool))


def test_illumination_field_follows_drifting_daylight():
    """Daylight from one side drifts (+15 % in red on the left, -10 % in blue at the
    top) while a person stands in the frame: the field recovers the drift away from the
    person, segmentation with it finds the person and not the walls, and a frame lit as
    the background gives no field."""
    s = synthetic_scene(31, n_frames=3)
    model = BackgroundModel.from_plates(s.plates, camera="c")
    model = replace(model, estimated=True)           # as estimated from a take
    h, w = model.mean.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    true = np.ones((h, w, 3), np.float32)
    true[..., 2] = 1.0 + 0.15 * (1 - xx / w)          # BGR: red stronger on the left
    true[..., 0] = 1.0 - 0.10 * (1 - yy / h)          # blue weaker at the top
    frame, fg = s.frames[0], s.foreground[0]
    lit = np.where(fg[..., None], frame, np.clip(frame * true, 0, 255)).astype(np.uint8)
    field = illumination_field(model, lit)
    assert field is not None and field.shape == (h, w, 3)
    inner = np.zeros((h, w), bool)
    inner[h // 8:-h // 8, w // 8:-w // 8] = True
    assert np.median(np.abs(field - true)[inner & ~fg]) < 0.02
    assert np.percentile(np.abs(field - true)[inner & ~fg], 95) < 0.05
    auto = segment(model, lit)
    off = segment(model, lit, replace(model.config, local_gain="off"))
    assert mask_iou(auto, fg) > 0.9 > mask_iou(off, fg)
    # plates: "auto" leaves them alone; "on" applies it to them too
    plate_model = BackgroundModel.from_plates(s.plates, camera="c")
    assert np.array_equal(segment(plate_model, lit), off)
    assert mask_iou(segment(plate_model, lit, replace(model.config, local_gain="on")), fg) > 0.9
    flat = illumination_field(model, s.frames[0])
    assert flat is None or np.abs(flat - 1.0).max() < 0.03


def test_refine_windowed_drops_a_halo_of_background_colour_and_keeps_look_alikes():
    """Unit test of the boundary refinement: pixels that only a windowed test marked are
    kept where their colour is nearer the silhouette's interior around them than the
    background; pixel-test foreground is never touched."""
    from mocap.core.vision.silhouettes import _refine_windowed

    rng = np.random.default_rng(4)
    h, w = 120, 200
    B = np.array([100, 120, 140], np.float32)
    mean = np.broadcast_to(B, (h, w, 3)).astype(np.float32).copy()
    im = np.clip(mean + rng.normal(0, 2, mean.shape), 0, 255).astype(np.uint8)
    square = np.zeros((h, w), bool)
    square[40:80, 30:70] = True                       # an object the pixel test found
    im[square] = (30, 60, 200)
    alike = np.zeros((h, w), bool)
    alike[40:80, 120:160] = True                      # a garment 10 levels from the background
    im[alike] = (110, 130, 150)
    ring = lambda m: cv2.dilate(m.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool) & ~m
    out = (square | ring(square) | alike | ring(alike)).astype(np.uint8)   # + 3-px halos
    fg = square.copy()
    fg[0, 0] = True                                   # a pixel-test pixel of background colour
    out[0, 0] = 1
    res = _refine_windowed(im, out.copy(), fg, mean, 1.0, 15).astype(bool)
    assert np.array_equal(res[square], np.ones(square.sum(), bool))
    assert not res[ring(square)].any()                # halo of background colour: dropped
    assert res[alike].all()                           # the look-alike resembles its interior
    assert not res[ring(alike)].any()
    assert res[0, 0]                                  # pixel-test foreground stays
    # a gain scales the background it is compared with: at gain 1.1 the look-alike
    # garment is nearer the background than before, but still nearer itself
    res2 = _refine_windowed(im, out.copy(), fg, mean, 1.1, 15).astype(bool)
    assert res2[alike].all()


def test_refinement_tightens_a_blurred_outline():
    """A motion-blurred / defocused edge (the object blended into a textured background
    with a Gaussian alpha of sigma 1.5 px): the windowed tests reach beyond the half-way
    contour; the refinement brings the mask closer to it."""
    rng = np.random.default_rng(7)
    h, w = 160, 200
    small = rng.uniform(60, 200, (h // 8 + 2, w // 8 + 2, 3)).astype(np.float32)
    bg = cv2.GaussianBlur(cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC), (0, 0), 2.0)
    plates = [np.clip(bg + rng.normal(0, 2, bg.shape), 0, 255).astype(np.uint8) for _ in range(4)]
    yy, xx = np.mgrid[0:h, 0:w]
    disc = ((yy - 80) ** 2 / 50.0 ** 2 + (xx - 100) ** 2 / 30.0 ** 2 <= 1).astype(np.float32)
    alpha = cv2.GaussianBlur(disc, (0, 0), 1.5)[..., None]
    frame = np.clip(bg * (1 - alpha) + np.float32([40, 70, 190]) * alpha
                    + rng.normal(0, 2, bg.shape), 0, 255).astype(np.uint8)
    truth = alpha[..., 0] >= 0.5
    iou = {}
    for r in (0, 15):
        cfg = SilhouetteConfig(refine_window_px=r)
        iou[r] = mask_iou(segment(BackgroundModel.from_plates(plates, camera="c", config=cfg), frame),
                          truth)
    assert iou[15] > iou[0] + 0.01 and iou[15] > 0.89


def test_refinement_keeps_the_synthetic_scene(colour_scene):
    """The look-alike parts of the synthetic figure (12-18 grey levels from the
    background) survive the refinement: the IoU does not drop."""
    s = colour_scene
    on = BackgroundModel.from_plates(s.plates, camera="c", config=SilhouetteConfig(refine_window_px=15))
    off_cfg = SilhouetteConfig(refine_window_px=0)
    off = BackgroundModel.from_plates(s.plates, camera="c", config=off_cfg)
    a = [mask_iou(segment(on, f), t) for f, t in zip(s.frames, s.foreground)]
    b = [mask_iou(segment(off, f), t) for f, t in zip(s.frames, s.foreground)]
    assert np.mean(a) >= np.mean(b) - 0.001 and np.mean(a) > 0.99
    with pytest.raises(ConfigError, match="refine_window_px"):
        SilhouetteConfig(refine_window_px=4)
