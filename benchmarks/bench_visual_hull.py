"""Visual hull: frames/s at 2 cm and 1 cm, against Open3D and a naive projection.

Scene: 8 cameras of 648 x 484 in a ring (``core.model.synthetic.ring_rig``, radius 3.6 m, no lens
distortion so that Open3D, which has no distortion model, sees the same geometry), the
project's super-quadric body (``core.model.anthropometry.default_model``) in several poses of the
synthetic motion, rasterised by ``core.model.render`` into exact masks, and the
2.4 x 2.4 x 2.2 m capture volume of DESIGN.md.

Figures (``run``), all measured side by side in one run:

* ``hull_fps_2cm``, ``hull_fps_1cm``: :class:`HullCarver` frames/s, the median over
  repeated frames (cycling through the poses), after the one-time look-up-table build.
* ``hull_lut_build_s_2cm``, ``hull_lut_build_s_1cm``, ``hull_lut_mb_*``: that build.
* ``hull_dense_lut_fps_2cm``: the same tables on one dense level (``levels=1``): a plain
  NumPy gather of every voxel, cameras with early exit.
* ``hull_naive_fps_2cm``: :func:`carve_reference`: every voxel projected with
  ``Camera.project`` in every frame.
* ``hull_open3d_fps_2cm``: Open3D 0.20 ``VoxelGrid.carve_silhouette`` (8 calls) on a dense
  grid; ``hull_open3d_dense_grid_s_2cm``: creating that grid (not counted in its fps);
  ``hull_speedup_vs_open3d`` = ``hull_fps_2cm / hull_open3d_fps_2cm``.  Skipped (and said
  so) when open3d cannot be imported.
* Sanity: ``hull_open3d_voxel_ratio_2cm`` (Open3D's voxel count / ours; Open3D keeps a
  voxel when any of its 8 corners is near the silhouette, so it is larger),
  ``hull_open3d_contains_ours_2cm`` (fraction of our voxels Open3D keeps).
* Accuracy: ``hull_overestimate_2cm`` / ``_1cm`` (hull voxels / voxels whose centre is in
  the body), ``hull_missed_body_voxels_2cm`` / ``_1cm`` (must be 0: the hull is
  conservative; voxels whose centre is within 1 mm of the analytic surface are counted
  apart in ``hull_missed_skin_voxels_*``, because the masks come from the body's
  triangle mesh, which lies up to about 1 mm inside it), ``hull_tolerance_cost_2cm`` (voxels with the default half-pixel rule /
  with the plain centre-pixel rule).

A picture of one frame's hull reprojected over the masks is written to
``out/visual_hull/hull_overlay.png``.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mocap.core.model.anthropometry import default_model  # noqa: E402
from mocap.core.model.render import rasterize  # noqa: E402
from mocap.core.model.synthetic import motion, ring_rig  # noqa: E402
from mocap.core.vision.visual_hull import CaptureVolume, HullCarver, carve_reference  # noqa: E402

SIZE = (648, 484)
VOLUME = CaptureVolume.around((0.0, 0.0), (2.4, 2.4, 2.2))
SKIN_M = 0.001


def _scene(n_frames: int):
    rig = ring_rig(8, size=SIZE, distortion=False)
    model = default_model()
    poses = motion(model, max(n_frames, 2) * 10, 30.0)[::10][:n_frames]
    frames = []
    for pose in poses:
        mesh = model.mesh(pose)
        frames.append([rasterize(cam, mesh.vertices, mesh.faces, mesh.face_segment).mask for cam in rig])
    return rig, model, poses, frames


def _median_frame_s(fn, frames, repeats: int) -> float:
    fn(frames[0])                                   # warm caches
    times = []
    for i in range(repeats):
        m = frames[i % len(frames)]
        t0 = time.perf_counter()
        fn(m)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _truth_stats(model, pose, vox, voxel_size):
    """(missed body voxels, missed skin voxels, hull / body) for one frame.

    Body voxels: centre inside the analytic super-quadrics.  The masks are rendered from
    the body's triangle mesh, whose faces lie up to about a millimetre inside the
    analytic surface, so a voxel centre within ``SKIN_M`` of the surface may be outside
    the mesh's silhouette: those are counted apart ("skin"), the others must all be kept.
    """
    origin, shape = VOLUME.grid(voxel_size)
    mesh = model.mesh(pose)
    lo = np.maximum(np.floor((mesh.vertices.min(0) - origin) / voxel_size).astype(int) - 3, 0)
    hi = np.minimum(np.ceil((mesh.vertices.max(0) - origin) / voxel_size).astype(int) + 4, shape)
    ijk = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
    body = ijk[model.inside(pose, origin + ijk * voxel_size) >= 0]
    occ = vox.occupancy()
    lost = body[~occ[tuple(body.T)]]
    depth = -model.surface_distance(pose, origin + lost * voxel_size) if len(lost) else np.zeros(0)
    skin = int(np.count_nonzero(depth < SKIN_M))
    return len(lost) - skin, skin, vox.count / max(len(body), 1)


def _open3d(rig, frames, ours, repeats: int) -> dict[str, float]:
    try:
        import open3d as o3d
    except Exception as exc:  # ImportError, or a missing shared library (libusb)
        print(f"   open3d not available ({exc.__class__.__name__}: {exc}); Open3D figures skipped "
              "(pip install open3d==0.20.0; apt-get install -y libusb-1.0-0)")
        return {}
    params = []
    for cam in rig:
        p = o3d.camera.PinholeCameraParameters()
        K = cam.K
        p.intrinsic = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        E = np.eye(4)
        E[:3, :3], E[:3, 3] = cam.R, cam.t
        p.extrinsic = E
        params.append(p)
    # carve_silhouette reads masks with Image.FloatValueAt, which needs one float32 channel
    images = [[o3d.geometry.Image(m.astype(np.float32)) for m in f] for f in frames]
    size = VOLUME.size

    def dense():
        return o3d.geometry.VoxelGrid.create_dense(VOLUME.lo, np.zeros(3), 0.02, *size)

    dense_s, carve_s, grids = [], [], []
    for i in range(repeats):
        t0 = time.perf_counter()
        g = dense()
        t1 = time.perf_counter()
        for img, p in zip(images[i % len(images)], params):
            g.carve_silhouette(img, p, keep_voxels_outside_image=False)
        t2 = time.perf_counter()
        dense_s.append(t1 - t0)
        carve_s.append(t2 - t1)
        if i < len(frames):
            grids.append(g)
    g = grids[0]
    idx = np.array([v.grid_index for v in g.get_voxels()], dtype=np.int64).reshape(-1, 3)
    theirs = {tuple(i) for i in idx.tolist()}
    mine = {tuple(i) for i in ours.indices.tolist()}
    fps = 1.0 / float(np.median(carve_s))
    return {"hull_open3d_fps_2cm": fps,
            "hull_open3d_dense_grid_s_2cm": float(np.median(dense_s)),
            "hull_open3d_voxel_ratio_2cm": len(theirs) / max(len(mine), 1),
            "hull_open3d_contains_ours_2cm": len(mine & theirs) / max(len(mine), 1)}


def _picture(rig, masks, vox, path: Path) -> None:
    """Each voxel drawn as a disc of its projected size: yellow where hull and mask agree,
    red where only the hull projects (its over-estimate), green where only the mask is
    (the hull would miss it: only specks between the discs, and any part of the body
    outside the capture volume, e.g. a foot of the synthetic motion below the floor))."""
    import cv2

    from mocap.core.io.images import contact_sheet, save_png

    tiles, titles = [], []
    P = vox.centres
    for cam, m in list(zip(rig, masks))[:4]:
        uv = cam.project(P)
        r = np.maximum(1, np.rint(0.5 * cam.K[0, 0] * vox.voxel_size / cam.depth(P))).astype(int)
        hull = np.zeros(m.shape, np.uint8)
        for (u, v), rr in zip(np.rint(uv).astype(int), r):
            cv2.circle(hull, (int(u), int(v)), int(rr), 1, -1)
        hull = hull.astype(bool)
        img = np.full(m.shape + (3,), 40, np.uint8)
        img[hull & m] = (0, 220, 220)
        img[hull & ~m] = (0, 0, 255)
        img[m & ~hull] = (0, 200, 0)
        y0, x0 = np.argwhere(m).min(0) - 12
        y1, x1 = np.argwhere(m).max(0) + 12
        tiles.append(img[max(y0, 0):y1, max(x0, 0):x1])
        titles.append(cam.name)
    save_png(path, contact_sheet(tiles, titles, cols=4, cell_width=300))


def run(quick: bool = False) -> dict[str, float]:
    n_frames = 3 if quick else 6
    rig, model, poses, frames = _scene(n_frames)
    out: dict[str, float] = {}

    # -- 2 cm: ours, dense single level, naive, tolerance cost, accuracy
    t0 = time.perf_counter()
    c2 = HullCarver(rig, VOLUME, 0.02)
    out["hull_lut_build_s_2cm"] = time.perf_counter() - t0
    out["hull_lut_mb_2cm"] = c2.nbytes / 2 ** 20
    s = _median_frame_s(c2.carve, frames, 60 if quick else 300)
    out["hull_fps_2cm"] = 1.0 / s
    out["hull_frame_ms_2cm"] = 1e3 * s
    v2 = c2.carve(frames[0])
    out["hull_voxels_2cm"] = v2.count
    missed, skin, over = _truth_stats(model, poses[0], v2, 0.02)
    out["hull_missed_body_voxels_2cm"], out["hull_missed_skin_voxels_2cm"] = missed, skin
    out["hull_overestimate_2cm"] = over
    c0 = HullCarver(rig, VOLUME, 0.02, tolerance_px=0)
    out["hull_tolerance_cost_2cm"] = v2.count / c0.carve(frames[0]).count
    del c0
    dense = HullCarver(rig, VOLUME, 0.02, levels=1)
    out["hull_dense_lut_fps_2cm"] = 1.0 / _median_frame_s(dense.carve, frames, 10 if quick else 40)
    del dense
    ref = carve_reference(rig, VOLUME, 0.02, frames[0])
    out["hull_reference_equal_2cm"] = float({tuple(i) for i in ref.indices.tolist()}
                                            == {tuple(i) for i in v2.indices.tolist()})
    out["hull_naive_fps_2cm"] = 1.0 / _median_frame_s(
        lambda m: carve_reference(rig, VOLUME, 0.02, m), frames, 2 if quick else 5)
    _picture(rig, frames[0], v2, ROOT / "out" / "visual_hull" / "hull_overlay.png")

    # -- Open3D on the same masks
    o3 = _open3d(rig, frames, v2, 2 if quick else 4)
    out.update(o3)
    if o3:
        out["hull_speedup_vs_open3d"] = out["hull_fps_2cm"] / o3["hull_open3d_fps_2cm"]
    del c2

    # -- 1 cm
    t0 = time.perf_counter()
    c1 = HullCarver(rig, VOLUME, 0.01)
    out["hull_lut_build_s_1cm"] = time.perf_counter() - t0
    out["hull_lut_mb_1cm"] = c1.nbytes / 2 ** 20
    s = _median_frame_s(c1.carve, frames, 30 if quick else 120)
    out["hull_fps_1cm"] = 1.0 / s
    out["hull_frame_ms_1cm"] = 1e3 * s
    v1 = c1.carve(frames[0])
    out["hull_voxels_1cm"] = v1.count
    missed, skin, over = _truth_stats(model, poses[0], v1, 0.01)
    out["hull_missed_body_voxels_1cm"], out["hull_missed_skin_voxels_1cm"] = missed, skin
    out["hull_overestimate_1cm"] = over
    del c1
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=1))
