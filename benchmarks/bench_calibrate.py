"""Rig calibration from board footage (``mocap calibrate``) on rendered synthetic footage.

A 5x7 ChArUco board (140 mm squares, DICT_4X4_50) filmed by the 8-camera ring of the
sample take (``core.model.synthetic.ring_rig``: 3.6 m radius, heights 1.3 / 2.5 m, 56 degrees,
a little radial distortion, principal points at the image centres), rendered by
``core.calibrate.board`` (homography + lens distortion in one remap, blur 0.7 px, sensor
noise sigma 2 grey levels).  The footage is written as PNG and read back by ``calibrate``
as a user's would be.  Two board paths:

* the **capture protocol** the README and ``mocap calibrate --help`` ask for
  (``protocol_board_poses``): frames 0-2 the board on the floor at three places a metre or
  more apart (the world frame: the plane through them, the origin at frame 0's corner
  0); a near pass for every camera in turn (half
  the take, 9+ views each: the board facing it, its long side spanning 40-60 % of the image
  height -- 2.0-3.1 m away at 648x484 --, its centre swept row by row over 15-85 % of the
  image, tilted 20-45 degrees about both axes, rolled +-30 degrees, at 0.25-2.3 m height);
  then the volume pass (the waved board below).  Its detected corners cover 68-79 % of each
  image.  Figures without a path suffix.
* the board only **waved** through the middle of the volume (``waved_board_poses``: centre
  within about 1.3 m, heights 0.5-1.7 m, turning twice round): small boards near the image
  centres, 8-39 % coverage (three cameras warned about at 648x484); frame 0 on the floor,
  the world frame from it alone.  The harder ``_sparse`` figures.

Sizes: 648x484 with 300 frames, ``_1080p``: 1920x1080 with 160 frames (protocol, 20 near
views a camera) / 100 frames (sparse), ``_long``: the protocol at 648x484 with 1200 frames
(75 near views a camera; 40 s at 30 fps), without aniposelib and the principal-point prior
beside (time).  Figures:

* ``calib_reproj_rms_px``, ``calib_reproj_median_px``: corner reprojection after the
  bundle adjustment (inliers).
* ``calib_centre_error_mm``, ``calib_rotation_error_deg``: worst camera, after a rigid
  alignment of the calibrated rig onto the truth (the rig's own geometry);
  ``..._world_...``: worst camera in the world frame taken from the floor frames, as users
  get it (adds the error of the floor plane); ``calib_one_floor_frame_..._world_...``: the
  same footage with the world frame from frame 0 alone (one board seen at grazing angles).
* ``calib_focal_error_frac``: worst |fx / fx_true - 1|; ``calib_principal_error_px``.
* ``calib_centre_sd_rig_mm``, ``calib_focal_sd_frac``: the worst camera's one-sigma
  uncertainty that the calibration itself reports (the adjustment's covariance at the
  measured corner noise; centres of the rig as a whole, its rigid motion projected out as
  in the aligned score, RMS over the axes): the errors should be of this size (the worst
  of 8 cameras typically about 1.4 times it), and no unbiased method can do much better on
  the same corners; ``calib_centre_sd_mm``: relative to the gauge camera (not comparable
  with the aligned errors).
* ``calib_coverage_min``: the smallest fraction of a camera's image covered by corners,
  ``calib_coverage_warnings``: cameras the calibration warns about.
* ``calib_seconds_8x300``: the whole ``calibrate`` call at 648x484 (reading, detection,
  lenses, bundle adjustment, writing; no report), 8 cameras x 300 frames;
  ``calib_load_average``: the machine's 1-minute load average when the benchmark started.
* ``..._noise1px``: the same detections with Gaussian noise of 1 px on each corner
  coordinate added (the issue's noise level; rendering alone gives about 0.1 px median with
  a tail at oblique and small views).
* ``calib_centre_error_vs_aniposelib`` (``_1080p``, ``_noise1px``): our worst centre error /
  aniposelib's on the same detected corners (``aniposelib==0.8.0`` with its defaults, in its own venv
  ``build/venv-anipose``, made on first use: it brings opencv-contrib-python, which would
  replace the project's opencv-python-headless; worker ``calib_aniposelib_worker.py``);
  ``calib_aniposelib_centre_error_mm`` etc. are its own figures.  Skipped, with the
  reason printed, where that venv cannot be installed.
* ``calib_track_mpjpe_delta_mm``: a 30-frame synthetic walk (the sample take's rig)
  tracked with the true model twice, once with the true calibration and once with the one
  recovered here at 648x484 (floor-frame world): |MPJPE difference|;
  ``calib_track_joint_shift_mm``: mean distance between the two runs' joints.

* ``calib_pp_prior_*``: the same detections calibrated with ``--principal-prior 0.01``
  (the principal points held near the image centres, one standard deviation 1 % of the
  image diagonal) beside the default (free).

``--quick``: fewer frames, no aniposelib, no tracking.  Reports under ``out/calibrate/``.

Measured (one run, load average 5.7 on the 2 shared cores, other jobs running; worst camera;
aniposelib on the same corners in brackets; the 1080p protocol rows re-run after the lens
start-value fix, the others from the run before it: six noise draws of 648 protocol + 1 px
gave the same figures with and without it, the sparse and long rows were not re-run):

=================  ==========  ==========  =========  ======  =========  ======================
footage            centre mm   rot. deg    focal %    RMS px  +-rig mm   aniposelib mm / deg / %
=================  ==========  ==========  =========  ======  =========  ======================
648 protocol       1.39        0.059       0.06       0.24    1.40       6.0 / 0.047 / 0.28
  + 1 px noise     11.4        0.359       0.70       1.37    7.96       21.6 / 0.319 / 0.57
648 sparse         9.2         0.269       0.20       0.24    16.8       138.1 / 0.356 / 3.57
  + 1 px noise     87.8        1.422       2.78       1.36    97.1       300.5 / 1.096 / 8.41
1080p protocol     0.31        0.009       0.01       0.17    0.33       3.3 / 0.008 / 0.08
  + 1 px noise     4.5         0.074       0.18       1.39    2.70       7.6 / 0.024 / 0.15
1080p sparse       1.07        0.028       0.03       0.18    1.11       2.4 / 0.011 / 0.06
  + 1 px noise     7.8         0.358       0.25       1.40    8.48       14.4 / 0.057 / 0.27
648 long (1200)    1.39        0.010       0.03       0.24    0.69       --
  + 1 px noise     2.8         0.127       0.09       1.38    3.90       --
=================  ==========  ==========  =========  ======  =========  ======================

One noise draw scatters: the same footage with six draws of 1 px noise (repeats outside
the benchmark) gave 648 protocol worst centre 12.8 mm (9.4-17.3),
rotation 0.27 deg (0.16-0.37), focal 0.46 % (0.37-0.70); 1080p protocol (five draws) 4.6 mm
(3.3-5.5), 0.093 deg (0.074-0.149), 0.16 % (0.10-0.21).  What the footage holds, by the
adjustment's own standard deviation of the worst camera's centre (``+-rig``, the rig's
rigid motion projected out; the worst of 8 cameras' errors is typically about 1.4 times
it): 648 protocol + 1 px +-8.0 mm, so about 11 mm worst-camera errors are what 300 frames
hold; the figure falls as the square root of the board poses: 1200 frames (``_long``)
+-3.9 mm (about 5.5 mm expected for the worst camera; 2.8 mm in its one draw), and a worst
camera within 5 mm on average takes about 1500 (50 s at 30 fps).  The centre errors are the focal lengths' (+-0.30 % at 300
frames: a camera's focal length and its distance to the board trade off, 0.1 % of focal
length is 3.6 mm of distance on this ring); with the principal points and distortion held
at the truth the focal length is still +-0.23 %, and only with the whole lens at the truth
do the centres fall to 4 mm.  The views the detector misses are the small far boards
(squares under about 13 px at 648x484, 4x4 markers of 7-10 px that OpenCV cannot decode:
relaxed detector parameters or a 2x upscale find 12 of 141): on projected corners they
would take the 300-frame figure from 9.1 to 5.6 mm (+-0.21 -> 0.14 % focal), because they
are the far end of the depth range that separates focal length from distance.  The rotations
missed are the principal points' (3.5 px at 648 + 1 px, 1 px = 0.094 deg at f = 609 px).
With 1 px of corner noise the reprojection RMS cannot fall below the noise (sqrt(2) px per
corner), so the 0.5 px target applies to the rendered corners only.  World frame (the floor
plane through the three floor frames, ``calib_one_floor_frame_*`` from frame 0 alone):
648 protocol 10.5 mm (14.2), 1080p 0.4 mm (1.1); with 1 px noise 648 102 mm (96: the floor boards
are found by one or two cameras each at 648x484, 6-16 corners, at grazing angles; six draws
108 mm against 103 from one frame), 1080p 4.6 mm (5.7), five draws 5.5 mm against 7.6 (0.094
against 0.134 deg).  Walk tracked with the recovered calibration (648, floor-plane world):
MPJPE 5.25 vs 5.12 mm (delta 0.13 mm; before, one floor frame: 1.41 mm).
``calib_seconds_8x300`` 16.4 s (protocol), 44.3 s (sparse); 1080p 93 s; ``_long`` 302 s (8 x 1200 frames,
other jobs running).  Before this session's changes (same machine, load 5.9, the footage
with one floor frame): 648 protocol 1.55 mm / 0.050 deg / 0.10 %, + 1 px 13.0 mm / 0.391 deg /
0.40 % (aniposelib 25.0 / 0.211 / 1.30), 1080p protocol + 1 px 3.64 mm / 0.077 deg / 0.18 %
(6.2 / 0.022 / 0.17), world 14.9 / 89.1 mm (648, + 1 px), 27.0 s for 8 x 300.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mocap.core.calibrate.board import (Board, make_board_footage, protocol_board_poses,  # noqa: E402
                                        waved_board_poses)
from mocap.core.calibrate.calibrate_rig import calibrate, solve_calibration  # noqa: E402
from mocap.core.io.camera import Camera, Rig  # noqa: E402
from mocap.core.model.synthetic import ring_rig  # noqa: E402

OUT = ROOT / "out" / "calibrate"
VENV = ROOT / "build" / "venv-anipose"
REQUIREMENT = "aniposelib==0.8.0"
STAMP = VENV / ".mocap-anipose-installed"
WORKER = ROOT / "benchmarks" / "calib_aniposelib_worker.py"
SCORER = ROOT.parent / "shared" / "tools" / "score_joints.py"


def _angle(Ra, Rb) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def score(rig: Rig, truth: Rig) -> dict:
    """Errors of a calibrated rig against the true one (worst camera)."""
    P, Q = rig.centers, truth.centers
    Pm, Qm = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((P - Pm).T @ (Q - Qm))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    Ra = (U @ D @ Vt).T  # rotation taking the calibrated rig onto the truth
    Pa = (P - Pm) @ Ra.T + Qm
    return {
        "centre_error_mm": float(1000 * np.linalg.norm(Pa - Q, axis=1).max()),
        "centre_error_world_mm": float(1000 * np.linalg.norm(P - Q, axis=1).max()),
        "rotation_error_deg": max(_angle(c.R @ Ra.T, g.R) for c, g in zip(rig, truth)),
        "rotation_error_world_deg": max(_angle(c.R, g.R) for c, g in zip(rig, truth)),
        "focal_error_frac": max(abs(c.K[0, 0] / g.K[0, 0] - 1) for c, g in zip(rig, truth)),
        "principal_error_px": max(float(np.linalg.norm(c.K[:2, 2] - g.K[:2, 2])) for c, g in zip(rig, truth)),
    }


def figures_of(res, truth) -> dict:
    out = score(res.rig, truth)
    cams = res.per_camera.values()
    out.update({"reproj_rms_px": res.rms_px, "reproj_median_px": res.median_px,
                "centre_sd_mm": max(s["centre_sd_mm"] for s in cams),
                "centre_sd_rig_mm": max(s["centre_sd_rig_mm"] for s in cams),
                "focal_sd_frac": max(s["focal_sd_frac"] for s in cams),
                "coverage_min": min(s["coverage"] for s in cams),
                "coverage_warnings": len(res.warnings)})
    return out


def with_noise(det, sigma_px: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    return dataclasses.replace(det, uv=det.uv + rng.normal(0.0, sigma_px, det.uv.shape))


# ---------------------------------------------------------------------- aniposelib
def ensure_venv() -> tuple[Path | None, str]:
    """aniposelib's venv python (installed now if it has no stamp), or (None, reason)."""
    py = VENV / "bin" / "python"
    if STAMP.is_file() and STAMP.read_text().strip() == REQUIREMENT and py.exists():
        return py, ""
    OUT.mkdir(parents=True, exist_ok=True)
    log = OUT / "anipose_venv_install.log"
    print(f"   making {VENV.relative_to(ROOT)} ({REQUIREMENT}; log {log.relative_to(ROOT)}) ...", flush=True)
    shutil.rmtree(VENV, ignore_errors=True)
    with open(log, "w") as f:
        for cmd in ([sys.executable, "-m", "venv", str(VENV)],
                    [str(py), "-m", "pip", "install", "--disable-pip-version-check", REQUIREMENT],
                    [str(py), "-c", "import aniposelib.cameras, cv2.aruco; print(cv2.__version__)"]):
            f.write("$ " + " ".join(cmd) + "\n")
            f.flush()
            if subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT).returncode != 0:
                return None, f"cannot install {REQUIREMENT} in {VENV.relative_to(ROOT)} (see {log})"
    STAMP.write_text(REQUIREMENT + "\n")
    return py, ""


