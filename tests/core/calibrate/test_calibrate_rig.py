"""mocap calibrate: board files, printable boards, detection, bundle adjustment, errors.

The footage is rendered on the fly (core.calibrate.board): a ChArUco board waved through a known
4-camera ring, 648x484, small enough to run in a few seconds.
"""
from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from mocap.cli import main
from mocap.core.calibrate import calibrate_rig
from mocap.core.calibrate.board import (Board, BoardRenderer, board_image, floor_board_poses, make_board_footage,
                                        protocol_board_poses, read_board, save_board,
                                        waved_board_poses, write_board)
from mocap.core.calibrate.calibrate_rig import (CHARUCO_OFFSET_PX, Detections, _Detector, _link_cameras, _Problem,
                                                bundle_adjust, calibrate, open_footage, rodrigues_batch,
                                                solve_calibration)
from mocap.core.io.calibration import read_toml
from mocap.core.errors import CalibrateError
from mocap.core.model.synthetic import ring_rig

BOARD = Board()  # 5x7 squares of 140 mm, DICT_4X4_50
N_FRAMES = 48


def _angle(Ra, Rb):
    return np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))


def _aligned(P, Q):
    """Centres ``P`` (n, 3) moved rigidly (least squares) onto ``Q``: the rig's own shape."""
    U, _, Vt = np.linalg.svd((P - P.mean(0)).T @ (Q - Q.mean(0)))
    Ra = (U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt).T
    return (P - P.mean(0)) @ Ra.T + Q.mean(0)


@pytest.fixture(scope="module")
def footage(tmp_path_factory):
    d = tmp_path_factory.mktemp("board_take")
    return make_board_footage(d, BOARD, ring_rig(6, seed=1), N_FRAMES, seed=2)


@pytest.fixture(scope="module")
def result(footage, tmp_path_factory):
    out = tmp_path_factory.mktemp("calib")
    return calibrate(footage["dir"], BOARD, out / "calibration.toml", report_dir=out / "report", floor_frame=0)


# ---------------------------------------------------------------------- board files
def test_board_toml_round_trip(tmp_path):
    b = Board(squares_x=6, squares_y=9, square_m=0.05, marker_m=0.037, dictionary="DICT_5X5_100")
    assert read_board(write_board(b, tmp_path / "b.toml")) == b
    c = Board(type="checkerboard", squares_x=8, squares_y=6, square_m=0.03, marker_m=0.0)
    assert read_board(write_board(c, tmp_path / "c.toml")) == c


@pytest.mark.parametrize("text, words", [
    ('type = "charuco"\nsquares_x = 5\nsquares_y = 7\nsquare_m = 0.1\nmarker_m = 0.2\n', "marker_m"),
    ('squares_x = 5\nsquares_y = 7\nsquare_m = 0.1\nmarker_m = 0.07\ndictionary = "DICT_9X9"\n', "DICT_9X9"),
    ('squares_x = 5\nsquares_y = 7\nsquare_m = 0.1\nmarker_m = 0.07\ncolour = 1\n', "unknown key"),
    ('squares_x = 5\nsquare_m = 0.1\nmarker_m = 0.07\n', "missing key"),
    ('squares_x = 12\nsquares_y = 12\nsquare_m = 0.1\nmarker_m = 0.07\n', "needs 72 markers"),
])
def test_bad_board_files_name_the_file_and_key(tmp_path, text, words):
    p = tmp_path / "board.toml"
    p.write_text(text)
    with pytest.raises(CalibrateError) as exc:
        read_board(p)
    assert str(p) in str(exc.value) and words in str(exc.value)


def test_printable_board_has_its_dpi_and_square_size(tmp_path):
    from PIL import Image

    res = save_board(Board(square_m=0.04, marker_m=0.03), tmp_path / "board.png", dpi=150)
    img = Image.open(res["png"])
    assert img.info["dpi"][0] == pytest.approx(150, abs=0.05)  # PNG keeps whole pixels per metre
    assert res["pdf"].is_file() and res["pdf"].read_bytes()[:4] == b"%PDF"
    assert abs(res["square_mm_printed"] - 40.0) < 25.4 / 150  # within one pixel
    assert img.size == res["pixels"]


