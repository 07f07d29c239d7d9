"""What model acquisition gives (the model, the key-frame poses, diagnostics) and how it
is written to a folder (model.json, poses.json, summary.txt, report/).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..model.body_model import SEGMENTS, BodyModel
from .config import AcquisitionConfig

__all__ = ['Acquisition']


def _finite_or_none(x):
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class Acquisition:
    """The acquired model and the key-frame poses.

    Attributes
    ----------
    model : BodyModel
    key_frames : list of int
        Indices into the ``results`` given to :func:`acquire` (for :func:`acquire_take`:
        take frame numbers in ``frames``).
    poses : list of Pose
        Pose at each key frame.
    stature_m : float
        Stature of the acquired model, metres.
    stature_estimate_m : float
        The limb-length (anthropometric) estimate, metres.
    skeleton_residual_m : float
        RMS joint error of the skeleton-model fit, metres.
    residual_m : float
        RMS voxel-model fitting error (boundary voxels to the super-quadric surfaces), metres.
    rejected : dict
        Reason -> count of frames that could not be used (bottom-up rejections).
    n_frames : int
        Frames examined.
    history : dict
        "skeleton" and "voxels": RMS residual after each round, metres.
    frames : list of int
        Take frame number of each key frame (same as key_frames for :func:`acquire`).
    initial_model : BodyModel or None
        The model with the initial super-quadric estimate (before the voxel-model loop).
    skeleton_poses : list of Pose
        The key-frame poses of the skeleton-model fit (before the voxel-model loop).
    n_registered : int
        Frames that bottom-up registered.
    """

    model: BodyModel
    key_frames: list
    poses: list
    stature_m: float
    stature_estimate_m: float
    skeleton_residual_m: float
    residual_m: float
    rejected: dict
    n_frames: int
    history: dict = field(default_factory=dict)
    frames: list = field(default_factory=list)
    initial_model: BodyModel | None = None
    skeleton_poses: list = field(default_factory=list)
    n_registered: int = 0
    #: "acquired" (paper Section 3), "default" (too few registered frames: the average
    #: body at the stature measured from the hull height, :func:`fallback_acquisition`)
    #: or "silhouettes" (that average body with its stature and bone lengths then fitted
    #: to the silhouettes: :mod:`mocap.core.tracking.bone_lengths`)
    method: str = "acquired"

    def write(self, out_dir) -> dict:
        """Write ``model.json``, ``poses.json`` (the key-frame poses), ``summary.txt`` and
        the report pictures (``report/acquisition_*.png``, when made by
        :func:`acquire_prepared`) into the folder ``out_dir``; returns {name: path}."""
        from pathlib import Path

        Path(out_dir).mkdir(parents=True, exist_ok=True)
        return write_acquisition(self, out_dir)

    def summary_dict(self) -> dict:
        """The summary as JSON-ready numbers (metres) and lists."""
        return {"line": self.summary().splitlines()[0], "method": self.method,
                "key_frames": [int(f) for f in self.frames],
                "frames_examined": int(self.n_frames), "registered": int(self.n_registered),
                "rejected": {k: int(v) for k, v in self.rejected.items()},
                "stature_m": float(self.stature_m),
                "stature_estimate_m": float(self.stature_estimate_m),
                "bone_lengths_m": {k: float(v) for k, v in self.model.bone_lengths.items()},
                "skeleton_residual_m": _finite_or_none(self.skeleton_residual_m),
                "voxel_residual_m": _finite_or_none(self.residual_m)}

    def summary(self) -> str:
        """A few lines for the terminal."""
        m = self.model
        bl = m.bone_lengths
        n_rej = sum(self.rejected.values())
        if self.method == "default":
            lines = [f"default model (NOT acquired): bottom-up registered {self.n_registered} of "
                     f"{self.n_frames} frames examined, too few key frames; the average body at the "
                     f"stature {self.stature_m * 1000:.0f} mm measured from the subject's hull height"]
            for reason, c in sorted(self.rejected.items(), key=lambda kv: -kv[1]):
                lines.append(f"  rejected {c:4d}: {reason}")
            return "\n".join(lines)
        if self.method == "silhouettes":
            lines = [f"model acquired from the silhouettes: bottom-up registered {self.n_registered} of "
                     f"{self.n_frames} frames examined, too few for the key-frame acquisition; the average "
                     f"body's shape with its stature ({self.model.stature * 1000:.0f} mm) and bone lengths "
                     "fitted to the silhouettes"]
            for reason, c in sorted(self.rejected.items(), key=lambda kv: -kv[1]):
                lines.append(f"  rejected by bottom-up {c:4d}: {reason}")
            return "\n".join(lines)
        lines = [f"model acquisition: {len(self.key_frames)} key frames used of {self.n_frames} "
                 f"frames examined ({self.n_registered} registered by bottom-up; {n_rej} rejected)"]
        for reason, c in sorted(self.rejected.items(), key=lambda kv: -kv[1]):
            lines.append(f"  rejected {c:4d}: {reason}")
        lines.append(f"stature: {self.stature_m * 1000:.0f} mm (limb-length estimate "
                     f"{self.stature_estimate_m * 1000:.0f} mm)")
        names = ("trunk", "neck", "r_upper_arm", "r_forearm", "l_upper_arm", "l_forearm",
                 "r_thigh", "r_shank", "l_thigh", "l_shank")
        lines.append("bone lengths (mm): " + ", ".join(f"{n} {bl[n] * 1000:.0f}" for n in names if n in bl))
        sh = m.shape_array
        lines.append("radii x0/y0 (mm): " + ", ".join(
            f"{SEGMENTS[i]} {sh[i, 0] * 1000:.0f}/{sh[i, 1] * 1000:.0f}" for i in (0, 2, 3, 4, 9, 10)))
        lines.append(f"fit residual: skeleton {self.skeleton_residual_m * 1000:.1f} mm RMS, "
                     f"voxels {self.residual_m * 1000:.1f} mm RMS")
        return "\n".join(lines)


def commit_dir(tmp, out) -> None:
    """Move everything in ``tmp`` into ``out`` (replacing same-named entries), then
    remove ``tmp``; a fresh ``out`` is a single rename."""
    import os
    import shutil
    from pathlib import Path

    tmp, out = Path(tmp), Path(out)
    if not out.exists():
        os.replace(tmp, out)
        return
    for entry in tmp.iterdir():
        dest = out / entry.name
        if dest.is_dir() and not dest.is_symlink():
            shutil.rmtree(dest)
        elif dest.exists() or dest.is_symlink():
            dest.unlink()
        os.replace(entry, dest)
    tmp.rmdir()


def write_acquisition(acq: Acquisition, out_dir) -> dict:
    """Write model.json, poses.json (key frames), summary.txt and report/ into
    ``out_dir`` (which must exist); returns {name: path}."""
    from pathlib import Path

    from ..io.frames import read_frame
    from ..model.poses import PoseSequence, write_poses_json

    out = Path(out_dir)
    prep = getattr(acq, "_prep", None)
    results = getattr(acq, "_results", None)
    acfg = getattr(acq, "_config", None) or AcquisitionConfig()
    fps = float(getattr(prep.take, "fps", 30.0) or 30.0) if prep is not None else 30.0
    written = {"model": acq.model.save_json(out / "model.json") or out / "model.json"}
    (out / "summary.txt").write_text(acq.summary() + "\n")
    written["summary"] = out / "summary.txt"
    if not acq.poses:                      # default model: no key frames, no key poses
        return written
    written["poses"] = write_poses_json(out / "poses.json", PoseSequence.from_poses(
        acq.poses, frames=acq.frames, fps=fps))
    (out / "summary.txt").write_text(acq.summary() + "\n")
    written["summary"] = out / "summary.txt"
    if acfg.report_frames and results is not None:
        from .report import model_over_images, plot_model_over_voxels
        from ..io.images import save_png

        rep = out / "report"
        rep.mkdir(exist_ok=True)
        n = min(acfg.report_frames, len(acq.key_frames))
        pick = np.unique(np.linspace(0, len(acq.key_frames) - 1, n).round().astype(int))
        written["report_voxels"] = plot_model_over_voxels(
            acq.model, [acq.poses[i] for i in pick], [results[acq.key_frames[i]] for i in pick],
            rep / "acquisition_model_over_voxels.png",
            titles=[f"frame {acq.frames[i]}" for i in pick], initial_model=acq.initial_model,
            initial_poses=[acq.skeleton_poses[i] for i in pick])
        if prep is not None:
            for i in pick:
                f = acq.frames[i]
                imgs = read_frame(prep.take, f, prep.scale)
                sheet = model_over_images(acq.model, acq.poses[i], prep.rig, imgs, title=f"frame {f}")
                written[f"report_images_{f}"] = save_png(rep / f"acquisition_model_{f:06d}.png", sheet)
    return written
