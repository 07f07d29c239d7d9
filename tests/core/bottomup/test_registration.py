"""The bottom-up stage end to end: key poses of several bodies, poses built to fail, the real
visual hull of rendered masks, a take with its success rate, config, pictures."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mocap.core.model.anthropometry import default_model
from mocap.core.bottomup.registration import (BottomUpConfig, bottom_up, bottom_up_iter, chain_accuracy,
                                              failure_poses, key_poses, pose_from_angles, touching_chains,
                                              voxelize_body)
from mocap.core.bottomup.chains import CHAINS, chain_labels_from_segments
from mocap.core.errors import ConfigError
from mocap.core.vision.voxels import Voxels

BODIES = ((1.75, 1.0), (1.55, 0.85), (1.95, 1.25), (1.65, 1.1))


@pytest.fixture(scope="module")
def key_results():
    """24 key poses with the limbs apart, 4 bodies, 2.5 cm voxels."""
    out = []
    for k, (stature, build) in enumerate(BODIES):
        model = default_model(stature, build)
        for pose in key_poses(model, 6, seed=100 + k, voxel_size=0.025):
            vox, seg = voxelize_body(model, pose, 0.025)
            out.append((model, pose, vox, chain_labels_from_segments(seg), bottom_up(vox)))
    return out


def test_key_poses_meet_the_targets(key_results):
    assert len(key_results) >= 20
    ok = [r.ok for *_, r in key_results]
    assert np.mean(ok) >= 0.9
    accs = [chain_accuracy(r, t) for _, _, _, t, r in key_results if r.ok]
    assert np.mean(accs) >= 0.95
    assert min(accs) >= 0.9                          # no registered frame is mislabelled
    errs = [np.linalg.norm(r.joints - m.joints(p), axis=1).mean() for m, p, _, _, r in key_results if r.ok]
    assert np.mean(errs) <= 0.03


def test_result_arrays_match_the_input(key_results):
    _, _, vox, truth, r = key_results[0]
    assert r.labels.shape == (vox.count,) and r.position.shape == (vox.count,)
    assert set(np.unique(r.labels)) <= set(range(len(CHAINS)))
    assert np.all(np.isfinite(r.position[r.labels >= 0]))
    assert r.last_good is r
    assert r.chain_voxels("r_arm").count == int(np.sum(r.labels == CHAINS.index("r_arm")))
    for key in ("graph", "eigenmap", "chains", "register", "skeleton", "total"):
        assert r.timings[key] >= 0
    assert r.joints.shape == (15, 3) and np.all(np.isfinite(r.joints))


def test_poses_built_to_fail_are_all_rejected():
    n = 0
    for stature, build in ((1.75, 1.0), (1.95, 1.25)):
        model = default_model(stature, build)
        for name, pose in failure_poses(model, headings=(0.0, 135.0)):
            vox, seg = voxelize_body(model, pose, 0.025)
            assert touching_chains(vox, chain_labels_from_segments(seg), model.joints(pose)), name
            r = bottom_up(vox)
            assert not r.ok, f"{name} at {stature} m was registered"
            assert r.reason and r.skeleton is None
            assert np.all(r.labels == -1) and np.all(np.isnan(r.joints))
            n += 1
    assert n == 28


@pytest.fixture(scope="module")
def hull_frames():
    from scipy.spatial import cKDTree

    from mocap.core.model.render import rasterize
    from mocap.core.model.synthetic import ring_rig
    from mocap.core.vision.visual_hull import CaptureVolume, HullCarver

    rig = ring_rig(8, size=(648, 484), distortion=False)
    carver = HullCarver(rig, CaptureVolume.around((0.0, 0.0), (2.0, 2.0, 2.0)), 0.025)
    out = []
    for stature, build, seed in ((1.75, 1.0, 21), (1.6, 0.9, 22)):
        model = default_model(stature, build)
        for pose in key_poses(model, 2, seed=seed, voxel_size=0.025):
            mesh = model.mesh(pose)
            masks = [rasterize(c, mesh.vertices, mesh.faces, mesh.face_segment).mask for c in rig]
            hull = carver.carve(masks)
            # truth for a hull voxel: the chain of the nearest voxel inside the body
            fine, seg = voxelize_body(model, pose, 0.0125)
            _, nn = cKDTree(fine.centres).query(hull.centres)
            out.append((model, pose, hull, chain_labels_from_segments(seg)[nn]))
    return out


def test_real_visual_hull(hull_frames):
    results = [(m, p, bottom_up(h), t) for m, p, h, t in hull_frames]
    assert sum(r.ok for _, _, r, _ in results) >= len(results) - 1
    for m, p, r, t in results:
        if r.ok:
            assert chain_accuracy(r, t) >= 0.95
            assert np.linalg.norm(r.joints - m.joints(p), axis=1).mean() < 0.04


def test_take_iterator_reports_the_success_rate_and_keeps_labels():
    model = default_model(1.75, 1.0)
    frames, truths = [], []
    for i, elbow in enumerate((20, 25, 30, None, 35)):
        if elbow is None:                               # a frame built to fail
            pose = dict(failure_poses(model, headings=(10.0 + 2 * i,)))["legs_together"]
        else:
            pose = pose_from_angles(model, {"r_arm_down": 25, "l_arm_down": 35, "r_elbow": elbow,
                                            "r_hip_abd": 12, "l_hip_abd": 10},
                                    heading_deg=10.0 + 2 * i)
        vox, seg = voxelize_body(model, pose, 0.025)
        frames.append(vox)
        truths.append(chain_labels_from_segments(seg))
    steps = list(bottom_up_iter(frames))
    assert [s.done for s in steps] == [1, 2, 3, 4, 5]
    assert steps[-1].registered == 4 and steps[-1].success_rate == pytest.approx(0.8)
    assert sum(steps[-1].reasons.values()) == 1
    assert not steps[3].result.ok
    # the failed frame passes on the last good one; later frames agree with it
    assert steps[3].result.last_good is steps[2].result
    assert steps[4].result.registration.temporal == "agreed"
    assert steps[1].result.eigenmap.warm
    for s, t in zip(steps, truths):
        if s.result.ok:
            assert chain_accuracy(s.result, t) > 0.97


def test_empty_and_tiny_frames_are_rejected_not_raised():
    empty = Voxels(np.zeros(3), 0.02, np.zeros((0, 3), int), (10, 10, 10))
    r = bottom_up(empty)
    assert not r.ok and "no voxels" in r.reason
    blob = Voxels(np.zeros(3), 0.02, np.argwhere(np.ones((3, 3, 3))), (5, 5, 5))
    r = bottom_up(blob)
    assert not r.ok and r.reason and r.labels.shape == (27,)


def test_config_validation_and_sections():
    cfg = BottomUpConfig()
    assert cfg.chain_config().max_chain_length_m == cfg.max_chain_length_m
    assert np.array_equal(cfg.up_vector, [0, 0, 1])
    for bad in ({"solver": "magic"}, {"neighbourhood": 8}, {"weights": "gauss"}, {"dims": 1},
                {"tol": 1.5}, {"arm_leg_ratio_min": 1.0}, {"up_axis": "x"}, {"max_gap_m": -1.0}):
        with pytest.raises(ConfigError, match=r"\[bottom_up\]"):
            BottomUpConfig(**bad)
    # every field is a plain number, string or bool: the TOML section is generated from it
    for f in dataclasses.fields(BottomUpConfig):
        assert f.type in ("int", "float", "str", "bool"), f.name


def test_pictures(key_results, tmp_path):
    from mocap.core.bottomup.plots import plot_chains, plot_embedding, plot_frame

    _, _, vox, _, r = key_results[1]
    for fn in (plot_frame, plot_embedding, plot_chains):
        path = fn(r, tmp_path / f"{fn.__name__}.png")
        assert path.exists() and path.stat().st_size > 20_000
    model = default_model(1.75, 1.0)
    pose = dict(failure_poses(model, headings=(0.0,)))["arms_against_trunk"]
    bad = bottom_up(voxelize_body(model, pose, 0.025)[0])
    assert plot_frame(bad, tmp_path / "rejected.png").stat().st_size > 20_000


def _sides_correct(r, joints) -> bool:
    """Every left / right joint of ``r`` nearer its own true joint than the mirrored one."""
    pairs = ((3, 6), (4, 7), (5, 8), (9, 12), (10, 13), (11, 14))     # r_* / l_* (JOINTS)
    for a, b in pairs:
        for i, j in ((a, b), (b, a)):
            if np.linalg.norm(r.joints[i] - joints[i]) >= np.linalg.norm(r.joints[i] - joints[j]):
                return False
    return True


def test_feet_folded_against_the_shanks_never_give_mirrored_labels():
    """Sample take, frame 11: knees bent ~90 deg, shanks folded back, level feet tucked
    under them.  Each leg chain's tip is the heel, so "toe minus ankle" points backwards;
    that frame used to be registered with left and right swapped (arms ~1 m off)."""
    from mocap.core.model.synthetic import motion, synthetic_body

    model = synthetic_body(1.75)                # the sample take's body
    poses = motion(model, 90, 30.0, "exercise", 0)
    vox, seg = voxelize_body(model, poses[11], 0.025)
    r = bottom_up(vox)
    if r.ok:
        assert _sides_correct(r, model.joints(poses[11]))
        assert chain_accuracy(r, chain_labels_from_segments(seg)) >= 0.9
    else:
        assert "front" in r.reason and r.skeleton is None and np.all(r.labels == -1)
    assert min(r.registration.checks["knee_front_cos"]) < 0    # the feet cue points backwards
    # where the feet show nothing, agreeing bent knees tell the front, the right way round
    vox, seg = voxelize_body(model, poses[0], 0.025)
    r = bottom_up(vox)
    assert r.ok and r.registration.checks["front_from"] == "knees"
    assert _sides_correct(r, model.joints(poses[0]))
    assert chain_accuracy(r, chain_labels_from_segments(seg)) >= 0.9
    assert np.isclose(np.linalg.norm(r.registration.front), 1.0)


def test_leg_split_plane_lies_between_legs_pressed_together_and_cuts_the_graph():
    from mocap.core.bottomup.registration import leg_split_plane
    from mocap.core.bottomup.eigenspace import voxel_graph

    h = 0.02
    # two legs (8 cm squares, touching along x = 0) under a trunk, facing -Y: 1.7 m tall
    ijk = [(i, j, k) for i in range(-8, 8) for j in range(-4, 4) for k in range(0, 42)]
    ijk += [(i, j, k) for i in range(-10, 10) for j in range(-5, 5) for k in range(42, 85)]
    vox = Voxels(np.array([0.0, 0.0, 0.01]), h, np.array(ijk) + [20, 20, 0], (60, 60, 90))
    point, normal, up, top = leg_split_plane(vox, np.array([0.0, 0.0, 1.0]), 0.45)
    assert abs(normal[0]) > 0.99 and abs(normal[2]) < 1e-9          # across the legs
    assert abs(point[0] - 20 * h) < h and 0.6 < top < 0.8                # where the legs touch
    g = voxel_graph(vox, max_gap_m=0.0, min_component=1, cut=(point, normal, up, top))
    C = vox.centres[g.keep]
    W = g.weights.tocoo()
    side = (C - point) @ normal >= 0
    low = C[:, 2] < top
    crossing = (side[W.row] != side[W.col]) & (low[W.row] | low[W.col])
    assert not crossing.any()                                        # no edge across, below the top
    assert ((side[W.row] != side[W.col]) & ~low[W.row] & ~low[W.col]).any()   # the trunk still joins them
    assert g.n == vox.count                                          # still one component