def test_charuco_corners_are_shifted_to_the_pixel_centre_convention():
    """OpenCV 4.11's ChArUco corners lie +0.5 px off on a board image whose square edges
    fall exactly on pixel boundaries; ours, refined, lie on the truth."""
    img, margin = board_image(BOARD, 40)
    cc, ci, _, _ = cv2.aruco.CharucoDetector(BOARD.cv_board()).detectBoard(img)
    expected = margin + BOARD.object_points[ci.ravel(), :2] * 40 / BOARD.square_m - 0.5
    assert np.abs(cc.reshape(-1, 2) - CHARUCO_OFFSET_PX - expected).max() < 0.05
    ids, uv, _, _ = _Detector(BOARD, 6)(img)
    assert np.array_equal(ids, ci.ravel())
    assert np.abs(uv - expected).max() < 0.01


def test_charuco_corners_are_unbiased_on_rendered_views():
    """Against the rendered ground truth (648x484, squares of 12-35 px, blur 0.7 px, noise
    2 grey levels, as in the benchmark): OpenCV's corners less 0.5 px lie 0.1 px up and left
    of the truth (0.1-0.2 px on squares under 24 px); refined, under 0.025 px either way,
    with a smaller median error."""
    rig = ring_rig(8)
    Rs, ts = waved_board_poses(BOARD, 40, seed=5, floor_first=False)
    cv_det, ours = cv2.aruco.CharucoDetector(BOARD.cv_board()), _Detector(BOARD, 6)
    raw_err, err = [], []
    for k in (0, 2, 5, 7):
        ren, rng = BoardRenderer(BOARD, rig[k], seed=k), np.random.default_rng(k)
        for f in range(40):
            img = ren.render(Rs[f], ts[f], rng)
            ids, uv, _, _ = ours(img)
            if ids is None:
                continue
            truth = rig[k].project(BOARD.object_points[ids] @ Rs[f].T + ts[f])
            cc, ci, _, _ = cv_det.detectBoard(img)
            assert np.array_equal(ci.ravel(), ids)
            raw_err.append(cc.reshape(-1, 2) - CHARUCO_OFFSET_PX - truth)
            err.append(uv - truth)
    raw_err, err = np.concatenate(raw_err), np.concatenate(err)
    assert len(err) > 400
    good = np.linalg.norm(err, axis=1) < 1.0  # (a few corners at grazing views are off; the adjustment drops them)
    assert good.mean() > 0.95
    assert np.all(raw_err[good].mean(0) < -0.05)  # what OpenCV alone gives (-0.10 px here)
    assert np.all(np.abs(err[good].mean(0)) < 0.025)  # (-0.007 px here)
    assert np.median(np.linalg.norm(err, axis=1)) < 0.85 * np.median(np.linalg.norm(raw_err, axis=1))  # 0.074 / 0.098


# ---------------------------------------------------------------------- the solver
def test_rodrigues_batch_matches_opencv():
    r = np.random.default_rng(0).normal(size=(20, 3)) * 1.5
    r[0] = 0
    want = np.array([cv2.Rodrigues(v)[0] for v in r])
    assert np.abs(rodrigues_batch(r) - want).max() < 1e-12


