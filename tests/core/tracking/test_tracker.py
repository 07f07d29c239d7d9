"""The tracker on a short synthetic take: accuracy against ground truth, a corrupted
stretch survived, automatic start and re-initialisation, the files track_take writes."""
from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap.core.model.body_model import BodyModel, Pose
from mocap.core.run.config import load_config
from mocap.core.io.joints import read_joints_csv
from mocap.core.vision.prepare import prepare_take
from mocap.core.io.frames import read_frame
from mocap.core.model.poses import read_poses_json
from mocap.core.vision.silhouettes import segment_frames
from mocap.core.model.synthetic import TakeSpec, make_take
from mocap.core.tracking.tracker import Continuation, FrameInput, TrackingConfig, collect, track, track_iter
from mocap.core.run.takes import track_take

N_FRAMES = 12
#: the small take is 320 x 240, so the tracker works at full size (the default 0.5 is for
#: 648 x 484 cameras: the same working resolution)
CFG = TrackingConfig(work_scale=1.0)


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    d = tmp_path_factory.mktemp("track") / "take"
    make_take(d, TakeSpec(n_cameras=5, size=(320, 240), frames=N_FRAMES, motion="arms", seed=4))
    gt = d / "ground_truth"
    model = BodyModel.load_json(gt / "model.json")
    poses = [Pose.from_dict(p) for p in json.loads((gt / "poses.json").read_text())["poses"]]
    _, joints = read_joints_csv(gt / "joints.csv")
    # a coarse hull: only the (lazy) bottom-up stage would use it
    prep = prepare_take(d, load_config(overrides=["visual_hull.voxel_size_m=0.04"]))
    frames = []
    for f in range(N_FRAMES):
        imgs = read_frame(prep.take, f, prep.scale)
        frames.append((imgs, list(segment_frames(prep.models, imgs).masks)))
    yield SimpleNamespace(path=d, model=model, poses=poses, joints=joints, prep=prep, frames=frames)
    prep.take.close()


def _errors_mm(joints_fj3, truth_fj3):
    return np.linalg.norm(joints_fj3 - truth_fj3, axis=2) * 1000


def _inputs(take, *, masks=None, bottom_up=None):
    for f, (imgs, m) in enumerate(take.frames):
        yield FrameInput(f, imgs, m if masks is None else masks(f, m), None if bottom_up is None else bottom_up(f))


@pytest.fixture(scope="module")
def tracked(take):
    return track(take.prep, take.model, CFG, initial_pose=take.poses[0])


def test_tracks_a_short_take_against_ground_truth(take, tracked):
    res = tracked
    err = _errors_mm(res.joints, take.joints)
    assert err.mean() < 15, err.mean(axis=1)
    assert err.max() < 60
    assert res.status == ("tracked",) * N_FRAMES
    assert res.confidence.min() > 0.8
    assert res.poses.status == res.status and len(res.poses) == N_FRAMES
    np.testing.assert_array_equal(res.frames, np.arange(N_FRAMES))
    assert res.timings["frames"] == N_FRAMES and res.fps > 0
    # the motion is real: standing still at the first pose would be far worse
    still = _errors_mm(np.repeat(take.joints[:1], N_FRAMES, 0), take.joints)
    assert still.mean() > 3 * err.mean()


def test_motion_cue_alone_is_worse_than_motion_and_spatial_cues(take, tracked):
    both = tracked
    motion = collect(list(track_iter(take.model, take.prep.rig, _inputs(take),
                                     TrackingConfig(work_scale=1.0, cues=("displacement",)),
                                     initial_pose=take.poses[0])), 30, 1)
    e_both = _errors_mm(both.joints, take.joints)
    e_motion = _errors_mm(motion.joints, take.joints)
    # the motion-only error grows (drift); the corrected one does not
    assert e_motion[-5:].mean() > e_motion[1:6].mean()
    assert e_motion[-5:].mean() > 1.5 * e_both[-5:].mean()


