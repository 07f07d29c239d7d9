"""Calibration readers / writer: exact TOML round trip, the real Qualisys file, bad input."""
from __future__ import annotations

import tomllib
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from mocap.core.io.calibration import (natural_key, read_calibration, read_opencv_yaml, read_qca, read_toml,
                                       write_toml)
from mocap.core.io.camera import Camera, Rig, matrix_to_rodrigues, rodrigues_to_matrix
from mocap.core.errors import CalibrationError


def _random_rig(seed: int = 7, n: int = 8) -> Rig:
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        w, h = int(rng.integers(320, 4000)), int(rng.integers(240, 3000))
        f = rng.uniform(300, 3000)
        K = np.array([[f * rng.uniform(0.98, 1.02), rng.normal() * 1e-3, w / 2 + rng.normal() * 9],
                      [0.0, f, h / 2 + rng.normal() * 9], [0.0, 0.0, 1.0]])
        fisheye = i == 5
        ndist = {5: 4, 6: 5, 7: 8}.get(i, 4)
        dist = rng.normal(size=ndist) * np.array([0.1, 0.01, 1e-3, 1e-3, 1e-4, 1e-2, 1e-3, 1e-4])[:ndist]
        ax = rng.normal(size=3)
        rvec = ax / np.linalg.norm(ax) * rng.uniform(0.01, 3.1)
        name = f"cam{i:02d}" if i != 3 else "side cam \"3\""
        cams.append(Camera(name=name, size=(w, h), K=K, dist=dist, R=rvec,
                           t=rng.normal(size=3) * 3, fisheye=fisheye))
    return Rig(tuple(cams))


# ---------------------------------------------------------------------- TOML
def test_toml_write_then_read_is_exact(tmp_path):
    rig = _random_rig()
    path = write_toml(rig, tmp_path / "calibration.toml")
    back = read_toml(path)
    assert back.names == rig.names
    raw = tomllib.loads(path.read_text())
    assert raw["metadata"] == {"adjusted": False, "error": 0.0}
    for a, b in zip(rig, back):
        assert a.size == b.size and a.fisheye == b.fisheye
        for x, y in ((a.K, b.K), (a.dist, b.dist), (a.t, b.t)):
            assert x.shape == y.shape and x.tobytes() == y.tobytes()  # bitwise
        # The Rodrigues vector written is exactly matrix_to_rodrigues(R) ...
        table = next(t for t in raw.values() if t.get("name") == a.name)
        assert np.array(table["rotation"]).tobytes() == matrix_to_rodrigues(a.R).tobytes()
        assert np.array(table["rotation"]).tobytes() == b.rvec.tobytes() or \
            np.abs(np.array(table["rotation"]) - b.rvec).max() < 1e-14
        # ... and the matrix rebuilt from it agrees to the last bits.
        assert np.abs(a.R - b.R).max() < 2e-15
        P = np.random.default_rng(0).normal(size=(20, 3)) + a.center + 3 * a.axis
        assert np.abs(a.project(P) - b.project(P)).max() < 1e-8
    # Writing what was read gives the same K/dist/t text again.
    path2 = write_toml(back, tmp_path / "again.toml")
    raw2 = tomllib.loads(path2.read_text())
    for k in raw:
        if k != "metadata":
            for key in ("matrix", "distortions", "translation", "size", "name", "fisheye"):
                assert raw2[k][key] == raw[k][key]


def test_toml_without_distortion_writes_four_zeros(tmp_path):
    cam = Camera("a", (64, 48), np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]]))
    back = read_toml(write_toml(Rig((cam,)), tmp_path / "c.toml"))
    assert back["a"].dist.tolist() == [0.0, 0.0, 0.0, 0.0]


def test_toml_anipose_layout_and_metadata_ignored(tmp_path):
    p = tmp_path / "anipose.toml"
    p.write_text(
        '[cam_0]\nname = "A"\nsize = [ 640, 480,]\n'
        'matrix = [ [ 500.0, 0.0, 320.0,], [ 0.0, 500.0, 240.0,], [ 0.0, 0.0, 1.0,],]\n'
        'distortions = [ -0.1, 0.01, 0.0, 0.0, 0.001,]\n'
        'rotation = [ 0.0, 0.0, 0.0,]\ntranslation = [ 1.0, 2.0, 3.0,]\n\n'
        '[cam_1]\nname = "B"\nsize = [ 640.0, 480.0]\n'
        'matrix = [ [ 500.0, 0.0, 320.0], [ 0.0, 500.0, 240.0], [ 0.0, 0.0, 1.0]]\n'
        'distortions = [ 0.0, 0.0, 0.0, 0.0]\nrotation = [ 0.0, 3.0, 0.0]\n'
        'translation = [ 0.0, 0.0, 2.0]\nfisheye = false\n\n'
        '[metadata]\nadjusted = true\nerror = 0.42\nsomething = "else"\n')
    rig = read_calibration(p)
    assert rig.names == ["A", "B"]
    assert rig["A"].dist.size == 5 and rig["A"].size == (640, 480)
    assert np.allclose(rig["B"].R, rodrigues_to_matrix([0.0, 3.0, 0.0]))
    assert np.allclose(rig["A"].center, [-1.0, -2.0, -3.0])