def test_bundle_adjustment_recovers_a_rig_from_noisy_corners():
    """Exact projections + 0.3 px noise, a perturbed start: poses back to the truth."""
    rng = np.random.default_rng(1)
    rig = ring_rig(4, seed=3, distortion=False)
    Rs, ts = waved_board_poses(BOARD, 40, seed=4, floor_first=False)
    root = 0
    Rw, tw = rig[root].R, rig[root].t  # world = camera 0
    obj, uv, cam, fidx = [], [], [], []
    for k, c in enumerate(rig):
        for f in range(40):
            X = BOARD.object_points @ Rs[f].T + ts[f]
            z = c.depth(X)
            normal_to_cam = (c.R @ Rs[f][:, 2]) @ (c.R @ X.mean(0) + c.t)
            if normal_to_cam <= 0 or (z <= 0).any():
                continue
            p = c.project(X) + rng.normal(0, 0.3, (len(X), 2))
            obj.append(BOARD.object_points), uv.append(p)
            cam.append(np.full(len(X), k)), fidx.append(np.full(len(X), f))
    obj, uv, cam, fidx = (np.concatenate(a) for a in (obj, uv, cam, fidx))
    intr = np.array([[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2], 0, 0, 0, 0] for c in rig])
    cams_true = np.array([np.r_[cv2.Rodrigues(c.R @ Rw.T)[0].ravel(), c.t - c.R @ Rw.T @ tw] for c in rig])
    fr_true = np.array([np.r_[cv2.Rodrigues(Rw @ R)[0].ravel(), Rw @ t + tw] for R, t in zip(Rs, ts)])
    prob = _Problem(obj, uv, cam, fidx, 4, 40, root, 4, False)
    cams0 = cams_true + rng.normal(0, 1, (4, 6)) * [0.02, 0.02, 0.02, 0.05, 0.05, 0.05]
    cams0[root] = 0
    cams, _, frames, res = bundle_adjust(prob, cams0, intr, fr_true + rng.normal(0, 0.01, fr_true.shape))
    assert np.sqrt(np.mean(np.sum(res ** 2, axis=1))) < 0.45
    assert np.abs(cams[:, 3:] - cams_true[:, 3:]).max() < 0.005  # metres


def _projected_detections(rig, n_frames, noise_px, seed, keep=None, poses=None):
    """Detections of the board's corners projected exactly into ``rig`` plus Gaussian noise;
    ``keep(k, uv)`` may drop views (camera index, (n, 2) pixels); ``poses`` (R, t) replaces
    the waved board."""
    rng = np.random.default_rng(seed)
    Rs, ts = poses if poses is not None else waved_board_poses(BOARD, n_frames, seed=seed)
    cam, fr, co, uv = [], [], [], []
    for k, c in enumerate(rig):
        w, h = c.size
        for f in range(n_frames):
            X = BOARD.object_points @ Rs[f].T + ts[f]
            if (c.R @ Rs[f][:, 2]) @ (c.R @ X.mean(0) + c.t) <= 0 or (c.depth(X) <= 0).any():
                continue
            p = c.project(X)
            ok = (p[:, 0] >= 0) & (p[:, 0] < w) & (p[:, 1] >= 0) & (p[:, 1] < h)
            if ok.sum() < 6 or (keep is not None and not keep(k, p[ok])):
                continue
            ids = np.nonzero(ok)[0]
            cam.append(np.full(len(ids), k)), fr.append(np.full(len(ids), f)), co.append(ids)
            uv.append(p[ok] + rng.normal(0, noise_px, (len(ids), 2)))
    return Detections(list(rig.names), [c.size for c in rig], n_frames, np.concatenate(cam), np.concatenate(fr),
                      np.concatenate(co), np.concatenate(uv))