def test_a_corrupted_stretch_is_survived(take):
    bad = range(3, 8)

    def masks(f, m):
        return [np.zeros_like(x) for x in m] if f in bad else m

    res = collect(list(track_iter(take.model, take.prep.rig, _inputs(take, masks=masks), CFG,
                                  initial_pose=take.poses[0])), 30, 1)
    err = _errors_mm(res.joints, take.joints)
    conf = res.confidence
    assert np.all(conf[list(bad)] < 0.1) and all(res.status[f] == "failed" for f in bad)
    assert conf[:3].min() > 0.8 and conf[9:].min() > 0.8
    assert all(s == "tracked" for s in res.status[9:])
    assert err.max() < 150                     # never lost
    assert err[-3:].mean() < 20                # and back on track afterwards


def test_automatic_start_and_reinitialisation_from_bottom_up(take):
    rng = np.random.default_rng(5)

    def fake_bottom_up(f):
        # what the bottom-up stage hands over: joint estimates with centimetre errors
        return lambda: SimpleNamespace(ok=True, joints=take.joints[f] + rng.normal(0, 0.01, (15, 3)))

    def rejected(f):
        return lambda: SimpleNamespace(ok=f >= 3, joints=take.joints[f] + rng.normal(0, 0.01, (15, 3)))

    # no first pose: the first frames whose bottom-up result registers starts the track
    res = collect(list(track_iter(take.model, take.prep.rig, _inputs(take, bottom_up=rejected), CFG)), 30, 1)
    assert res.status[:3] == ("failed",) * 3 and res.status[3] == "reinitialised"
    assert np.all(np.isnan(res.joints[:3])) and np.all(res.confidence[:3] == 0)
    err = _errors_mm(res.joints[3:], take.joints[3:])
    assert err.mean() < 20 and res.confidence[3:].min() > 0.8

    # a lost track (a wrong first pose, far from the subject) recovers instead of staying lost
    rot = np.array(take.poses[0].rotations)
    rot[0] = (Rotation.from_rotvec([0, 0, np.pi / 2]) * Rotation.from_rotvec(rot[0])).as_rotvec()
    wrong = Pose(take.poses[0].root_translation + [0.5, 0.3, 0.0], rot)
    res = collect(list(track_iter(take.model, take.prep.rig, _inputs(take, bottom_up=fake_bottom_up), CFG,
                                  initial_pose=wrong)), 30, 1)
    first = res.status.index("reinitialised")
    assert first <= 2
    err = _errors_mm(res.joints, take.joints)
    assert err[0].mean() > 100          # lost at the start ...
    assert err[first:].mean() < 20 and err[-1].mean() < 20   # ... found again


def test_track_take_writes_joints_poses_trc_and_report(take, tmp_path):
    cfg = load_config(overrides=["tracking.work_scale=1.0", "take.stop=4", "visual_hull.voxel_size_m=0.04"])
    out = tmp_path / "out"
    res = track_take(take.path, take.path / "ground_truth" / "model.json", out, cfg, progress=False,
                     initial_pose=take.poses[0])
    frames, J = read_joints_csv(out / "joints.csv")
    np.testing.assert_array_equal(frames, np.arange(4))
    np.testing.assert_allclose(J, res.joints, atol=1e-6)  # joints.csv keeps micrometres
    seq = read_poses_json(out / "poses.json")
    assert seq.status == res.status and np.allclose(seq.confidence, res.confidence)
    assert (out / "joints.trc").stat().st_size > 0
    rep = out / "report"
    overlays = sorted(rep.glob("overlay_frame*.png"))
    assert len(overlays) >= 2 and (rep / "confidence.png").exists()
    summary = json.loads((rep / "summary.json").read_text())
    assert summary["frames"] == 4 and summary["mean_joint_error_mm"] < 15


def test_automatic_start_tracks_the_frames_before_it_backwards(take, monkeypatch):
    import mocap.core.bottomup.registration as bu_mod

    calls = []
    rng = np.random.default_rng(6)

    def fake_bottom_up(voxels, config=None, previous=None, max_voxels=None):
        # the bottom-up stage registers only the 4th frame it is given (frame 3)
        calls.append(voxels.count)
        ok = len(calls) == 4
        return SimpleNamespace(ok=ok, joints=take.joints[3] + rng.normal(0, 0.01, (15, 3)))

    monkeypatch.setattr(bu_mod, "bottom_up", fake_bottom_up)
    res = track(take.prep, take.model, replace(CFG, search_headings=0), frames=range(6))
    assert len(calls) == 4 and all(c > 0 for c in calls)      # the hull was carved for it
    assert res.status[3] == "reinitialised"
    assert res.status[:3] == ("tracked",) * 3 and res.status[4:] == ("tracked",) * 2
    err = _errors_mm(res.joints, take.joints[:6])
    assert np.all(np.isfinite(err)) and err.mean() < 20


