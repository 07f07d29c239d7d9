"""The report folder of ``mocap calibrate``: numbers and pictures to judge a calibration.

``summary.json`` / ``summary.txt``
    Reprojection error per camera (median, 95th percentile, RMS, pixels), frames seen,
    lens-calibration views, dropped outliers, the spanning tree and the world frame.
``rig.png``
    The cameras (centres, viewing directions) and the adjusted board poses (outlines),
    world metres, from above (X-Y) and from the side (X-Z): a wrong scale, a mirrored
    camera or a floor at an angle shows at a glance.
``coverage.png``
    Per camera, every detected corner of the take in its image frame and their convex hull
    with the fraction of the image it covers; cameras the calibration warns about (less
    than ``min_coverage``: distortion poorly determined) are titled in red.
``detections/<camera>_<frame>.png``
    A few frames per camera with the detected corners (green) and the corners reprojected
    through the calibration (red crosses): the two should coincide.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["write_report"]


def write_report(result, footage, det, out_dir, *, frames_per_camera: int = 2) -> Path:
    """Write the report of a :class:`~.calibrate.CalibrationResult`; return the folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(result.to_dict(), indent=1), encoding="utf-8")
    (out / "summary.txt").write_text(result.summary() + "\n", encoding="utf-8")
    _rig_picture(result, out / "rig.png")
    _coverage_picture(result, det, out / "coverage.png")
    _detection_pictures(result, footage, det, out / "detections", frames_per_camera)
    return out


def _rig_picture(result, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    board = result.board
    w, h = board.size_m
    outline = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0], [0, 0, 0]], float)
    centres = result.rig.centers
    axes = np.array([c.axis for c in result.rig])
    span = max(np.ptp(centres, axis=0).max(), 1.0)
    fig, axs = plt.subplots(1, 2, figsize=(12, 6))
    for ax, (i, j), title in zip(axs, ((0, 1), (0, 2)), ("from above (X-Y)", "from the side (X-Z)")):
        step = max(1, len(result.frames) // 60)
        for R, t in zip(result.board_R[::step], result.board_t[::step]):
            p = outline @ R.T + t
            ax.plot(p[:, i], p[:, j], color="0.6", lw=0.6)
        ax.scatter(centres[:, i], centres[:, j], c="C0", s=30, zorder=3)
        ax.quiver(centres[:, i], centres[:, j], axes[:, i], axes[:, j], color="C0", angles="xy",
                  scale_units="xy", scale=2.0 / (0.15 * span), width=0.004, zorder=3)
        for c, cam in zip(centres, result.rig):
            ax.annotate(cam.name, (c[i], c[j]), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("XYZ"[i] + " (m)")
        ax.set_ylabel("XYZ"[j] + " (m)")
        ax.set_title(title)
        ax.grid(True, lw=0.3)
    fig.suptitle(f"{len(result.rig)} cameras, {len(result.frames)} board poses; world: {result.world[:70]}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _coverage_picture(result, det, path: Path) -> None:
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    C = len(det.names)
    cols = min(4, C)
    rows = (C + cols - 1) // cols
    fig, axs = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False)
    warned = {w.split("'")[1] for w in result.warnings if "'" in w}
    for k, name in enumerate(det.names):
        ax = axs[k // cols][k % cols]
        w, h = det.sizes[k]
        uv = det.uv[det.cam == k]
        ax.add_patch(plt.Rectangle((0, 0), w, h, fill=False, color="0.3", lw=1))
        if len(uv):
            ax.scatter(uv[:, 0], uv[:, 1], s=0.5, color="C0", alpha=0.4, rasterized=True)
        if len(uv) >= 3:
            hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)
            hull = np.vstack([hull, hull[:1]])
            ax.plot(hull[:, 0], hull[:, 1], color="C1", lw=1)
        cover = result.per_camera.get(name, {}).get("coverage", float("nan"))
        ax.set_title(f"{name}: {100 * cover:.0f} % covered", fontsize=9,
                     color="red" if name in warned else "black")
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    for k in range(C, rows * cols):
        axs[k // cols][k % cols].axis("off")
    fig.suptitle("detected corners over the take (hull in orange); cover the whole image, corners included",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _detection_pictures(result, footage, det, folder: Path, n: int) -> None:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    obj = result.board.object_points
    for k, cam in enumerate(result.rig):
        views = det.views(k)
        if not views:
            continue
        best = sorted(views, key=lambda f: -len(views[f][0]))
        picks = sorted(set(best[: max(1, 3 * n)][:: 3][:n]))
        reader = footage.sources[k].reader()
        try:
            for f in picks:
                img = reader.read(f)
                if img.ndim == 2:
                    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
                ids, uv = views[f]
                j = np.nonzero(result.frames == f)[0]
                for p in uv:
                    cv2.circle(img, (int(round(p[0])), int(round(p[1]))), 4, (0, 200, 0), 1, cv2.LINE_AA)
                if j.size:
                    R, t = result.board_R[j[0]], result.board_t[j[0]]
                    proj = cam.project(obj[ids] @ R.T + t)
                    for p in proj:
                        x, y = int(round(p[0])), int(round(p[1]))
                        cv2.drawMarker(img, (x, y), (0, 0, 255), cv2.MARKER_CROSS, 7, 1)
                cv2.putText(img, f"{cam.name} frame {f}: {len(ids)} corners", (8, 20),
                            cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 255, 255), 1, cv2.LINE_AA)
                cv2.imwrite(str(folder / f"{cam.name}_{f:06d}.png"), img)
        finally:
            reader.close()
