"""The learned peer on the realistic development takes: MediaPipe Pose + DLT (FreeMoCap's way).

Every camera of each shared motion take (``../shared/takes/{S1,S2}_{kick,wave}``) goes
through MediaPipe Pose (``mediapipe==0.10.21``, ``solutions.pose``, model complexity 1,
video mode) in its own venv, ``build/venv-peer`` (mediapipe brings opencv-contrib-python
and jax, which would replace the project's OpenCV), made on first use with the Python
that runs this benchmark (``sys.executable -m venv``, then ``pip install``; a stamp file
marks a finished install; ``peer_venv_install_s`` is reported when this run made it).
The worker ``benchmarks/peer_mediapipe_worker.py`` writes per-camera 2-D landmarks and
their visibility; here, in the project's venv, each joint is triangulated by a
confidence-weighted DLT: every camera whose landmark visibility is above 0.5 gives its
two DLT rows weighted by that visibility (in undistorted normalised coordinates, from
``core.io.calibration``), and a joint needs at least two such cameras (else it is missing,
which the scorer counts as a lost frame).

MediaPipe's 33 landmarks -> our 15 joints (MediaPipe's left = the subject's left = our
``l_``): shoulders, elbows, wrists, hips, knees, ankles directly (landmarks 11-16,
23-28); ``pelvis`` = midpoint of the triangulated hips; ``neck`` = midpoint of the
triangulated shoulders (MediaPipe has no neck: the ground truth's neck is the base of the
neck, C7/T1, which lies behind and a little above that midpoint, so part of the peer's
neck error is this definition); ``head`` = midpoint of the triangulated ears (landmarks
7, 8; the ground truth is the centre of the skull).  No smoothing, no left/right repair.
Measured on the shared takes, these definitions alone cost something: the ears' midpoint
lies about 40 mm below and 20 mm in front of the skull centre, MediaPipe's hips about
25 mm above the rig's hip joints (pelvis), its shoulders' midpoint within about 15 mm of
C7/T1 on the wave takes.

Figures (scored by ``../shared/tools/score_joints.py``):

* ``peer_mpjpe_mm_<take>``, ``peer_lost_fraction_<take>``, ``peer_elbow_deg_<take>``,
  ``peer_knee_deg_<take>``; ``peer_fps``: multi-camera frames per second of MediaPipe
  (8 images per frame, decoding excluded), median over takes;
* ``dev_vs_peer_ratio_max`` and ``dev_truthmodel_vs_peer_ratio_max``: the largest, over
  the takes, of our MPJPE (``dev_mpjpe_mm_<take>``: the acquired model;
  ``dev_truthmodel_mpjpe_mm_<take>``: the model with subject.json's lengths) / the peer's,
  when bench_dev_tracking's figures are in the runner's results file (``--out``, default
  ``out/bench/results.json``; it writes them there before this benchmark runs:
  ``python -m benchmarks.run dev_tracking peer``).
  Takes where our figure is NaN (no acquired model) are left out of the max and counted
  in ``dev_vs_peer_ratio_takes_missing``.

``--quick``: S1_kick, its first 30 frames (scored against those frames only).
Skipped (no figures) where ``../shared/takes`` is absent or the venv cannot be installed.
Outputs under ``out/peer/``.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.bench_dev_tracking import MOTION_TAKES, TAKES, quick_take, score  # noqa: E402

VENV = ROOT / "build" / "venv-peer"
REQUIREMENT = "mediapipe==0.10.21"
STAMP = VENV / ".mocap-peer-installed"
WORKER = ROOT / "benchmarks" / "peer_mediapipe_worker.py"
OUT = ROOT / "out" / "peer"
RESULTS = ROOT / "out" / "bench" / "results.json"
MIN_VISIBILITY = 0.5
QUICK_FRAMES = 30

#: our joint -> MediaPipe Pose landmark index (the subject's sides)
DIRECT = {"r_shoulder": 12, "r_elbow": 14, "r_wrist": 16, "l_shoulder": 11, "l_elbow": 13, "l_wrist": 15,
          "r_hip": 24, "r_knee": 26, "r_ankle": 28, "l_hip": 23, "l_knee": 25, "l_ankle": 27}
#: our joint -> the landmarks whose triangulated midpoint it is
MIDPOINTS = {"pelvis": (23, 24), "neck": (11, 12), "head": (7, 8)}


def venv_python() -> Path:
    return VENV / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def ensure_venv() -> tuple[Path | None, float | None]:
    """The peer venv's python (made and installed now if it has no stamp) and the install
    seconds when this call installed it; (None, None) with a message when it cannot."""
    py = venv_python()
    if STAMP.is_file() and STAMP.read_text().strip() == REQUIREMENT and py.exists():
        return py, None
    OUT.mkdir(parents=True, exist_ok=True)
    log = OUT / "venv_install.log"
    print(f"   making {VENV.relative_to(ROOT)} ({REQUIREMENT}; log {log.relative_to(ROOT)}) ...", flush=True)
    t0 = time.perf_counter()
    shutil.rmtree(VENV, ignore_errors=True)
    with open(log, "w") as f:
        steps = ([sys.executable, "-m", "venv", str(VENV)],
                 [str(py), "-m", "pip", "install", "--disable-pip-version-check", REQUIREMENT],
                 [str(py), "-c", "import mediapipe as mp, cv2; mp.solutions.pose.Pose; "
                                 "print('mediapipe', mp.__version__, 'opencv', cv2.__version__)"])
        for cmd in steps:
            f.write("$ " + " ".join(cmd) + "\n")
            f.flush()
            r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
            if r.returncode != 0:
                print(f"   cannot make the peer venv ({' '.join(cmd[-2:])} exited {r.returncode}; see {log}): "
                      "skipped", flush=True)
                return None, None
    STAMP.write_text(REQUIREMENT + "\n")
    dt = time.perf_counter() - t0
    print(f"   peer venv ready in {dt:.0f} s", flush=True)
    return py, dt


def projection_matrices(take: Path):
    """(names, (C, 3, 4) [R | t] per camera, the Camera objects) from calibration.toml."""
    from mocap.core.io.calibration import read_calibration

    rig = read_calibration(take / "calibration.toml")
    return rig.names, np.stack([np.hstack([c.R, c.t[:, None]]) for c in rig]), list(rig)


def triangulate(xy: np.ndarray, vis: np.ndarray, P: np.ndarray, min_vis: float = MIN_VISIBILITY) -> np.ndarray:
    """Confidence-weighted DLT.  ``xy`` (C, N, 2) undistorted normalised coordinates,
    ``vis`` (C, N) visibilities (NaN = not detected), ``P`` (C, 3, 4).  Each camera with
    visibility > ``min_vis`` gives its two rows times its visibility; a point seen by
    fewer than two such cameras is NaN.  Returns (N, 3)."""
    C, N = vis.shape
    out = np.full((N, 3), np.nan)
    ok = np.nan_to_num(vis, nan=0.0) > min_vis
    for n in range(N):
        cams = np.flatnonzero(ok[:, n])
        if len(cams) < 2:
            continue
        rows = []
        for c in cams:
            x, y = xy[c, n]
            w = vis[c, n]
            rows.append(w * (x * P[c, 2] - P[c, 0]))
            rows.append(w * (y * P[c, 2] - P[c, 1]))
        A = np.array(rows)
        _, _, Vt = np.linalg.svd(A)
        X = Vt[-1]
        if abs(X[3]) > 1e-12:
            out[n] = X[:3] / X[3]
    return out


def joints_from_keypoints(take: Path, npz: Path) -> tuple[np.ndarray, np.ndarray]:
    """(frames, (F, 15, 3) joints) triangulated from the worker's landmarks."""
    from mocap.core.io.joints import JOINTS

    d = np.load(npz)
    names, P, cams = projection_matrices(take)
    order = [list(d["cameras"]).index(n) for n in names]
    kp = d["keypoints"][order].astype(np.float64)              # (C, F, 33, 3)
    C, F = kp.shape[:2]
    # pixels -> undistorted normalised coordinates (K^-1 where there is no distortion)
    xy = np.full(kp.shape[:3] + (2,), np.nan)
    for c, cam in enumerate(cams):
        uv = kp[c, ..., :2].reshape(-1, 2)
        good = np.isfinite(uv).all(1)
        flat = np.full((len(uv), 2), np.nan)
        if good.any():
            flat[good] = cam.undistort_pixels(uv[good])
        xy[c] = flat.reshape(F, 33, 2)
    X = triangulate(xy.reshape(C, F * 33, 2), kp[..., 2].reshape(C, F * 33), P).reshape(F, 33, 3)
    J = np.full((F, len(JOINTS), 3), np.nan)
    for name, i in DIRECT.items():
        J[:, JOINTS.index(name)] = X[:, i]
    for name, (a, b) in MIDPOINTS.items():
        J[:, JOINTS.index(name)] = 0.5 * (X[:, a] + X[:, b])    # NaN unless both
    return np.arange(F), J


