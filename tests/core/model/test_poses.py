"""poses.json reading and writing."""
from __future__ import annotations

import json

import numpy as np
import pytest

from mocap.core.model.body_model import SEGMENTS, Pose
from mocap.core.errors import MocapError
from mocap.core.model.poses import PoseSequence, PosesError, read_poses_json, write_poses_json


def _seq(n=12, seed=0, frames=None):
    rng = np.random.default_rng(seed)
    frames = np.arange(5, 5 + n) if frames is None else frames
    return PoseSequence(frames, rng.normal(size=(n, 3)), rng.normal(size=(n, 15, 3)),
                        rng.uniform(0, 1, n), fps=29.97)


def test_round_trip_is_exact(tmp_path):
    seq = _seq()
    p = write_poses_json(tmp_path / "poses.json", seq)
    back = read_poses_json(p)
    np.testing.assert_array_equal(back.frames, seq.frames)
    np.testing.assert_array_equal(back.root_translation, seq.root_translation)
    np.testing.assert_array_equal(back.rotations, seq.rotations)
    np.testing.assert_array_equal(back.confidence, seq.confidence)
    assert back.fps == 29.97 and len(back) == 12 and back.contiguous
    pose = back.pose(3)
    assert isinstance(pose, Pose)
    np.testing.assert_array_equal(pose.rotations, seq.rotations[3])
    data = json.loads(p.read_text())
    assert data["format"] == "mocap.poses" and data["segments"] == list(SEGMENTS)


def test_from_poses_defaults():
    poses = [Pose.zero((0, 0, i)) for i in range(4)]
    seq = PoseSequence.from_poses(poses, fps=60)
    np.testing.assert_array_equal(seq.frames, [0, 1, 2, 3])
    np.testing.assert_array_equal(seq.confidence, 1.0)
    assert seq.root_translation[3, 2] == 3.0
    gap = PoseSequence.from_poses(poses, frames=[0, 1, 5, 6])
    assert not gap.contiguous


@pytest.mark.parametrize("frames,match", [([3, 2, 4], "increasing"), ([0.5, 1, 2], "integers")])
def test_invalid_frames(frames, match):
    with pytest.raises(PosesError, match=match):
        PoseSequence(np.array(frames), np.zeros((3, 3)), np.zeros((3, 15, 3)), None)


def test_invalid_shapes_and_values():
    with pytest.raises(PosesError, match="rotations"):
        PoseSequence(np.arange(3), np.zeros((3, 3)), np.zeros((3, 14, 3)), None)
    rot = np.zeros((3, 15, 3))
    rot[1, 2, 0] = np.nan
    with pytest.raises(PosesError, match="NaN"):
        PoseSequence(np.arange(3), np.zeros((3, 3)), rot, None)
    with pytest.raises(PosesError, match="fps"):
        PoseSequence(np.arange(3), np.zeros((3, 3)), np.zeros((3, 15, 3)), None, fps=0)


def test_read_errors_name_the_file(tmp_path):
    with pytest.raises(PosesError, match="not found"):
        read_poses_json(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(PosesError, match="bad.json"):
        read_poses_json(bad)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"format": "mocap.body_model"}))
    with pytest.raises(PosesError, match="not a poses file"):
        read_poses_json(other)
    p = write_poses_json(tmp_path / "p.json", _seq())
    data = json.loads(p.read_text())
    data["segments"] = data["segments"][::-1]
    p.write_text(json.dumps(data))
    with pytest.raises(MocapError, match="segments"):
        read_poses_json(p)
    data["segments"] = list(SEGMENTS)
    data["rotations"] = data["rotations"][:-1]
    p.write_text(json.dumps(data))
    with pytest.raises(PosesError, match="p.json.*rotations"):
        read_poses_json(p)


