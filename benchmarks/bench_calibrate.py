"""Rig calibration from board footage (``mocap calibrate``) on rendered synthetic footage.

A 5x7 ChArUco board (140 mm squares, DICT_4X4_50) waved through the 8-camera ring of the
sample take (``core.model.synthetic.ring_rig``: 3.6 m radius, heights 1.3 / 2.5 m, 56 degrees,
a little radial distortion), rendered by ``core.calibrate.board`` (homography + lens distortion in
one remap, blur 0.7 px, sensor noise sigma 2 grey levels), frame 0 the board on the floor
(the world frame).  The footage is written as PNG and read back by ``calibrate`` as a
user's would be.  Figures (648x484, 300 frames; ``_1080p``: 1920x1080, 100 frames):

* ``calib_reproj_rms_px``, ``calib_reproj_median_px``: corner reprojection after the
  bundle adjustment (inliers).
* ``calib_centre_error_mm``, ``calib_rotation_error_deg``: worst camera, after a rigid
  alignment of the calibrated rig onto the truth (the rig's own geometry);
  ``..._world_...``: worst camera in the world frame taken from the floor frame, as users
  get it (adds the error of that one board pose, seen at grazing angles).
* ``calib_focal_error_frac``: worst |fx / fx_true - 1|; ``calib_principal_error_px``.
* ``calib_centre_sd_mm``, ``calib_focal_sd_frac``: the worst camera's one-sigma
  uncertainty that the calibration itself reports (the adjustment's covariance at the
  measured corner noise; centres relative to the gauge camera): the errors should be of
  this size, and no unbiased method can do much better on the same corners.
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

``--quick``: 80 / 30 frames, no aniposelib, no tracking.  Reports under ``out/calibrate/``.

Measured (one run, load average 6.5 on the 2 shared cores): 648x484 centres 15.4 mm, rotations
0.75 deg, focal 0.30 %, reprojection RMS 0.31 px (its own one-sigma +-30 mm: cameras whose
corners cover 8-16 % of the image); aniposelib 55.9 mm (ratio 0.28); with 1 px noise 66.5 mm
(+-146 mm), aniposelib 71.0 mm.  1080p: 0.81 mm, 0.024 deg, 0.03 %, aniposelib 7.6 mm (0.11);
with 1 px noise 7.3 mm, aniposelib 17.3 mm.  Walk tracked with the recovered calibration:
MPJPE 5.99 vs 5.12 mm (delta 0.87 mm).  calib_seconds_8x300 29 s.  The 648x484 errors are of
the size of the adjustment's own standard deviations: that footage (small boards near the
image centres) does not hold the information for the issue's 5 mm / 0.1 deg targets.
aniposelib's rotations are better (0.17 / 0.014 deg) because it holds every principal point
at the image centre, exactly where the synthetic cameras have it (``--principal-prior``
does the same softly; off here).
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

from mocap.core.calibrate.board import Board, make_board_footage  # noqa: E402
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
def one(size, n_frames, tmp: Path, suffix: str, py, report=None) -> tuple[dict, Rig]:
    board = Board()
    rig = ring_rig(8, size=size)
    d = tmp / f"board_{size[0]}x{size[1]}"
    make_board_footage(d, board, rig, n_frames, seed=5)
    t0 = time.perf_counter()
    res = calibrate(d, board, d / "calibration.toml", floor_frame=0)
    seconds = time.perf_counter() - t0
    print(res.summary(), flush=True)
    if report is not None:
        from mocap.core.calibrate.calibrate_rig import open_footage
        from mocap.core.calibrate.report import write_report

        write_report(res, open_footage(d), res.detections, report)
    out = {f"calib_{k}{suffix}": v for k, v in figures_of(res, rig).items()}
    out[f"calib_seconds{suffix}"] = seconds
    if size == (648, 484) and n_frames == 300:
        out["calib_seconds_8x300"] = seconds
    det_noisy = with_noise(res.detections, 1.0)
    noisy = solve_calibration(det_noisy, board, floor_frame=0)
    for k, v in figures_of(noisy, rig).items():
        out[f"calib_{k}_noise1px{suffix}"] = v
    print(f"   with 1 px corner noise: worst centre {out[f'calib_centre_error_mm_noise1px{suffix}']:.1f} mm "
          f"(its own +-{out[f'calib_centre_sd_mm_noise1px{suffix}']:.1f} mm), focal "
          f"{100 * out[f'calib_focal_error_frac_noise1px{suffix}']:.2f} %", flush=True)
    for det, tag in ((res.detections, ""), (det_noisy, "_noise1px")) if py is not None else ():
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
        for size, frames, suffix in (((648, 484), 80 if quick else 300, ""),
                                     ((1920, 1080), 30 if quick else 100, "_1080p")):
            f, rigs[suffix] = one(size, frames, tmp, suffix, py, report=OUT / f"report{suffix or '_648'}")
            figures.update(f)
        if not quick and SCORER.is_file():
            figures.update(track_delta(rigs[""], tmp))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return figures


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv), indent=1))
