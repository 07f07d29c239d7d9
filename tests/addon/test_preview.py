"""The baked model seen through an imported camera lines up with the footage.

Footage: core's own rasteriser (``core.model.render``) paints the posed body into a camera
with fx != fy and an off-centre principal point, over a textured background, as an
image-sequence take.  The take is imported (cameras + footage), the model built and the
poses baked; Blender's Workbench render of each camera must cover the same pixels as
core's rasterisation (IoU).  The overlay pictures are also written to ``out/blender/``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out" / "blender"


def _make_take(ext, folder, model, seq):
    import cv2

    render, cam_mod = ext.render, ext.camera
    cams = []
    for k, (eye, size) in enumerate((((2.0, -1.7, 1.5), (400, 300)), ((-1.1, -2.4, 1.1), (300, 400)))):
        c = cam_mod.look_at(f"cam{k}", eye, (0, -0.3, 0.9), size=size, fov_x_deg=62)
        K = c.K.copy()
        K[1, 1] *= 1.04
        K[0, 2] += 9.0
        K[1, 2] -= 7.0
        cams.append(cam_mod.Camera(c.name, size, K, (), c.R, c.t))
    rig = cam_mod.Rig(tuple(cams))
    ext.calibration.write_toml(rig, folder / "calibration.toml")
    rng = np.random.default_rng(0)
    masks = {}
    for c in rig:
        (folder / "images" / c.name).mkdir(parents=True)
        bg = render.textured_background(c.size, rng, colour=True)
        for i in range(len(seq)):
            m = model.mesh(seq.pose(i))
            ras = render.rasterize(c, m.vertices, m.faces, m.face_segment)
            img = render.shade(ras, m.faces, m.vertices, background=bg, texture_coords_v3=m.vertex_local)
            cv2.imwrite(str(folder / "images" / c.name / f"{i:06d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            masks[c.name, i] = ras.mask
    return rig, masks


def test_workbench_render_lines_up_with_core_footage(ext, scene, tmp_path):
    import bpy

    model = ext.anthropometry.default_model(1.75)
    n = 4
    tr, rv = ext.smooth_motion(n, seed=5)
    tr[:, 2] = model.standing_pose().root_translation[2] + 0.05
    seq = ext.poses.PoseSequence(np.arange(n), tr, rv, None, fps=30)
    take = tmp_path / "take"
    rig, masks = _make_take(ext, take, model, seq)
    ext.poses.write_poses_json(tmp_path / "poses.json", seq)
    ext.headless.bake_take(tmp_path / "out", tmp_path / "poses.json", take_dir=take, outputs=())
    scene = bpy.context.scene
    preview = ext.mod("addon.preview")
    cams = ext.rig_import.camera_objects(scene)
    OUT.mkdir(parents=True, exist_ok=True)
    for obj in cams:
        for i in (0, n - 1):
            frame = 1 + i
            foot = preview.footage_frame(obj, frame)
            assert foot is not None and foot.shape[:2] == masks[obj.name, i].shape
            rgba = preview.render_rgba(scene, obj, frame=frame, antialias=False)
            blender_mask = rgba[..., 3] > 127
            core_mask = masks[obj.name, i]
            iou = (blender_mask & core_mask).sum() / (blender_mask | core_mask).sum()
            assert core_mask.sum() > 2000
            assert iou > 0.98, (obj.name, i, iou)     # measured: 0.9995 .. 1.0
        path = preview.render_overlay(scene, obj, OUT / f"overlay_{obj.name}_frame{frame:04d}.png", frame=frame)
        assert path.is_file()
    # the scene camera and resolution are restored after rendering
    assert scene.camera == cams[0]