# ---------------------------------------------------------------------- Qualisys
@pytest.fixture(scope="module")
def qca_path(pose2sim_dir):
    return pose2sim_dir / "Pose2Sim" / "Demo_SinglePerson" / "calibration" / "Calib.qca.txt"


def _qca_plain(path):
    """Expected cameras from the file by plain arithmetic (Pose2Sim's conventions)."""
    out = {}
    for el in ET.parse(path).getroot().iter("camera"):
        tr, it, fov = el.find("transform").attrib, el.find("intrinsic").attrib, el.find("fov_video").attrib
        g = lambda d, k: float(d[k])  # noqa: E731
        # Camera axes in world (Qualisys): x = (r11, r12, r13), y = (r21, ..), z = (r31, ..).
        # OpenCV camera: x same, y and z flipped (pi about x); rows of R are the axes.
        x_ax = [g(tr, "r11"), g(tr, "r12"), g(tr, "r13")]
        y_ax = [-g(tr, "r21"), -g(tr, "r22"), -g(tr, "r23")]
        z_ax = [-g(tr, "r31"), -g(tr, "r32"), -g(tr, "r33")]
        R = np.array([x_ax, y_ax, z_ax])
        C = np.array([g(tr, "x"), g(tr, "y"), g(tr, "z")]) / 1000.0
        t = np.array([-sum(R[i][j] * C[j] for j in range(3)) for i in range(3)])
        K = np.array([[g(it, "focalLengthU") / 64, 0, g(it, "centerPointU") / 64 - g(fov, "left")],
                      [0, g(it, "focalLengthV") / 64, g(it, "centerPointV") / 64 - g(fov, "top")],
                      [0, 0, 1]])
        dist = [g(it, k) / 64 for k in ("radialDistortion1", "radialDistortion2",
                                         "tangentalDistortion1", "tangentalDistortion2")]
        size = (int(g(fov, "right") - g(fov, "left") + 1), int(g(fov, "bottom") - g(fov, "top") + 1))
        out[el.get("serial")] = dict(R=R, C=C, t=t, K=K, dist=np.array(dist), size=size)
    return out


def test_read_qca_real_file_matches_plain_arithmetic(qca_path):
    rig = read_calibration(qca_path)
    exp = _qca_plain(qca_path)
    assert rig.names == ["cam01", "cam02", "cam03", "cam04"]
    for cam in rig:
        e = exp[cam.name]
        assert cam.size == e["size"] == (1088, 1920)
        assert np.abs(cam.center - e["C"]).max() < 1e-9
        assert np.abs(cam.R - e["R"]).max() < 1e-12
        assert np.abs(cam.t - e["t"]).max() < 1e-12
        assert np.abs(cam.K - e["K"]).max() < 1e-9
        assert np.abs(cam.dist - e["dist"]).max() < 1e-15
        assert 1600 < cam.K[0, 0] < 1760 and 1600 < cam.K[1, 1] < 1760
    # What Pose2Sim 0.10.49's own converter (calib_qca_fun) writes for cam01, rounded:
    # checked by running it on this file (agreement to 5e-16).
    assert np.allclose(rig["cam01"].rvec, [1.68827548, 1.04832205, -0.41955852], atol=1e-7)
    assert np.allclose(rig["cam01"].t, [0.32110489, 0.95633206, 2.89071305], atol=1e-7)
    assert np.allclose(rig["cam01"].K[:2, 2], [532.97369384375, 948.137390140625], atol=1e-9)


def test_read_qca_cameras_look_at_the_capture_area(qca_path):
    rig = read_qca(qca_path)
    centres = rig.centers
    target = np.array([centres[:, 0].mean(), centres[:, 1].mean(), 1.0])
    for cam in rig:
        c = cam.center
        assert 1.6 < c[2] < 2.2, cam
        assert -0.6 < cam.axis[2] < -0.1, cam  # looking down slightly
        to_target = (target - c) / np.linalg.norm(target - c)
        assert np.degrees(np.arccos(cam.axis @ to_target)) < 25, cam
        assert cam.depth(target[None])[0] > 1.0
        uv = cam.project(target[None])
        assert cam.in_image(uv, margin=100)[0], (cam, uv)
        # The floor below the target is in view too, a standing person fits.
        assert cam.in_image(cam.project(np.array([[target[0], target[1], 0.0]])))[0]


