"""Girths of the average body fitted to silhouettes (core/refinement.py): recovered
scales against a known subject, no bias from limbs beside the trunk, key-frame choice,
settings."""
from __future__ import annotations

import numpy as np
import pytest

from mocap.core.model.body_model import Pose
from mocap.core.model.anthropometry import default_model
from mocap.core.io.camera import look_at
from mocap.core.errors import ConfigError
from mocap.core.tracking.refinement import (GROUPS, RefinementConfig, choose_key_frames, fit_girth_scales,
                                            refine_girths, silhouette_widths)
from mocap.core.model.render import rasterize

TRUE_SCALES = {"trunk": (1.10, 1.20), "upper_arm": (1.25, 1.15), "forearm": (0.85, 0.90),
               "thigh": (1.30, 1.20), "shank": (1.15, 1.25)}


def _scaled(model, scales):
    sh = model.shape_array
    for g, (sx, sy) in scales.items():
        for i in GROUPS[g]:
            sh[i, 0] *= sx
            sh[i, 1] *= sy
    return model.with_shape_array(sh)


def _rig(n=4, size=(640, 720)):
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n + 0.4
        cams.append(look_at(f"cam{k}", (3.2 * np.cos(a), 3.2 * np.sin(a), 1.2), (0, 0, 0.95), size=size,
                            fov_x_deg=45.0))
    return cams


def _poses(model, n=4, seed=0):
    rng = np.random.default_rng(seed)
    base = model.standing_pose()
    out = []
    for k in range(n):
        rot = base.rotations.copy()
        rot[3] += (0.0, 0.5 + 0.3 * rng.random(), 0.2 * rng.standard_normal())   # arms out a little
        rot[6] += (0.0, -0.5 - 0.3 * rng.random(), 0.2 * rng.standard_normal())
        rot[4] += (0.6 * rng.random(), 0.0, 0.0)                                  # elbows bend
        rot[7] += (0.6 * rng.random(), 0.0, 0.0)
        rot[9] += (-0.4 * rng.random(), 0.0, 0.1)                                 # a thigh forward
        rot[10] += (0.5 * rng.random(), 0.0, 0.0)
        rot[0] += (0.0, 0.0, 2 * np.pi * k / n)                                   # turned about z
        out.append(Pose(base.root_translation, rot))
    return out


def _masks(model, pose, rig):
    m = model.mesh(pose, 16, 10)
    return [rasterize(cam, m.vertices, m.faces, m.face_segment).label >= 0 for cam in rig]


def test_girths_of_a_known_subject_are_recovered_from_its_silhouettes():
    avg = default_model(1.75)
    true = _scaled(avg, TRUE_SCALES)
    rig = _rig()
    poses = _poses(avg)
    masks = [_masks(true, p, rig) for p in poses]
    model, scales, counts = refine_girths(avg, poses, rig, masks, RefinementConfig())
    for g, (sx, sy) in TRUE_SCALES.items():
        assert counts[g] >= 100, (g, counts[g])
        assert scales[g][0] == pytest.approx(sx, rel=0.06), (g, scales[g], (sx, sy))
        assert scales[g][1] == pytest.approx(sy, rel=0.06), (g, scales[g], (sx, sy))
    got, ref, start = model.shape_array, true.shape_array, avg.shape_array
    for i in sorted(i for s in GROUPS.values() for i in s):
        assert np.allclose(got[i, :2], ref[i, :2], rtol=0.06), (i, got[i, :2], ref[i, :2])
    # lengths, tapers and the segments outside the groups are the average body's
    untouched = [i for i in range(len(start)) if i not in {j for s in GROUPS.values() for j in s}]
    assert np.array_equal(got[untouched], start[untouched])
    assert np.array_equal(got[:, 2:], start[:, 2:])


def test_the_right_model_is_left_alone_with_arms_hanging_beside_the_trunk():
    # standing pose: the arms hang against the trunk in the frontal views; measures that
    # ran through an arm into the trunk's half-width would widen the trunk
    avg = default_model(1.70)
    rig = _rig(4)
    pose = avg.standing_pose()
    masks = _masks(avg, pose, rig)
    samples = [silhouette_widths(avg, pose, cam, m) for cam, m in zip(rig, masks)]
    trunk = np.concatenate([s.silhouette_px[s.seg == 0] - s.model_px[s.seg == 0] for s in samples])
    assert len(trunk) > 20 and np.max(np.abs(trunk)) <= 1.0
    _, scales, _ = refine_girths(avg, [pose], rig, [masks], RefinementConfig(min_measures=10))
    for g, (sx, sy) in scales.items():
        assert abs(sx - 1) < 0.03 and abs(sy - 1) < 0.03, (g, sx, sy)