def test_without_bottom_up_the_first_pose_is_found_by_a_heading_search(take, monkeypatch):
    import mocap.core.bottomup.registration as bu_mod

    monkeypatch.setattr(bu_mod, "bottom_up", lambda v, config=None, previous=None, max_voxels=None:
                        SimpleNamespace(ok=False, joints=np.full((15, 3), np.nan)))
    res = track(take.prep, take.model, replace(CFG, search_headings=4), frames=range(3))
    assert res.status[0] == "reinitialised" and res.confidence.min() > 0.8
    # the body is found where it stands (pelvis, neck, head); silhouettes alone cannot
    # tell front from back, so its limbs may come out mirrored: the bottom-up start is
    # the reliable one, this search is the fallback
    axial = [0, 1, 2]
    assert _errors_mm(res.joints[:, axial], take.joints[:3, axial]).mean() < 40


def test_overlapped_frames_track_the_same_as_one_thread(take, tracked):
    # the next frames' silhouettes and hull made in a background thread (the default)
    # change nothing: the same poses, confidences and timings' keys as frame after frame
    plain = track(take.prep, take.model, CFG, initial_pose=take.poses[0], overlap=False)
    np.testing.assert_array_equal(plain.joints, tracked.joints)
    np.testing.assert_array_equal(plain.confidence, tracked.confidence)
    assert plain.status == tracked.status and set(plain.timings) == set(tracked.timings)


def test_a_track_continued_from_where_another_stopped_joins_it_without_a_jump(take, tracked):
    """A take tracked in two pieces, the second following the first (``follow``: its last
    two poses, as ``mocap run``'s checkpointed chunks do), gives the poses of one track
    over the whole take, the joint frame included; restarting the second piece from the
    first's last pose (initial_pose) is what it replaces."""
    k = N_FRAMES // 2
    first = track(take.prep, take.model, CFG, initial_pose=take.poses[0], frames=range(k))
    last = [Pose(first.poses.root_translation[i], first.poses.rotations[i]) for i in (k - 2, k - 1)]
    second = track(take.prep, take.model, CFG, frames=range(k, N_FRAMES), follow=Continuation(k - 1, last[1], last[0]))
    np.testing.assert_array_equal(second.frames, np.arange(k, N_FRAMES))
    joined = np.concatenate([first.joints, second.joints])
    np.testing.assert_allclose(joined, tracked.joints, atol=1e-9)
    assert second.status == tracked.status[k:]
    restarted = track(take.prep, take.model, CFG, initial_pose=last[1], frames=range(k, N_FRAMES))
    assert np.abs(restarted.joints - tracked.joints[k:]).max() > 1e-6   # it did differ
    with pytest.raises(Exception, match="not both"):
        track(take.prep, take.model, CFG, initial_pose=last[1], frames=range(k, N_FRAMES),
              follow=Continuation(k - 1, last[1]))


def test_mocap_runs_checkpointed_chunks_track_as_one_track(take, tracked):
    """``mocap run`` tracks in checkpointed chunks (:func:`track_resumable`); each chunk
    follows the one before, so the chunks' poses are those of one track of the take."""
    from mocap.core.run.checkpoint import MemoryCheckpoint
    from mocap.core.run.resume import track_resumable

    cfg = load_config(overrides=["tracking.work_scale=1.0"])
    prep = replace(take.prep, frames=list(range(N_FRAMES)))
    whole = track(prep, take.model, cfg.tracking)
    chunked, resumed = track_resumable(prep, take.model, cfg, MemoryCheckpoint(4), None)
    assert resumed == 0 and whole.status == chunked.status
    np.testing.assert_allclose(chunked.joints, whole.joints, atol=1e-9)
    assert _errors_mm(chunked.joints, take.joints).mean() < 15


def test_progress_callback_gets_fractions_and_messages(take):
    seen = []
    track(take.prep, take.model, CFG, initial_pose=take.poses[0], frames=range(3),
          progress=lambda f, msg="": seen.append((f, msg)))
    assert [round(f, 3) for f, _ in seen] == [0.333, 0.667, 1.0]
    assert all("confidence" in m and "frames/s" in m for _, m in seen)