def _qca_text(qca_path, old, new):
    text = qca_path.read_text()
    assert old in text
    return text.replace(old, new, 1)


# ---------------------------------------------------------------------- OpenCV
def test_opencv_yaml_multi_camera_and_single_camera(tmp_path):
    rig = _random_rig(seed=3, n=3)
    rig = Rig(tuple(c if not c.fisheye else Camera(c.name, c.size, c.K, np.zeros(4), c.R, c.t)
                    for c in rig if c.name.isidentifier()))
    p = tmp_path / "calib.yml"
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    fs.write("names", rig.names)
    for c in rig:
        fs.write(f"K_{c.name}", c.K)
        fs.write(f"dist_{c.name}", c.dist.reshape(1, -1))
        fs.write(f"R_{c.name}", c.rvec.reshape(3, 1))
        fs.write(f"T_{c.name}", c.t.reshape(3, 1))
        fs.write(f"W_{c.name}", c.size[0])
        fs.write(f"H_{c.name}", c.size[1])
    fs.release()
    back = read_calibration(p)
    assert back.names == rig.names
    for a, b in zip(rig, back):
        assert a.size == b.size
        assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist) and np.array_equal(a.t, b.t)
        assert np.abs(a.R - b.R).max() < 1e-14

    # EasyMocap split: intri.yml + extri.yml (Rot_ as a matrix), XML flavour.
    cam = rig[0]
    fi = cv2.FileStorage(str(tmp_path / "intri.xml"), cv2.FILE_STORAGE_WRITE)
    fi.write("names", [cam.name])
    fi.write(f"K_{cam.name}", cam.K)
    fi.write(f"size_{cam.name}", np.array([[cam.size[0], cam.size[1]]], dtype=np.float64))
    fi.release()
    fe = cv2.FileStorage(str(tmp_path / "extri.xml"), cv2.FILE_STORAGE_WRITE)
    fe.write(f"Rot_{cam.name}", cam.R)
    fe.write(f"T_{cam.name}", cam.t.reshape(3, 1))
    fe.release()
    one = read_calibration(tmp_path / "intri.xml")
    assert one.names == [cam.name] and one[0].dist.size == 0
    assert np.array_equal(one[0].R, cam.R) and np.array_equal(one[0].t, cam.t)

    # OpenCV calibration-sample layout (single camera, no extrinsics -> identity pose).
    s = tmp_path / "left.yaml"
    fs = cv2.FileStorage(str(s), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[0.1, -0.01, 0.0, 0.0, 0.0]]))
    fs.release()
    single = read_opencv_yaml(s)
    assert single.names == ["left"] and single[0].size == (640, 480)
    assert np.array_equal(single[0].R, np.eye(3)) and single[0].dist.size == 5


def test_natural_key_orders_numbers():
    assert sorted(["cam10", "cam2", "Cam1"], key=natural_key) == ["Cam1", "cam2", "cam10"]


# ---------------------------------------------------------------------- bad input
_CAM = ('[{key}]\nname = "{name}"\nsize = {size}\nmatrix = {K}\ndistortions = [ 0.0, 0.0, 0.0, 0.0]\n'
        'rotation = {rot}\ntranslation = {t}\nfisheye = false\n\n')
_GOOD = dict(key="cam01", name="cam01", size="[ 640, 480]",
             K="[ [ 500.0, 0.0, 320.0], [ 0.0, 500.0, 240.0], [ 0.0, 0.0, 1.0]]",
             rot="[ 0.1, 0.2, 0.3]", t="[ 0.0, 0.0, 3.0]")


def _toml(**over):
    return _CAM.format(**{**_GOOD, **over}) + "[metadata]\nadjusted = false\nerror = 0.0\n"


