"""The thin orchestrator: runs the stages in order, times and logs each.

Each stage is one call into its own module; this file only wires them together and
writes what a user looks at.  :func:`run_demo` runs the pipeline as far as it exists
today on one take and returns a printable summary.
"""
from __future__ import annotations

import json
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import Config
from .config import load_config
from ..errors import MocapError
from ..io.joints import JOINTS, SKELETON_EDGES, read_joints_csv
from ..io.images import contact_sheet, save_png
from ..io.frames import processing_rig, read_frame
from ..vision.prepare import _check_hull_budget, background_models

__all__ = ['run_demo', 'StageLog', 'draw_skeleton', 'draw_voxels', 'ground_truth_voxels', 'label_iou']

@dataclass
class StageLog:
    """Wall time and a one-line result per stage."""

    rows: list = field(default_factory=list)
    outputs: list = field(default_factory=list)

    @contextmanager
    def stage(self, name: str, verbose: bool = True):
        t0 = time.perf_counter()
        if verbose:
            print(f"[{name}] ...", flush=True)
        note = {"text": ""}
        yield note
        dt = time.perf_counter() - t0
        self.rows.append((name, dt, note["text"]))
        if verbose:
            print(f"[{name}] {dt:.2f} s  {note['text']}", flush=True)

    def output(self, path, what: str) -> Path:
        self.outputs.append((Path(path), what))
        return Path(path)

    def summary(self) -> str:
        lines = ["stages:"]
        lines += [f"  {n:<14} {dt:7.2f} s  {t}" for n, dt, t in self.rows]
        lines.append("outputs:")
        lines += [f"  {p}  ({w})" for p, w in self.outputs]
        return "\n".join(lines)


def draw_skeleton(image_bgr: np.ndarray, camera, joints_j3: np.ndarray, colour=(0, 255, 255)) -> np.ndarray:
    """Draw joint centres (world metres) and the bones between them into a copy."""
    import cv2

    img = image_bgr.copy()
    ok = np.all(np.isfinite(joints_j3), axis=1) & (camera.depth(np.nan_to_num(joints_j3)) > 0)
    uv = camera.project(np.nan_to_num(joints_j3))
    for a, b in SKELETON_EDGES:
        if ok[a] and ok[b]:
            cv2.line(img, tuple(int(round(v)) for v in uv[a]), tuple(int(round(v)) for v in uv[b]),
                     colour, 2, cv2.LINE_AA)
    for j in np.flatnonzero(ok):
        side = JOINTS[j][:2]
        c = (0, 0, 255) if side == "r_" else (255, 0, 0) if side == "l_" else (255, 255, 255)
        cv2.circle(img, tuple(int(round(v)) for v in uv[j]), 4, c, -1, cv2.LINE_AA)
    return img


def draw_voxels(image_bgr: np.ndarray, camera, voxels, *, dim: float = 0.45) -> np.ndarray:
    """Voxel centres projected into a darkened copy of the image, coloured by height
    (blue at the floor to red at 2 m), far ones first so near ones stay on top."""
    import cv2

    img = (image_bgr.astype(np.float32) * dim).astype(np.uint8)
    if voxels.count == 0:
        return img
    P = voxels.centres
    z = camera.depth(P)
    front = z > 0
    P, z = P[front], z[front]
    uv = np.rint(camera.project(P)).astype(np.int64)
    order = np.argsort(-z)
    uv, P = uv[order], P[order]
    hue = np.clip(P[:, 2] / 2.0, 0, 1)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), cv2.COLORMAP_JET).reshape(256, 3)
    col = lut[(hue * 255).astype(int)]
    h, w = img.shape[:2]
    r = max(1, int(round(0.5 * camera.K[0, 0] * voxels.voxel_size / max(float(np.median(z)), 1e-6))))
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            u, v = uv[:, 0] + dx, uv[:, 1] + dy
            ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            img[v[ok], u[ok]] = col[ok]
    return img


def ground_truth_voxels(model, pose, origin, voxel_size: float, grid_shape) -> np.ndarray:
    """(N, 3) int grid indices of the cells whose centre is inside the body (metres)."""
    J = model.joints(pose)
    lo = np.floor((J.min(0) - 0.35 - origin) / voxel_size).astype(int)
    hi = np.ceil((J.max(0) + 0.35 - origin) / voxel_size).astype(int)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.asarray(grid_shape) - 1)
    ax = [np.arange(a, b + 1) for a, b in zip(lo, hi)]
    ijk = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
    inside = model.inside(pose, origin + ijk * voxel_size) >= 0
    return ijk[inside]


def label_iou(mask: np.ndarray, labels: np.ndarray) -> float:
    """IoU of a mask against a ground-truth label image (0 = background)."""
    gt = labels > 0
    union = np.count_nonzero(mask | gt)
    return float(np.count_nonzero(mask & gt) / union) if union else 1.0