def aniposelib_rig(py: Path, det, board: Board, tmp: Path) -> tuple[Rig, float]:
    """aniposelib's calibration of the same detections (its own world frame: camera 1)."""
    import cv2

    rows = [[{"frame": f, "ids": ids.tolist(), "uv": uv.tolist()} for f, (ids, uv) in det.views(k).items()]
            for k in range(len(det.names))]
    spec = {"names": list(det.names), "sizes": [list(s) for s in det.sizes], "rows": rows,
            "board": {"squares_x": board.squares_x, "squares_y": board.squares_y, "square_m": board.square_m,
                      "marker_m": board.marker_m, "marker_bits": int(board.dictionary.split("_")[1][0]),
                      "dict_size": int(board.dictionary.split("_")[2])}}
    src, dst = tmp / "anipose_in.json", tmp / "anipose_out.json"
    src.write_text(json.dumps(spec))
    r = subprocess.run([str(py), str(WORKER), str(src), str(dst)], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"aniposelib worker failed: {r.stderr.strip().splitlines()[-1:]}")
    got = json.loads(dst.read_text())
    cams = []
    for c, size in zip(got["cameras"], det.sizes):
        R = cv2.Rodrigues(np.array(c["rvec"], float))[0]
        dist = np.array(c["dist"], float)
        cams.append(Camera(name=c["name"], size=tuple(size), K=np.array(c["matrix"], float),
                           dist=dist[:5] if np.any(dist[4:]) else dist[:4], R=R, t=np.array(c["tvec"], float)))
    return Rig(tuple(cams)), float(got["seconds"])