BAD_TOML = {
    "malformed": ('[cam01]\nname = "cam01"\nsize = 640 480]\n', "line 3"),
    "missing key": (_toml().replace("translation = [ 0.0, 0.0, 3.0]\n", ""), "translation"),
    "wrong shape": (_toml(K="[ [ 500.0, 0.0, 320.0], [ 0.0, 500.0, 240.0]]"), "shape"),
    "wrong rotation shape": (_toml(rot="[ 0.1, 0.2]"), "rotation"),
    "nan": (_toml(t="[ 0.0, nan, 3.0]"), "NaN"),
    "inf in K": (_toml(K="[ [ inf, 0.0, 320.0], [ 0.0, 500.0, 240.0], [ 0.0, 0.0, 1.0]]"), "NaN or inf"),
    "singular K": (_toml(K="[ [ 0.0, 0.0, 320.0], [ 0.0, 500.0, 240.0], [ 0.0, 0.0, 1.0]]"), "singular"),
    "non-rotation": (_toml(rot="[ [ 1.0, 0.0, 0.0], [ 0.0, 2.0, 0.0], [ 0.0, 0.0, 1.0]]"), "not a proper rotation"),
    "size not whole": (_toml(size="[ 640.5, 480]"), "whole numbers"),
    "size three values": (_toml(size="[ 640, 480, 3]"), "width, height"),
    "zero cameras": ("[metadata]\nadjusted = false\nerror = 0.0\n", "no camera"),
    "duplicate names": (_CAM.format(**_GOOD) + _CAM.format(**{**_GOOD, "key": "other"}), "repeated: cam01"),
    "fisheye not bool": (_toml().replace("fisheye = false", 'fisheye = "no"'), "fisheye"),
}


@pytest.mark.parametrize("case", sorted(BAD_TOML))
def test_bad_toml_raises_with_file_name(tmp_path, case):
    text, needle = BAD_TOML[case]
    p = tmp_path / "bad_calib.toml"
    p.write_text(text)
    with pytest.raises(CalibrationError) as info:
        read_calibration(p)
    msg = str(info.value)
    assert "bad_calib.toml" in msg
    assert needle.lower() in msg.lower(), msg
    if case not in ("malformed", "zero cameras", "duplicate names"):
        assert "cam01" in msg


BAD_QCA = {
    "malformed xml": (lambda t: t.replace("</cameras>", "", 1), "line"),
    "missing attribute": (lambda t: t.replace('focalLengthU="107599.671875" ', "", 1), "focalLengthU"),
    "not a number": (lambda t: t.replace('x="1460.2323709212087"', 'x="1460,23"', 1), "not a number"),
    "not a rotation": (lambda t: t.replace('r11="0.5536380477336265"', 'r11="0.9536380477336265"', 1), "rotation"),
    "no cameras": (lambda t: t[:t.index("<camera ")] + "</cameras>\n</calibration>\n", "no video camera"),
    "wrong root": (lambda t: "<?xml version='1.0'?>\n<something/>\n", "<something>"),
}


@pytest.mark.parametrize("case", sorted(BAD_QCA))
def test_bad_qca_raises_with_file_name(tmp_path, qca_path, case):
    edit, needle = BAD_QCA[case]
    p = tmp_path / "broken.qca.txt"
    p.write_text(edit(qca_path.read_text()))
    with pytest.raises(CalibrationError) as info:
        read_calibration(p)
    msg = str(info.value)
    assert "broken.qca.txt" in msg and needle in msg, msg
    if case in ("missing attribute", "not a number", "not a rotation"):
        assert "cam01" in msg


def test_bad_files_of_other_kinds(tmp_path):
    cases = {}
    (tmp_path / "rig.json").write_text("{}")
    cases["rig.json"] = "unknown calibration file type"
    cases["absent.toml"] = "not found"
    (tmp_path / "junk.yml").write_text("%YAML:1.0\n---\nK: [1, 2\nfoo: : :\n")
    cases["junk.yml"] = "not a valid OpenCV"
    fs = cv2.FileStorage(str(tmp_path / "nok.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("names", ["c1"])
    fs.write("W_c1", 640)
    fs.write("H_c1", 480)
    fs.release()
    cases["nok.yml"] = "missing K_c1"
    fs = cv2.FileStorage(str(tmp_path / "other.yml"), cv2.FILE_STORAGE_WRITE)
    fs.write("foo", 1)
    fs.release()
    cases["other.yml"] = "top-level keys are: foo"
    (tmp_path / "folder.toml").mkdir()
    cases["folder.toml"] = "is a folder"
    for name, needle in cases.items():
        with pytest.raises(CalibrationError) as info:
            read_calibration(tmp_path / name)
        assert name in str(info.value) and needle in str(info.value), str(info.value)


def test_write_rejects_reserved_name(tmp_path):
    cam = Camera("metadata", (64, 48), np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]]))
    with pytest.raises(CalibrationError, match="reserved"):
        write_toml(Rig((cam,)), tmp_path / "c.toml")
