"""The tracking cues: interface, registry, geometry and each cue against ground truth."""
from __future__ import annotations

import numpy as np
import pytest

from mocap.core.model.anthropometry import default_model
from mocap.core.tracking.cues import (N_PARAMS, N_ROT_END, Cue, CueTerm, PosedModel, RigProjector, apply_increment,
                                      available_cues, make_cue, project_jacobian, register_cue)
from mocap.core.tracking.cues import _REGISTRY
from mocap.core.tracking.cues.displacement import fit_affine_motion
from mocap.core.errors import ConfigError
from mocap.core.model.synthetic import motion, ring_rig
from mocap.core.tracking.solver import register_pixels, solve_pose, surface_samples
from mocap.core.tracking.tracker import Tracker, TrackingConfig


@pytest.fixture(scope="module")
def scene():
    model = default_model(1.75)
    poses = motion(model, 12, 30.0, "arms", seed=3)
    rig = ring_rig(5, (320, 240), seed=1)
    return model, poses, rig


def test_registry_lists_the_builtin_cues_and_rejects_unknown_names():
    cues = available_cues()
    assert cues == {"displacement": "predict", "motion_residue": "correct", "silhouette": "correct"}
    with pytest.raises(KeyError, match="registered cues"):
        make_cue("no_such_cue", TrackingConfig())
    with pytest.raises(ConfigError, match="unknown cue"):
        TrackingConfig(cues=("silhouette", "edges"))
    with pytest.raises(TypeError):
        register_cue(int)


def test_a_new_cue_is_one_class_and_the_tracker_uses_it(scene):
    model, poses, rig = scene
    calls = []

    class _PullTerm(CueTerm):
        name = "pull"
        huber = 1e9

        def __init__(self, target):
            self.target = target

        def residuals(self, posed):
            # pull the root towards a fixed point: r = 100 (t - target)
            r = 100.0 * (posed.pose.root_translation - self.target)
            J = np.zeros((3, N_PARAMS))
            J[:, :3] = 100.0 * np.eye(3)
            return r, J

    @register_cue
    class PullCue(Cue):
        name = "test_pull"
        stage = "correct"

        def prepare(self, frame):
            calls.append(frame.frame)
            return _PullTerm(frame.pose_prev.root_translation + np.array([0.05, 0.0, 0.0]))

    try:
        cfg = TrackingConfig(cues=("test_pull",), prior_weight=0.0)
        tr = Tracker(model, rig, cfg)
        imgs = [np.zeros((c.size[1], c.size[0], 3), np.uint8) for c in rig]
        tr.start(poses[0], imgs)
        res = tr.step(imgs, [None] * len(rig), frame=1)
        assert calls == [1]
        np.testing.assert_allclose(res.pose.root_translation - poses[0].root_translation, [0.05, 0, 0], atol=1e-6)
        assert res.confidence == 0.0 and res.status == "failed"  # no usable silhouette
    finally:
        _REGISTRY.pop("test_pull", None)


def test_world_jacobian_matches_finite_differences(scene):
    model, poses, rig = scene
    S = surface_samples(model, 8, 6)
    pm = PosedModel.of(model, poses[5])
    X, dX = pm.world_jacobian(S.segment, S.local)
    rng = np.random.default_rng(0)
    for _ in range(3):
        d = rng.normal(size=N_PARAMS) * 1e-6
        X2 = PosedModel.of(model, apply_increment(poses[5], d)).world(S.segment, S.local)
        np.testing.assert_allclose(X2 - X, dX @ d, atol=1e-11)
    # the trunk's rotation moves every point, a hand's only the hand
    hand = S.segment == 5
    assert np.all(dX[~hand][:, :, 3 + 15: 3 + 18] == 0)
    assert np.abs(dX[:, :, 3:6]).sum(axis=(1, 2)).min() > 0


def test_projection_agrees_with_the_camera_and_its_jacobian_with_differences(scene):
    model, poses, rig = scene
    P = RigProjector(rig)
    rng = np.random.default_rng(1)
    X = rng.normal(size=(200, 3)) * 0.4 + [0, 0, 1]
    uv, z = P.project_all(X)
    for i, cam in enumerate(rig):
        np.testing.assert_allclose(uv[i], cam.project(X), atol=1e-9)
        np.testing.assert_allclose(z[i], cam.depth(X), atol=1e-12)
    # pinhole Jacobian within a few percent of the distorted projection's
    S = surface_samples(model, 8, 6)
    pm = PosedModel.of(model, poses[2])
    Xw, dX = pm.world_jacobian(S.segment, S.local)
    cam_idx = np.arange(len(Xw)) % len(rig)
    u0, duv, ok = P.project_rows(cam_idx, Xw, dX)
    d = rng.normal(size=N_PARAMS) * 1e-5
    X2 = PosedModel.of(model, apply_increment(poses[2], d)).world(S.segment, S.local)
    u1, _, _ = P.project_rows(cam_idx, X2)
    lin = np.einsum("nip,p->ni", duv, d)
    assert np.all(ok)
    assert np.linalg.norm(u1 - u0 - lin) / np.linalg.norm(u1 - u0) < 0.05
    u_cam, duv_cam, _ = project_jacobian(rig[0], Xw, dX)
    np.testing.assert_allclose(u_cam, rig[0].project(Xw), atol=1e-9)