def peer_take(py: Path, take: Path, stop: int) -> tuple[dict, float]:
    """Run the worker on one take, triangulate, write joints.csv, score.  Returns
    (score dict, multi-camera frames per second of MediaPipe)."""
    from mocap.core.io.joints import write_joints_csv

    d = OUT / take.name
    d.mkdir(parents=True, exist_ok=True)
    npz = d / "keypoints.npz"
    cmd = [str(py), str(WORKER), str(take), str(npz), "--stop", str(stop), "--complexity", "1"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    (d / "worker.log").write_text(r.stdout + r.stderr)
    if r.returncode != 0:
        raise RuntimeError(f"MediaPipe worker failed on {take.name} (exit {r.returncode}):\n{r.stderr[-3000:]}")
    frames, J = joints_from_keypoints(take, npz)
    write_joints_csv(d / "joints.csv", frames, J)
    n_frames = len(frames)
    mp_s = float(np.load(npz)["seconds"].sum())
    print(f"   {take.name}: MediaPipe {n_frames} frames x 8 cameras in {mp_s:.1f} s "
          f"({n_frames / max(mp_s, 1e-9):.2f} frames/s; worker wall {wall:.1f} s)", flush=True)
    gt_take = quick_take(take, stop) if stop > 0 else take
    return score(d / "joints.csv", gt_take), n_frames / max(mp_s, 1e-9)


def ratios(res: dict, names: list[str]) -> dict:
    """Ours / peer's MPJPE, the worst take, from bench_dev_tracking's figures in
    out/bench/results.json (or in ``res``)."""
    path = Path(os.environ.get("MOCAP_BENCH_RESULTS", RESULTS))     # the runner's --out
    dev = json.loads(path.read_text()) if path.is_file() else {}
    dev.update(res)
    out = {}
    for ours, key in (("dev_mpjpe_mm", "dev_vs_peer_ratio"), ("dev_truthmodel_mpjpe_mm", "dev_truthmodel_vs_peer_ratio")):
        vals, missing = [], []
        for n in names:
            v, p = dev.get(f"{ours}_{n}"), res.get(f"peer_mpjpe_mm_{n}")
            if isinstance(v, (int, float)) and math.isfinite(v) and p and math.isfinite(p):
                vals.append(v / p)
                out[f"{key}_{n}"] = v / p
            else:
                missing.append(n)
        if missing and len(missing) == len(names):
            print(f"   {key}_max: no {ours}_<take> figures (run dev_tracking first)", flush=True)
            continue
        if missing:
            print(f"   {key}_max: {ours} not finite for {', '.join(missing)}: left out", flush=True)
        out[f"{key}_max"] = max(vals)
        out[f"{key}_takes_missing"] = len(missing)
    return out


def run(quick: bool = False) -> dict:
    takes = [TAKES / n for n in MOTION_TAKES if (TAKES / n / "ground_truth" / "joints.csv").is_file()]
    if not takes:
        print("   no ../shared/takes motion takes: skipped")
        return {}
    takes = takes[:1] if quick else takes
    py, install_s = ensure_venv()
    if py is None:
        return {}
    res: dict = {}
    if install_s is not None:
        res["peer_venv_install_s"] = install_s
    fps = []
    for take in takes:
        sc, f = peer_take(py, take, QUICK_FRAMES if quick else -1)
        n = take.name
        res[f"peer_mpjpe_mm_{n}"] = sc["mpjpe_mm"]
        res[f"peer_lost_fraction_{n}"] = sc["lost_track_fraction"]
        res[f"peer_missing_fraction_{n}"] = sc["missing_fraction"]
        res[f"peer_elbow_deg_{n}"] = sc["elbow_flexion_err_deg"] if sc["elbow_flexion_err_deg"] is not None else math.nan
        res[f"peer_knee_deg_{n}"] = sc["knee_flexion_err_deg"] if sc["knee_flexion_err_deg"] is not None else math.nan
        fps.append(f)
        print(f"   {n:10s} peer MPJPE {sc['mpjpe_mm']:6.1f} mm  lost {sc['lost_track_fraction']:.3f}  missing "
              f"{sc['missing_fraction']:.3f}  per joint " + ", ".join(
                  f"{j} {v:.0f}" for j, v in sc["per_joint_mm"].items() if v is not None), flush=True)
    res["peer_fps"] = float(np.median(fps))
    if not quick:
        res.update(ratios(res, [t.name for t in takes]))
    return res


if __name__ == "__main__":
    for k, v in run("--quick" in sys.argv).items():
        print(f"{k:<44} {v}")
