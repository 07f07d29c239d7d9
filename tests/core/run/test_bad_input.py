"""Bad input, as users meet it overnight: every case raises (or records) a message naming
the file and the fix, the CLI exits non-zero with one line, and earlier outputs survive.

Calibrations: malformed, truncated, of the wrong kind, impossible values.  Videos:
missing, truncated, corrupt mid-way, of different lengths.  Plates of the wrong size.  A
subject absent or outside the capture volume; frames where a stage fails.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from mocap.cli import main
from mocap.core.run.batch import summarise_take
from mocap.core.io.calibration import read_calibration
from mocap.core.run.config import load_config
from mocap.core.errors import CalibrationError, MocapError, TakeError
from mocap.core.model.synthetic import TakeSpec, make_take
from mocap.core.io.take import open_take

OVERRIDES = ["visual_hull.voxel_size_m=0.04"]
N = 6


@pytest.fixture(scope="module")
def image_take(tmp_path_factory):
    return make_take(tmp_path_factory.mktemp("bad") / "imgs", TakeSpec(n_cameras=4, size=(160, 120), frames=N, seed=5))


@pytest.fixture(scope="module")
def video_take(image_take, tmp_path_factory):
    """The same take as MJPG .avi videos (one per camera)."""
    d = tmp_path_factory.mktemp("badv") / "vids"
    shutil.copytree(image_take, d, ignore=shutil.ignore_patterns("images"))
    (d / "videos").mkdir()
    for cam in sorted(p.name for p in (image_take / "images").iterdir()):
        _write_video(d / "videos" / f"{cam}.avi", sorted((image_take / "images" / cam).glob("*.png")))
    return d


def _write_video(path: Path, frames) -> None:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    assert w.isOpened()
    for f in frames:
        w.write(cv2.imread(str(f)))
    w.release()


@pytest.fixture()
def take_copy(tmp_path):
    def copy(src):
        return Path(shutil.copytree(src, tmp_path / src.name))
    return copy


@pytest.fixture(scope="module")
def cfg():
    return load_config(overrides=OVERRIDES)


def _cli_info(take, capsys) -> str:
    rc = main(["info", str(take)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, "the CLI must exit non-zero on bad input"
    assert len(err) == 1 and err[0].startswith("mocap: error:"), err
    return err[0]


# ---------------------------------------------------------------------- calibrations
def _good_table(**over) -> str:
    vals = {"size": "[160, 120]", "matrix": "[[150.0, 0.0, 80.0], [0.0, 150.0, 60.0], [0.0, 0.0, 1.0]]",
            "distortions": "[0.0, 0.0, 0.0, 0.0]", "rotation": "[0.0, 0.0, 0.0]", "translation": "[0.0, 0.0, 3.0]"}
    vals.update(over)
    return "[cam01]\nname = \"cam01\"\n" + "".join(f"{k} = {v}\n" for k, v in vals.items())


def _truncated(good: str) -> str:
    """The file cut in the middle of a value (an array left open), past half its length.

    A cut at a fixed fraction can land on a table boundary, which leaves valid TOML with
    missing keys; the float digits (and so where the half falls) differ between machines.
    """
    at = good.find("\nmatrix", len(good) // 2)
    at = good.index("\nmatrix") if at < 0 else at
    return good[: good.index(",", at)]


CALIBRATIONS = [
    ("malformed", lambda good: good.replace("[cam01]", "[cam01"), "not valid TOML"),
    ("truncated", lambda good: _truncated(good), "not valid TOML"),
    ("wrong kind: a poses.json", lambda good: '{"format": "mocap.poses", "frames": [0]}\n', "not valid TOML"),
    ("wrong kind: a take.toml", lambda good: "fps = 30.0\n", "lists no camera"),
    ("NaN focal length", lambda good: _good_table(matrix="[[nan, 0.0, 80.0], [0.0, 150.0, 60.0], [0.0, 0.0, 1.0]]"),
     "NaN"),
    ("negative focal length", lambda good: _good_table(matrix="[[-150.0, 0.0, 80.0], [0.0, 150.0, 60.0], [0.0, 0.0, 1.0]]"),
     "focal"),
    ("singular rotation", lambda good: _good_table(rotation="[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]"),
     "rotation"),
    ("zero image size", lambda good: _good_table(size="[0, 120]"), "size"),
    ("missing key", lambda good: _good_table().replace("translation = [0.0, 0.0, 3.0]\n", ""), "translation"),
]


@pytest.mark.parametrize("what,make,words", CALIBRATIONS, ids=[c[0] for c in CALIBRATIONS])
def test_bad_calibration_names_the_file_and_cli_exits_2(image_take, take_copy, capsys, what, make, words):
    take = take_copy(image_take)
    cal = take / "calibration.toml"
    cal.write_text(make(cal.read_text()))
    with pytest.raises(CalibrationError) as ei:
        open_take(take)
    msg = str(ei.value)
    assert str(cal) in msg and words in msg, msg
    line = _cli_info(take, capsys)
    assert "calibration.toml" in line and words in line


def test_impossible_values_in_qca_and_opencv(tmp_path, capsys):
    qca = tmp_path / "c.qca.txt"
    qca.write_text('<calibration><cameras><camera serial="cam01" model="Miqus Video">'
                   '<fov_video left="0" top="0" right="159" bottom="119"/>'
                   '<transform x="0" y="0" z="3000" r11="1" r12="0" r13="0" r21="0" r22="1" r23="0" r31="0" r32="0" r33="1"/>'
                   '<intrinsic focalLengthU="-9600" focalLengthV="9600" centerPointU="5120" centerPointV="3840" '
                   'radialDistortion1="0" radialDistortion2="0" tangentalDistortion1="0" tangentalDistortion2="0"/>'
                   '</camera></cameras></calibration>')
    with pytest.raises(CalibrationError, match=r"c\.qca\.txt.*cam01"):
        read_calibration(qca)
    yml = tmp_path / "c.yml"
    yml.write_text("%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
                   "   data: [ .nan, 0., 80., 0., 150., 60., 0., 0., 1. ]\nimage_width: 160\nimage_height: 120\n")
    with pytest.raises(CalibrationError, match=r"c\.yml.*NaN"):
        read_calibration(yml)
    rc = main(["convert-calibration", str(yml), str(tmp_path / "out.toml")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "c.yml" in err[0]
    assert not (tmp_path / "out.toml").exists()


# ---------------------------------------------------------------------- videos and plates
def test_missing_video(video_take, take_copy, capsys):
    take = take_copy(video_take)
    (take / "videos" / "cam03.avi").unlink()
    with pytest.raises(TakeError, match=r"cam03.*neither.*videos/<camera>"):
        open_take(take)
    assert "cam03" in _cli_info(take, capsys)


def test_unreadable_video(video_take, take_copy, capsys):
    take = take_copy(video_take)
    (take / "videos" / "cam01.avi").write_bytes(b"RIFF\x00\x00\x00\x00garbage" * 10)
    with pytest.raises(TakeError, match=r"cam01\.avi: OpenCV cannot open this video.*re-encode"):
        open_take(take)
    assert "cam01.avi" in _cli_info(take, capsys)


def test_different_lengths(video_take, image_take, take_copy):
    take = take_copy(video_take)
    _write_video(take / "videos" / "cam02.avi", sorted((image_take / "images" / "cam02").glob("*.png"))[: N - 2])
    with pytest.raises(TakeError, match=r"different frame counts \(cam01: 6, cam02: 4.*truncate=True"):
        open_take(take)
    t = open_take(take, truncate=True)
    assert t.frame_count == N - 2 and any("frame counts differ" in w for w in t.warnings)


def test_plate_of_the_wrong_size(image_take, take_copy, capsys):
    take = take_copy(image_take)
    plate = take / "background" / "cam04.png"
    cv2.imwrite(str(plate), np.zeros((60, 80, 3), np.uint8))
    with pytest.raises(TakeError, match=r"cam04\.png: the background plate is 80x60 but camera 'cam04' frames are 160x120"):
        open_take(take)
    assert "cam04.png" in _cli_info(take, capsys)


def _frames_json(out):
    import json

    return json.loads((out / "frames.json").read_text())


def _corrupt_frame(video: Path, index: int) -> None:
    """Zero the start of the ``index``-th JPEG of an MJPG .avi (that frame cannot decode)."""
    data = bytearray(video.read_bytes())
    sois = [i for i in range(len(data) - 2) if data[i:i + 3] == b"\xff\xd8\xff"]
    k = sois[index]
    data[k:k + 600] = bytes(600)
    video.write_bytes(bytes(data))


def test_corrupt_midway_marks_frames_failed_and_keeps_the_rest(video_take, take_copy, tmp_path, cfg):
    take = take_copy(video_take)
    good = tmp_path / "good"
    ref = summarise_take(take, good, cfg, progress=False)
    assert ref["status"] == "ok"
    _corrupt_frame(take / "videos" / "cam02.avi", 2)
    out = tmp_path / "out"
    s = summarise_take(take, out, cfg, progress=False)
    assert s["status"] == "partial" and s["counts"]["failed"] == 1
    assert "cam02.avi" in s["message"] and "camera 'cam02'" in s["message"] and "frame 2" in s["message"]
    assert "re-encode" in s["message"] and "take.stop=2" in s["message"]
    rows = _frames_json(out)["frames"]
    assert [r["status"] == "failed" for r in rows] == [f == 2 for f in range(N)]
    ref_rows = _frames_json(good)["frames"]
    # the frames around the bad one are processed as before, except for the warm start,
    # which restarts after the failed frame: the voxel counts are unchanged
    assert [r["voxels"] for i, r in enumerate(rows) if i != 2] == [r["voxels"] for i, r in enumerate(ref_rows) if i != 2]
    assert rows[:2] == ref_rows[:2]


def test_truncated_video(video_take, take_copy, tmp_path, cfg):
    take = take_copy(video_take)
    v = take / "videos" / "cam03.avi"
    v.write_bytes(v.read_bytes()[: int(v.stat().st_size * 0.6)])
    s = summarise_take(take, tmp_path / "out", cfg, progress=False)
    rows = _frames_json(tmp_path / "out")["frames"]
    failed = [r["frame"] for r in rows if r["status"] == "failed"]
    assert failed and failed == list(range(failed[0], N))   # the tail is lost, the head kept
    assert s["status"] == "partial" and "cam03" in s["message"] and f"frame {failed[0]}" in s["message"]


# ---------------------------------------------------------------------- subject, stages
def test_subject_absent_frames_are_marked_empty(image_take, take_copy, tmp_path, cfg):
    take = take_copy(image_take)
    for cam in ("cam01", "cam02", "cam03", "cam04"):
        for f in (2, 3):  # the subject is out of the room: the frame is the empty scene
            shutil.copy(take / "background" / f"{cam}.png", take / "images" / cam / f"{f:06d}.png")
    s = summarise_take(take, tmp_path / "out", cfg, progress=False)
    rows = _frames_json(tmp_path / "out")["frames"]
    assert [r["status"] == "empty" for r in rows] == [f in (2, 3) for f in range(N)]
    assert "absent" in rows[2]["reason"] and rows[2]["voxels"] == 0
    assert s["status"] == "ok"  # an absent subject is not an error of the input


def test_subject_outside_the_volume(image_take, tmp_path):
    cfg = load_config(overrides=OVERRIDES + ["visual_hull.volume_m=[2.0, 2.0, 0.0, 2.8, 2.8, 2.0]"])
    s = summarise_take(image_take, tmp_path / "out", cfg, progress=False)
    assert s["counts"]["empty"] == N


def test_every_stage_failing_is_recorded_not_raised(image_take, tmp_path, cfg, monkeypatch):
    import mocap.core.bottomup.registration as bu_mod

    real = bu_mod.bottom_up
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise FloatingPointError("eigensolver diverged")
        return real(*a, **k)

    monkeypatch.setattr(bu_mod, "bottom_up", flaky)
    import mocap.core.vision.silhouettes as sil

    real_seg = sil.segment_frames

    def seg(models, imgs):
        if float(np.mean(imgs[0])) < 1.0:
            raise MocapError("camera 'cam01': the image is black")
        return real_seg(models, imgs)

    monkeypatch.setattr(sil, "segment_frames", seg)
    take = Path(shutil.copytree(image_take, tmp_path / "t"))
    for cam in ("cam01", "cam02", "cam03", "cam04"):
        cv2.imwrite(str(take / "images" / cam / "000004.png"), np.zeros((120, 160, 3), np.uint8))
    s = summarise_take(take, tmp_path / "out", cfg, progress=False)
    rows = _frames_json(tmp_path / "out")["frames"]
    assert rows[2]["status"] == "failed" and "FloatingPointError" in rows[2]["reason"]
    assert rows[4]["status"] == "failed" and "black" in rows[4]["reason"]
    assert all(r["status"] in ("ok", "rejected") for i, r in enumerate(rows) if i not in (2, 4))
    assert s["status"] == "partial" and s["counts"]["failed"] == 2


def test_failed_run_leaves_the_earlier_output(image_take, take_copy, tmp_path, cfg):
    take = take_copy(image_take)
    out = tmp_path / "out"
    summarise_take(take, out, cfg, progress=False)
    before = (out / "frames.json").read_bytes()
    (take / "calibration.toml").write_text("[cam01\n")
    with pytest.raises(CalibrationError):
        summarise_take(take, out, cfg, progress=False)
    assert (out / "frames.json").read_bytes() == before
    assert sorted(p.name for p in out.iterdir()) == ["frames.json"]


def test_damaged_png_header_fails_fast(image_take, take_copy, cfg):
    """A flipped byte in a PNG's IHDR length made OpenCV spend seconds before failing
    (found by test_fuzz_parsers); the header check refuses such a file at once."""
    import time

    take = take_copy(image_take)
    for p in (take / "background" / "cam01.png", take / "images" / "cam02" / "000001.png"):
        data = bytearray(p.read_bytes())
        data[8] = 0x7F
        p.write_bytes(bytes(data))
    t0 = time.perf_counter()
    with pytest.raises(TakeError, match=r"cam01\.png: cannot read the background plate .*PNG header is damaged"):
        open_take(take)
    (take / "background" / "cam01.png").unlink()
    t = open_take(take)
    with pytest.raises(TakeError, match=r"000001\.png: cannot read frame 1: the PNG header is damaged"):
        t.frame(1)
    assert time.perf_counter() - t0 < 1.0