def test_grouped_world_jacobian_equals_the_reference_scatter(scene):
    # the fast path (from _GROUPED_MIN_POINTS points on) writes the same numbers as the
    # padded-table scatter it replaces, bit for bit
    from mocap.core.tracking.cues import _GROUPED_MIN_POINTS

    model, poses, _ = scene
    rng = np.random.default_rng(4)
    pm = PosedModel.of(model, poses[7])
    for n in (0, 5, _GROUPED_MIN_POINTS - 1, _GROUPED_MIN_POINTS, 3000):
        seg = rng.integers(0, 15, n)
        loc = rng.normal(size=(n, 3)) * 0.2
        X, dX = pm.world_jacobian(seg, loc)
        Xr, dXr = pm.world_jacobian_reference(seg, loc)
        assert np.array_equal(X, Xr) and np.array_equal(dX, dXr)
        # without the shoulder shifts (a solve with no girdle): the same first 48 columns
        rigid = PosedModel.of(model, poses[7], N_ROT_END)
        for fn in (rigid.world_jacobian, rigid.world_jacobian_reference):
            _, d48 = fn(seg, loc)
            assert d48.shape == (n, 3, N_ROT_END) and np.array_equal(d48, dX[:, :, :N_ROT_END])


def test_pinhole_fast_path_gives_the_distortion_formulas_pixels(scene):
    # a rig without distortion skips the distortion's arithmetic (x 1, + 0): same pixels
    from dataclasses import replace

    _, _, bent = scene
    rig = [replace(c, dist=np.zeros(4)) for c in bent]
    P = RigProjector(rig)
    assert not P.distorted
    rng = np.random.default_rng(5)
    X = rng.normal(size=(500, 3)) * 0.5 + [0, 0, 1]
    X[0] = P.centers[0]                       # depth 0 in camera 0: the 1e-12 guard
    uv, z = P.project_all(X)
    Pc = np.einsum("cij,nj->cni", P.R, X) + P.t[:, None, :]
    assert np.array_equal(uv, P._distort_project(Pc, P.K[:, None], P.k[:, None]))
    cams = rng.integers(0, len(rig), len(X))
    u_rows, _, _ = P.project_rows(cams, X)
    Pr = np.einsum("nij,nj->ni", P.R[cams], X) + P.t[cams]
    assert np.array_equal(u_rows, P._distort_project(Pr, P.K[cams], P.k[cams]))
    # a distorted rig still goes through the formulas
    Pd = RigProjector(bent)
    assert Pd.distorted
    for i, cam in enumerate(bent):
        np.testing.assert_allclose(Pd.project_all(X[1:])[0][i], cam.project(X[1:]), atol=1e-9)


def test_affine_motion_model_is_recovered_despite_outliers():
    rng = np.random.default_rng(2)
    uv = rng.uniform(0, 100, size=(300, 2))
    g = (np.arange(300) % 3)
    A_true = np.array([[[0.02, -0.01], [0.01, 0.03], [2.0, -1.0]],
                       [[0.0, 0.0], [0.0, 0.0], [-5.0, 7.5]],
                       [[-0.05, 0.02], [0.04, 0.0], [0.5, 0.5]]])
    d = np.einsum("ni,nij->nj", np.column_stack([uv, np.ones(300)]), A_true[g])
    d += rng.normal(0, 0.05, d.shape)
    out = rng.choice(300, 30, replace=False)
    d[out] += rng.uniform(5, 10, (30, 2))
    A, res = fit_affine_motion(uv, d, g, scale_px=0.5)
    M = np.column_stack([uv, np.ones(300)])
    model_d = np.einsum("ni,nij->nj", M, A[g])
    true_d = np.einsum("ni,nij->nj", M, A_true[g])
    inl = np.setdiff1d(np.arange(300), out)
    err = np.abs(model_d - true_d)[inl]
    assert err.max() < 0.25 and np.median(err) < 0.05
    np.testing.assert_allclose(A[:, :2], A_true[:, :2], atol=0.005)
    assert np.all(res[out] > 3) and np.median(res[inl]) < 0.1