def _one_step(take, f: int, previous: Pose, **changes):
    """One Tracker step from ``previous`` at frame f-1 to frame f, with CFG ``changes``,
    every frame's searches forced (min_confidence 0.99) and no re-initialisation."""
    from mocap.core.tracking.tracker import Tracker

    tr = Tracker(take.model, take.prep.rig, replace(CFG, min_confidence=0.99, reinitialise=False, **changes))
    tr.start(previous, take.frames[f - 1][0], frame=f - 1)
    return tr.step(take.frames[f][0], take.frames[f][1], frame=f)


def test_limb_search_brings_back_an_arm_the_correction_cannot_reach(take):
    """The previous pose has the right upper arm turned 45 degrees off; the local
    correction leaves it there, the limb search (candidates 35 degrees apart) brings it
    back to the silhouettes."""
    from mocap.core.model.body_model import JOINTS, SEGMENTS

    f = 6
    seg = SEGMENTS.index("r_upper_arm")
    good = take.poses[f - 1]
    rot = np.array(good.rotations, float, copy=True)
    rot[seg] = (Rotation.from_rotvec(rot[seg]) * Rotation.from_rotvec([np.deg2rad(45), 0, 0])).as_rotvec()
    off = Pose(np.asarray(good.root_translation, float), rot)
    arm = [JOINTS.index("r_elbow"), JOINTS.index("r_wrist")]
    errs = {}
    for deg in (0.0, 35.0):
        st = _one_step(take, f, off, limb_search_deg=deg)
        errs[deg] = (np.linalg.norm(st.joints[arm] - take.joints[f][arm], axis=1).max() * 1000, st.confidence)
    assert errs[0.0][0] > 80                      # the correction alone leaves the arm off
    assert errs[35.0][0] < 0.5 * errs[0.0][0]     # the search brings it back
    assert errs[35.0][1] > errs[0.0][1]


def test_hull_limb_search_finds_an_arm_far_from_where_the_tracker_has_it(take):
    """The previous pose has the right upper arm turned 70 degrees off (beyond the local
    correction and the +-35 degree limb search); the visual hull's part that the rest of
    the model does not explain says where the arm is (core.tracking.limb_search)."""
    from mocap.core.model.body_model import JOINTS, SEGMENTS
    from mocap.core.tracking.tracker import Tracker

    f = 6
    seg = SEGMENTS.index("r_upper_arm")
    good = take.poses[f - 1]
    rot = np.array(good.rotations, float, copy=True)
    rot[seg] = (Rotation.from_rotvec(rot[seg]) * Rotation.from_rotvec([np.deg2rad(70), 0, 0])).as_rotvec()
    off = Pose(np.asarray(good.root_translation, float), rot)
    arm = [JOINTS.index("r_elbow"), JOINTS.index("r_wrist")]
    # the hull at the default 2 cm (the fixture's 4 cm one is only for bottom-up)
    prep = prepare_take(take.path, load_config(overrides=["visual_hull.voxel_size_m=0.02"]))
    voxels = prep.carver.carve_frame(take.frames[f][1], allow_empty=True).voxels
    prep.take.close()
    assert voxels.count > 1000
    errs = {}
    for on in (False, True):
        cfg = replace(CFG, hull_limb_search=on, reinitialise=False)
        tr = Tracker(take.model, take.prep.rig, cfg)
        tr.start(off, take.frames[f - 1][0], frame=f - 1)
        st = tr.step(take.frames[f][0], take.frames[f][1], frame=f, hull=lambda: voxels)
        errs[on] = (np.linalg.norm(st.joints[arm] - take.joints[f][arm], axis=1).max() * 1000, st.confidence)
    assert errs[False][0] > 100                    # the correction alone leaves the arm off
    assert errs[True][0] < 40, errs                # the hull hypothesis brings it back
    assert errs[True][1] > errs[False][1] + 0.02


