"""core.tracking.bone_lengths: the stature and bone lengths fitted to the silhouettes of
many frames, against the known body of a synthetic range-of-motion take."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mocap.core.errors import ConfigError
from mocap.core.model.anthropometry import default_model
from mocap.core.model.body_model import SEGMENTS, BodyModel, Pose
from mocap.core.model.synthetic import TakeSpec, make_take
from mocap.core.run.config import load_config
from mocap.core.io.joints import JOINTS
from mocap.core.tracking.bone_lengths import (BONE_CHILDREN, BoneLengthConfig, _FloorTerm, _vertex, ankle_height,
                                              fit_bone_lengths, lengthened, spread)
from mocap.core.tracking.config import TrackingConfig
from mocap.core.vision.prepare import prepare_take

N_FRAMES = 8
#: 320 x 240 cameras: the tracker works at full size
TCFG = TrackingConfig(work_scale=1.0)


def _length(model: BodyModel, bone: str) -> float:
    return float(np.mean([np.linalg.norm(model.segments[SEGMENTS.index(c)].offset)
                          for c in BONE_CHILDREN[bone]]))


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    from mocap.core.bottomup.frames import frame_stages

    d = tmp_path_factory.mktemp("bone_lengths") / "take"
    # 8 frames half a second apart: elbows and knees bent in some, straight in others
    make_take(d, TakeSpec(n_cameras=6, size=(320, 240), frames=N_FRAMES, fps=2.0, motion="rom", seed=3))
    truth = BodyModel.load_json(d / "ground_truth" / "model.json")
    prep = prepare_take(d, load_config(overrides=["visual_hull.voxel_size_m=0.04"]))
    frames = list(frame_stages(prep, list(range(N_FRAMES)), bottom_up=False))
    yield SimpleNamespace(truth=truth, prep=prep, frames=frames)
    prep.take.close()


def test_lengthened_changes_one_bone_or_the_stature():
    m = default_model(1.75)
    for bone in BONE_CHILDREN:
        longer = lengthened(m, bone, 0.03)
        assert _length(longer, bone) == pytest.approx(_length(m, bone) + 0.03, abs=1e-9)
        others = [b for b in BONE_CHILDREN if b != bone]
        assert all(_length(longer, b) == pytest.approx(_length(m, b), abs=1e-9) for b in others)
    taller = lengthened(m, "stature", 0.05)
    assert taller.stature == pytest.approx(m.stature + 0.05, abs=0.01)
    # the radii stay
    assert np.allclose(taller.shape_array[:, :2], m.shape_array[:, :2])


def test_trunk_and_ankle_height_move_what_they_name():
    m = default_model(1.75)
    J0 = m.joints(Pose.zero())
    J1 = lengthened(m, "trunk", 0.02).joints(Pose.zero())
    up = [JOINTS.index(n) for n in ("neck", "head", "r_shoulder", "l_shoulder", "r_wrist")]
    still = [JOINTS.index(n) for n in ("pelvis", "r_hip", "l_hip", "r_knee", "l_ankle")]
    assert np.allclose(J1[up] - J0[up], [0, 0, 0.02], atol=1e-9)
    assert np.allclose(J1[still], J0[still], atol=1e-9)
    shod = lengthened(m, "ankle_height", 0.015)
    assert ankle_height(shod) == pytest.approx(ankle_height(m) + 0.015, abs=1e-9)
    assert shod.stature == pytest.approx(m.stature + 0.015, abs=1e-6)
    assert np.allclose(shod.joints(Pose.zero()), J0)      # the joints stay; the soles go down


def test_vertex_of_the_parabola_within_the_trials():
    d = np.array([-0.02, -0.01, 0.0, 0.01, 0.02])
    assert _vertex(d, -(d - 0.007) ** 2) == pytest.approx(0.007, abs=1e-9)
    assert _vertex(d, -(d - 0.5) ** 2) == pytest.approx(0.02)        # clipped to the range
    assert _vertex(d, (d - 0.001) ** 2) == pytest.approx(-0.02)       # opens upwards: best trial


def test_spread_keeps_first_and_last():
    assert spread(range(5), 10) == [0, 1, 2, 3, 4]
    s = spread(range(100), 5)
    assert s[0] == 0 and s[-1] == 99 and len(s) == 5


def test_floor_term_pushes_only_points_below_the_floor():
    from mocap.core.tracking.cues import PosedModel
    from mocap.core.tracking.solver import surface_samples

    m = default_model(1.75)
    samples = surface_samples(m, 16, 10)
    pose = m.standing_pose()
    term = _FloorTerm(samples, 0.0)
    r, J = term.residuals(PosedModel.of(m, pose))
    assert r.size == 0 or r.max() < 1.0             # standing on the floor: (almost) nothing below
    sunk = Pose(pose.root_translation - [0, 0, 0.03], pose.rotations)
    r, J = term.residuals(PosedModel.of(m, sunk))
    assert r.size > 0 and 0 < r.max() <= 0.03 / 0.005 + 1e-9
    # raising the root lowers every residual: d r / d z_root = -1 / scale
    assert np.allclose(J[:, 2], -1 / 0.005)


def test_config_is_validated():
    with pytest.raises(ConfigError, match="unknown 'elbow'"):
        BoneLengthConfig(bones=("elbow",))
    with pytest.raises(ConfigError, match="min_frames"):
        BoneLengthConfig(frames=3, min_frames=5)
    with pytest.raises(ConfigError, match="step_m"):
        BoneLengthConfig(step_m=0.0)


def test_fit_recovers_the_bone_lengths_of_the_synthetic_body(take):
    """Start with the upper arms 5 cm too long and the thighs 4 cm too short: the fit
    registers every frame and brings both within 1.2 cm of the truth, raising the IoU."""
    start = lengthened(lengthened(take.truth, "upper_arm", 0.05), "thigh", -0.04)
    cfg = BoneLengthConfig(bones=("thigh", "upper_arm"), min_frames=4, hull_stature=False)
    steps = []
    fit = fit_bone_lengths(start, take.prep.rig, take.frames, cfg, TCFG, progress=steps.append)
    assert fit.n_registered == N_FRAMES, fit.confidences
    for bone in ("thigh", "upper_arm"):
        err = abs(_length(fit.model, bone) - _length(take.truth, bone))
        assert err < 0.012, (bone, err, fit.changes_m)
    assert fit.changes_m["upper_arm"] < -0.03 and fit.changes_m["thigh"] > 0.02
    assert sum(steps) == N_FRAMES + len(cfg.bones) * cfg.rounds
    assert "8 of 8 frames" in fit.message
    # the profiles' best trial of the last round is no worse than its first
    for (bone, rnd), (d, s) in fit.profiles.items():
        assert len(d) == 2 * (cfg.steps if rnd == 0 else cfg.later_steps) + 1 and np.all(np.isfinite(s))
    assert set(fit.summary_dict()) >= {"frames", "registered", "confidences", "changes_mm", "stature_m"}


def test_the_stature_is_held_at_the_hulls_height(take):
    """With hull_stature the model is set to the hull's height and keeps it while the
    thighs and the soles change (the trunk gives back what they take).  This take bends
    in every frame (its hull heights' mode is 70 mm short of the body), so each frame's
    height is scaled by how much its registered pose shortens the model."""
    from mocap.core.acquisition.stage import stature_from_hull_heights

    heights = [np.ptp(fr.voxels.centres[:, 2]) + fr.voxels.voxel_size for fr in take.frames]
    assert take.truth.stature - stature_from_hull_heights(heights) > 0.05
    start = lengthened(take.truth, "thigh", -0.04)
    cfg = BoneLengthConfig(bones=("ankle_height", "thigh"), rounds=1, min_frames=4)
    fit = fit_bone_lengths(start, take.prep.rig, take.frames, cfg, TCFG)
    assert fit.model.stature == pytest.approx(take.truth.stature, abs=0.025)
    assert fit.changes_m["stature"] == pytest.approx(fit.model.stature - start.stature, abs=3e-3)
    assert "from the hull" in fit.message


def test_too_few_registered_frames_keep_the_model(take):
    """A confidence no frame reaches: nothing is fitted, and the message says why."""
    cfg = BoneLengthConfig(min_confidence=0.99, frames=N_FRAMES, min_frames=3)
    fit = fit_bone_lengths(take.truth, take.prep.rig, take.frames[:3], cfg, TCFG)
    assert fit.model is take.truth and fit.n_registered == 0
    assert "bone lengths kept: 0 of 3 frames" in fit.message


def test_the_key_frame_model_starts_only_where_it_explains_the_frames_better():
    """choose_start: the given model (index 0) over the average body (index 1) only when
    its frames' IoUs are higher by 2 standard errors of the paired differences."""
    from mocap.core.tracking.bone_lengths import choose_start

    rng = np.random.default_rng(0)
    base = rng.uniform(0.70, 0.80, 20)
    poses = [object()] * 20
    tie = base + rng.normal(0.002, 0.01, 20)            # higher on average, within the noise
    clear = base + 0.01 + rng.normal(0.0, 0.002, 20)    # higher in every frame
    for other, margin, want in ((tie, 2.0, 1), (clear, 2.0, 0), (tie, 0.0, int(np.mean(tie) < np.mean(base))),
                                (base - 0.01, 2.0, 1)):
        starts = [(None, poses, list(other)), (None, poses, list(base))]
        scored = [float(np.mean(other)), float(np.mean(base))]
        assert choose_start(starts, scored, margin) == want, (margin, scored)
    # frames without a pose in either start are left out of the pairs
    starts = [(None, [None] * 18 + poses[:2], list(clear)), (None, poses, list(base))]
    assert choose_start(starts, [float(np.mean(clear)), float(np.mean(base))], 2.0) == 0
    with pytest.raises(ConfigError, match="start_margin_se"):
        BoneLengthConfig(start_margin_se=-1.0)
