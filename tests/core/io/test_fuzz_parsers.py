"""Fuzzing every file parser (hypothesis): a valid file is truncated, has bytes flipped,
lines dropped or doubled, numbers replaced by NaN / negatives / junk.  Each parser must
either read it or raise a MocapError whose message names the file; never a bare
KeyError / ValueError / IndexError / cv2.error.  Cases the fuzzing found are kept below as
explicit regression tests."""
from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from mocap.core.model.body_model import BodyModel
from mocap.core.model.anthropometry import default_model
from mocap.core.io.calibration import read_calibration, write_toml
from mocap.core.errors import MocapError
from mocap.core.io.joints import read_joints_csv, read_trc, write_joints_csv, write_trc
from mocap.core.model.poses import PoseSequence, read_poses_json, write_poses_json
from mocap.core.model.synthetic import ring_rig

FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

_NUMBER = re.compile(rb"-?\d+(\.\d+)?(e[-+]?\d+)?", re.I)
_JUNK = [b"nan", b"NaN", b"inf", b"-inf", b"-1", b"0", b"-0.0", b"1e400", b"1e308", b"abc", b"", b"[", b'"x"',
         b"null", b"true", b"1e-320", b"99999999999999999999"]


@st.composite
def mutations(draw, base: bytes) -> bytes:
    """One to three random edits of ``base``."""
    data = base
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["truncate", "flip", "insert", "number", "drop_line", "dup_line", "swap"]))
        n = len(data)
        if n == 0:
            break
        if kind == "truncate":
            data = data[: draw(st.integers(0, n - 1))]
        elif kind == "flip":
            i = draw(st.integers(0, n - 1))
            data = data[:i] + bytes([draw(st.integers(0, 255))]) + data[i + 1:]
        elif kind == "insert":
            i = draw(st.integers(0, n))
            data = data[:i] + draw(st.sampled_from(_JUNK + [b"\n", b"\x00", b"\xff\xfe", b"]]", b"<", b">", b","])) + data[i:]
        elif kind == "number":
            nums = list(_NUMBER.finditer(data))
            if nums:
                m = nums[draw(st.integers(0, len(nums) - 1))]
                data = data[:m.start()] + draw(st.sampled_from(_JUNK)) + data[m.end():]
        else:
            lines = data.split(b"\n")
            i = draw(st.integers(0, len(lines) - 1))
            if kind == "drop_line":
                del lines[i]
            elif kind == "dup_line":
                lines.insert(i, lines[i])
            else:
                j = draw(st.integers(0, len(lines) - 1))
                lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
    return data


def _check(parse, path: Path, data: bytes):
    path.write_bytes(data)
    try:
        parse(path)
    except MocapError as exc:
        assert path.name in str(exc), f"message does not name the file: {exc}"
    # any other exception propagates and fails the example


# ---------------------------------------------------------------------- valid bases
def _rig():
    return ring_rig(2, (160, 120), seed=1)


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    d = tmp_path_factory.mktemp("bases")
    out = {}
    write_toml(_rig(), d / "calibration.toml")
    out["toml"] = (d / "calibration.toml").read_bytes()
    out["qca"] = _qca_text(_rig()).encode()
    out["yml"], out["xml"] = _opencv_files(_rig(), d)
    J = np.random.default_rng(0).standard_normal((3, 15, 3))
    write_joints_csv(d / "joints.csv", [0, 1, 2], J)
    out["csv"] = (d / "joints.csv").read_bytes()
    write_trc(d / "joints.trc", [0, 1, 2], J, 30.0)
    out["trc"] = (d / "joints.trc").read_bytes()
    default_model(1.75).save_json(d / "model.json")
    out["model"] = (d / "model.json").read_bytes()
    rng = np.random.default_rng(1)
    import dataclasses

    extra = ({"status": ("tracked", "reinitialised")}
             if "status" in {f.name for f in dataclasses.fields(PoseSequence)} else {})
    write_poses_json(d / "poses.json", PoseSequence(np.arange(2), rng.standard_normal((2, 3)),
                                                    rng.standard_normal((2, 15, 3)) * 0.1, np.ones(2), 30.0,
                                                    **extra))
    out["poses"] = (d / "poses.json").read_bytes()
    return out