def test_bundle_adjustment_with_lenses_converges_to_one_minimum():
    """Refining the lenses with the poses: started from intrinsics 3 % / 8 px off it lands
    on the same solution as started from the truth (scipy's TRF stopped short of it), and
    that solution is within a few of its own standard deviations of the truth."""
    rig = ring_rig(4, seed=3)
    det = _projected_detections(rig, 40, 0.3, seed=7)
    good = solve_calibration(det, BOARD, world_from_camera="cam01", max_intrinsic_views=10)
    # the same problem from a worse start: perturb the corners' lenses through the start
    # values of the adjustment, by adjusting from a rig whose focal lengths are 3 % off
    obj, uv, cam, fidx = [], [], [], []
    fpos = {int(f): i for i, f in enumerate(np.unique(det.frame))}
    for k in range(len(rig)):
        for f, (ids, p) in det.views(k).items():
            obj.append(BOARD.object_points[ids]), uv.append(p)
            cam.append(np.full(len(ids), k)), fidx.append(np.full(len(ids), fpos[f]))
    obj, uv, cam, fidx = (np.concatenate(a) for a in (obj, uv, cam, fidx))
    Rw, tw = rig[0].R, rig[0].t
    cams_true = np.array([np.r_[cv2.Rodrigues(c.R @ Rw.T)[0].ravel(), c.t - c.R @ Rw.T @ tw] for c in rig])
    Rs, ts = waved_board_poses(BOARD, 40, seed=7)
    fr_true = np.array([np.r_[cv2.Rodrigues(Rw @ Rs[f])[0].ravel(), Rw @ ts[f] + tw] for f in fpos])
    intr_true = np.array([np.r_[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2], c.dist[:4]] for c in rig])
    start = intr_true * [1.03, 1.03, 1, 1, 0, 0, 0, 0] + [0, 0, 8, -8, 0, 0, 0, 0]
    prob = _Problem(obj, uv, cam, fidx, 4, len(fpos), 0, 4, True, (0, 1, 2, 3, 4, 5))
    out = [bundle_adjust(prob, cams_true, x0, fr_true, f_scale=1.0, covariance=True, info=info)
           for x0, info in ((intr_true, {}), (start, {}))]
    (c_a, i_a, _, e_a), (c_b, i_b, _, e_b) = out
    assert np.abs(i_a - i_b).max() < 1e-3 and np.abs(c_a - c_b).max() < 1e-6
    assert np.sqrt(np.mean(np.sum(e_b ** 2, axis=1))) < 0.45
    assert np.abs(i_b[:, 0] / intr_true[:, 0] - 1).max() < 0.01
    for cam_res, c in zip(good.rig, rig):
        s = good.per_camera[c.name]
        assert s["focal_sd_frac"] > 0 and abs(cam_res.K[0, 0] / c.K[0, 0] - 1) < 5 * s["focal_sd_frac"]


def test_reported_uncertainty_matches_the_scatter():
    """The focal-length and rig-centre standard deviations the calibration reports are what
    repeated noisy calibrations of the same rig scatter by (within a factor of two); the
    centres' after a rigid alignment of the whole rig onto the truth, as the benchmark
    scores them (the gauge camera has its share: the alignment spreads the error over all)."""
    rig = ring_rig(4, seed=3)
    f_est, sds, c_err, c_sds = [], [], [], []
    for seed in range(8):
        res = solve_calibration(_projected_detections(rig, 30, 0.5, seed=100 + seed), BOARD,
                                world_from_camera="cam01", max_intrinsic_views=10)
        f_est.append([c.K[0, 0] / g.K[0, 0] - 1 for c, g in zip(res.rig, rig)])
        sds.append([res.per_camera[n]["focal_sd_frac"] for n in rig.names])
        c_err.append(np.linalg.norm(_aligned(res.rig.centers, rig.centers) - rig.centers, axis=1))
        c_sds.append([res.per_camera[n]["centre_sd_rig_mm"] / 1000 for n in rig.names])
    scatter = np.sqrt(np.mean(np.square(f_est), axis=0))   # around the truth
    ratio = scatter / np.mean(sds, axis=0)
    assert np.all((ratio > 0.33) & (ratio < 2.5)), ratio   # 8 draws: the RMS itself scatters by ~25 %
    ratio = np.sqrt(np.mean(np.square(c_err), axis=0)) / np.mean(c_sds, axis=0)
    assert np.all((ratio > 0.33) & (ratio < 2.5)), ratio
    assert np.all(np.array(c_sds) > 0)