def run_demo(take_path, out_dir, config: Config | None = None, progress: bool = True,
             background_from=()) -> str:
    """Run every stage that exists on ``take_path``; write pictures and data to ``out_dir``."""
    from ..io.take import open_take

    cfg = config or load_config()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = StageLog()
    with log.stage("take", progress) as note:
        take = open_take(take_path, truncate=cfg.take.truncate)
        stop = take.frame_count if cfg.take.stop < 0 else min(cfg.take.stop, take.frame_count)
        if cfg.take.start >= stop:
            raise MocapError(f"{take.path}: [take] start={cfg.take.start} leaves no frames (the take has {take.frame_count})")
        frames = list(range(cfg.take.start, stop))
        note["text"] = (f"{len(take.rig)} cameras, {take.frame_count} frames at {take.fps:g} frames/s"
                        + (f"; {len(take.warnings)} warnings" if take.warnings else ""))
    gt_joints = None
    if take.ground_truth_dir is not None and (take.ground_truth_dir / "joints.csv").exists():
        gt_frames, gt = read_joints_csv(take.ground_truth_dir / "joints.csv")
        gt_joints = dict(zip(gt_frames.tolist(), gt))
    with log.stage("contact sheet", progress) as note:
        show = sorted({frames[0], frames[len(frames) // 2], frames[-1]})
        for f in show:
            imgs = take.frame(f)
            if gt_joints is not None and f in gt_joints:
                imgs = [draw_skeleton(im, cam, gt_joints[f]) for im, cam in zip(imgs, take.rig)]
            p = log.output(out / f"cameras_frame{f:06d}.png", f"frame {f} in every camera"
                           + (" with the ground-truth joints" if gt_joints is not None else ""))
            save_png(p, contact_sheet(imgs, [f"{c.name}  frame {f}" for c in take.rig], cols=4))
        note["text"] = f"frames {', '.join(map(str, show))}"
    scale = cfg.take.image_scale
    rig = processing_rig(take, scale)
    _check_hull_budget(take, rig, cfg)
    with log.stage("background", progress) as note:
        extra = [open_take(p, truncate=cfg.take.truncate) for p in background_from]
        models, how = background_models(take, cfg, extra_takes=extra, scale=scale)
        for t in extra:
            t.close()
        note["text"] = how
    metrics = _per_frame_stages(take, rig, models, frames, show, cfg, out, log, progress)
    summary = {"take": str(take.path), "cameras": take.camera_names, "frames": take.frame_count,
               "fps": take.fps, "warnings": take.warnings, "background": how, "metrics": metrics,
               "stages": [{"name": n, "seconds": round(dt, 3), "result": t} for n, dt, t in log.rows]}
    p = log.output(out / "summary.json", "what ran, with timings and measurements")
    p.write_text(json.dumps(summary, indent=1))
    take.close()
    lines = [log.summary(), "", "measurements:"]
    lines += [f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}" for k, v in metrics.items()]
    return "\n".join(lines) + f"\n\nall outputs are in {out.resolve()}"


def _per_frame_stages(take, rig, models, frames, show, cfg, out, log, progress) -> dict:
    """Silhouettes, the visual hull and the bottom-up stage of every frame; pictures for
    the ``show`` frames; on synthetic takes, the measurements against the ground truth."""
    import cv2

    from ..model.body_model import BodyModel, Pose
    from ..bottomup.registration import bottom_up, rejected_frame
    from ..bottomup.plots import plot_frame
    from ..vision.silhouettes import segment_frames
    from ..vision.visual_hull import HullCarver

    metrics: dict = {}
    gt = take.ground_truth_dir if take.ground_truth_dir is not None and (take.ground_truth_dir / "labels").is_dir() else None
    with log.stage("hull tables", progress) as note:
        carver = HullCarver.from_config(rig, cfg.visual_hull)
        note["text"] = (f"{'x'.join(map(str, carver.grid_shape))} voxels of {carver.voxel_size * 100:g} cm "
                        f"in {carver.volume}, built in {carver.build_seconds:.1f} s")
    nx, ny, nz = carver.grid_shape

    def cell_keys(ijk):  # linear cell index, for set operations between voxel lists
        return (ijk[:, 0].astype(np.int64) * ny + ijk[:, 1]) * nz + ijk[:, 2]
    model = poses = None
    if gt is not None and (gt / "model.json").exists() and (gt / "poses.json").exists():
        model = BodyModel.load_json(gt / "model.json")
        poses = [Pose.from_dict(d) for d in json.loads((gt / "poses.json").read_text())["poses"]]
    ious = {c.name: [] for c in rig}
    counts, missed, over, missing_views = [], [], [], 0
    bu_prev, bu_ok, bu_reasons, bu_err, t_bu = None, 0, {}, [], 0.0
    gt_joints = None
    if gt is not None and (gt / "joints.csv").exists():
        gt_frames, gt_J = read_joints_csv(gt / "joints.csv")
        gt_joints = dict(zip(gt_frames.tolist(), gt_J))
    sheets_masks, sheets_hull = [], {}
    it = frames
    if progress:
        from tqdm import tqdm

        it = tqdm(frames, desc="silhouettes, hull, bottom-up", unit="frame")
    with log.stage("per-frame stages", False) as note:
        t_sil = t_hull = 0.0
        for f in it:
            imgs = read_frame(take, f, cfg.take.image_scale)
            t0 = time.perf_counter()
            res = segment_frames(models, imgs)
            t1 = time.perf_counter()
            hull = carver.carve_frame(res.masks, allow_empty=True)
            t2 = time.perf_counter()
            t_sil += t1 - t0
            t_hull += t2 - t1
            missing_views += len(hull.missing)
            vox = hull.voxels
            counts.append(vox.count)
            if gt is not None:
                for cam, m in zip(rig, res.masks):
                    lab = cv2.imread(str(gt / "labels" / cam.name / f"{f:06d}.png"), cv2.IMREAD_UNCHANGED)
                    if lab is not None and lab.shape == m.shape:
                        ious[cam.name].append(label_iou(m, lab))
            if model is not None and f < len(poses):
                true = ground_truth_voxels(model, poses[f], carver.origin, carver.voxel_size, carver.grid_shape)
                missed.append(int((~np.isin(cell_keys(true), cell_keys(vox.indices))).sum()))
                over.append(vox.count / max(len(true), 1))
            t3 = time.perf_counter()
            if hull.rejected:        # over [visual_hull] max_voxels
                bu = rejected_frame(vox, hull.rejected, previous=bu_prev)
            else:
                bu = bottom_up(vox, config=cfg.bottom_up, previous=bu_prev,
                               max_voxels=cfg.visual_hull.max_voxels) if vox.count else None
            t_bu += time.perf_counter() - t3
            if bu is not None:
                bu_prev = bu
                if bu.ok:
                    bu_ok += 1
                    if gt_joints is not None and f in gt_joints:
                        bu_err.append(np.linalg.norm(bu.joints - gt_joints[f], axis=1).mean() * 1000)
                else:
                    key = bu.reason.split("(")[0].split(":")[0].strip()[:70]
                    bu_reasons[key] = bu_reasons.get(key, 0) + 1
            if f in show and bu is not None and bu.eigenmap is not None:
                p = log.output(out / f"bottomup_frame{f:06d}.png",
                               f"frame {f}: Laplacian eigenspace with the chains' splines, voxels by chain"
                               + ("" if bu.ok else f" (rejected: {bu.reason})"))
                plot_frame(bu, p)
            if f in show:
                sheets_masks += [_overlay(im, m)
                                 for im, m in zip(imgs, res.masks)]
                sheets_hull[f] = (imgs, vox)
        n = max(len(frames), 1)
        note["text"] = f"{n} frames"
    log.rows.append(("silhouettes", t_sil, f"{n / max(t_sil, 1e-9):.1f} frames/s ({len(rig)} cameras)"))
    log.rows.append(("visual hull", t_hull, f"{n / max(t_hull, 1e-9):.1f} frames/s, median {int(np.median(counts))} voxels"
                     + (f", {missing_views} degenerate masks" if missing_views else "")))
    log.rows.append(("bottom-up", t_bu, f"{bu_ok} of {n} frames registered"
                     + (f"; rejected: {', '.join(f'{k} ({v})' for k, v in sorted(bu_reasons.items()))}" if bu_reasons else "")))
    if progress:
        for row in log.rows[-3:]:
            print(f"[{row[0]}] {row[1]:.2f} s  {row[2]}", flush=True)
    titles = [f"{c.name}  frame {f}" for f in show for c in rig]
    p = log.output(out / "silhouettes.png", "silhouette masks (green) over the images")
    save_png(p, contact_sheet(sheets_masks, titles, cols=min(len(rig), 4)))
    for f, (imgs, vox) in sheets_hull.items():
        p = log.output(out / f"hull_frame{f:06d}.png", f"visual hull of frame {f} projected into every camera")
        save_png(p, contact_sheet([draw_voxels(im, cam, vox) for im, cam in zip(imgs, rig)],
                                  [f"{cam.name}  hull frame {f}" for cam in rig], cols=min(len(rig), 4)))
    mid = show[len(show) // 2]
    p = log.output(out / f"hull_frame{mid:06d}.ply", "the hull as a point cloud (File > Import > PLY in Blender)")
    sheets_hull[mid][1].to_ply(p)
    metrics["silhouettes_fps"] = len(frames) / max(t_sil, 1e-9)
    metrics["hull_fps"] = len(frames) / max(t_hull, 1e-9)
    metrics["hull_median_voxels"] = int(np.median(counts))
    if any(ious.values()):
        per = {c: float(np.mean(v)) for c, v in ious.items() if v}
        metrics["silhouette_iou_min_camera"] = min(per.values())
        metrics["silhouette_iou_per_camera"] = {c: round(v, 4) for c, v in per.items()}
    metrics["bottomup_registration_rate"] = bu_ok / n
    if bu_err:
        metrics["bottomup_joint_error_mm"] = float(np.mean(bu_err))
    if missed:
        metrics["hull_missed_true_voxels_total"] = int(np.sum(missed))
        metrics["hull_overestimate_median"] = float(np.median(over))
    return metrics


def _overlay(image, mask):
    from ..io.images import overlay_mask

    return overlay_mask(image, mask, (0, 255, 0), 0.45)