def test_a_limb_cut_by_a_false_background_patch_does_not_thin_it_much():
    # robust loss: a quarter of the thigh's measures see a silhouette cut short
    avg = default_model(1.75)
    true = _scaled(avg, {"thigh": (1.2, 1.2)})
    rig = _rig()
    poses = _poses(avg, 3, seed=1)
    from mocap.core.tracking.refinement import WidthSamples
    parts = []
    rng = np.random.default_rng(4)
    for p in poses:
        for cam, m in zip(rig, _masks(true, p, rig)):
            s = silhouette_widths(avg, p, cam, m)
            cut = (np.isin(s.seg, GROUPS["thigh"])) & (rng.random(len(s.seg)) < 0.25)
            s.silhouette_px[cut] *= 0.3
            parts.append(s)
    scales, _ = fit_girth_scales(avg, WidthSamples.concat(parts), RefinementConfig())
    assert scales["thigh"][0] == pytest.approx(1.2, rel=0.08) and scales["thigh"][1] == pytest.approx(1.2, rel=0.08)


def test_key_frames_skip_failed_unsure_and_touching_frames_and_spread_over_the_take():
    n = 40
    status = ["uncertain"] * n
    conf = np.full(n, 0.6)
    touching = [False] * n
    status[3] = "failed"
    conf[5] = 0.2
    touching[7] = True
    got = choose_key_frames(list(range(n)), status, conf, touching, 10, 0.4)
    assert len(got) == 10 and not {3, 5, 7} & set(got)
    assert got[0] == 0 and got[-1] == n - 1 and np.all(np.diff(got) >= 3)
    assert choose_key_frames(list(range(4)), ["failed"] * 4, conf[:4], touching[:4], 10, 0.4) == []


@pytest.mark.parametrize("bad", [dict(key_frames=0), dict(min_key_frames=30), dict(track_stride=0),
                                 dict(min_scale=1.2), dict(max_scale=0.9), dict(min_scale=1.0, max_scale=1.0),
                                 dict(loss_px=0.0),
                                 dict(search_factor=1.0), dict(min_confidence=1.5)])
def test_bad_settings_are_refused(bad):
    with pytest.raises(ConfigError, match=r"\[refinement\]"):
        RefinementConfig(**bad)


def test_a_take_tracked_with_the_average_body_gives_the_subjects_girths(tmp_path):
    """End to end on a small synthetic take of a stocky subject: the first tracking pass
    with the average body, then the girths from its silhouettes come out nearer the
    subject's than the average body's (the first pass's poses are not exact)."""
    from mocap.core.model import synthetic as S
    from mocap.core.run.config import load_config
    from mocap.core.vision.prepare import prepare_take
    from mocap.core.run.run import refine_default_model

    avg = default_model(1.75)
    true = _scaled(avg, {"trunk": (1.15, 1.15), "upper_arm": (1.3, 1.3), "forearm": (1.25, 1.25),
                         "thigh": (1.25, 1.25), "shank": (1.3, 1.3)})
    spec = S.TakeSpec(n_cameras=4, size=(480, 360), frames=12, motion="rom", seed=5, stature_m=1.75)
    take = S.make_take(tmp_path / "take", spec, true)
    cfg = load_config(overrides=["refinement.track_stride=2", "refinement.min_key_frames=3"])
    prep = prepare_take(take, cfg)
    try:
        ref = refine_default_model(prep, avg, cfg)
    finally:
        prep.take.close()
    assert len(ref.frames) >= 3, ref.message
    got, want, start = ref.model.shape_array, true.shape_array, avg.shape_array
    for g, segs in GROUPS.items():
        for i in segs:
            err0 = np.abs(start[i, :2] / want[i, :2] - 1).mean()
            err = np.abs(got[i, :2] / want[i, :2] - 1).mean()
            assert err < 0.5 * err0 and err < 0.08, (g, i, got[i, :2], want[i, :2])
    assert "refined from the silhouettes of" in ref.message