def test_a_camera_whose_board_views_cover_little_of_its_image_is_warned_about(tmp_path):
    rig = ring_rig(4, seed=3)
    W, H = rig[1].size
    centre = np.array([W / 2, H / 2])

    def keep(k, uv):  # camera 2 only keeps views near its image centre
        return k != 1 or np.abs(uv - centre).max(axis=0).max() < 0.22 * W
    det = _projected_detections(rig, 60, 0.3, seed=11, keep=keep)
    res = solve_calibration(det, BOARD, max_intrinsic_views=10)
    cov = {n: res.per_camera[n]["coverage"] for n in rig.names}
    assert cov["cam02"] < 0.2 and all(cov[n] > 0.25 for n in rig.names if n != "cam02"), cov
    assert len(res.warnings) == 1 and "cam02" in res.warnings[0] and "distortion" in res.warnings[0]
    assert "warning: camera 'cam02'" in res.summary()
    assert res.per_camera["cam02"]["focal_sd_frac"] > max(res.per_camera[n]["focal_sd_frac"]
                                                          for n in ("cam01", "cam03", "cam04"))
    # the principal-point prior: a tight one holds every principal point at the image centre
    held = solve_calibration(det, BOARD, max_intrinsic_views=10, principal_sd=1e-5)
    for c in held.rig:
        assert np.abs(c.K[:2, 2] - [(W - 1) / 2, (H - 1) / 2]).max() < 0.05


def _hull_coverage(det, k):
    uv = det.uv[det.cam == k].astype(np.float32)
    return cv2.contourArea(cv2.convexHull(uv)) / np.prod(det.sizes[k])


def test_the_documented_protocol_covers_every_camera_and_calibrates_it():
    """The README's capture protocol (protocol_board_poses: a near pass for each camera, its
    image swept with the board, then the volume): every camera's corners cover over 60 % of
    its image, where the board only waved through the volume leaves cameras under the 25 %
    the calibration warns about; calibrated from its exact corners + 0.3 px noise, no
    warning, the rig within 5 mm and under half the waved board's error (projections only,
    no rendering)."""
    rig = ring_rig(8)
    poses = protocol_board_poses(BOARD, rig, 300, seed=5)
    Xc = np.einsum("fij,nj->fni", poses[0], BOARD.object_points)[3:, :, 2] + poses[1][3:, None, 2]  # 0-2: floor
    assert Xc.mean(1).min() > 0.2 and Xc.mean(1).max() < 2.35  # heights a person can hold it at
    proto = _projected_detections(rig, 300, 0.0, seed=5, poses=poses)
    waved = _projected_detections(rig, 300, 0.0, seed=5)
    cov_p = [_hull_coverage(proto, k) for k in range(8)]
    cov_w = [_hull_coverage(waved, k) for k in range(8)]
    assert min(cov_p) > 0.6 and min(cov_w) < 0.25, (cov_p, cov_w)
    rig4 = ring_rig(4, seed=3)
    errs = {}
    for name, p in (("protocol", protocol_board_poses(BOARD, rig4, 100, seed=7)), ("waved", None)):
        res = solve_calibration(_projected_detections(rig4, 100, 0.3, seed=7, poses=p), BOARD,
                                world_from_camera="cam01", max_intrinsic_views=10)
        errs[name] = np.linalg.norm(_aligned(res.rig.centers, rig4.centers) - rig4.centers, axis=1).max()
        if name == "protocol":
            assert not res.warnings
            assert max(abs(c.K[0, 0] / g.K[0, 0] - 1) for c, g in zip(res.rig, rig4)) < 0.003  # 0.13 %
    assert errs["protocol"] < 0.005 and errs["protocol"] < 0.5 * errs["waved"], errs  # 3.6 vs 12.9 mm


def test_the_protocols_floor_frames_lie_flat_a_metre_or_more_apart():
    Rs, ts = floor_board_poses(BOARD, 3)
    corners = np.einsum("fij,nj->fni", Rs, BOARD.object_points) + ts[:, None]
    assert np.abs(corners[..., 2]).max() < 1e-12 and np.allclose(Rs[:, :, 2], [0, 0, -1])  # printed side up
    assert np.allclose(corners[0, 0], 0) and np.allclose(Rs[0][:, 0], [1, 0, 0])  # frame 0 is the world frame
    centres = corners.mean(axis=1)
    assert min(np.linalg.norm(centres[a] - centres[b]) for a, b in ((0, 1), (0, 2), (1, 2))) > 1.0
    Rp, tp = protocol_board_poses(BOARD, ring_rig(8), 300, seed=5)
    assert np.allclose(Rp[:3], Rs) and np.allclose(tp[:3], ts)