def test_status_round_trips_and_stays_optional(tmp_path):
    from mocap.core.model.poses import STATUSES

    seq = _seq(n=4)
    assert seq.status is None
    data = json.loads(write_poses_json(tmp_path / "a.json", seq).read_text())
    assert "status" not in data                                 # old readers see the old file
    assert read_poses_json(tmp_path / "a.json").status is None
    st = ("tracked", "failed", "reinitialised", "tracked")
    seq2 = PoseSequence(seq.frames, seq.root_translation, seq.rotations, seq.confidence, seq.fps, st)
    back = read_poses_json(write_poses_json(tmp_path / "b.json", seq2))
    assert back.status == st and set(st) <= set(STATUSES)
    np.testing.assert_array_equal(back.confidence, seq.confidence)
    seq3 = PoseSequence.from_poses([seq.pose(i) for i in range(4)], status=st)
    assert seq3.status == st
    with pytest.raises(PosesError, match="one value per frame"):
        PoseSequence(seq.frames, seq.root_translation, seq.rotations, None, 30.0, st[:3])
    with pytest.raises(PosesError, match="not among"):
        PoseSequence(seq.frames, seq.root_translation, seq.rotations, None, 30.0, ("tracked", "lost", "x", "y"))
    bad = json.loads((tmp_path / "b.json").read_text())
    bad["status"] = ["tracked", "gone", "tracked", "tracked"]
    (tmp_path / "c.json").write_text(json.dumps(bad))
    with pytest.raises(PosesError, match="c.json"):
        read_poses_json(tmp_path / "c.json")


def test_flags_round_trip_and_stay_optional(tmp_path):
    seq = _seq(n=4)
    assert seq.flags is None and not seq.flagged("touching").any()
    data = json.loads(write_poses_json(tmp_path / "a.json", seq).read_text())
    assert "flags" not in data                                   # files without flags unchanged
    fl = ((), ("touching",), (), ("touching",))
    seq2 = PoseSequence(seq.frames, seq.root_translation, seq.rotations, seq.confidence, seq.fps,
                        ("tracked",) * 4, fl)
    p = write_poses_json(tmp_path / "b.json", seq2)
    assert json.loads(p.read_text())["flags"] == [[], ["touching"], [], ["touching"]]
    back = read_poses_json(p)
    assert back.flags == fl
    np.testing.assert_array_equal(back.flagged("touching"), [False, True, False, True])
    # an old file (no "flags" key) reads as no flags; a file with flags but an old reader's
    # keys only still holds every field it knew
    old = json.loads(p.read_text())
    del old["flags"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    assert read_poses_json(tmp_path / "old.json").flags is None
    assert PoseSequence.from_poses([seq.pose(i) for i in range(4)], flags=fl).flags == fl
    with pytest.raises(PosesError, match="one list per frame"):
        PoseSequence(seq.frames, seq.root_translation, seq.rotations, None, 30.0, None, fl[:3])
    with pytest.raises(PosesError, match="not among"):
        PoseSequence(seq.frames, seq.root_translation, seq.rotations, None, 30.0, None,
                     ((), ("hugging",), (), ()))
    with pytest.raises(PosesError, match="one list of flag names"):
        PoseSequence(seq.frames, seq.root_translation, seq.rotations, None, 30.0, None,
                     ("touching", (), (), ()))
    bad = json.loads(p.read_text())
    bad["flags"] = 3
    (tmp_path / "c.json").write_text(json.dumps(bad))
    with pytest.raises(PosesError, match="c.json"):
        read_poses_json(tmp_path / "c.json")


def test_shoulder_shifts_round_trip_and_old_files_read_as_none(tmp_path):
    seq = _seq()
    assert np.array_equal(seq.shoulder_shift, np.zeros((12, 2, 3)))
    p = write_poses_json(tmp_path / "rigid.json", seq)
    assert "shoulder_shift" not in json.loads(p.read_text())      # files without a girdle stay as they were
    assert np.array_equal(read_poses_json(p).shoulder_shift, np.zeros((12, 2, 3)))
    shift = np.random.default_rng(2).normal(scale=0.03, size=(12, 2, 3))
    moved = PoseSequence(seq.frames, seq.root_translation, seq.rotations, seq.confidence, fps=seq.fps,
                         shoulder_shift=shift)
    back = read_poses_json(write_poses_json(tmp_path / "girdle.json", moved))
    np.testing.assert_array_equal(back.shoulder_shift, shift)
    np.testing.assert_array_equal(back.pose(4).shoulder_shift, shift[4])
    again = PoseSequence.from_poses([back.pose(i) for i in range(12)], frames=back.frames)
    np.testing.assert_array_equal(again.shoulder_shift, shift)
    with pytest.raises(PosesError, match="shoulder_shift must be"):
        PoseSequence(seq.frames, seq.root_translation, seq.rotations, None, shoulder_shift=shift[:, :1])
