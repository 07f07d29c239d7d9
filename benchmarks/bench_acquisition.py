"""Model acquisition (paper Section 3, second part; Section 5.1).

(b) Synthetic takes of four subjects of different stature, build and proportions (8-camera
ring, 648 x 484, the ``rom`` motion: limbs apart, turning on the spot), rendered by
``core.model.synthetic.make_take`` from known models and cached under
``build/cache/acquisition/``; each goes through the whole pipeline (silhouettes, visual
hull at 2 cm, bottom-up, acquisition) with the same parameters for all.  The masks of a
synthetic take are clean, so the hull is carved with ``visual_hull.k_missing = 0`` (the
automatic default tolerates one bad view with 8 cameras, which fattens the hull).

* ``acq_stature_error_mm``: mean |stature error| over the subjects (``_max``: the worst);
* ``acq_bone_length_error_mm``: the worst long bone (upper arm, forearm, thigh, shank,
  both sides) of the mean |length error| over subjects (``_max``: worst bone, worst subject);
* ``acq_radius_error_frac``: mean |relative error| of the super-quadric radii x0, y0 of the
  trunk, upper arms, forearms, thighs and shanks (``_max``: the worst one);
* ``acq_key_frames_mean``, ``acq_registered_fraction``, ``acq_seconds_per_take``.

(a) The paper's protocol (Section 5.1): synthetic voxels (2 cm) are built from the model
estimated for the first subject and its key-frame poses, the model is acquired again
from them, and the 24 joint angles (``body_model.joint_angles_deg``) of the two sets of
key-frame poses are compared over all key frames: ``acq_angle_mean_deg`` and
``acq_angle_median_deg`` (the paper: 6.9 and 2.1 deg; our targets 3 and 1.5).  The
angles that joint centres and voxels determine worst are also given
(``acq_angle_worst_name`` is not a number, so the worst angle's mean is
``acq_angle_worst_mean_deg``).
"""
from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mocap.core.acquisition.stage import acquire  # noqa: E402
from mocap.core.acquisition.config import AcquisitionConfig  # noqa: E402
from mocap.core.acquisition.skeleton_fit import model_with_offsets  # noqa: E402
from mocap.core.run.takes import acquire_take  # noqa: E402
from mocap.core.model.angles import JOINT_ANGLES, joint_angles_deg  # noqa: E402
from mocap.core.model.body_model import SEGMENTS, BodyModel  # noqa: E402
from mocap.core.model.anthropometry import default_model  # noqa: E402
from mocap.core.bottomup.registration import bottom_up, voxelize_body  # noqa: E402
from mocap.core.run.config import load_config  # noqa: E402
from mocap.core.model.synthetic import TakeSpec, make_take  # noqa: E402

CACHE = ROOT / "build" / "cache" / "acquisition"
OUT = ROOT / "out" / "acquisition"

# (stature m, build, upper-arm, forearm, thigh, shank length factors)
SUBJECTS = ((1.58, 0.9, 1.00, 1.03, 0.97, 1.00),
            (1.70, 1.0, 1.04, 0.98, 1.00, 1.03),
            (1.80, 1.15, 0.97, 1.00, 1.04, 0.97),
            (1.92, 1.25, 1.02, 1.02, 0.98, 1.02))
LONG_BONES = ("r_upper_arm", "r_forearm", "l_upper_arm", "l_forearm",
              "r_thigh", "r_shank", "l_thigh", "l_shank")
RADII_SEGS = (0, 3, 4, 6, 7, 9, 10, 12, 13)


def subject_model(H, build, ua, fa, th, sh) -> BodyModel:
    m = default_model(H, build)
    o = m.offset_array.copy()
    o[[4, 7], 2] *= ua            # elbow offsets = upper-arm lengths
    o[[5, 8], 2] *= fa            # wrist offsets = forearm lengths
    o[[10, 13], 2] *= th          # knee offsets = thigh lengths
    o[[11, 14], 2] *= sh          # ankle offsets = shank lengths
    return model_with_offsets(m, o)


def _take(i: int, frames: int) -> tuple[Path, BodyModel]:
    model = subject_model(*SUBJECTS[i])
    path = CACHE / f"subject{i}_rom_{frames}"
    if not (path / "ground_truth" / "model.json").exists():
        spec = TakeSpec(frames=frames, fps=10.0, motion="rom", seed=i,
                        stature_m=SUBJECTS[i][0], build=SUBJECTS[i][1])
        make_take(path, spec, model)
    return path, BodyModel.load_json(path / "ground_truth" / "model.json")


def _errors(true: BodyModel, est: BodyModel) -> dict:
    bt, be = true.bone_lengths, est.bone_lengths
    st, se = true.shape_array, est.shape_array
    return {"stature": abs(est.stature - true.stature),
            "bones": np.array([abs(be[n] - bt[n]) for n in LONG_BONES]),
            "radii": np.abs(se[list(RADII_SEGS), :2] / st[list(RADII_SEGS), :2] - 1).ravel()}