def test_world_frame_from_several_floor_frames():
    """The floor plane fitted through the corners of the protocol's three floor frames holds
    the world's up axis far better than the one board's own tilt, seen at grazing angles:
    8-camera ring at 648x484, exact corners + 1 px noise (projections only), two noise
    draws: the worst camera centre in the world frame 28 mm from one floor frame, 13 mm from
    three (the rig's own error is most of that), the tilt of the world's Z 0.36 -> 0.10 deg."""
    rig = ring_rig(8)
    poses = protocol_board_poses(BOARD, rig, 300, seed=5)
    err = {1: [], 3: []}
    tilt = {1: [], 3: []}
    for seed in (0, 1):
        det = _projected_detections(rig, 300, 1.0, seed=seed, poses=poses)
        for n in (1, 3):
            res = solve_calibration(det, BOARD, floor_frame=list(range(n)))
            assert ("frames 0, 1, 2" in res.world) == (n == 3)
            err[n].append(np.linalg.norm(res.rig.centers - rig.centers, axis=1).max())
            # the world's up axis as the calibration has it, in the true world (cameras' view)
            R_tw = np.mean([g.R.T @ c.R for c, g in zip(res.rig, rig)], axis=0)  # ~ calibrated world -> true
            U, _, Vt = np.linalg.svd(R_tw)
            tilt[n].append(np.degrees(np.arccos(np.clip((U @ Vt)[2, 2], -1, 1))))
    one, three = np.mean(err[1]), np.mean(err[3])
    assert three < 0.5 * one, (err, tilt)
    assert np.mean(tilt[3]) < 0.5 * np.mean(tilt[1]), tilt


def test_the_robust_loss_keeps_the_precision_of_least_squares(monkeypatch):
    """On Gaussian corner noise (1 px) the robust loss, at its scale of 2 x the median
    residual (up to 3 px), reports the focal lengths within 8 % as precise as plain least
    squares does (measured 5 %; the scale's earlier cap of 1 px gave 21 % more: it weighed
    the good corners down)."""
    rig = ring_rig(4, seed=3)
    det = _projected_detections(rig, 60, 1.0, seed=21)
    robust = solve_calibration(det, BOARD, world_from_camera="cam01", max_intrinsic_views=10)
    monkeypatch.setattr(calibrate_rig, "LOSS_SCALE_RANGE_PX", (1e4, 1e4))  # soft_l1 ~ least squares
    plain = solve_calibration(det, BOARD, world_from_camera="cam01", max_intrinsic_views=10)
    ratio = [robust.per_camera[n]["focal_sd_frac"] / plain.per_camera[n]["focal_sd_frac"] for n in rig.names]
    assert max(ratio) < 1.08, ratio


def test_separate_camera_groups_are_named():
    pose = (np.eye(3), np.zeros(3), 0.1)
    poses = [{0: pose, 1: pose, 2: pose}, {0: pose, 1: pose, 2: pose}, {7: pose, 8: pose, 9: pose},
             {7: pose, 8: pose, 9: pose}]
    with pytest.raises(CalibrateError, match=r"\{a, b\} \| \{c, d\}"):
        _link_cameras(["a", "b", "c", "d"], poses, 3)


# ---------------------------------------------------------------------- end to end
def test_calibrate_recovers_the_rendered_rig(result, footage):
    truth = footage["rig"]
    assert result.rms_px < 0.6 and result.median_px < 0.3
    for cam, gt in zip(result.rig, truth):
        assert abs(cam.K[0, 0] / gt.K[0, 0] - 1) < 0.02, cam.name
        assert np.linalg.norm(cam.center - gt.center) < 0.15, cam.name  # world via one floor frame
        assert _angle(cam.R, gt.R) < 2.0, cam.name
    # the rig's shape, whatever the world frame: distances between camera centres
    d = np.linalg.norm(result.rig.centers[:, None] - result.rig.centers[None], axis=2)
    d0 = np.linalg.norm(truth.centers[:, None] - truth.centers[None], axis=2)
    assert np.abs(d - d0).max() < 0.05  # 48 frames only: the benchmark measures precision