# ---------------------------------------------------------------------- tracking
def track_delta(calibrated: Rig, tmp: Path, frames: int = 30) -> dict:
    """A synthetic walk tracked with the true and with the recovered calibration."""
    from mocap.core.model.body_model import BodyModel, Pose
    from mocap.core.io.calibration import write_toml
    from mocap.core.run.config import load_config
    from mocap.core.io.joints import write_joints_csv
    from mocap.core.vision.prepare import prepare_take
    from mocap.core.model.synthetic import TakeSpec, make_take
    from mocap.core.tracking.tracker import TrackingConfig, track

    take = tmp / "walk"
    make_take(take, TakeSpec(frames=frames, motion="walk"))
    model = BodyModel.load_json(take / "ground_truth" / "model.json")
    first = Pose.from_dict(json.loads((take / "ground_truth" / "poses.json").read_text())["poses"][0])
    truth_toml = take / "calibration.toml"
    kept = tmp / "true_calibration.toml"
    shutil.copy(truth_toml, kept)
    config = load_config()
    scores, joints = {}, {}
    for name in ("true", "recovered"):
        if name == "recovered":
            write_toml(calibrated, truth_toml)
        else:
            shutil.copy(kept, truth_toml)
        prep = prepare_take(take, config)
        try:
            res = track(prep, model, TrackingConfig(), initial_pose=first)
        finally:
            prep.take.close()
        csv = tmp / f"joints_{name}.csv"
        write_joints_csv(csv, res.frames, res.joints)
        js = csv.with_suffix(".json")
        subprocess.run([sys.executable, str(SCORER), str(csv), str(take), "--json", str(js)], check=True,
                       capture_output=True)
        scores[name] = json.loads(js.read_text())["mpjpe_mm"]
        joints[name] = np.asarray(res.joints)
    shutil.copy(kept, truth_toml)
    print(f"   tracked walk ({frames} frames): MPJPE {scores['true']:.1f} mm with the true calibration, "
          f"{scores['recovered']:.1f} mm with the recovered one", flush=True)
    return {"calib_track_mpjpe_true_mm": scores["true"], "calib_track_mpjpe_recovered_mm": scores["recovered"],
            "calib_track_mpjpe_delta_mm": abs(scores["recovered"] - scores["true"]),
            "calib_track_joint_shift_mm": float(1000 * np.linalg.norm(joints["recovered"] - joints["true"],
                                                                         axis=2).mean())}