def _render(rig, model, pose):
    """Textured images (BGR) and exact silhouettes of the model in the rig."""
    import cv2

    from mocap.core.model.synthetic import render_frame

    bgs = [(np.full((c.size[1], c.size[0], 3), 90, np.uint8), None) for c in rig]
    imgs, labels = render_frame(rig, model, pose, bgs, rng=np.random.default_rng(0), noise_sigma=0.0,
                                shadows=False)
    return [cv2.cvtColor(i, cv2.COLOR_RGB2BGR) for i in imgs], [lab >= 0 for lab in labels]


def _mean_joint_error_mm(model, a, b):
    return float(np.linalg.norm(model.joints(a) - model.joints(b), axis=1).mean() * 1000)


def test_displacement_alone_predicts_the_next_pose(scene):
    model, poses, rig = scene
    cfg = TrackingConfig(cues=("displacement",), work_scale=1.0)
    tr = Tracker(model, rig, cfg)
    i0, _ = _render(rig, model, poses[0])
    i1, m1 = _render(rig, model, poses[4])   # 4 frames apart: a few pixels of motion
    tr.start(poses[0], i0)
    res = tr.step(i1, m1, frame=1)
    before = _mean_joint_error_mm(model, poses[0], poses[4])
    after = _mean_joint_error_mm(model, res.pose, poses[4])
    assert before > 20 and after < 0.3 * before, (before, after)
    assert res.confidence > 0.85


def test_silhouette_alone_pulls_a_displaced_pose_back(scene):
    model, poses, rig = scene
    cfg = TrackingConfig(cues=("silhouette",), work_scale=1.0, prior_weight=0.0)
    imgs, masks = _render(rig, model, poses[6])
    wrong = poses[6].with_translation(poses[6].root_translation + [0.04, -0.03, 0.02])
    tr = Tracker(model, rig, cfg)
    fixed, conf = tr.refine(wrong, imgs, masks)
    assert _mean_joint_error_mm(model, wrong, poses[6]) > 40
    assert _mean_joint_error_mm(model, fixed, poses[6]) < 8
    _, conf_wrong = tr.refine(wrong, imgs, masks, iterations=0)
    assert conf > 0.9 > conf_wrong


def test_motion_residue_is_lowest_at_the_true_pose(scene):
    model, poses, rig = scene
    from mocap.core.tracking.cues import FrameData
    from mocap.core.tracking.tracker import _smooth

    cfg = TrackingConfig(work_scale=1.0)
    tr = Tracker(model, rig, cfg)
    i0, _ = _render(rig, model, poses[0])
    i1, m1 = _render(rig, model, poses[2])
    g0, g1 = tr._images(i0), tr._images(i1)
    reg, _ = register_pixels(model, tr.rig, poses[0], cfg)
    fd = FrameData(tr.rig, model, cfg, poses[0], g0, g1, _smooth(g0, 1.0), _smooth(g1, 1.0), m1, reg,
                   tr.samples, 2, tr.projector)
    term = make_cue("motion_residue", cfg).prepare(fd)

    def cost(p):
        r, _ = term.residuals(PosedModel.of(model, p))
        return float(np.mean(np.minimum(r ** 2, 9.0)))

    true = cost(poses[2])
    assert true < cost(poses[0])
    assert true < cost(poses[2].with_translation(poses[2].root_translation + [0.01, 0, 0]))
    # and Gauss-Newton on it from the pose at t moves towards t+1
    moved = solve_pose(model, poses[0], [term], poses[0], cfg, 5)
    assert _mean_joint_error_mm(model, moved, poses[2]) < 0.6 * _mean_joint_error_mm(model, poses[0], poses[2])


def test_with_the_girdle_the_silhouettes_raise_a_shoulder_and_without_it_they_cannot(scene):
    model, poses, rig = scene
    shift = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.0]])        # the right shoulder 5 cm up
    truth = type(poses[6])(poses[6].root_translation, poses[6].rotations, shift)
    imgs, masks = _render(rig, model, truth)
    arm = [3, 4, 5]                                              # right shoulder, elbow, wrist
    J_true = model.joints(truth)[arm]
    out = {}
    for girdle in (False, True):
        cfg = TrackingConfig(cues=("silhouette",), work_scale=1.0, prior_weight=0.0, shoulder_girdle=girdle)
        fixed, conf = Tracker(model, rig, cfg).refine(poses[6], imgs, masks, iterations=8)
        out[girdle] = (fixed, 1000 * np.linalg.norm(model.joints(fixed)[arm] - J_true, axis=1).mean())
    rigid, free = out[False][0], out[True][0]
    assert np.array_equal(rigid.shoulder_shift, np.zeros((2, 3)))
    # the free girdle finds most of the rise (its prior about the rest holds some back),
    # on the right side only, and the arm's joints come within a centimetre
    assert 0.03 < free.shoulder_shift[0, 2] < 0.06, free.shoulder_shift
    assert np.abs(free.shoulder_shift[1]).max() < 0.015, free.shoulder_shift
    assert out[True][1] < 10 < out[False][1], (out[True][1], out[False][1])
