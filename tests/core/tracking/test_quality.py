"""Quality checks without ground truth: model-silhouette IoU and left/right swaps."""
from __future__ import annotations

import json

import numpy as np

from mocap.core.model.body_model import JOINTS
from mocap.core.model.anthropometry import default_model
from mocap.core.io.camera import look_at
from mocap.core.tracking.quality import TakeQuality, left_right_swaps, mask_iou, model_mask, write_quality


def test_mask_iou_analytic_and_resized():
    a = np.zeros((100, 200), bool)
    b = np.zeros((100, 200), bool)
    a[10:50, 20:100] = True            # 40 x 80
    b[30:70, 20:100] = True            # overlap 20 x 80
    assert abs(mask_iou(a, b) - 1600 / 4800) < 1e-12
    big = np.kron(a, np.ones((2, 2), bool))           # the same mask at twice the size
    assert abs(mask_iou(big, b) - 1600 / 4800) < 1e-12
    assert np.isnan(mask_iou(None, b))
    assert mask_iou(np.zeros_like(a), np.zeros_like(b)) == 1.0


def test_model_mask_agrees_with_itself_and_not_with_a_moved_model():
    model = default_model(1.75)
    cam = look_at("c", eye=(0.0, -4.0, 1.0), target=(0.0, 0.0, 0.9), size=(320, 240), fov_x_deg=50)
    pose = model.standing_pose()
    full = model_mask(model, cam, pose, scale=1.0)
    half = model_mask(model, cam, pose, scale=0.5)
    assert half.shape == (120, 160) and full.any()
    assert mask_iou(full, half) > 0.85                # the same body at half resolution
    moved = model.standing_pose((0.6, 0.0))
    assert mask_iou(full, model_mask(model, cam, moved, scale=1.0)) < 0.1


def _walk(F=30):
    """Joints of a walk along +Y: left limbs at x = +0.2, right at -0.2."""
    t = np.arange(F)
    J = np.zeros((F, len(JOINTS), 3))
    for k, n in enumerate(JOINTS):
        x = 0.2 if n.startswith("l_") else -0.2 if n.startswith("r_") else 0.0
        J[:, k, 0] = x
        J[:, k, 1] = 0.02 * t
        J[:, k, 2] = 1.0 - 0.05 * k
    return J


def test_left_right_swaps_found_where_the_legs_change_sides():
    J = _walk()
    lr = left_right_swaps(J)
    assert lr["swaps"] == {"arms": [], "legs": []} and lr["consistency"] == 1.0
    assert lr["transitions"] == 29
    S = J.copy()
    li, ri = [JOINTS.index("l_knee"), JOINTS.index("l_ankle")], [JOINTS.index("r_knee"), JOINTS.index("r_ankle")]
    S[12:, li], S[12:, ri] = J[12:, ri], J[12:, li]         # the legs swap at frame 12 and stay
    lr = left_right_swaps(S)
    assert lr["swaps"] == {"arms": [], "legs": [12]}
    assert abs(lr["consistency"] - 28 / 29) < 1e-12
    S[5] = np.nan                                             # NaN frames are skipped
    assert left_right_swaps(S)["transitions"] == 27


def test_write_quality_files(tmp_path):
    F = 6
    iou = np.tile([0.8, 0.6], (F, 1))
    iou[2, 1] = np.nan
    q = TakeQuality(np.arange(F), ["a", "b"], iou, iou - 0.1, np.array([0, 0, 1, 1, 0, 0], bool),
                    left_right_swaps(_walk(F)))
    s = q.summary_dict()
    assert s["iou_median"] == {"a": 0.8, "b": 0.6} and s["iou_median_min_camera"] == 0.6
    assert s["touching_frames"] == 2 and s["left_right_consistency"] == 1.0
    p_json, p_png = write_quality(tmp_path, q)
    data = json.loads(p_json.read_text())
    assert data["iou"][2][1] is None and data["touching"][2] is True
    assert p_png.stat().st_size > 1000
