"""Model acquisition end to end (acquisition.stage: paper Section 3, Figures 7, 9, 10) against ground truth."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mocap.core.acquisition import stage as acquire_stage
from mocap.core.acquisition.stage import acquire
from mocap.core.acquisition.config import AcquisitionConfig, AcquisitionError
from mocap.core.acquisition.skeleton_fit import model_with_offsets
from mocap.core.acquisition.voxel_fit import fit_voxel_model
from mocap.core.model.body_model import JOINTS
from mocap.core.model.angles import JOINT_ANGLES, joint_angles_deg
from mocap.core.model.body_model import Pose
from mocap.core.model.anthropometry import default_model
from mocap.core.bottomup.registration import bottom_up, key_poses, voxelize_body
from mocap.core.errors import MocapError


def _angle_errors(a: Pose, b: Pose, skip=()) -> np.ndarray:
    x, y = joint_angles_deg(a), joint_angles_deg(b)
    return np.array([abs(x[k] - y[k]) for k in JOINT_ANGLES if k not in skip])


def _fake(ok: bool, joints=None, reason=""):
    return SimpleNamespace(ok=ok, reason=reason, skeleton=object() if ok else None,
                           joints=joints if joints is not None else np.full((15, 3), np.nan))


def test_too_few_key_frames_is_a_clear_error(model):
    res = [_fake(False, reason="chains do not attach as legs")] * 7 + \
          [_fake(False, reason="a limb touches the trunk")] * 2 + [None] + \
          [_fake(True, model.joints(model.standing_pose()))] * 2
    with pytest.raises(AcquisitionError) as e:
        acquire(res, AcquisitionConfig(min_key_frames=5))
    msg = str(e.value)
    assert isinstance(e.value, MocapError)
    assert "found 2 of 12 frames" in msg
    assert "7 x chains do not attach as legs" in msg and "2 x a limb touches the trunk" in msg
    assert "1 x no voxels" in msg


def test_frames_to_examine_keep_a_short_take_whole():
    cfg = AcquisitionConfig()                     # frame_stride 2, n_key_frames 20
    assert cfg.frames_to_examine(range(20)) == list(range(20))       # 20 key poses: all
    assert cfg.frames_to_examine(range(79)) == list(range(79))
    assert cfg.frames_to_examine(range(90)) == list(range(0, 90, 2))
    assert cfg.frames_to_examine(range(10, 310)) == list(range(10, 310, 2))
    assert AcquisitionConfig(frame_stride=5, max_frames=7).frames_to_examine(range(300)) == \
        list(range(0, 35, 5))


def test_acquire_from_synthetic_voxels_recovers_the_body(monkeypatch):
    """Key poses of a subject whose proportions differ from the average (long forearms,
    short thighs, heavier build), voxelised at 2 cm, through bottom-up and acquisition."""
    seen = {}
    fit = fit_voxel_model

    def spy(*args, **kw):
        seen.update(kw)
        return fit(*args, **kw)
    monkeypatch.setattr(acquire_stage, "fit_voxel_model", spy)
    true = default_model(1.66, 1.15)
    o = true.offset_array.copy()
    o[[4, 7], 2] *= 1.05          # upper arms (elbow offsets)
    o[[10, 13], 2] *= 0.96        # thighs (knee offsets)
    true = model_with_offsets(true, o)
    poses = key_poses(true, 8, seed=21, voxel_size=0.02)
    res = [bottom_up(voxelize_body(true, p, 0.02)[0]) for p in poses]
    assert sum(r.ok for r in res) >= 7
    cfg = AcquisitionConfig(n_key_frames=8, min_key_frames=5, stature_steps=5,
                              skeleton_iterations=5, shape_iterations=3)
    acq = acquire(res, cfg)
    assert len(acq.key_frames) == len(acq.poses) >= 7
    assert abs(acq.stature_m - true.stature) < 0.02
    bt, bm = true.bone_lengths, acq.model.bone_lengths
    for name in ("trunk", "r_upper_arm", "r_thigh", "r_shank", "l_thigh"):
        assert abs(bm[name] - bt[name]) < 0.03, (name, bm[name], bt[name])
    # the build: trunk, thigh and shank radii within 12 %
    st, sa = true.shape_array, acq.model.shape_array
    for i in (0, 9, 10, 12, 13):
        assert np.all(np.abs(sa[i, :2] / st[i, :2] - 1) < 0.12), (i, sa[i, :2], st[i, :2])
    err = np.concatenate([_angle_errors(poses[k], p) for k, p in zip(acq.key_frames, acq.poses)])
    assert np.median(err) < 3.0 and err.mean() < 6.0
    assert acq.residual_m < 0.012
    assert "key frames used" in acq.summary()
    # floor_ankles: the soles lie the ankle height (of the limbs' stature) below the ankles
    from mocap.core.model.anthropometry import ANTHROPOMETRIC_RATIOS
    from mocap.core.model.body_model import JOINTS
    h = seen["foot_height_m"]
    assert h == pytest.approx(ANTHROPOMETRIC_RATIOS["ankle_height"] * true.stature, rel=0.05)
    _, bot = acq.model._rest_extents()
    ankle = acq.model.joints(Pose.zero())[JOINTS.index("r_ankle"), 2]
    assert ankle - bot[11] == pytest.approx(h, abs=1e-9)


def test_fallback_is_the_average_body_at_the_hull_height_and_says_so(tmp_path):
    from mocap.core.acquisition.stage import (fallback_acquisition, stature_from_hull_and_poses,
                                              stature_from_hull_heights)

    h = [1.78, 1.80, 1.79, 1.20, 1.30, 1.81, 1.25]        # crouching frames
    assert stature_from_hull_heights(h) == pytest.approx(np.mean([1.78, 1.79, 1.80, 1.81]))
    # a range-of-motion take: standing, arms overhead, bending, crouching
    rom = [1.62, 1.62, 1.92, 1.61, 1.94, 1.63, 2.0, 1.56, 1.34, 1.62, 1.26, 1.42, 1.62]
    assert stature_from_hull_heights(rom) == pytest.approx(1.62, abs=0.01)
    assert stature_from_hull_heights([2.6, 2.7, 2.5]) == 2.1   # limited to a human range
    assert stature_from_hull_heights([]) == 1.75
    acq = fallback_acquisition(h, [None, None], 0)
    assert acq.method == "default" and abs(acq.model.stature - stature_from_hull_heights(h)) < 1e-6
    # with the registered poses' extents: upright frames keep their cluster's height
    extents = [1.75, 1.75, 1.76, 1.18, np.nan, 1.75, 1.22]
    assert stature_from_hull_and_poses(h, extents, 1.75) == pytest.approx(stature_from_hull_heights(h))
    assert acq.key_frames == [] and acq.n_registered == 0
    s = acq.summary_dict()
    assert s["method"] == "default" and "NOT acquired" in s["line"]
    assert s["skeleton_residual_m"] is None
    assert s["rejected"] == {"no voxels (empty visual hull)": 2}
    w = acq.write(tmp_path)
    assert (tmp_path / "model.json").exists() and "NOT acquired" in (tmp_path / "summary.txt").read_text()
    assert "poses" not in w


def test_stature_from_bending_frames_scales_each_by_its_pose():
    """An exercise without an upright frame: the hull heights' mode is short, and the
    registered poses' extents (a model of 1.70 m, each pose shortening it) scale every
    frame's height back to the body's 1.80 m (within the hull's 2 cm voxel)."""
    from mocap.core.acquisition.stage import stature_from_hull_and_poses, stature_from_hull_heights

    rng = np.random.default_rng(3)
    shorten = rng.uniform(0.90, 0.97, 25)               # each frame bends a little
    heights = np.round(1.80 * shorten / 0.02) * 0.02     # the hull's 2 cm voxels
    extents = 1.70 * shorten
    extents[:3] = np.nan                                 # frames without a pose
    assert 1.80 - stature_from_hull_heights(heights) > 0.05
    assert stature_from_hull_and_poses(heights, extents, 1.70) == pytest.approx(1.80, abs=0.02)
    with pytest.raises(ValueError, match="25 hull heights but 3"):
        stature_from_hull_and_poses(heights, extents[:3], 1.70)