def run(quick: bool = False) -> dict:
    frames = 30 if quick else 60
    subjects = range(2) if quick else range(len(SUBJECTS))
    cfg = load_config(overrides=["visual_hull.k_missing=0", "acquisition.frame_stride=1"])
    out: dict = {}
    errs, secs, nkeys, regs = [], [], [], []
    first = None
    for i in subjects:
        path, true = _take(i, frames)
        t0 = time.perf_counter()
        acq = acquire_take(path, OUT / f"subject{i}", cfg, progress=False)
        secs.append(time.perf_counter() - t0)
        e = _errors(true, acq.model)
        errs.append(e)
        nkeys.append(len(acq.key_frames))
        regs.append(acq.n_registered / acq.n_frames)
        print(f"  subject {i}: H {true.stature:.3f} -> {acq.stature_m:.3f} m, bones "
              f"{np.round(e['bones'] * 1000, 1).tolist()} mm, radii "
              f"{np.round(e['radii'].mean(), 3)}, {len(acq.key_frames)} key frames", file=sys.stderr)
        # signed errors per bone and per radius (diagnostics: which part is off, and which way)
        bt, be = true.bone_lengths, acq.model.bone_lengths
        print("    bones signed mm: " + ", ".join(f"{n} {(be[n] - bt[n]) * 1000:+.1f}" for n in LONG_BONES),
              file=sys.stderr)
        rel = acq.model.shape_array[list(RADII_SEGS), :2] / true.shape_array[list(RADII_SEGS), :2] - 1
        print("    radii signed (x0, y0): " + ", ".join(
            f"{SEGMENTS[s]} {r[0]:+.2f} {r[1]:+.2f}" for s, r in zip(RADII_SEGS, rel)), file=sys.stderr)
        if first is None:
            first = acq
    bones = np.stack([e["bones"] for e in errs])
    radii = np.stack([e["radii"] for e in errs])
    out["acq_stature_error_mm"] = float(np.mean([e["stature"] for e in errs]) * 1000)
    out["acq_stature_error_max_mm"] = float(np.max([e["stature"] for e in errs]) * 1000)
    out["acq_bone_length_error_mm"] = float(bones.mean(axis=0).max() * 1000)
    out["acq_bone_length_error_max_mm"] = float(bones.max() * 1000)
    out["acq_bone_length_error_mean_mm"] = float(bones.mean() * 1000)
    out["acq_radius_error_frac"] = float(radii.mean())
    out["acq_radius_error_max_frac"] = float(radii.max())
    out["acq_key_frames_mean"] = float(np.mean(nkeys))
    out["acq_registered_fraction"] = float(np.mean(regs))
    out["acq_seconds_per_take"] = float(np.mean(secs))

    # (a) the paper's protocol: synthetic voxels from the estimated model and poses
    est, poses = first.model, first.poses
    h = 0.02
    t0 = time.perf_counter()
    results = [bottom_up(voxelize_body(est, p, h)[0]) for p in poses]
    acq2 = acquire(results, AcquisitionConfig(min_key_frames=min(5, len(poses))))
    D = angle_errors_deg(poses, acq2)
    out["acq_angle_mean_deg"] = float(D.mean())
    out["acq_angle_median_deg"] = float(np.median(D))
    out["acq_angle_worst_mean_deg"] = float(D.mean(axis=0).max())
    out["acq_protocol_key_frames"] = float(len(acq2.key_frames))
    out["acq_protocol_seconds"] = float(time.perf_counter() - t0)
    worst = sorted(zip(D.mean(axis=0), JOINT_ANGLES))[-4:]
    print("  protocol: worst angles " + ", ".join(f"{n} {v:.1f}" for v, n in worst), file=sys.stderr)
    e2 = _errors(est, acq2.model)
    out["acq_protocol_stature_error_mm"] = float(e2["stature"] * 1000)
    out["acq_protocol_bone_length_error_mm"] = float(e2["bones"].max() * 1000)
    out.update(_lm_versus_scipy(results, AcquisitionConfig(min_key_frames=min(5, len(poses))), poses))
    return out


def angle_errors_deg(poses, acq) -> np.ndarray:
    """(key frames, JOINT_ANGLES) |angle differences| (deg, wrapped) between the true poses
    and an acquisition's key-frame poses."""
    diffs = []
    for k, p in zip(acq.key_frames, acq.poses):
        a, b = joint_angles_deg(poses[k]), joint_angles_deg(p)
        diffs.append([abs((a[n] - b[n] + 180.0) % 360.0 - 180.0) for n in JOINT_ANGLES])
    return np.array(diffs)


def _lm_versus_scipy(results, config, poses, repeats: int = 3) -> dict:
    """The protocol's acquisition timed with our batched-Jacobian Levenberg-Marquardt and
    with SciPy's ``least_squares`` in its place in every fit (same Jacobian, same
    problems), alternately ``repeats`` times: medians and their ratio, and the protocol's
    mean angle error with SciPy's solver (ours is ``acq_angle_mean_deg``)."""
    from unittest import mock

    from mocap.core.acquisition import bone_profile, pose_fit, shape_fit, voxel_fit
    from mocap.core.acquisition.lm import levenberg_marquardt_scipy

    def once(scipy: bool):
        with contextlib.ExitStack() as stack:
            if scipy:
                for mod in (pose_fit, shape_fit, voxel_fit, bone_profile):
                    stack.enter_context(mock.patch.object(mod, "levenberg_marquardt", levenberg_marquardt_scipy))
            t0 = time.perf_counter()
            acq = acquire(results, config)
            return time.perf_counter() - t0, acq

    ours, theirs, acq_s = [], [], None
    for _ in range(repeats):
        ours.append(once(False)[0])
        dt, acq_s = once(True)
        theirs.append(dt)
    D = angle_errors_deg(poses, acq_s)
    return {"acq_lm_seconds": float(np.median(ours)), "acq_lm_scipy_seconds": float(np.median(theirs)),
            "acq_lm_speedup_vs_scipy": float(np.median(theirs) / np.median(ours)),
            "acq_lm_scipy_angle_mean_deg": float(np.mean(D))}


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=1))
