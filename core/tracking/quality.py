"""Quality of a tracked take without ground truth (issue 8; the paper's Figure 14 by eye).

Two measures that need only the footage and the track:

* **model-silhouette IoU**, per frame and camera: the tracked model rendered into the
  camera (:func:`mocap.core.model.render.rasterize`) against the silhouette mask.  Two masks:
  the *subject's* silhouette (the mask cut to the subject by
  :func:`mocap.core.vision.subject.subject_masks`: false foreground the carving removed and
  other persons out; what the tracker fits) and the *raw* mask of background
  subtraction (everything that differs from the background);
* **left/right consistency** of the limbs across frames: a limb pair (elbows and wrists,
  knees and ankles) whose left joints at frame t lie where the right ones were at t-1 and
  vice versa, much nearer than to their own previous places, has swapped sides (the
  tracker put the left leg's model on the right leg); the measure is the fraction of
  frame-to-frame transitions without such a swap.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model.body_model import JOINTS

__all__ = ["TakeQuality", "model_mask", "mask_iou", "left_right_swaps", "take_quality",
           "write_quality", "plot_quality"]

#: (left, right) joint-name pairs per limb tested for left/right swaps
_LIMBS = {"arms": (("l_elbow", "r_elbow"), ("l_wrist", "r_wrist")),
          "legs": (("l_knee", "r_knee"), ("l_ankle", "r_ankle"))}


def _jidx(name: str) -> int:
    return list(JOINTS).index(name)


def model_mask(model, camera, pose, *, scale: float = 0.5, mesh=(16, 10)) -> np.ndarray:
    """(h, w) bool: the posed model rendered into ``camera`` scaled by ``scale``."""
    from ..model.render import rasterize

    cam = camera.scaled(scale) if scale != 1.0 else camera
    m = model.mesh(pose, *mesh)
    return rasterize(cam, m.vertices, m.faces, m.face_segment).label >= 0


def _resize(mask, shape) -> np.ndarray:
    import cv2

    h, w = shape
    m = np.asarray(mask, bool)
    if m.shape == (h, w):
        return m
    return cv2.resize(m.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) > 0.5


def mask_iou(silhouette, rendered) -> float:
    """IoU of a silhouette (any size: resized to ``rendered``'s) and a rendered model mask;
    NaN when the silhouette is None (camera unusable), 1.0 when both are empty."""
    if silhouette is None:
        return float("nan")
    b = np.asarray(rendered, bool)
    a = _resize(silhouette, b.shape)
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b)) / union


def left_right_swaps(joints_fj3, *, min_move_m: float = 0.05, ratio: float = 0.5) -> dict:
    """Frame-to-frame left/right swaps of the limbs.

    For each limb (arms: elbows and wrists; legs: knees and ankles) and each transition
    t-1 -> t: ``d_keep`` = summed distance of every joint to its own place at t-1,
    ``d_swap`` = summed distance of every left joint to its right partner's place at t-1
    and vice versa.  A swap is ``d_swap < ratio * d_keep`` with ``d_keep > min_move_m``
    (the limbs jumped, and they jumped onto each other's places).

    Parameters
    ----------
    joints_fj3 : (F, 15, 3) array, metres (NaN rows are skipped)

    Returns
    -------
    dict: "swaps" {limb: [frame indices t]}, "transitions" (valid t-1 -> t pairs),
    "consistency" (fraction of transitions with no swap in any limb, 1.0 without any)
    """
    J = np.asarray(joints_fj3, dtype=np.float64)
    ok = np.all(np.isfinite(J.reshape(len(J), -1)), axis=1)
    valid = np.flatnonzero(ok[1:] & ok[:-1]) + 1
    swaps = {}
    bad = np.zeros(len(J), bool)
    for limb, pairs in _LIMBS.items():
        L = [_jidx(a) for a, _ in pairs]
        R = [_jidx(b) for _, b in pairs]
        cur_l, cur_r = J[valid][:, L], J[valid][:, R]
        pre_l, pre_r = J[valid - 1][:, L], J[valid - 1][:, R]
        keep = (np.linalg.norm(cur_l - pre_l, axis=2) + np.linalg.norm(cur_r - pre_r, axis=2)).sum(axis=1)
        swap = (np.linalg.norm(cur_l - pre_r, axis=2) + np.linalg.norm(cur_r - pre_l, axis=2)).sum(axis=1)
        hit = (keep > min_move_m) & (swap < ratio * keep)
        swaps[limb] = [int(t) for t in valid[hit]]
        bad[valid[hit]] = True
    n = int(valid.size)
    return {"swaps": swaps, "transitions": n,
            "consistency": 1.0 if n == 0 else float(1.0 - bad[valid].mean())}


@dataclass(frozen=True, eq=False)
class TakeQuality:
    """Per-frame, per-camera quality of a tracked take.

    Attributes
    ----------
    frames : (F,) int, take frame numbers
    cameras : list of str
    iou : (F, C) float, model vs the subject's silhouette (NaN: camera unusable)
    iou_raw : (F, C) float, model vs the raw background-subtraction mask
    touching : (F,) bool, another person touches the subject (core.vision.subject)
    left_right : dict, :func:`left_right_swaps` of the tracked joints
    """

    frames: np.ndarray
    cameras: list
    iou: np.ndarray
    iou_raw: np.ndarray
    touching: np.ndarray
    left_right: dict

    def summary_dict(self) -> dict:
        """Medians per camera, the lowest camera median, and the left/right figures."""
        def med(a):
            return {c: (float(np.nanmedian(a[:, k])) if np.isfinite(a[:, k]).any() else None)
                    for k, c in enumerate(self.cameras)}
        m, mr = med(self.iou), med(self.iou_raw)
        vals = [v for v in m.values() if v is not None]
        return {"frames": int(len(self.frames)),
                "iou_median": m, "iou_median_min_camera": min(vals) if vals else None,
                "iou_raw_median": mr,
                "iou_raw_median_min_camera": min([v for v in mr.values() if v is not None], default=None),
                "iou_fraction_frames_all_cameras_ge_0.5": float(np.mean(np.all(
                    np.nan_to_num(self.iou, nan=1.0) >= 0.5, axis=1))) if len(self.frames) else 0.0,
                "touching_frames": int(np.count_nonzero(self.touching)),
                "left_right_consistency": float(self.left_right["consistency"]),
                "left_right_swaps": {k: len(v) for k, v in self.left_right["swaps"].items()}}


def take_quality(prep, model, result, *, scale: float = 0.5, progress=None) -> TakeQuality:
    """Measure a tracked take (:func:`mocap.core.tracking.tracker.track`'s result) against its
    footage: every frame is read and segmented again, its hull carved and cut to the
    subject as the tracker did (:func:`mocap.core.vision.subject.select_subject`, chained), and
    the model at the tracked pose rendered at ``scale`` of the processing size."""
    from ..io.frames import read_frame
    from ..vision.silhouettes import segment_frames
    from ..vision.subject import select_subject, subject_masks

    vol = prep.carver.volume
    centre = 0.5 * (np.asarray(vol.lo[:2]) + np.asarray(vol.hi[:2]))
    frames = np.asarray(result.frames)
    F, C = len(frames), len(prep.rig)
    iou = np.full((F, C), np.nan)
    iou_raw = np.full((F, C), np.nan)
    touching = np.zeros(F, bool)
    prev = None
    min_px = getattr(getattr(prep.config, "tracking", None), "min_mask_pixels", 150) \
        if "tracking" in getattr(prep.config, "sections", {}) else 150
    for i, f in enumerate(frames):
        imgs = read_frame(prep.take, int(f), prep.scale)
        raw = list(segment_frames(prep.models, imgs).masks)
        full = prep.carver.carve_frame(raw, allow_empty=True).voxels
        cut = raw
        if full.count:
            sel = select_subject(full, prev, centre_xy=centre)
            prev = sel
            touching[i] = sel.touching
            cut = subject_masks(prep.rig, raw, full, sel.voxels)
        pose = result.poses.pose(i)
        for c, cam in enumerate(prep.rig):
            if raw[c] is None or np.count_nonzero(raw[c]) < min_px:
                continue
            r = model_mask(model, cam, pose, scale=scale)
            iou[i, c] = mask_iou(cut[c], r)
            iou_raw[i, c] = mask_iou(raw[c], r)
        if progress is not None:
            progress((i + 1) / max(F, 1), f"quality: frame {int(f)}")
    return TakeQuality(frames, [c.name for c in prep.rig], iou, iou_raw, touching,
                       left_right_swaps(result.joints))


def plot_quality(path, q: TakeQuality) -> Path:
    """IoU of model and subject silhouette per camera over time (raw-mask IoU dashed),
    touching frames shaded, left/right swaps marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 3.8), dpi=100)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, c in enumerate(q.cameras):
        col = colours[k % len(colours)]
        med = np.nanmedian(q.iou[:, k]) if np.isfinite(q.iou[:, k]).any() else float("nan")
        ax.plot(q.frames, q.iou[:, k], color=col, lw=1.2, label=f"{c} (median {med:.2f})")
        ax.plot(q.frames, q.iou_raw[:, k], color=col, lw=0.8, ls="--")
    for t in np.flatnonzero(q.touching):
        ax.axvspan(q.frames[t] - 0.5, q.frames[t] + 0.5, color="0.85", zorder=0)
    first = True
    for limb, ts in q.left_right["swaps"].items():
        for t in ts:
            ax.axvline(q.frames[t], color="tab:red", lw=0.8, label="left/right swap" if first else None)
            first = False
    ax.axhline(0.7, color="0.4", lw=0.6, ls=":")
    ax.set_ylim(0, 1.0)
    ax.set_xlabel("frame")
    ax.set_ylabel("IoU model / silhouette")
    ax.set_title("model-silhouette IoU per camera (solid: subject's silhouette, dashed: raw mask; "
                 "grey: touching)", fontsize=9)
    ax.legend(loc="lower left", fontsize=8, ncol=3)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_quality(out_dir, q: TakeQuality) -> list[Path]:
    """``quality.json`` (per-frame arrays and the summary) and ``quality.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def arr(a):
        return [[None if not np.isfinite(v) else round(float(v), 4) for v in row] for row in a]
    data = {"summary": q.summary_dict(), "cameras": list(q.cameras),
            "frames": [int(f) for f in q.frames], "iou": arr(q.iou), "iou_raw": arr(q.iou_raw),
            "touching": [bool(t) for t in q.touching], "left_right": q.left_right}
    p = out / "quality.json"
    p.write_text(json.dumps(data, indent=1))
    return [p, plot_quality(out / "quality.png", q)]