def test_calibrate_writes_toml_and_report(result):
    back = read_toml(result.path)
    assert back.names == result.rig.names
    assert np.allclose(back[0].K, result.rig[0].K) and np.allclose(back[1].t, result.rig[1].t)
    rep = result.report_dir
    assert (rep / "summary.json").is_file() and (rep / "summary.txt").is_file()
    assert cv2.imread(str(rep / "rig.png")) is not None
    assert list((rep / "detections").glob("*.png"))
    import json

    s = json.loads((rep / "summary.json").read_text())
    assert set(s["cameras"]) == set(result.rig.names)
    assert all({"median_px", "p95_px", "rms_px"} <= set(v) for v in s["cameras"].values())


def test_world_from_camera(footage, tmp_path):
    res = calibrate(footage["dir"], BOARD, None, world_from_camera="cam03", refine_intrinsics=False)
    cam = res.rig["cam03"]
    assert np.allclose(cam.R, np.eye(3), atol=1e-9) and np.allclose(cam.t, 0, atol=1e-9)


# ---------------------------------------------------------------------- errors
def _copy(footage, tmp_path):
    d = tmp_path / "take"
    shutil.copytree(footage["dir"] / "images", d / "images")
    return d


def test_unsynchronised_footage(footage, tmp_path):
    d = _copy(footage, tmp_path)
    (d / "images" / "cam02" / f"{N_FRAMES - 1:06d}.png").unlink()
    with pytest.raises(CalibrateError, match=rf"not synchronised.*cam02: {N_FRAMES - 1}"):
        open_footage(d)


def test_camera_that_never_sees_the_board(tmp_path):
    f = make_board_footage(tmp_path / "t", BOARD, ring_rig(3, seed=1), 6, seed=2, drop_camera="cam02")
    with pytest.raises(CalibrateError, match=r"camera 'cam02' \(.*cam02\) never sees the board"):
        calibrate(f["dir"], BOARD, None)


def test_board_file_that_does_not_match_the_print(footage, tmp_path):
    d = _copy(footage, tmp_path)
    for p in sorted((d / "images").glob("*/*.png"))[N_FRAMES // 4 * 0 + 8:]:
        if int(p.stem) >= 8:
            p.unlink()  # keep 8 frames: quick
    wrong_dict = Board(dictionary="DICT_5X5_50")
    with pytest.raises(CalibrateError, match=r"no marker of DICT_5X5_50.*DICT_4X4_50"):
        calibrate(d, wrong_dict, None)
    small = Board(squares_x=3, squares_y=3, square_m=0.14, marker_m=0.105)  # ids 0..3
    with pytest.raises(CalibrateError, match="does not match the printed board"):
        calibrate(d, small, None)


def test_cli_calibrate_and_its_errors(footage, tmp_path, capsys):
    board = write_board(BOARD, tmp_path / "board.toml")
    out = tmp_path / "calibration.toml"
    rc = main(["calibrate", str(footage["dir"]), "--board", str(board), "--out", str(out), "--fixed-intrinsics",
               "--world-from-camera", "cam01", "--quiet"])
    assert rc == 0 and out.is_file() and (tmp_path / "calibration_report" / "rig.png").is_file()
    printed = capsys.readouterr().out
    assert "reprojection error median" in printed and "+-f %" in printed
    rc = main(["calibrate", str(footage["dir"]), "--board", str(board), "--out", str(out),
               "--world-from-camera", "cam01", "--quiet", "--min-coverage", "0.99"])
    printed = capsys.readouterr().out
    assert rc == 0 and printed.count("warning: camera") == len(footage["rig"]) and "poorly determined" in printed
    rc = main(["calibrate", str(footage["dir"]), "--board", str(tmp_path / "nope.toml"), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("mocap: error: ") and "nope.toml" in err and "\n" not in err
    rc = main(["calibrate", "--make-board", str(board), "--out", str(tmp_path / "b.png"), "--dpi", "72"])
    assert rc == 0 and (tmp_path / "b.png").is_file() and (tmp_path / "b.pdf").is_file()
