"""Pictures of a tracked take (DESIGN.md "report/"; the paper's Figure 14).

* ``overlay_frameNNNNNN.png``: the model at the tracked pose drawn over the camera images
  (segments in colour, their outlines, the joint skeleton) for a spread of frames, in a
  few cameras spread around the rig;
* ``confidence.png``: the per-frame confidence with the frames' status, and the joint
  error per frame when the take has ground truth;
* ``quality.png`` / ``quality.json``: the checks that need no ground truth
  (:mod:`mocap.core.tracking.quality`): model-silhouette IoU per frame and camera, touching
  frames, left/right consistency of the limbs;
* ``summary.json``: counts of each status, confidence, timings, the quality summary.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..model.render import rasterize

__all__ = ["draw_model", "write_report", "plot_confidence"]

_PALETTE = np.array([
    [60, 60, 220], [60, 200, 200], [40, 220, 255],          # trunk, neck, head (BGR)
    [240, 80, 40], [255, 150, 60], [255, 210, 120],          # right arm: blues
    [40, 160, 40], [80, 220, 80], [150, 255, 150],           # left arm: greens
    [200, 40, 160], [230, 90, 200], [250, 150, 240],         # right leg: magentas
    [20, 120, 200], [50, 160, 240], [110, 200, 255],         # left leg: oranges
], dtype=np.float32)


def draw_model(image_bgr, camera, model, pose, *, alpha: float = 0.45, joints=True) -> np.ndarray:
    """The image with the posed model's segments blended in, outlined, and its joints.

    ``camera`` must match the image's size.
    """
    import cv2

    from ..io.joints import SKELETON_EDGES

    img = np.asarray(image_bgr)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    mesh = model.mesh(pose, 20, 12)
    r = rasterize(camera, mesh.vertices, mesh.faces, mesh.face_segment)
    out = img.astype(np.float32)
    m = r.label >= 0
    out[m] = (1 - alpha) * out[m] + alpha * _PALETTE[r.label[m]]
    out = np.clip(out, 0, 255).astype(np.uint8)
    # segment outlines
    L = r.label
    edge = np.zeros(L.shape, bool)
    edge[1:, :] |= L[1:, :] != L[:-1, :]
    edge[:, 1:] |= L[:, 1:] != L[:, :-1]
    out[edge] = (255, 255, 255)
    if joints:
        J = model.joints(pose)
        ok = camera.depth(J) > 0
        uv = camera.project(J)
        for a, b in SKELETON_EDGES:
            if ok[a] and ok[b]:
                cv2.line(out, tuple(int(round(v)) for v in uv[a]), tuple(int(round(v)) for v in uv[b]),
                         (0, 255, 255), 1, cv2.LINE_AA)
        for j in np.flatnonzero(ok):
            cv2.circle(out, tuple(int(round(v)) for v in uv[j]), 2, (0, 0, 0), -1, cv2.LINE_AA)
    return out


def plot_confidence(path, frames, confidence, status, *, error_mm=None, min_confidence=None) -> Path:
    """Confidence over time (status as colour), optionally with the per-frame joint error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = np.asarray(frames)
    conf = np.asarray(confidence)
    fig, ax = plt.subplots(figsize=(10, 3.6), dpi=100)
    ax.plot(frames, conf, color="0.3", lw=1, label="confidence (silhouette agreement)")
    colours = {"tracked": "tab:green", "reinitialised": "tab:blue", "uncertain": "tab:orange",
               "failed": "tab:red"}
    st = np.asarray(status)
    for k, c in colours.items():
        sel = st == k
        if sel.any():
            ax.scatter(frames[sel], conf[sel], s=8, color=c, label=f"{k} ({int(sel.sum())})", zorder=3)
    if min_confidence is not None:
        ax.axhline(min_confidence, color="tab:red", lw=0.8, ls="--", label="re-initialise below")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("frame")
    ax.set_ylabel("confidence")
    if error_mm is not None:
        ax2 = ax.twinx()
        ax2.plot(frames, error_mm, color="tab:purple", lw=1, label="mean joint error (ground truth)")
        ax2.set_ylabel("mean joint error, mm", color="tab:purple")
        ax2.set_ylim(0, max(50.0, float(np.nanmax(error_mm)) * 1.1 if np.isfinite(error_mm).any() else 50.0))
        ax2.legend(loc="lower right", fontsize=8)
    ax.legend(loc="lower left", fontsize=8, ncol=2)
    ax.set_title("tracking confidence per frame")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_report(out_dir, prep, model, result, *, n_frames: int = 4, n_cameras: int = 4,
                 quality: bool = True) -> list[Path]:
    """Write the overlays, the confidence plot and a summary into ``out_dir``.

    ``prep`` is the :class:`~mocap.core.vision.prepare.PreparedTake` that was tracked, ``result``
    the :class:`~mocap.core.tracking.tracker.TrackResult`.  Returns the files written.
    """
    from ..io.joints import read_joints_csv
    from ..io.frames import read_frame
    from ..io.images import contact_sheet, save_png

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    frames = result.frames
    F = len(frames)
    pick = sorted({int(i) for i in np.linspace(0, F - 1, min(n_frames, F)).round()})
    C = len(prep.rig)
    cams = sorted({int(i) for i in np.linspace(0, C, min(n_cameras, C), endpoint=False)})
    for i in pick:
        f = int(frames[i])
        imgs = read_frame(prep.take, f, prep.scale)
        tiles = [draw_model(imgs[c], prep.rig[c], model, result.poses.pose(i)) for c in cams]
        titles = [f"{prep.rig[c].name} frame {f} conf {result.confidence[i]:.2f} {result.status[i]}" for c in cams]
        p = save_png(out / f"overlay_frame{f:06d}.png", contact_sheet(tiles, titles, cols=min(len(cams), 4)))
        written.append(Path(p))
    err = None
    gt_dir = getattr(prep.take, "ground_truth_dir", None)
    if gt_dir is not None and (Path(gt_dir) / "joints.csv").exists():
        gf, gj = read_joints_csv(Path(gt_dir) / "joints.csv")
        lut = {int(a): k for k, a in enumerate(gf)}
        err = np.full(F, np.nan)
        for k, f in enumerate(frames):
            if int(f) in lut:
                err[k] = np.linalg.norm(result.joints[k] - gj[lut[int(f)]], axis=1).mean() * 1000
    written.append(plot_confidence(out / "confidence.png", frames, result.confidence, result.status,
                                   error_mm=err, min_confidence=getattr(prep.config, "tracking").min_confidence
                                   if "tracking" in prep.config.sections else None))
    summary = {
        "frames": F,
        "status": {k: int(sum(1 for s in result.status if s == k)) for k in ("tracked", "reinitialised", "uncertain", "failed")},
        "confidence_mean": float(np.mean(result.confidence)),
        "confidence_min": float(np.min(result.confidence)),
        "frames_per_second": result.fps,
        "seconds": {k: round(float(v), 3) for k, v in result.timings.items()},
    }
    if err is not None:
        summary["mean_joint_error_mm"] = float(np.nanmean(err))
    flags = getattr(result.poses, "flags", None)
    if flags is not None:
        summary["touching_frames_flagged"] = int(sum("touching" in v for v in flags))
    if quality:
        from .quality import take_quality, write_quality

        q = take_quality(prep, model, result)
        written += write_quality(out, q)
        summary["quality"] = q.summary_dict()
    p = out / "summary.json"
    p.write_text(json.dumps(summary, indent=1))
    written.append(p)
    return written
