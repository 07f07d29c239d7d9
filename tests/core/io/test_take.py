"""Take folders: synchronised lazy reading, the checks on bad input, the real Pose2Sim demo."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocap.core.io.calibration import write_toml
from mocap.core.io.camera import Rig, look_at
from mocap.core.errors import CalibrationError, TakeError
from mocap.core.io.take import open_take, to_gray

W, H, N = 64, 48, 5
NAMES = ("camA", "camB", "camC")


def _rig(size=(W, H), names=NAMES) -> Rig:
    cams = []
    for k, n in enumerate(names):
        a = 2 * np.pi * k / len(names)
        cams.append(look_at(n, [3 * np.cos(a), 3 * np.sin(a), 1.5], [0, 0, 1], size=size))
    return Rig(tuple(cams))


def _image(i: int, c: int, size=(W, H)) -> np.ndarray:
    """Left half carries the frame number, right half the camera (MJPG-safe flat blocks)."""
    w, h = size
    img = np.empty((h, w, 3), np.uint8)
    img[:, : w // 2] = 20 + 40 * i
    img[:, w // 2:] = 50 + 60 * c
    return img


def _decode(img: np.ndarray) -> tuple[int, int]:
    w = img.shape[1]
    i = (float(img[4:-4, 4: w // 2 - 4].mean()) - 20) / 40
    c = (float(img[4:-4, w // 2 + 4: -4].mean()) - 50) / 60
    assert abs(i - round(i)) < 0.1 and abs(c - round(c)) < 0.1
    return int(round(i)), int(round(c))


def _write_images(take, name, c, n=N, size=(W, H), ext="png", start=0):
    d = take / "images" / name
    d.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        assert cv2.imwrite(str(d / f"{start + i:06d}.{ext}"), _image(i, c, size))


def _write_avi(take, name, c, n=N, size=(W, H), fps=25.0):
    d = take / "videos"
    d.mkdir(parents=True, exist_ok=True)
    vw = cv2.VideoWriter(str(d / f"{name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert vw.isOpened()
    for i in range(n):
        vw.write(_image(i, c, size))
    vw.release()


@pytest.fixture
def image_take(tmp_path):
    take = tmp_path / "take_img"
    take.mkdir()
    write_toml(_rig(), take / "calibration.toml")
    for c, n in enumerate(NAMES):
        _write_images(take, n, c)
    return take


@pytest.fixture
def video_take(tmp_path):
    take = tmp_path / "take_vid"
    take.mkdir()
    write_toml(_rig(), take / "calibration.toml")
    for c, n in enumerate(NAMES):
        _write_avi(take, n, c)
    return take


# ---------------------------------------------------------------------- reading
def test_image_take_reads_in_sync(image_take):
    (image_take / "take.toml").write_text('fps = 50.0\nsubject = "synthetic"\n[notes]\nlight = 3\n')
    (image_take / "background").mkdir()
    for c, n in enumerate(NAMES):
        cv2.imwrite(str(image_take / "background" / f"{n}.png"), np.full((H, W, 3), 7 + c, np.uint8))
    (image_take / "ground_truth").mkdir()
    take = open_take(image_take)
    assert take.camera_names == list(NAMES) and take.frame_count == N and len(take) == N
    assert take.fps == 50.0 and take.metadata["subject"] == "synthetic"
    assert take.metadata["notes"] == {"light": 3}
    assert take.ground_truth_dir == image_take / "ground_truth"
    assert take.warnings == []
    seen = []
    for i, imgs in take.frames():
        assert len(imgs) == 3
        for c, img in enumerate(imgs):
            assert img.dtype == np.uint8 and img.shape == (H, W, 3)
            assert np.array_equal(img, _image(i, c))  # PNG: exact
        seen.append(i)
    assert seen == list(range(N))
    # random access, backwards, negative index, grey
    for i in (3, 1, -1):
        assert [_decode(m) for m in take.frame(i)] == [(i % N, c) for c in range(3)]
    g = take.frame(2, gray=True)
    assert g[0].shape == (H, W) and np.array_equal(g[1], to_gray(_image(2, 1)))
    assert sorted(take.plates) == list(NAMES)
    assert np.all(take.plate("camB") == 8) and take.plate(2, gray=True).shape == (H, W)
    with pytest.raises(IndexError):
        take.frame(N)
    take.close()


def test_video_take_reads_in_sync(video_take):
    take = open_take(video_take)
    assert take.frame_count == N and take.fps == pytest.approx(25.0) and take.plates is None
    assert take.ground_truth_dir is None and take.metadata == {}
    got = [(i, [_decode(m) for m in imgs]) for i, imgs in take.frames()]
    assert got == [(i, [(i, 0), (i, 1), (i, 2)]) for i in range(N)]
    assert [i for i, _ in take.frames(1, None, 2)] == [1, 3]
    for i, imgs in take.frames(3, 5):
        assert [_decode(m)[0] for m in imgs] == [i] * 3
    for i in (4, 0, 2, 3):  # forward, backward (seek), forward again
        assert [_decode(m) for m in take.frame(i)] == [(i, c) for c in range(3)]
    with take:
        assert take.frame(1, gray=True)[2].shape == (H, W)


def test_frames_decode_forward_without_per_frame_seeks(video_take, monkeypatch):
    calls = {"set": 0, "open": 0}

    real = cv2.VideoCapture

    class Counting:  # a wrapper: cv2's own class does not subclass safely
        def __init__(self, *a):
            calls["open"] += 1
            self._cap = real(*a)

        def set(self, *a):
            calls["set"] += 1
            return self._cap.set(*a)

        def __getattr__(self, name):
            return getattr(self._cap, name)

    take = open_take(video_take)
    monkeypatch.setattr(cv2, "VideoCapture", Counting)
    assert [i for i, _ in take.frames()] == list(range(N))
    assert calls == {"set": 0, "open": 3}
    assert [i for i, _ in take.frames(1, step=2)] == [1, 3]  # short skips are grabbed
    assert calls == {"set": 0, "open": 6}
    for i in range(N):  # frame(i) in order keeps its decoders and never seeks
        take.frame(i)
    assert calls == {"set": 0, "open": 9}
    take.frame(0)  # backwards: one seek per camera
    assert calls == {"set": 3, "open": 9}
    take.close()


def test_image_headers_give_the_size(tmp_path):
    from mocap.core.io.take import _image_size

    img = np.zeros((37, 53, 3), np.uint8)
    for name, params in (("a.png", []), ("b.jpg", []),
                         ("c.jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])):
        cv2.imwrite(str(tmp_path / name), img, params)
        assert _image_size(tmp_path / name) == (53, 37), name
    (tmp_path / "d.png").write_bytes(b"not an image")
    assert _image_size(tmp_path / "d.png") is None


def test_mixed_sources_and_explicit_calibration(tmp_path):
    take = tmp_path / "mixed"
    _write_avi(take, "camA", 0)
    _write_images(take, "camB", 1, ext="jpg")
    _write_images(take, "camC", 2)
    _write_images(take, "camZ", 3)  # not calibrated: ignored with a warning
    calib = write_toml(_rig(), tmp_path / "elsewhere.toml")
    t = open_take(take, calibration=calib)
    assert t.calibration_path == calib and any("camZ" in w for w in t.warnings)
    for i, imgs in t.frames():
        assert [_decode(m) for m in imgs] == [(i, c) for c in range(3)]
    t2 = open_take(take, calibration=_rig())
    assert t2.calibration_path is None and t2.frame(4)[1].shape == (H, W, 3)


def test_pose2sim_project_layout(tmp_path):
    trial = tmp_path / "batch" / "trial_1"
    (tmp_path / "batch" / "calibration").mkdir(parents=True)
    write_toml(_rig(), tmp_path / "batch" / "calibration" / "Calib_scene.toml")
    for c, n in enumerate(NAMES):
        _write_avi(trial, n, c)
    t = open_take(trial)
    assert t.calibration_path.name == "Calib_scene.toml" and t.frame_count == N


def test_encoder_padding_is_accepted_with_a_warning(tmp_path):
    take = tmp_path / "padded"
    take.mkdir()
    rig = _rig()
    write_toml(rig, take / "calibration.toml")
    _write_avi(take, "camA", 0, size=(W - 8, H))   # 8 px of width padding
    _write_images(take, "camB", 1, size=(W, H - 8))
    _write_images(take, "camC", 2)
    t = open_take(take)
    assert t.rig["camA"].size == (W - 8, H) and t.rig["camB"].size == (W, H - 8)
    assert t.rig["camC"].size == (W, H)
    assert np.array_equal(t.rig["camA"].K, rig["camA"].K)
    assert len(t.warnings) == 2 and "camA" in t.warnings[0] and "padding" in t.warnings[0]
    assert [m.shape for m in t.frame(0)] == [(H, W - 8, 3), (H - 8, W, 3), (H, W, 3)]


def test_truncate_uses_the_shortest(tmp_path):
    take = tmp_path / "uneven"
    take.mkdir()
    write_toml(_rig(), take / "calibration.toml")
    _write_avi(take, "camA", 0, n=5)
    _write_images(take, "camB", 1, n=4)
    _write_images(take, "camC", 2, n=6)
    with pytest.raises(TakeError) as info:
        open_take(take)
    assert "camA: 5, camB: 4, camC: 6" in str(info.value) and "truncate=True" in str(info.value)
    t = open_take(take, truncate=True)
    assert t.frame_count == 4 and any("first 4 frames" in w for w in t.warnings)
    assert [i for i, _ in t.frames()] == [0, 1, 2, 3]


# ---------------------------------------------------------------------- bad input
def _raises(exc_type, fn, *needles):
    with pytest.raises(exc_type) as info:
        fn()
    msg = str(info.value)
    for n in needles:
        assert n in msg, msg
    return msg


def test_missing_folder_and_missing_calibration(tmp_path):
    _raises(TakeError, lambda: open_take(tmp_path / "nope"), "nope", "not found")
    (tmp_path / "file.txt").write_text("x")
    _raises(TakeError, lambda: open_take(tmp_path / "file.txt"), "file.txt", "is a file")
    empty = tmp_path / "empty"
    _write_images(empty, "camA", 0)
    _raises(TakeError, lambda: open_take(empty), "empty", "no calibration found", "calibration.toml")
    (empty / "calibration").mkdir()
    write_toml(_rig(), empty / "calibration" / "a.toml")
    write_toml(_rig(), empty / "calibration" / "b.toml")
    _raises(TakeError, lambda: open_take(empty), "several calibration files", "a.toml, b.toml")


def test_camera_without_footage_lists_what_was_found(image_take):
    import shutil

    shutil.rmtree(image_take / "images" / "camB")
    _write_avi(image_take, "camX", 1)
    msg = _raises(TakeError, lambda: open_take(image_take), "camB", "found videos: camX.avi",
                  "image folders: camA, camC")
    assert "camA," not in msg.split("camera(s)")[1].split("have")[0]


@pytest.mark.parametrize("size", [(W // 2, H // 2), (W + 8, H), (W - 16, H)])
def test_size_disagreeing_with_calibration(tmp_path, size):
    take = tmp_path / "wrong_size"
    take.mkdir()
    write_toml(_rig(), take / "calibration.toml")
    _write_images(take, "camA", 0)
    _write_images(take, "camB", 1)
    _write_avi(take, "camC", 2, size=size)
    _raises(TakeError, lambda: open_take(take), "camC.avi", f"{size[0]}x{size[1]}", f"{W}x{H}")


def test_corrupt_and_empty_videos(image_take):
    import shutil

    shutil.rmtree(image_take / "images" / "camC")
    (image_take / "videos").mkdir()
    (image_take / "videos" / "camC.mp4").write_bytes(np.random.default_rng(0).bytes(5000))
    _raises(TakeError, lambda: open_take(image_take), "camC.mp4", "cannot open")
    (image_take / "videos" / "camC.mp4").unlink()
    vw = cv2.VideoWriter(str(image_take / "videos" / "camC.avi"), cv2.VideoWriter_fourcc(*"MJPG"),
                         25.0, (W, H))
    vw.release()  # no frame written
    msg = _raises(TakeError, lambda: open_take(image_take), "camC.avi")
    assert "cannot open" in msg or "no decodable frame" in msg


def test_corrupt_image_is_reported_when_read(image_take):
    (image_take / "images" / "camB" / "000003.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(40))
    t = open_take(image_take)  # headers of the first images only
    assert t.frame(2)[1].shape == (H, W, 3)
    _raises(TakeError, lambda: t.frame(3), "000003.png", "cannot read frame 3")


def test_gaps_in_image_numbers(image_take):
    (image_take / "images" / "camA" / "000002.png").unlink()
    _raises(TakeError, lambda: open_take(image_take), "camA", "not consecutive", "2")


def test_malformed_calibration_propagates(image_take):
    (image_take / "calibration.toml").write_text('[camA]\nname = "camA"\nsize = [64, 48\n')
    _raises(CalibrationError, lambda: open_take(image_take), "calibration.toml", "not valid TOML")


def test_plate_of_wrong_size(image_take):
    (image_take / "background").mkdir()
    cv2.imwrite(str(image_take / "background" / "camA.png"), np.zeros((H, W, 3), np.uint8))
    cv2.imwrite(str(image_take / "background" / "camB.png"), np.zeros((H // 2, W, 3), np.uint8))
    _raises(TakeError, lambda: open_take(image_take), "camB.png", f"{W}x{H // 2}", "background plate")
    (image_take / "background" / "camB.png").unlink()
    t = open_take(image_take)
    assert list(t.plates) == ["camA"] and t.plate("camB") is None
    assert sum("no background plate" in w for w in t.warnings) == 2


def test_bad_take_toml(image_take):
    (image_take / "take.toml").write_text("fps = = 3\n")
    _raises(TakeError, lambda: open_take(image_take), "take.toml", "line 1")
    (image_take / "take.toml").write_text("fps = -3\n")
    _raises(TakeError, lambda: open_take(image_take), "take.toml", "fps must be a positive number")
    (image_take / "take.toml").unlink()
    t = open_take(image_take)
    assert t.fps == 30.0 and any("assuming 30 fps" in w for w in t.warnings)


# ---------------------------------------------------------------------- real footage
def test_real_pose2sim_demo_opens(pose2sim_dir):
    folder = pose2sim_dir / "Pose2Sim" / "Demo_SinglePerson"
    take = open_take(folder)
    assert take.camera_names == ["cam01", "cam02", "cam03", "cam04"]
    assert take.calibration_path.name == "Calib.qca.txt"
    # The files say: 60 fps, 100 frames each; cam01/cam02 decode at 1080x1920, cam03/cam04
    # at the calibrated 1088x1920.
    assert take.fps == pytest.approx(60.0) and take.frame_count == 100
    assert [c.size for c in take.rig] == [(1080, 1920), (1080, 1920), (1088, 1920), (1088, 1920)]
    assert len(take.warnings) == 2 and all("padding" in w for w in take.warnings)
    assert "cam01" in take.warnings[0] and "cam02" in take.warnings[1]
    imgs = take.frame(0)
    assert [m.shape for m in imgs] == [(1920, 1080, 3)] * 2 + [(1920, 1088, 3)] * 2
    assert all(m.dtype == np.uint8 and 40 < m.mean() < 220 for m in imgs)
    take.close()
    batch = open_take(pose2sim_dir / "Pose2Sim" / "Demo_Batch" / "Trial_2")
    assert batch.calibration_path.parent.name == "calibration" and batch.frame_count == 100
