"""core.vision.background: plate-free background estimation across takes."""
import cv2
import numpy as np
import pytest

from mocap.core.vision.background import (BackgroundError, align_take, channel_gains, estimate_background,
                                          masked_median, modal_background, repair_ghosts,
                                          reseen_behind_subject, reseen_ghost, subject_region)
from mocap.core.io.camera import Rig, look_at
from mocap.core.vision.background_model import BackgroundModel
from mocap.core.vision.visual_hull import CaptureVolume
from mocap.core.vision.voxels import Voxels


def _texture(seed, size=(160, 120)):
    """Smooth random BGR texture (w, h), values in ~[40, 215]."""
    rng = np.random.default_rng(seed)
    w, h = size
    small = rng.uniform(40, 215, size=(h // 6 + 2, w // 6 + 2, 3)).astype(np.float32)
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    img += rng.normal(0, 6, img.shape).astype(np.float32)
    return np.clip(cv2.GaussianBlur(img, (0, 0), 1.0), 0, 255).astype(np.uint8)


def test_masked_median_is_exact():
    rng = np.random.default_rng(0)
    stack = rng.integers(0, 256, size=(15, 12, 14, 3), dtype=np.uint8)
    stack[:, 0, 0] = 255                      # a pixel that is 255 everywhere
    excluded = rng.random((15, 12, 14)) < 0.4
    excluded[:, 1, 1] = True                  # never free
    excluded[:, 2, 2] = False                 # always free
    fallback = np.median(stack, axis=0).astype(np.float32)
    med, n_free, mad = masked_median(stack, excluded, fallback)
    for y in range(12):
        for x in range(14):
            free = ~excluded[:, y, x]
            assert n_free[y, x] == free.sum()
            if free.any():
                vals = stack[free, y, x].astype(np.float64)
                np.testing.assert_allclose(med[y, x], np.median(vals, axis=0))
                np.testing.assert_allclose(mad[y, x], np.abs(vals - med[y, x]).mean(axis=0), rtol=1e-5)
            else:
                np.testing.assert_array_equal(med[y, x], fallback[y, x])


def test_align_take_recovers_a_zoom_and_shift():
    ref = _texture(1)
    zoom, shift = 1.004, np.array([2.5, -1.5])
    c = np.array([80.0, 60.0])
    M = np.c_[np.eye(2) * zoom, c + shift - zoom * c].astype(np.float32)  # other(y) = ref(M y)
    other = cv2.warpAffine(ref, M, (160, 120), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_REFLECT)
    warp = align_take(ref, other)
    assert warp is not None
    Minv = cv2.invertAffineTransform(M)
    pts = np.array([[10, 10, 1], [150, 10, 1], [80, 60, 1], [10, 110, 1]], np.float64)
    err = np.abs(pts @ warp.T.astype(np.float64) - pts @ Minv.T).max()
    assert err < 0.1, err
    back = cv2.warpAffine(other, warp, (160, 120), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    inner = (slice(10, -10), slice(10, -10))
    assert np.median(np.abs(back[inner].astype(int) - ref[inner].astype(int))) <= 2
    # something that is not the same scene is refused or at least not silently "aligned"
    noise = np.random.default_rng(5).integers(0, 255, ref.shape, dtype=np.uint8)
    w2 = align_take(ref, noise)
    assert w2 is None or np.abs(w2 - np.eye(2, 3)).max() < 0.05


def test_channel_gains_ignore_a_person():
    ref = _texture(2)
    g = np.array([0.8, 1.0, 1.15])
    frame = np.clip(ref.astype(np.float32) * g, 0, 255).astype(np.uint8)
    frame[30:90, 50:100] = (20, 200, 30)     # a "person" over a quarter of the image
    np.testing.assert_allclose(channel_gains(frame, ref), g, rtol=0.012)


def _rig(size=(160, 120)):
    cams = [look_at(f"cam{i}", eye=(3.0 * np.cos(a), 3.0 * np.sin(a), 2.0), target=(0, 0, 0.9),
                    size=size, fov_x_deg=60) for i, a in enumerate(np.linspace(0, 2 * np.pi, 4, endpoint=False))]
    return Rig(cams)


def _take(backgrounds, n, seed, gains=None, shift=None):
    """Frames of moving discs (never more than ~40 % of the frames on a pixel) over the
    backgrounds, with a per-frame brightness gain, optionally per-channel gains and a
    shift of the whole image (another take of a camera that moved slightly)."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, bg in backgrounds.items():
        base = bg.astype(np.float32)
        if shift is not None:
            M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
            base = cv2.warpAffine(base, M, (bg.shape[1], bg.shape[0]), borderMode=cv2.BORDER_REFLECT)
        if gains is not None:
            base = base * np.asarray(gains, np.float32)
        frames = []
        for i in range(n):
            f = base * rng.uniform(0.92, 1.08)
            x = 20 + (i * 120 // n) + rng.integers(-4, 5)
            cv2.circle(f, (int(x), 60 + int(rng.integers(-10, 10))), 14, (30.0, 30.0, 220.0), -1)
            frames.append(np.clip(f + rng.normal(0, 1.5, f.shape), 0, 255).astype(np.uint8))
        out[name] = np.stack(frames)
    return out


def test_estimate_background_two_takes_with_shift_and_white_balance():
    rig = _rig()
    truth = {c.name: _texture(10 + i) for i, c in enumerate(rig)}
    a = _take(truth, 12, 0)
    b = _take(truth, 12, 1, gains=(1.12, 1.0, 0.9), shift=(1.5, -1.0))
    inner = (slice(6, -6), slice(6, -6))

    def err(est):
        """Worst camera's median error (grey levels) up to one gain per channel: the
        frames' random exposure leaves the background's overall brightness open."""
        out = []
        for m in est.models:
            t = truth[m.camera][inner].astype(np.float32)
            e = m.mean[inner]
            g = np.median(e / np.maximum(t, 1), axis=(0, 1))
            out.append(float(np.median(np.abs(e / g - t))))
        return max(out)

    vol = CaptureVolume.around((0.0, 0.0), (2.0, 2.0, 2.0))
    est = estimate_background([a, b], rig, iterations=1, volume=vol)
    assert len(est.models) == 4 and all(m.estimated for m in est.models)
    assert est.frames_used == (12, 12)
    assert err(est) < 3.0
    w = est.alignment[1]["cam0"]
    assert w is not None and abs(w[0, 2] - 1.5) < 0.3 and abs(w[1, 2] + 1.0) < 0.3
    # a median pools both takes: without the registration the second take blurs it
    med_aligned = err(estimate_background([a, b], rig, initial="median"))
    assert med_aligned < 3.0
    assert err(estimate_background([a, b], rig, initial="median", align=False)) > med_aligned + 1.0
    # sigma is sane: a few grey levels, not zero, not huge
    s = np.median(est.models[0].sigma)
    assert 1.0 < s < 12.0


def test_estimate_background_errors():
    rig = _rig()
    truth = {c.name: _texture(20 + i) for i, c in enumerate(rig)}
    a = _take(truth, 4, 0)
    with pytest.raises(BackgroundError, match="cam3"):
        estimate_background([{k: v for k, v in a.items() if k != "cam3"}], rig)
    small = {k: v[:, :60, :80] for k, v in a.items()}
    with pytest.raises(BackgroundError, match="same cameras"):
        estimate_background([a, small], rig)
    with pytest.raises(BackgroundError, match="at least 3"):
        estimate_background([{k: v[:2] for k, v in a.items()}], rig)


def test_subject_region_covers_the_projected_voxels_and_the_mask():
    rig = _rig()
    cam = rig[0]
    ijk = np.stack(np.meshgrid(np.arange(10, 16), np.arange(10, 16), np.arange(0, 80), indexing="ij"), -1).reshape(-1, 3)
    vox = Voxels(np.array([-0.25, -0.25, 0.01]), 0.02, ijk, (30, 30, 100))
    reg = subject_region(cam, vox, column_radius_m=0.0)
    uv = cam.project(vox.centres)
    inside = reg[np.clip(np.rint(uv[:, 1]).astype(int), 0, 119), np.clip(np.rint(uv[:, 0]).astype(int), 0, 159)]
    assert inside.all()
    assert reg.mean() < 0.25
    mask = np.zeros((120, 160), bool)
    mask[5:15, 5:15] = True
    reg2 = subject_region(cam, None, mask)
    assert reg2[5:15, 5:15].all() and reg2.sum() < 400
    col = subject_region(cam, vox, column_radius_m=0.4)
    assert col.sum() > reg.sum()


def test_modal_background_survives_a_subject_on_most_frames():
    """A pixel covered in 60 % of the frames by changing colours: the median returns the
    subject, the mode the background; its sigma is the noise's."""
    rng = np.random.default_rng(3)
    n, h, w = 30, 8, 9
    bg = rng.uniform(60, 200, size=(h, w, 3))
    frames = bg + rng.normal(0, 2.0, size=(n, h, w, 3))
    cover = rng.random((n, h, w)) < 0.6
    subject = bg + rng.uniform(40, 120, size=(n, h, w, 1))  # brighter, and varied (shading)
    frames = np.where(cover[..., None], subject, frames)
    stack = np.clip(np.rint(frames), 0, 255).astype(np.uint8)
    mode, sigma = modal_background(stack, fraction=0.3, with_sigma=True)
    assert np.median(np.abs(mode - bg)) < 1.5
    assert np.median(np.abs(np.median(stack, axis=0) - bg)) > 10
    # the cluster is then 3/4 of the background's frames, not its central 30 %: sigma is
    # overestimated (within 3x; estimate_background clips it to 3x the camera's typical)
    assert 1.0 < np.median(sigma) < 6.0
    clean = np.clip(np.rint(bg + rng.normal(0, 2.0, size=(n, h, w, 3))), 0, 255).astype(np.uint8)
    _, s_clean = modal_background(clean, fraction=0.3, with_sigma=True)
    assert 1.0 < np.median(s_clean) < 2.8   # the tightest window is a bit tighter than the central one


def test_repair_ghosts_fills_a_subject_who_stood_still():
    """A subject standing on one spot for every frame: his uniformly coloured middle is
    the tightest cluster (a ghost), his moving rim a wide one.  The rim, closed, and the
    middle it encloses are found and filled from the surroundings; elsewhere nothing
    changes."""
    rng = np.random.default_rng(5)
    n, h, w = 30, 90, 120
    yy, xx = np.mgrid[0:h, 0:w]
    bg = np.stack([80 + 0.5 * xx, 100 + 0.4 * yy, 150 + 0 * xx], -1).astype(np.float64)  # a lit wall
    r = np.hypot(yy - 45, xx - 60)
    frames = np.repeat(bg[None], n, 0) + rng.normal(0, 2.0, (n, h, w, 3))
    for t in range(n):
        rim = (r < 24 + 4 * np.sin(t)) & (r >= 14)           # moving limbs, changing shading
        frames[t][rim] = rng.uniform(30, 220, (rim.sum(), 1)) * np.array([0.7, 0.8, 1.0])
        frames[t][r < 14] = (90, 120, 200) + rng.normal(0, 2.0, (int((r < 14).sum()), 3))   # still torso
    stack = np.clip(np.rint(frames), 0, 255).astype(np.uint8)
    mode, spread = modal_background(stack, fraction=0.3, with_sigma=True)
    sig = cv2.blur(spread, (7, 7))
    typ = np.median(sig.reshape(-1, 3), axis=0)
    err_before = np.abs(mode - bg).max(axis=2)
    assert np.median(err_before[r < 10]) > 40                 # the ghost
    fixed, sig2, ghost = repair_ghosts(mode, np.clip(sig, 0.5 * typ, 3 * typ).astype(np.float32), typ)
    assert ghost[r < 20].mean() > 0.98                         # torso and rim found
    assert ghost[r > 40].mean() < 0.01                         # the rest left alone
    err_after = np.abs(fixed - bg).max(axis=2)
    assert np.median(err_after[r < 10]) < 0.2 * np.median(err_before[r < 10])
    assert np.array_equal(fixed[r > 40], mode[r > 40])
    assert np.all(sig2[ghost] >= 2.5 * typ.max() - 1e-3)      # the fill is a guess: wide sigma
    # with the frames, where the background was seen for a moment (the limbs' reach) it
    # is taken from those frames; the torso, never seen, keeps the fill
    band = ghost & (r >= 21) & (r < 27)
    assert band.sum() > 100
    fixed3, sig3, ghost3 = repair_ghosts(mode, np.clip(sig, 0.5 * typ, 3 * typ).astype(np.float32), typ,
                                         stack=stack)
    assert np.array_equal(ghost3, ghost)
    err3 = np.abs(fixed3 - bg).max(axis=2)
    assert np.median(err3[band]) < 3.0 and np.median(err_after[band]) > np.median(err3[band])
    assert np.all(sig3[band & (err3 < 3.0)] < 2.0 * typ.max())
    assert np.median(err3[r < 10]) < 0.2 * np.median(err_before[r < 10])
    # a background without a ghost comes back unchanged
    clean = np.clip(np.rint(bg + rng.normal(0, 2.0, (n, h, w, 3))), 0, 255).astype(np.uint8)
    m2, s2 = modal_background(clean, fraction=0.3, with_sigma=True)
    s2 = cv2.blur(s2, (7, 7))
    t2 = np.median(s2.reshape(-1, 3), axis=0)
    f2, _, g2 = repair_ghosts(m2, np.clip(s2, 0.5 * t2, 3 * t2).astype(np.float32), t2)
    assert g2.mean() < 0.002 and np.array_equal(f2[~g2], m2[~g2])


def test_reseen_ghost_takes_the_frames_where_the_subject_is_elsewhere():
    """A ghost over window blinds: the blinds are seen in the 8 frames where the hull
    says the subject is elsewhere; there the median of those frames replaces the guess
    (exactly the blinds, up to noise), with a 'seen' sigma.  Ghost pixels free in fewer
    than min_free frames, and pixels outside the ghost, keep what they had."""
    rng = np.random.default_rng(8)
    n, h, w = 20, 40, 60
    yy, xx = np.mgrid[0:h, 0:w]
    blinds = np.where((yy // 2) % 2 == 0, 220.0, 60.0)[..., None] * np.array([1.0, 0.97, 0.9])
    frames = np.repeat(blinds[None], n, 0) + rng.normal(0, 2.0, (n, h, w, 3))
    covered = np.zeros((n, h, w), bool)
    covered[:12, 10:30, 10:40] = True                   # he stands there in frames 0-11
    covered[:, 10:30, 35:40] = True                     # ... and his arm never leaves this strip
    frames[covered] = (60, 90, 160)                     # his torso
    stack = np.clip(np.rint(frames), 0, 255).astype(np.uint8)
    ghost = np.zeros((h, w), bool)
    ghost[8:32, 8:42] = True
    guess = np.full((h, w, 3), 140.0, np.float32)       # a smooth fill of the blinds
    sigma = np.full((h, w, 3), 5.0, np.float32)
    mean, sig, taken = reseen_ghost(stack, covered, guess, sigma, ghost, 1.5, min_free=4)
    assert np.array_equal(taken, ghost & ~covered.all(axis=0))
    err = np.abs(mean - blinds).max(axis=2)
    assert np.median(err[taken]) < 3.0 and err[taken].max() < 8.0
    assert np.all(sig[taken] == 2.25) and np.all(sig[~taken] == 5.0)
    assert np.all(mean[~taken] == 140.0)
    # where he stood, 8 free frames are too few for min_free = 9: only the ghost pixels
    # he never covered are taken (the median of all frames)
    m9, _, some = reseen_ghost(stack, covered, guess, sigma, ghost, 1.5, min_free=9)
    assert np.array_equal(some, ghost & ~covered.any(axis=0))
    assert np.median(np.abs(m9 - blinds).max(axis=2)[some]) < 3.0


def test_ghost_round_is_skipped_without_a_ghost():
    """Discs that never stand still leave no ghost: the strict-hull round then does not
    run (no extra segmentation and carving) and the estimate is the same as without it."""
    rig = _rig()
    truth = {c.name: _texture(20 + i) for i, c in enumerate(rig)}
    a = _take(truth, 12, 3)
    vol = CaptureVolume.around((0.0, 0.0), (2.0, 2.0, 2.0))
    on = estimate_background([a], rig, volume=vol, ghost_round=True)
    off = estimate_background([a], rig, volume=vol)
    assert all(v == 0.0 for v in on.ghosts.values())
    for m1, m2 in zip(on.models, off.models):
        assert np.array_equal(m1.mean, m2.mean) and np.array_equal(m1.sigma, m2.sigma)
    assert on.ghosts_seen == {} and off.ghosts_seen == {}
    assert "re-seen" not in on.describe()


def test_reseen_behind_subject_corrects_the_ghost_where_the_tracked_subject_is_elsewhere():
    """A subject (a block) walks right across blinds; the estimate kept his torso colour
    where he stood in the first half of the frames (the ghost).  Given where the tracked
    model says he is, the ghost's pixels free in >= min_free frames get the blinds back
    (their median, to noise) and a 'seen' sigma; a correct estimate is left alone (the
    same object when nothing changes); a strip where the free frames disagree (a second
    person passing in every other free frame) and pixels free in too few frames keep
    what they had."""
    rng = np.random.default_rng(11)
    n, h, w = 24, 40, 80
    yy, xx = np.mgrid[0:h, 0:w]
    blinds = np.where((yy // 2) % 2 == 0, 210.0, 70.0)[..., None] * np.array([1.0, 0.95, 0.9])
    frames = np.repeat(blinds[None], n, 0) + rng.normal(0, 2.0, (n, h, w, 3))
    covered = np.zeros((n, h, w), bool)
    x0 = np.r_[np.full(12, 10), np.linspace(10, 50, 12).round().astype(int)]
    for i in range(n):
        covered[i, 8:32, x0[i]:x0[i] + 20] = True
    frames[covered] = (60, 90, 160)
    # a second person in every other frame over columns 62-68 (never the subject's)
    frames[::2, :, 62:68] = (30, 200, 40)
    stack = np.clip(np.rint(frames), 0, 255).astype(np.uint8)
    ghost = np.zeros((h, w), bool)
    ghost[8:32, 10:30] = True
    est = blinds.astype(np.float32).copy()
    est[ghost] = (60, 90, 160)
    bm = BackgroundModel("cam", est, np.full((h, w, 3), 2.0, np.float32), estimated=True)
    union = covered.any(axis=0)
    union[:, 62:68] = True                                # examine the strip too
    ys, xs = np.nonzero(union)
    new, taken = reseen_behind_subject(bm, stack[:, ys, xs], covered[:, ys, xs], (ys, xs), min_free=4)
    n_free = (~covered).sum(axis=0)
    assert np.array_equal(taken, ghost & (n_free >= 4))
    assert taken.sum() > 0.5 * ghost.sum()
    err = np.abs(new.mean - blinds).max(axis=2)
    assert np.median(err[taken]) < 2.0 and err[taken].max() < 6.0
    assert np.allclose(new.sigma[taken], 3.0, atol=1.0)
    keep = ~taken
    assert np.array_equal(new.mean[keep], bm.mean[keep]) and np.array_equal(new.sigma[keep], bm.sigma[keep])
    assert new.estimated and new.camera == "cam"
    # the same estimate corrected already: nothing to do
    again, none = reseen_behind_subject(new, stack[:, ys, xs], covered[:, ys, xs], (ys, xs), min_free=4)
    assert again is new and not none.any()
    # too few free frames anywhere: nothing taken
    _, none = reseen_behind_subject(bm, stack[:, ys, xs], covered[:, ys, xs], (ys, xs), min_free=n)
    assert not none.any()
    with pytest.raises(BackgroundError, match="cam"):
        reseen_behind_subject(bm, stack[:, ys[:5], xs[:5]], covered[:, ys, xs], (ys, xs))
