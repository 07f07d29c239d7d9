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
* ``calib_seconds``: the whole ``calibrate`` call (reading, detection, lenses, bundle
  adjustment, writing; no report), 8 cameras x 300 frames.

The corner noise is what rendering gives (measured, not set): about 0.1 px median with a
tail at oblique views, not the 1 px of the issue's wording.

Peer: ``aniposelib`` 0.8.0 is not compared.  ``pip install --dry-run aniposelib`` in this
venv would install ``opencv-contrib-python`` over our ``opencv-python-headless`` (both
own the ``cv2`` package; 4.11.0.86 with numpy pinned, 5.1 and numpy 2.4 without), plus
jax and numba; the project keeps numpy 1.26 / opencv-headless 4.11, so the comparison
``calib_centre_error_vs_aniposelib`` is skipped.
"""
from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mocap.core.calibrate.board import Board, make_board_footage  # noqa: E402
from mocap.core.calibrate.calibrate_rig import calibrate  # noqa: E402
from mocap.core.model.synthetic import ring_rig  # noqa: E402


def _angle(Ra, Rb) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def score(res, truth) -> dict:
    """Errors of a calibrated rig against the true one (worst camera)."""
    P, Q = res.rig.centers, truth.centers
    Pm, Qm = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((P - Pm).T @ (Q - Qm))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    Ra = (U @ D @ Vt).T  # rotation taking the calibrated rig onto the truth
    Pa = (P - Pm) @ Ra.T + Qm
    return {
        "centre_error_mm": float(1000 * np.linalg.norm(Pa - Q, axis=1).max()),
        "centre_error_world_mm": float(1000 * np.linalg.norm(P - Q, axis=1).max()),
        "rotation_error_deg": max(_angle(c.R @ Ra.T, g.R) for c, g in zip(res.rig, truth)),
        "rotation_error_world_deg": max(_angle(c.R, g.R) for c, g in zip(res.rig, truth)),
        "focal_error_frac": max(abs(c.K[0, 0] / g.K[0, 0] - 1) for c, g in zip(res.rig, truth)),
        "principal_error_px": max(float(np.linalg.norm(c.K[:2, 2] - g.K[:2, 2])) for c, g in zip(res.rig, truth)),
        "reproj_rms_px": res.rms_px, "reproj_median_px": res.median_px, "seconds": res.seconds,
    }


def one(size, n_frames, tmp: Path, report=None) -> dict:
    board = Board()
    rig = ring_rig(8, size=size)
    d = tmp / f"board_{size[0]}x{size[1]}"
    make_board_footage(d, board, rig, n_frames, seed=5)
    t0 = time.perf_counter()
    res = calibrate(d, board, d / "calibration.toml", floor_frame=0)
    seconds = time.perf_counter() - t0
    if report is not None:
        from mocap.core.calibrate.report import write_report
        from mocap.core.calibrate.calibrate_rig import detect_footage, open_footage

        foot = open_footage(d)
        write_report(res, foot, detect_footage(foot, board, step=max(1, n_frames // 20)), report)
    out = score(res, rig)
    out["seconds"] = seconds
    print(res.summary())
    return out


def run(quick: bool = False) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="bench-calibrate-"))
    figures = {}
    try:
        for size, frames, suffix in (((648, 484), 80 if quick else 300, ""),
                                     ((1920, 1080), 30 if quick else 100, "_1080p")):
            s = one(size, frames, tmp, report=ROOT / "out" / "calibrate" / f"report{suffix or '_648'}")
            for k, v in s.items():
                figures[f"calib_{k}{suffix}"] = v
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("calib_centre_error_vs_aniposelib: skipped (aniposelib would replace opencv-python-headless "
          "with opencv-contrib-python; see the module docstring)")
    return figures


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