def _qca_text(rig) -> str:
    """A minimal Qualisys .qca.txt for ``rig`` (inverse of core.io.calibration.read_qca)."""
    cams = []
    for c in rig:
        R = np.diag([1.0, -1.0, -1.0]) @ c.R  # world -> Qualisys camera
        centre = c.center * 1000.0
        w, h = c.size
        k = (c.dist.tolist() + [0, 0, 0, 0])[:4]
        rattr = " ".join(f'r{a + 1}{b + 1}="{float(R[a, b])!r}"' for a in range(3) for b in range(3))
        cams.append(
            f'<camera active="1" serial="{c.name}" model="Miqus Video">'
            f'<fov_video left="0" top="0" right="{w - 1}" bottom="{h - 1}"/>'
            f'<transform x="{float(centre[0])!r}" y="{float(centre[1])!r}" z="{float(centre[2])!r}" {rattr}/>'
            f'<intrinsic focalLengthU="{float(c.K[0, 0] * 64)!r}" focalLengthV="{float(c.K[1, 1] * 64)!r}" '
            f'centerPointU="{float(c.K[0, 2] * 64)!r}" centerPointV="{float(c.K[1, 2] * 64)!r}" '
            f'radialDistortion1="{float(k[0] * 64)!r}" radialDistortion2="{float(k[1] * 64)!r}" radialDistortion3="0" '
            f'tangentalDistortion1="{float(k[2] * 64)!r}" tangentalDistortion2="{float(k[3] * 64)!r}"/></camera>')
    return "<?xml version='1.0'?>\n<calibration>\n<cameras>\n" + "\n".join(cams) + "\n</cameras>\n</calibration>\n"


def _opencv_files(rig, d: Path):
    import cv2

    out = []
    for ext in ("yml", "xml"):
        p = d / f"calib.{ext}"
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
        fs.startWriteStruct("names", cv2.FileNode_SEQ)
        for c in rig:
            fs.write("", c.name)
        fs.endWriteStruct()
        for c in rig:
            fs.write(f"K_{c.name}", c.K)
            fs.write(f"dist_{c.name}", c.dist.reshape(1, -1))
            fs.write(f"Rot_{c.name}", c.R)
            fs.write(f"T_{c.name}", c.t.reshape(3, 1))
            fs.write(f"W_{c.name}", int(c.width))
            fs.write(f"H_{c.name}", int(c.height))
        fs.release()
        out.append(p.read_bytes())
    return out


def test_bases_are_valid(bases, tmp_path):
    for key, name in (("toml", "calibration.toml"), ("qca", "c.qca.txt"), ("yml", "c.yml"), ("xml", "c.xml")):
        (tmp_path / name).write_bytes(bases[key])
        rig = read_calibration(tmp_path / name)
        assert rig.names == _rig().names
        assert np.allclose(rig[1].R, _rig()[1].R, atol=1e-9) and np.allclose(rig[1].K, _rig()[1].K)
    (tmp_path / "j.csv").write_bytes(bases["csv"])
    assert read_joints_csv(tmp_path / "j.csv")[1].shape == (3, 15, 3)


# ---------------------------------------------------------------------- the fuzzers
@pytest.mark.parametrize("key,name", [("toml", "calibration.toml"), ("qca", "calib.qca.txt"),
                                      ("yml", "calib.yml"), ("xml", "calib.xml")])
def test_fuzz_calibration(bases, tmp_path, key, name):
    @FUZZ
    @given(data=mutations(bases[key]))
    def run(data):
        _check(read_calibration, tmp_path / name, data)

    run()


def test_fuzz_joints_csv(bases, tmp_path):
    @FUZZ
    @given(data=mutations(bases["csv"]))
    def run(data):
        _check(read_joints_csv, tmp_path / "joints.csv", data)

    run()


def test_fuzz_trc(bases, tmp_path):
    @FUZZ
    @given(data=mutations(bases["trc"]))
    def run(data):
        _check(read_trc, tmp_path / "joints.trc", data)

    run()


def test_fuzz_body_model_json(bases, tmp_path):
    @FUZZ
    @given(data=mutations(bases["model"]))
    def run(data):
        _check(BodyModel.load_json, tmp_path / "model.json", data)

    run()


def test_fuzz_poses_json(bases, tmp_path):
    @FUZZ
    @given(data=mutations(bases["poses"]))
    def run(data):
        _check(read_poses_json, tmp_path / "poses.json", data)

    run()


# ---------------------------------------------------------------------- found cases, kept
def _edit(data: bytes, old: bytes, new: bytes) -> bytes:
    assert old in data, old
    return data.replace(old, new, 1)