# ---------------------------------------------------------------------- the benchmark
# (suffix, image size, frames, board path): the capture protocol the README asks for, and the
# board only waved through the middle of the volume (the harder "_sparse" figures)
FOOTAGES = (("", (648, 484), 300, "protocol"), ("_sparse", (648, 484), 300, "waved"),
            ("_1080p", (1920, 1080), 160, "protocol"), ("_1080p_sparse", (1920, 1080), 100, "waved"),
            ("_long", (648, 484), 1200, "protocol"))
QUICK_FRAMES = {"": 100, "_sparse": 80, "_1080p": 80, "_1080p_sparse": 30, "_long": 200}
N_FLOOR = 3  # the protocol's floor frames (0, 1, 2: the board laid at three places); the waved board's: 1
PRINCIPAL_SD = 0.01  # the --principal-prior measured beside the default (free principal points)


def footage_poses(board: Board, rig: Rig, n_frames: int, path: str):
    if path == "protocol":
        return protocol_board_poses(board, rig, n_frames, seed=5)
    return waved_board_poses(board, n_frames, seed=5)


def one(size, n_frames, path, tmp: Path, suffix: str, py, report=None) -> tuple[dict, Rig]:
    board = Board()
    rig = ring_rig(8, size=size)
    d = tmp / f"board{suffix or '_648'}"
    make_board_footage(d, board, rig, n_frames, seed=5, poses=footage_poses(board, rig, n_frames, path))
    floors = list(range(N_FLOOR)) if path == "protocol" else [0]
    t0 = time.perf_counter()
    res = calibrate(d, board, d / "calibration.toml", floor_frame=floors)
    seconds = time.perf_counter() - t0
    print(f"-- {size[0]}x{size[1]}, {n_frames} frames, board path '{path}'", flush=True)
    print(res.summary(), flush=True)
    if report is not None:
        from mocap.core.calibrate.calibrate_rig import open_footage
        from mocap.core.calibrate.report import write_report

        write_report(res, open_footage(d), res.detections, report)
    out = {f"calib_{k}{suffix}": v for k, v in figures_of(res, rig).items()}
    out[f"calib_seconds{suffix}"] = seconds
    if size == (648, 484) and n_frames == 300:
        out[f"calib_seconds_8x300{suffix}"] = seconds
    det_noisy = with_noise(res.detections, 1.0)
    noisy = solve_calibration(det_noisy, board, floor_frame=floors)
    for k, v in figures_of(noisy, rig).items():
        out[f"calib_{k}_noise1px{suffix}"] = v
    if len(floors) > 1:  # the world frame from the first floor frame alone, beside
        for det, tag in ((res.detections, ""), (det_noisy, "_noise1px")):
            one_floor = score(solve_calibration(det, board, floor_frame=0).rig, rig)
            for k in ("centre_error_world_mm", "rotation_error_world_deg"):
                out[f"calib_one_floor_frame_{k}{tag}{suffix}"] = one_floor[k]
    print(f"   with 1 px corner noise: worst centre {out[f'calib_centre_error_mm_noise1px{suffix}']:.1f} mm "
          f"(its own +-{out[f'calib_centre_sd_rig_mm_noise1px{suffix}']:.1f} mm), rotation "
          f"{out[f'calib_rotation_error_deg_noise1px{suffix}']:.3f} deg, focal "
          f"{100 * out[f'calib_focal_error_frac_noise1px{suffix}']:.2f} %", flush=True)
    extras = suffix != "_long"  # the long take: no principal-point prior or aniposelib beside (time)
    for det, tag in ((res.detections, ""), (det_noisy, "_noise1px")) if extras else ():  # the pp prior beside
        pp = score(solve_calibration(det, board, floor_frame=floors, principal_sd=PRINCIPAL_SD).rig, rig)
        for k in ("centre_error_mm", "rotation_error_deg", "focal_error_frac", "principal_error_px"):
            out[f"calib_pp_prior_{k}{tag}{suffix}"] = pp[k]
        print(f"   --principal-prior {PRINCIPAL_SD}{' + 1 px noise' if tag else ''}: worst centre "
              f"{pp['centre_error_mm']:.1f} mm, rotation {pp['rotation_error_deg']:.3f} deg, principal point "
              f"{pp['principal_error_px']:.2f} px", flush=True)
    for det, tag in ((res.detections, ""), (det_noisy, "_noise1px")) if py is not None and extras else ():
        try:
            arig, secs = aniposelib_rig(py, det, board, tmp)
        except (RuntimeError, OSError, ValueError, KeyError) as exc:
            print(f"   aniposelib: {exc}", flush=True)
            continue
        theirs = score(arig, rig)
        for k, v in theirs.items():
            if "world" not in k:
                out[f"calib_aniposelib_{k}{tag}{suffix}"] = v
        out[f"calib_aniposelib_seconds{tag}{suffix}"] = secs
        out[f"calib_centre_error_vs_aniposelib{tag}{suffix}"] = (out[f"calib_centre_error_mm{tag}{suffix}"]
                                                                  / theirs["centre_error_mm"])
        print(f"   aniposelib on the same corners{' + 1 px noise' if tag else ''}: worst centre "
              f"{theirs['centre_error_mm']:.1f} mm, rotation {theirs['rotation_error_deg']:.3f} deg, focal "
              f"{100 * theirs['focal_error_frac']:.2f} % ({secs:.0f} s)", flush=True)
    shutil.rmtree(d / "images", ignore_errors=True)
    return out, res.rig


def run(quick: bool = False) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="bench-calibrate-"))
    figures: dict = {"calib_load_average": os.getloadavg()[0]}  # the timings depend on it (shared CPUs)
    py = None
    if not quick:
        py, why = ensure_venv()
        if py is None:
            print(f"   calib_centre_error_vs_aniposelib: skipped ({why})", flush=True)
    try:
        rigs = {}
        for suffix, size, frames, path in FOOTAGES:
            f, rigs[suffix] = one(size, QUICK_FRAMES[suffix] if quick else frames, path, tmp, suffix, py,
                                  report=OUT / f"report{suffix or '_648'}")
            figures.update(f)
        if not quick and SCORER.is_file():
            for suffix in ("", "_sparse"):
                (tmp / f"track{suffix}").mkdir()
                figures.update({f"{k}{suffix}": v for k, v in track_delta(rigs[suffix], tmp / f"track{suffix}").items()})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return figures


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv), indent=1))
