"""Silhouette extraction: speed on an 8-camera 648x484 rig and accuracy on synthetic frames.

Figures (``run``):

* ``silhouettes_fps``: rig frames per second (all 8 cameras segmented = one frame), the
  median over repeated frames, with ``segment_frames``' default of a thread per core;
  ``silhouettes_fps_1thread`` the same on one thread; ``silhouettes_fps_grey`` grey.
* ``silhouettes_iou_synthetic``: mean IoU of the masks against the rendered foreground
  (colour, plates, soft shadows, +-5-8 % brightness changes, sensor noise sigma 2.5).
* ``silhouettes_iou_synthetic_grey``: the same scenes in grey.
* ``silhouettes_shadow_fp``: fraction of shadow pixels marked foreground.
* ``silhouettes_iou_estimated``: background estimated from the frames (temporal median).

The synthetic scene maker (:func:`synthetic_scene`) lives here so that the tests and the
benchmark judge the same frames; it needs nothing but NumPy and OpenCV.  A contact sheet
of a few frames and their masks is written to ``out/silhouettes/``.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mocap.core.io.images import contact_sheet, overlay_mask, save_png  # noqa: E402
from mocap.core.vision.background_model import BackgroundModel  # noqa: E402
from mocap.core.vision.silhouette_config import SilhouetteConfig  # noqa: E402
from mocap.core.vision.silhouettes import mask_iou, segment, segment_frames  # noqa: E402

_LUM = np.array([0.114, 0.587, 0.299], np.float32)


@dataclass(frozen=True)
class SyntheticScene:
    """Frames of one synthetic camera with their ground truth.

    Attributes
    ----------
    plates : list of (H, W[, 3]) uint8
        Noisy renders of the empty scene.
    frames : list of (H, W[, 3]) uint8
    foreground : list of (H, W) bool
        Where the subject is.
    shadow : list of (H, W) bool
        Background pixels the subject's shadow darkens by 10 % or more.
    gains : list of float
        Global brightness gain of each frame.
    """

    plates: list
    frames: list
    foreground: list
    shadow: list
    gains: list


def _background(rng, w, h) -> np.ndarray:
    """Textured BGR background (float32, grey levels): smooth colour field, blobs, fine
    texture, a tiled floor in the lower third."""
    base = cv2.resize(rng.uniform(50, 200, (5, 7, 3)).astype(np.float32), (w, h),
                      interpolation=cv2.INTER_CUBIC)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for _ in range(30):
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        s = rng.uniform(8, 50)
        amp = rng.uniform(-40, 40, 3).astype(np.float32)
        base += np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * s * s))[..., None] * amp
    floor_y = int(0.64 * h)
    floor = np.array(rng.uniform(70, 170, 3), np.float32)
    tiles = ((xx // 40 + yy // 40) % 2)[..., None] * np.float32(12)
    grout = (((xx % 40) < 2) | ((yy % 40) < 2))[..., None] * np.float32(-25)
    base[floor_y:] = (floor + tiles + grout)[floor_y:] + 0.3 * (base[floor_y:] - 120)
    tex_l = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 1.0)
    tex_c = cv2.GaussianBlur(rng.normal(0, 1, (h, w, 3)).astype(np.float32), (0, 0), 1.0)
    base += tex_l[..., None] * np.float32(8 / 0.28) + tex_c * np.float32(3 / 0.28)
    return np.clip(base, 15, 240)


def _subject(rng, w, h, cx, bg) -> tuple[np.ndarray, np.ndarray]:
    """A body-like figure of blobs: (labels (H, W) uint8, colour image float32 (H, W, 3))."""
    s = h / 484.0
    top = 0.2 * h
    lab = np.zeros((h, w), np.uint8)

    def P(x, y):
        return int(round(cx + x * s)), int(round(top + y * s))

    def limb(label, a, ang1, l1, ang2, l2, thick):
        x, y = a
        e = (x + l1 * np.sin(ang1), y + l1 * np.cos(ang1))
        f = (e[0] + l2 * np.sin(ang2), e[1] + l2 * np.cos(ang2))
        cv2.line(lab, P(*a), P(*e), label, int(thick * s), cv2.LINE_8)
        cv2.line(lab, P(*e), P(*f), label, int(thick * 0.85 * s), cv2.LINE_8)

    ang = lambda lo, hi: rng.uniform(np.radians(lo), np.radians(hi))  # noqa: E731
    limb(5, (-17, 170), ang(-5, 25), 85, ang(-15, 15), 85, 24)    # right leg
    limb(6, (17, 170), ang(-25, 5), 85, ang(-15, 15), 85, 24)     # left leg
    cv2.ellipse(lab, P(0, 100), (int(38 * s), int(78 * s)), 0, 0, 360, 2, -1, cv2.LINE_8)
    cv2.circle(lab, P(0, 22), int(21 * s), 1, -1, cv2.LINE_8)
    cv2.line(lab, P(0, 30), P(0, 45), 1, int(16 * s), cv2.LINE_8)
    limb(3, (-36, 48), ang(-70, -5), 65, ang(-120, 10), 60, 17)   # right arm
    limb(4, (36, 48), ang(5, 70), 65, ang(-10, 120), 60, 17)      # left arm
    img = np.zeros((h, w, 3), np.float32)
    for label in range(1, 7):
        ys, xs = np.nonzero(lab == label)
        if ys.size == 0:
            continue
        behind = bg[int(np.median(ys)), int(np.median(xs))]
        if label in (2, 5):  # torso and one leg: close to the background behind them
            # a hue shift of 12-18 grey levels per channel, never a pure brightness
            # change (that would be a shadow / highlight and is left to texture alone)
            signs = rng.permutation([1.0, -1.0, rng.choice([-1.0, 1.0])])
            col = behind + signs * rng.uniform(12, 18, 3)
        else:  # any colour well away from the background behind the part
            col = rng.uniform(30, 220, 3)
            while np.linalg.norm(col - behind) < 60:
                col = rng.uniform(30, 220, 3)
        # the part's own texture (stripes and fine grain), drawn in its bounding box
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
        stripe = np.sin((xx * rng.uniform(-1, 1) + yy * rng.uniform(-1, 1)) * 0.35) * 6
        grain = cv2.GaussianBlur(rng.normal(0, 1, (y1 - y0, x1 - x0)).astype(np.float32),
                                 (0, 0), 1.2) * 20
        tex = (col + (stripe + grain)[..., None]).astype(np.float32)
        img[ys, xs] = tex[ys - y0, xs - x0]
    return lab, img


def synthetic_scene(seed: int = 0, *, size=(648, 484), n_frames: int = 6, n_plates: int = 3,
                    colour: bool = True, noise_sigma: float = 2.5, gains=None,
                    shadow_strength=(0.3, 0.5), moving: bool = False,
                    stand_at: float | None = None, subject: bool = True) -> SyntheticScene:
    """Render frames of one camera: textured background, a body-like figure with its own
    texture (two parts coloured close to the background), a soft shadow on the floor
    (a blurred, offset copy of the figure darkening by 30-50 %), global brightness
    changes and Gaussian sensor noise.

    Parameters
    ----------
    seed : int
    size : (width, height) pixels
    n_frames, n_plates : int
    colour : bool
        BGR frames, else grey.
    noise_sigma : float
        Sensor noise per channel, grey levels.
    gains : sequence of float, optional
        Brightness gain per frame; default cycles 1, 1.06, 0.93, 1, 1.08, 0.95.
    shadow_strength : (lo, hi)
        Darkening of the shadow core, drawn per frame.
    moving : bool
        The figure walks across the image (for a background estimated from the frames);
        otherwise it stays near the centre (within +-10 % of the width).
    stand_at : float, optional
        The figure stands at this fraction of the width, swaying by +-3 pixels and
        moving its limbs (a take where the subject hardly moves).
    subject : bool
        False renders the empty scene (frames = more plates, with gains).
    """
    rng = np.random.default_rng(seed)
    w, h = size
    bg = _background(rng, w, h)
    floor = np.zeros((h, w), np.float32)
    floor[int(0.64 * h):] = 1
    floor = cv2.GaussianBlur(floor, (0, 0), 3)
    cycle = (1.0, 1.06, 0.93, 1.0, 1.08, 0.95)
    gains = list(gains) if gains is not None else [cycle[i % 6] for i in range(n_frames)]

    def finish(img):
        if not colour:
            img = img @ _LUM
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_sigma)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    plates = [finish(bg.copy()) for _ in range(n_plates)]
    frames, fgs, shadows = [], [], []
    for i in range(n_frames):
        if subject:
            if stand_at is not None:
                cx = stand_at * w + rng.uniform(-3, 3)
            elif moving:
                cx = (0.12 + 0.76 * i / max(1, n_frames - 1)) * w
            else:
                cx = w * 0.5 + rng.uniform(-0.1, 0.1) * w
            lab, body = _subject(rng, w, h, cx, bg)
            fg = lab > 0
        else:
            fg = np.zeros((h, w), bool)
            body = np.zeros_like(bg)
        m = fg.astype(np.float32)
        shift = np.float32([[1, 0, 0.08 * w], [0, 1, 0.04 * h]])
        sh = cv2.GaussianBlur(cv2.warpAffine(m, shift, (w, h)), (0, 0), 4.0) * floor
        dark = np.float32(rng.uniform(*shadow_strength)) * sh
        img = bg * (1 - dark)[..., None]
        img[fg] = body[fg]
        frames.append(finish(img * np.float32(gains[i])))
        fgs.append(fg)
        shadows.append((dark >= 0.1) & ~fg)
    return SyntheticScene(plates, frames, fgs, shadows, gains)


def _iou_mean(models, scenes, config) -> float:
    ious = []
    for f in range(len(scenes[0].frames)):
        res = segment_frames(models, [s.frames[f] for s in scenes], config)
        ious += [mask_iou(m, s.foreground[f]) for m, s in zip(res.masks, scenes)]
    return float(np.mean(ious))


def run(quick: bool = False) -> dict:
    n_cam = 8
    n_frames = 3 if quick else 6
    repeats = 5 if quick else 15
    config = SilhouetteConfig()
    scenes = [synthetic_scene(100 + c, n_frames=n_frames) for c in range(n_cam)]
    models = [BackgroundModel.from_plates(s.plates, camera=f"cam{c}", config=config)
              for c, s in enumerate(scenes)]

    # speed: one rig frame = 8 cameras; the default (a thread per core) and one thread,
    # interleaved so that both see the same machine load
    times = {None: [], 1: []}
    for r in range(repeats):
        for f in range(n_frames):
            images = [s.frames[f] for s in scenes]
            for workers in times:
                t0 = time.perf_counter()
                segment_frames(models, images, config, workers=workers)
                times[workers].append(time.perf_counter() - t0)
    fps = 1.0 / float(np.median(times[None]))
    fps_1 = 1.0 / float(np.median(times[1]))

    iou = _iou_mean(models, scenes, config)
    shadow_fp = []
    for f in range(n_frames):
        res = segment_frames(models, [s.frames[f] for s in scenes], config)
        for m, s in zip(res.masks, scenes):
            shadow_fp.append(np.count_nonzero(m & s.shadow[f]) / max(1, s.shadow[f].sum()))

    grey = [synthetic_scene(100 + c, n_frames=n_frames, colour=False) for c in range(n_cam)]
    gmodels = [BackgroundModel.from_plates(s.plates, camera=f"cam{c}", config=config)
               for c, s in enumerate(grey)]
    iou_grey = _iou_mean(gmodels, grey, config)
    gtimes = []
    for r in range(max(1, repeats // 3)):
        for f in range(n_frames):
            t0 = time.perf_counter()
            segment_frames(gmodels, [s.frames[f] for s in grey], config)
            gtimes.append(time.perf_counter() - t0)
    fps_grey = 1.0 / float(np.median(gtimes))

    walk = [synthetic_scene(200 + c, n_frames=24, moving=True) for c in range(2 if quick else 4)]
    ious_est = []
    for c, s in enumerate(walk):
        model = BackgroundModel.from_frames(s.frames, camera=f"cam{c}", config=config)
        ious_est += [mask_iou(segment(model, fr, config), fg)
                     for fr, fg in zip(s.frames[::4], s.foreground[::4])]

    # contact sheet: frames with masks overlaid, and the masks, for two cameras
    tiles, titles = [], []
    res_c = [segment_frames(models, [s.frames[f] for s in scenes], config) for f in range(3)]
    for c in range(2):
        for f in range(3):
            m = res_c[f].masks[c]
            fg = scenes[c].foreground[f]
            err = np.zeros(m.shape + (3,), np.uint8)
            err[m & fg] = 255
            err[m & ~fg] = (0, 0, 255)        # false foreground: red
            err[~m & fg] = (255, 128, 0)      # missed: blue
            err[scenes[c].shadow[f] & ~m] = (60, 60, 60)  # shadow, correctly background
            tiles += [overlay_mask(scenes[c].frames[f], m, (0, 255, 0), 0.4), err]
            titles += [f"cam{c} f{f} gain {scenes[c].gains[f]:.2f}",
                       f"IoU {mask_iou(m, fg):.4f} red: false, blue: missed"]
    gm = segment(gmodels[0], grey[0].frames[1], config)
    tiles += [overlay_mask(grey[0].frames[1], gm, (0, 255, 0), 0.4),
              gm, walk[0].frames[8], segment(
                  BackgroundModel.from_frames(walk[0].frames, camera="w", config=config),
                  walk[0].frames[8], config)]
    titles += ["grey cam0 f1", f"grey IoU {mask_iou(gm, grey[0].foreground[1]):.4f}",
               "walk frame 8", "estimated background"]
    save_png(ROOT / "out" / "silhouettes" / "contact_sheet.png",
             contact_sheet(tiles, titles, cols=4, cell_width=324))

    return {
        "silhouettes_fps": fps,
        "silhouettes_fps_1thread": fps_1,
        "silhouettes_fps_grey": fps_grey,
        "silhouettes_iou_synthetic": iou,
        "silhouettes_iou_synthetic_grey": iou_grey,
        "silhouettes_shadow_fp": float(np.mean(shadow_fp)),
        "silhouettes_iou_estimated": float(np.mean(ious_est)),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=1))