FOUND = [
    # (base, file name, edit, expected words in the message)
    ("yml", "c.yml", lambda b: _edit(b, b"K_cam01: !!opencv-matrix\n   rows: 3\n", b"K_cam01: !!opencv-matrix\n"),
     "malformed"),
    ("xml", "c.xml", lambda b: _edit(b, b"<rows>3</rows>", b""), "malformed"),
    ("yml", "c.yml", lambda b: b"%YAML:1.", "not"),
    ("yml", "c.yml", lambda b: _edit(b, b"names", b"na\x80es"), "not a valid OpenCV"),
    ("qca", "c.qca.txt", lambda b: _edit(b, b'radialDistortion3="0"', b'radialDistortion3="abc"'), "not a number"),
    ("csv", "joints.csv", lambda b: b"\x80" + b[1:], "cannot read"),
    ("csv", "joints.csv", lambda b: b.split(b"\n")[0] + b"\n" + b, "not a number"),
    ("csv", "joints.csv", lambda b: _edit(b, b"\n0,pelvis", b"\n1e308,pelvis"), "whole number"),
    ("csv", "joints.csv", lambda b: _edit(b, b"\n0,neck,0.104900", b"\n0,neck,abc"), "not numbers"),
    ("csv", "joints.csv", lambda b: _edit(b, b"\n0,neck,0.104900,-0.535669,0.361595", b"\n0,neck"), "fewer than 5"),
    ("trc", "j.trc", lambda b: b"", "not a TRC file"),
    ("trc", "j.trc", lambda b: b[: b.index(b"\n", b.index(b"Frame#")) + 2], "truncated"),
    ("trc", "j.trc", lambda b: b[: b.index(b"\n1\t") + 12], "coordinates"),
    ("trc", "j.trc", lambda b: _edit(b, b"30.00\t30.00", b"nan\t30.00"), "data rate"),
    ("trc", "j.trc", lambda b: b"\n".join(b.split(b"\n")[1:]), "not a TRC file"),
    ("model", "model.json", lambda b: b"\x80" + b[1:], "not valid JSON"),
    ("model", "model.json", lambda b: _edit(b, b'"parent": -1', b'"parent": 1e400'), "malformed"),
]


@pytest.mark.parametrize("key,name,edit,words", FOUND, ids=[f"{k}-{i}" for i, (k, *_r) in enumerate(FOUND)])
def test_found_cases(bases, tmp_path, key, name, edit, words):
    parse = {"yml": read_calibration, "xml": read_calibration, "qca": read_calibration,
             "csv": read_joints_csv, "trc": read_trc, "model": BodyModel.load_json}[key]
    p = tmp_path / name
    p.write_bytes(edit(bases[key]))
    with pytest.raises(MocapError) as ei:
        parse(p)
    assert name in str(ei.value) and words in str(ei.value), str(ei.value)


# ---------------------------------------------------------------------- take folder files
@pytest.fixture(scope="module")
def small_take(tmp_path_factory):
    from mocap.core.model.synthetic import TakeSpec, make_take

    return make_take(tmp_path_factory.mktemp("ft") / "take", TakeSpec(n_cameras=2, size=(160, 120), frames=2))


def _open_take_ok_or_mocap(take, name):
    from mocap.core.io.take import open_take

    try:
        t = open_take(take)
    except MocapError as exc:
        assert name in str(exc), str(exc)
        return
    if t.plates:  # opened: the plate must then also be readable, or fail with a MocapError
        try:
            t.plate("cam01")
        except MocapError as exc:
            assert name in str(exc), str(exc)


def test_fuzz_take_toml(small_take, tmp_path):
    import shutil

    take = Path(shutil.copytree(small_take, tmp_path / "t"))
    base = b'fps = 30.0\nname = "take"\n[notes]\nsubject = "s01"\n'

    @FUZZ
    @given(data=mutations(base))
    def run(data):
        (take / "take.toml").write_bytes(data)
        _open_take_ok_or_mocap(take, "take.toml")

    run()


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_fuzz_plate_headers(small_take, tmp_path, ext):
    import shutil

    take = Path(shutil.copytree(small_take, tmp_path / "t"))
    plate = cv2.imread(str(take / "background" / "cam01.png"))
    (take / "background" / "cam01.png").unlink()
    ok, buf = cv2.imencode(ext, plate)
    base = buf.tobytes()[:400]  # the headers (JPEG markers, PNG IHDR) and some data

    @settings(max_examples=150, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(data=mutations(base))
    def run(data):
        (take / "background" / f"cam01{ext}").write_bytes(data + buf.tobytes()[400:])
        _open_take_ok_or_mocap(take, f"cam01{ext}")

    run()