def test_the_prediction_carries_the_last_motion_on(take):
    """The constant-velocity motion model: with no cue at all, a step predicts the pose
    at t moved on by the last step's motion, which on the smooth synthetic motion is
    nearer the truth than the pose at t; velocity_prior = 0 keeps the pose at t, and a
    new start forgets the motion."""
    from mocap.core.tracking.tracker import Tracker

    f = 4
    err = {}
    for v in (0.0, 1.0):
        tr = Tracker(take.model, take.prep.rig, replace(CFG, velocity_prior=v, hull_limb_search=False))
        tr.start(take.poses[f - 2], take.frames[f - 2][0], frame=f - 2)
        tr.step(take.frames[f - 1][0], take.frames[f - 1][1], frame=f - 1)
        p1 = tr.pose
        tr.predict_cues, tr.correct_cues = [], []      # the motion model alone
        st = tr.step(take.frames[f][0], take.frames[f][1], frame=f)
        err[v] = _errors_mm(st.joints[None], take.joints[f][None]).mean()
        if v == 0.0:
            assert np.allclose(st.joints, take.model.joints(p1))
    still = _errors_mm(take.model.joints(take.poses[f - 1])[None], take.joints[f][None]).mean()
    assert still > 5                                   # the body does move
    assert err[1.0] < 0.75 * err[0.0], err
    tr.start(take.poses[f], take.frames[f][0], frame=f)
    st = tr.step(take.frames[f + 1][0], take.frames[f + 1][1], frame=f + 1)
    assert np.allclose(st.joints, take.model.joints(take.poses[f]))


def test_uncertain_frames_retry_reinitialisation_only_every_few_frames(take):
    """Every frame below min_confidence but not lost, bottom-up never registering: the
    bottom-up stages are asked again only reinit_every frames after an attempt that found
    nothing, then twice that after two such attempts in a row (they cost as much as the
    tracking itself on real footage); failed frames ask every time."""
    calls = []

    def never(f):
        def bu():
            calls.append(f)
            return SimpleNamespace(ok=False, joints=None)
        return bu

    cfg = replace(CFG, min_confidence=0.99, reinit_every=5, search_headings=0)
    res = collect(list(track_iter(take.model, take.prep.rig, _inputs(take, bottom_up=never), cfg,
                                  initial_pose=take.poses[0])), 30, 1)
    assert res.status[0] == "tracked"                     # the given first pose
    assert all(s == "uncertain" for s in res.status[1:]), res.status
    assert calls == [1, 6], calls                           # then 16: 6 + 2 x 5
    calls.clear()
    lost = replace(cfg, min_pose_confidence=0.995)        # every frame "failed" now
    collect(list(track_iter(take.model, take.prep.rig, _inputs(take, bottom_up=never), lost,
                            initial_pose=take.poses[0])), 30, 1)
    assert calls == list(range(1, N_FRAMES)), calls


def test_restart_points_find_where_a_poor_start_is_recovered():
    """Latest first: the first index from which `run` steps in a row hold (confidence >=
    min) after poorer steps, and re-initialisations (and the first search jump over
    ``jump_m``) after which the track holds and before which it was poorer; none when the
    track holds from its start (and is not re-initialised), never holds, or the check is off."""
    from mocap.core.tracking.tracker import restart_points

    def steps(conf, nan_at=(), reinit=(), jumps=None):
        return [SimpleNamespace(confidence=c, status="reinitialised" if i in reinit else "tracked",
                                joints=np.full((15, 3), np.nan) if i in nan_at else np.zeros((15, 3)),
                                search_jump_m=(jumps or {}).get(i, 0.0))
                for i, c in enumerate(conf)]
    poor_start = [0.6] * 5 + [0.75] * 10
    assert restart_points(steps(poor_start), 0.7, 4) == [5]
    assert restart_points(steps([0.72, 0.6, 0.65] + [0.8] * 6), 0.7, 4) == [3]
    assert restart_points(steps([0.8] * 10), 0.7, 4) == []                 # holds from the start
    assert restart_points(steps([0.6, 0.75, 0.6, 0.75, 0.6]), 0.7, 2) == []  # never 2 in a row
    assert restart_points(steps(poor_start), 0.7, 0) == []                 # off
    assert restart_points(steps(poor_start, nan_at=(6,)), 0.7, 4) == [7]   # a frame without a pose breaks a run
    # a body turned the wrong way round, confident enough, replaced at frame 6
    flipped = [0.6, 0.6, 0.7, 0.71, 0.7, 0.7] + [0.74] * 8
    assert restart_points(steps(flipped, reinit=(6,)), 0.7, 4) == [6, 2]
    # a re-initialisation after a track that was better before it is no restart point
    assert restart_points(steps([0.8] * 6 + [0.72] * 6, reinit=(6,)), 0.7, 4) == []
    # an arm of the first pose carried wrong until the hull limb search moved it 0.36 m at
    # frame 5: the first such jump is a restart point (not the later one, nor a small one)
    arm = [0.75, 0.752, 0.75, 0.748, 0.75] + [0.76] * 10
    assert restart_points(steps(arm, jumps={5: 0.36, 9: 0.3, 2: 0.05}), 0.7, 4, jump_m=0.15) == [5]
    assert restart_points(steps(arm, jumps={5: 0.36}), 0.7, 4) == []                 # off by default
    assert restart_points(steps(arm, jumps={5: 0.1}), 0.7, 4, jump_m=0.15) == []     # too small a move
    # a second jump before the track held: the limbs were wrong until the later one
    arm2 = [0.75, 0.752, 0.75, 0.748, 0.75, 0.75, 0.75] + [0.76] * 10
    assert restart_points(steps(arm2, jumps={3: 0.3, 5: 0.05, 6: 0.27, 10: 0.4}), 0.7, 4, jump_m=0.15) == [6]