def test_reseen_background_restores_an_estimate_where_the_true_track_leaves_pixels_free(tmp_path):
    """A synthetic take's plate for one camera is spoilt where the subject is in the first
    frame (a ghost of him, as a plate-free estimate can hold) and marked
    estimated; with the take's true poses as the track, the spoilt pixels free in enough
    frames get the plate back (to noise), the other cameras' plates stay the same objects,
    and where the spoilt pixels show the background, the silhouette against the corrected
    model has (almost) none of the false blob the spoilt one gives; pixels free in too few
    frames keep what they had."""
    import json
    from dataclasses import replace

    import cv2

    from mocap.core.model import synthetic as S
    from mocap.core.model.body_model import BodyModel
    from mocap.core.run.config import load_config
    from mocap.core.run.demo import label_iou
    from mocap.core.vision.prepare import prepare_take
    from mocap.core.io.frames import read_frame
    from mocap.core.model.poses import PoseSequence
    from mocap.core.tracking.refinement import reseen_background
    from mocap.core.vision.silhouettes import segment
    from mocap.core.tracking.tracker import TrackResult

    true = default_model(1.75)
    spec = S.TakeSpec(n_cameras=4, size=(480, 360), frames=12, motion="rom", seed=5, stature_m=1.75)
    take = S.make_take(tmp_path / "take", spec, true)
    cfg = load_config()
    rc = cfg.refinement
    prep = prepare_take(take, cfg)
    try:
        gt = [Pose.from_dict(d) for d in json.loads((take / "ground_truth" / "poses.json").read_text())["poses"]]
        seq = PoseSequence(np.arange(len(gt)), np.stack([p.root_translation for p in gt]),
                           np.stack([p.rotations for p in gt]), np.ones(len(gt)))
        model = BodyModel.load_json(take / "ground_truth" / "model.json")
        n = len(seq.frames)
        tr = TrackResult(seq, np.zeros((n, 15, 3)), np.ones(n), ("tracked",) * n, {})
        cam = prep.rig[0]
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rc.background_margin_px + 1,) * 2)
        cover = np.stack([cv2.dilate((rasterize(cam, *model.mesh(seq.pose(i), 16, 10)[:3]).label >= 0)
                                     .astype(np.uint8), ker).astype(bool) for i in range(n)])
        first = rasterize(cam, *model.mesh(seq.pose(0), 16, 10)[:3]).label >= 0
        spoilt = first & ((~cover).sum(axis=0) >= rc.background_min_free)
        assert spoilt.sum() > 200                        # the limbs move: part of him is free
        plate = prep.models[0]
        mean = plate.mean.copy()
        mean[first] = (60, 90, 160)                      # his ghost, where he stands in frame 0
        bad = replace(plate, mean=mean, estimated=True)
        models, seen, used = reseen_background(replace(prep, models=[bad, *prep.models[1:]]), model, tr, rc)
        assert used == n and set(seen) == {cam.name}
        assert all(a is b for a, b in zip(models[1:], prep.models[1:]))
        err = np.abs(models[0].mean - plate.mean).max(axis=2)
        assert np.median(err[spoilt]) < 6.0
        assert seen[cam.name] > 0.8 * spoilt.mean()
        # the frame where most of the spoilt pixels show the background (false foreground there)
        k = int(np.argmax([(spoilt & ~c).sum() for c in cover]))
        img = read_frame(prep.take, int(seq.frames[k]), prep.scale)[0]
        labels = cv2.imread(str(take / "ground_truth" / "labels" / cam.name / f"{k:06d}.png"), cv2.IMREAD_UNCHANGED)
        fg = {name: segment(m, img) for name, m in (("plate", plate), ("spoilt", bad), ("corrected", models[0]))}
        free = spoilt & ~cover[k]
        false_fg = {name: int((m & free & (labels == 0)).sum()) for name, m in fg.items()}
        assert false_fg["spoilt"] > 100 and false_fg["corrected"] <= 0.1 * false_fg["spoilt"] + false_fg["plate"], false_fg
        iou = {name: label_iou(m, labels) for name, m in fg.items()}
        assert iou["corrected"] > iou["spoilt"] + 0.02, iou
        # pixels he covers in too many frames keep the ghost: nothing seen there
        stuck = first & ((~cover).sum(axis=0) < rc.background_min_free)
        assert stuck.any() and np.array_equal(models[0].mean[stuck], bad.mean[stuck])
    finally:
        prep.take.close()
