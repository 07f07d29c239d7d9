"""Pictures of an acquired body model (paper Figures 9 and 10).

* :func:`plot_model_over_voxels`: per key frame, the registered voxels, the model in its
  fitted pose drawn over them (as in the paper's Figure 10 (c, d)), and the bottom-up
  skeleton's joints beside the model's joints (Figure 9);
* :func:`model_over_images`: the posed model rendered into every camera and blended
  over the images, one contact sheet per key frame.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..model.body_model import JOINTS, PARENTS, SEGMENTS, BodyModel, Pose

__all__ = ["plot_model_over_voxels", "model_over_images", "SEGMENT_COLOURS"]

# one colour per segment (RGB 0..1): trunk grey, head yellow, right side warm, left cool
SEGMENT_COLOURS = np.array([
    (0.6, 0.6, 0.6), (0.9, 0.8, 0.3), (0.95, 0.85, 0.2),
    (0.85, 0.2, 0.2), (0.95, 0.45, 0.25), (1.0, 0.65, 0.4),
    (0.2, 0.35, 0.85), (0.25, 0.6, 0.95), (0.45, 0.8, 1.0),
    (0.7, 0.15, 0.5), (0.85, 0.3, 0.65), (0.95, 0.5, 0.8),
    (0.15, 0.55, 0.3), (0.3, 0.75, 0.4), (0.5, 0.9, 0.55),
])
_CHAIN_COLOURS = np.array([(0.55, 0.55, 0.55), (0.85, 0.75, 0.2), (0.85, 0.25, 0.2),
                           (0.2, 0.4, 0.85), (0.7, 0.2, 0.55), (0.2, 0.6, 0.3)])
_BONES_J = ((0, 1), (1, 2), (1, 3), (3, 4), (4, 5), (1, 6), (6, 7), (7, 8), (0, 9), (9, 10),
            (10, 11), (0, 12), (12, 13), (13, 14))


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _set_equal(ax, P: np.ndarray) -> None:
    lo, hi = P.min(axis=0), P.max(axis=0)
    c, r = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 0.05
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))


def plot_model_over_voxels(model: BodyModel, poses: Sequence[Pose], results: Sequence, path,
                           *, titles: Sequence[str] | None = None, max_points: int = 6000,
                           initial_model: BodyModel | None = None,
                           initial_poses: Sequence[Pose] | None = None) -> Path:
    """One row per key frame: (a) the registered voxels coloured by chain, (b) the model
    in its fitted pose over the voxels, (c) bottom-up skeleton joints (black) and the
    model's joints (red); with ``initial_model``, a column before (b) shows the model
    from the initial super-quadric estimate.  Writes a PNG, returns its path."""
    plt = _plt()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    rows = len(poses)
    cols = 4 if initial_model is not None else 3
    fig = plt.figure(figsize=(3.6 * cols, 3.6 * rows))
    rng = np.random.default_rng(0)
    for r, (pose, res) in enumerate(zip(poses, results)):
        P = res.voxels.centres
        lab = np.asarray(res.labels)
        sel = np.arange(len(P))
        if len(sel) > max_points:
            sel = np.sort(rng.choice(sel, max_points, replace=False))
        col = np.where(lab[sel, None] >= 0, _CHAIN_COLOURS[np.clip(lab[sel], 0, 5)], 0.85)
        panels = [("voxels (chains)", None, None)]
        if initial_model is not None:
            panels.append(("initial super-quadrics", initial_model,
                           initial_poses[r] if initial_poses is not None else pose))
        panels += [("model over voxels", model, pose), ("skeleton (black) / model joints (red)", "joints", pose)]
        for c, (name, mdl, ps) in enumerate(panels):
            ax = fig.add_subplot(rows, cols, r * cols + c + 1, projection="3d")
            ax.scatter(P[sel, 0], P[sel, 1], P[sel, 2], s=1.0, c=col if mdl is None else "0.7",
                       alpha=0.6 if mdl is None else 0.25, depthshade=False)
            if isinstance(mdl, BodyModel):
                mesh = mdl.mesh(ps, 12, 8)
                tris = mesh.vertices[mesh.faces]
                pc = Poly3DCollection(tris, facecolors=SEGMENT_COLOURS[mesh.face_segment],
                                      edgecolors="none", alpha=0.45)
                ax.add_collection3d(pc)
            elif mdl == "joints":
                Jb = res.joints
                Jm = model.joints(ps)
                for a, b in _BONES_J:
                    ax.plot(*np.stack([Jb[a], Jb[b]]).T, color="k", lw=1.5)
                    ax.plot(*np.stack([Jm[a], Jm[b]]).T, color="r", lw=1.5)
                ax.scatter(*Jm.T, color="r", s=8)
            _set_equal(ax, P)
            ax.view_init(elev=12, azim=-60)
            ax.set_xticks([]); ax.set_yticks([]); ax.set_zticks([])
            t = name if titles is None or c else f"{titles[r]}: {name}"
            ax.set_title(t, fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def model_over_images(model: BodyModel, pose: Pose, rig, images_bgr: Sequence[np.ndarray], *,
                      alpha: float = 0.5, title: str = "") -> np.ndarray:
    """The model rendered into every camera (segment colours, z-buffered) and blended over
    the images; returns one contact sheet (BGR uint8)."""
    import cv2

    from ..model.render import rasterize
    from ..io.images import as_bgr, contact_sheet

    mesh = model.mesh(pose, 20, 12)
    bgr = (SEGMENT_COLOURS[:, ::-1] * 255).astype(np.float32)
    tiles, names = [], []
    J = model.joints(pose)
    for cam, img in zip(rig.cameras if hasattr(rig, "cameras") else rig, images_bgr):
        im = as_bgr(img).astype(np.float32)
        ras = rasterize(cam, mesh.vertices, mesh.faces, mesh.face_segment)
        m = ras.label >= 0
        im[m] = (1 - alpha) * im[m] + alpha * bgr[ras.label[m]]
        out = np.clip(im, 0, 255).astype(np.uint8)
        uv = cam.project(J)
        for a, b in _BONES_J:
            pa, pb = uv[a], uv[b]
            if np.all(np.isfinite([*pa, *pb])):
                cv2.line(out, tuple(int(v) for v in pa), tuple(int(v) for v in pb), (0, 255, 255), 1,
                         cv2.LINE_AA)
        tiles.append(out)
        names.append(f"{title} {cam.name}".strip())
    return contact_sheet(tiles, names, cols=4)