def test_tracking_back_stops_where_it_meets_the_forward_track(take):
    """The start's restart tracks back from step k until a backward pose agrees with the
    forward pose of its frame (every joint within meet_m): frames the forward track had
    right are not tracked again; where it had them wrong the backward poses are returned."""
    from mocap.core.tracking.tracker import _track_back

    fwd = list(track_iter(take.model, take.prep.rig, _inputs(take), CFG, initial_pose=take.poses[0]))
    k = 8

    def back_frames():
        return (fi for fi in reversed(list(_inputs(take))[:k + 1]))

    back, met = _track_back(take.model, take.prep.rig, back_frames(), CFG, fwd, k, 0.075)
    assert met and back == []                         # the same track: met at once
    back, met = _track_back(take.model, take.prep.rig, back_frames(), CFG, fwd, k, 0.0)
    assert not met and [s.frame for s in back] == list(range(k - 1, -1, -1))
    # the forward track 30 cm off in frames 5-7: tracked back to frame 4, where they meet
    wrong = list(fwd)
    for f in (5, 6, 7):
        wrong[f] = replace(fwd[f], joints=fwd[f].joints + np.array([0.3, 0.0, 0.0]))
    back, met = _track_back(take.model, take.prep.rig, back_frames(), CFG, wrong, k, 0.075)
    assert met and [s.frame for s in back] == [7, 6, 5]
    err = _errors_mm(np.stack([s.joints for s in back]), take.joints[[7, 6, 5]])
    assert err.mean() < 20


def test_trunk_search_brings_back_a_trunk_turned_over_the_legs(take):
    """The previous pose has the trunk turned 40 degrees about its long axis over the
    legs (as when hips and shoulders turn apart in a kick); the local correction leaves it
    turned, the trunk search (candidates 20 and 40 degrees either way) turns it back."""
    from mocap.core.model.body_model import JOINTS
    from mocap.core.tracking.limb_search import pose_with_trunk_turned

    f = 6
    off = pose_with_trunk_turned(take.model, take.poses[f - 1], np.deg2rad(40.0))
    upper = [JOINTS.index(n) for n in ("r_shoulder", "l_shoulder", "r_elbow", "l_elbow", "r_wrist", "l_wrist")]
    errs = {}
    for deg in (0.0, 20.0):
        st = _one_step(take, f, off, trunk_search_deg=deg)
        errs[deg] = (np.linalg.norm(st.joints[upper] - take.joints[f][upper], axis=1).max() * 1000,
                     st.confidence, st.seconds)
    assert errs[0.0][0] > 100, errs               # the correction alone leaves the trunk turned
    assert errs[20.0][0] < 0.4 * errs[0.0][0], errs   # 235 -> 86 mm (the worst arm joint)
    assert errs[20.0][1] > errs[0.0][1] + 0.3       # confidence 0.25 -> 0.87
    assert "trunk_search" in errs[20.0][2] and "trunk_search" not in errs[0.0][2]
