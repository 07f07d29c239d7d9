"""Bottom-up stage: eigenmap speed against scikit-learn, chain accuracy, registration rate,
skeleton joint error, rejection of poses built to fail, and the real visual hull.

Figures (``run``), all measured in one run on the same machine:

* Accuracy on synthetic key poses (``mocap.core.bottomup.registration.key_poses``: limbs apart from the
  trunk, random headings) of four bodies (statures 1.55 - 1.95 m, builds 0.85 - 1.25),
  voxelised at 2 cm from the body model (truth: the segment each voxel centre is in):
  ``bottomup_chain_accuracy`` (fraction of voxels with the right chain, mean over the
  registered frames; ``_min`` the worst frame), ``bottomup_registration_rate``,
  ``skeleton_joint_error_mm`` (mean over registered frames and the 15 joints of
  ``joints.csv``; ``skeleton_joint_error_max_joint_mm``: the worst joint's mean).
* ``bottomup_failure_rejection_rate``: poses built to fail (``failure_poses``: limbs
  pressed against the trunk or each other, checked to touch) that were rejected (must be 1).
* The real visual hull (8-camera ring, 648 x 484, ``HullCarver`` at 2 cm on rendered masks):
  ``bottomup_hull_registration_rate``, ``bottomup_hull_chain_accuracy``,
  ``skeleton_hull_joint_error_mm``.
* Speed at about 10k, 20k and 50k voxels (the same pose voxelised finer), medians of
  repeated runs, BLAS limited to one thread for every solver alike (the machine is shared;
  small dense products are slower threaded under load):
  ``eigenmap_s_{10k,20k,50k}`` (our default solver, cold start: geometric multigrid +
  LOBPCG), ``eigenmap_warm_s_*`` (warm-started from the previous frame of a 30 frames/s
  motion), ``eigenmap_pyamg_s_*`` (LOBPCG with a pyamg smoothed-aggregation V-cycle),
  ``eigenmap_shift_invert_s_*`` (scipy ``eigsh`` shift-invert, generalised problem; 10k and
  20k), ``sklearn_arpack_s_*`` / ``sklearn_amg_s_*`` (scikit-learn ``SpectralEmbedding``,
  ``affinity="precomputed"`` on the same weight matrix), ``bottomup_s_*`` (the whole stage:
  graph, eigenmap, chains, registration, skeleton), ``eigenmap_subspace_angle_deg_*``
  (largest principal angle between our embedding and the exact one, degrees) and
  ``eigenmap_speedup_vs_sklearn`` = the faster scikit-learn solver's seconds / ours at 20k
  (``_arpack`` and ``_amg``: each one's).  ``bench_voxels_*``: the voxel counts used.

Pictures: ``out/bottomup/`` (a registered key pose, a rejected pose, a hull frame).
"""
from __future__ import annotations

import sys
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mocap.core.model.anthropometry import default_model  # noqa: E402
from mocap.core.bottomup.registration import (bottom_up, chain_accuracy, failure_poses, key_poses,
                                              touching_chains, voxelize_body)
from mocap.core.bottomup.plots import plot_frame  # noqa: E402
from mocap.core.bottomup.chains import chain_labels_from_segments  # noqa: E402
from mocap.core.bottomup.eigenspace import laplacian_eigenmap, subspace_angles_deg, voxel_graph  # noqa: E402

BODIES = ((1.75, 1.0), (1.55, 0.85), (1.95, 1.25), (1.65, 1.1))
OUT = ROOT / "out" / "bottomup"


@contextmanager
def _one_blas_thread():
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - scikit-learn brings it
        yield 0
        return
    with threadpool_limits(limits=1):
        yield 1


def _median_s(fn, repeats: int) -> tuple[float, object]:
    out = fn()                                     # warm caches, imports
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def _accuracy(quick: bool, res: dict) -> None:
    h = 0.025 if quick else 0.02
    per_body = 3 if quick else 8
    accs, oks, errs, per_joint = [], [], [], []
    first = None
    for k, (stature, build) in enumerate(BODIES):
        model = default_model(stature, build)
        for pose in key_poses(model, per_body, seed=500 + k, voxel_size=h):
            vox, seg = voxelize_body(model, pose, h)
            r = bottom_up(vox)
            oks.append(r.ok)
            if r.ok:
                accs.append(chain_accuracy(r, chain_labels_from_segments(seg)))
                e = np.linalg.norm(r.joints - model.joints(pose), axis=1)
                errs.append(e.mean())
                per_joint.append(e)
                first = first or r
    res["bottomup_key_poses"] = len(oks)
    res["bottomup_registration_rate"] = float(np.mean(oks))
    res["bottomup_chain_accuracy"] = float(np.mean(accs)) if accs else 0.0
    res["bottomup_chain_accuracy_min"] = float(np.min(accs)) if accs else 0.0
    res["skeleton_joint_error_mm"] = 1000 * float(np.mean(errs)) if errs else float("nan")
    if per_joint:
        res["skeleton_joint_error_max_joint_mm"] = 1000 * float(np.max(np.mean(per_joint, axis=0)))
    if first is not None:
        plot_frame(first, OUT / "key_pose_registered.png")


def _failures(quick: bool, res: dict) -> None:
    headings = (0.0,) if quick else (0.0, 135.0, 250.0)
    rejected, total, touching = 0, 0, 0
    shown = None
    for stature, build in BODIES[:3]:
        model = default_model(stature, build)
        for name, pose in failure_poses(model, headings=headings):
            vox, seg = voxelize_body(model, pose, 0.025)
            touching += bool(touching_chains(vox, chain_labels_from_segments(seg), model.joints(pose)))
            r = bottom_up(vox)
            total += 1
            rejected += not r.ok
            shown = shown or (r if not r.ok and name == "arms_against_trunk" else None)
    res["bottomup_failure_poses"] = total
    res["bottomup_failure_touching_fraction"] = touching / total
    res["bottomup_failure_rejection_rate"] = rejected / total
    if shown is not None:
        plot_frame(shown, OUT / "failure_pose_rejected.png")


def _hull(quick: bool, res: dict) -> None:
    from scipy.spatial import cKDTree

    from mocap.core.model.render import rasterize
    from mocap.core.model.synthetic import ring_rig
    from mocap.core.vision.visual_hull import CaptureVolume, HullCarver

    rig = ring_rig(8, size=(648, 484), distortion=False)
    carver = HullCarver(rig, CaptureVolume.around((0.0, 0.0), (2.4, 2.4, 2.2)), 0.02)
    oks, accs, errs = [], [], []
    shown = None
    for k, (stature, build) in enumerate(BODIES[:2] if quick else BODIES):
        model = default_model(stature, build)
        for pose in key_poses(model, 2 if quick else 4, seed=700 + k, voxel_size=0.02):
            mesh = model.mesh(pose)
            hull = carver.carve([rasterize(c, mesh.vertices, mesh.faces, mesh.face_segment).mask
                                 for c in rig])
            fine, seg = voxelize_body(model, pose, 0.01)
            _, nn = cKDTree(fine.centres).query(hull.centres)
            r = bottom_up(hull)
            oks.append(r.ok)
            if r.ok:
                accs.append(chain_accuracy(r, chain_labels_from_segments(seg)[nn]))
                errs.append(np.linalg.norm(r.joints - model.joints(pose), axis=1).mean())
                shown = shown or r
    res["bottomup_hull_frames"] = len(oks)
    res["bottomup_hull_registration_rate"] = float(np.mean(oks))
    res["bottomup_hull_chain_accuracy"] = float(np.mean(accs)) if accs else 0.0
    res["skeleton_hull_joint_error_mm"] = 1000 * float(np.mean(errs)) if errs else float("nan")
    if shown is not None:
        plot_frame(shown, OUT / "hull_frame_registered.png")


def _sklearn(W, solver):
    from sklearn.manifold import SpectralEmbedding

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return SpectralEmbedding(n_components=6, affinity="precomputed", eigen_solver=solver,
                                 random_state=0).fit_transform(W)


def _speed(quick: bool, res: dict) -> None:
    from mocap.core.model.synthetic import motion

    model = default_model(1.75, 1.0)
    poses = motion(model, 2, 30.0, "exercise", seed=3)          # two consecutive frames
    n2 = voxelize_body(model, poses[0], 0.02)[0].count
    targets = {"10k": 10_000, "20k": 20_000} if quick else {"10k": 10_000, "20k": 20_000, "50k": 50_000}
    reps = 3 if quick else 7
    from importlib.util import find_spec

    have_sklearn = find_spec("sklearn") is not None
    have_pyamg = find_spec("pyamg") is not None
    if not have_sklearn:
        print("   scikit-learn not installed: no sklearn_* figures (pip install scikit-learn==1.9.1)")
    with _one_blas_thread() as limited:
        res["bench_blas_threads"] = limited or -1
        for tag, n in targets.items():
            h = 0.02 * (n2 / n) ** (1.0 / 3.0)
            v0 = voxelize_body(model, poses[0], h)[0]
            v1 = voxelize_body(model, poses[1], h)[0]
            g0 = voxel_graph(v0, max_gap_m=0.15, min_component=4)
            g1 = voxel_graph(v1, max_gap_m=0.15, min_component=4)
            res[f"bench_voxels_{tag}"] = g1.n
            t, e1 = _median_s(lambda: laplacian_eigenmap(g1), reps)
            res[f"eigenmap_s_{tag}"] = t
            e0 = laplacian_eigenmap(g0)
            res[f"eigenmap_warm_s_{tag}"], ew = _median_s(lambda: laplacian_eigenmap(g1, previous=e0), reps)
            res[f"eigenmap_iterations_{tag}"] = e1.iterations
            res[f"eigenmap_warm_iterations_{tag}"] = ew.iterations
            if have_pyamg:
                res[f"eigenmap_pyamg_s_{tag}"] = _median_s(lambda: laplacian_eigenmap(g1, solver="pyamg"),
                                                           max(1, reps // 2))[0]
            ref = None
            if n <= 20_000:
                t0 = time.perf_counter()
                ref = laplacian_eigenmap(g1, solver="shift_invert")
                res[f"eigenmap_shift_invert_s_{tag}"] = time.perf_counter() - t0
                res[f"eigenmap_subspace_angle_deg_{tag}"] = float(
                    subspace_angles_deg(e1.vectors, ref.vectors, g1.degree).max())
            if have_sklearn and (n <= 20_000 or not quick):
                r_sk = 1 if n > 20_000 else max(1, reps // 2)
                res[f"sklearn_arpack_s_{tag}"], z = _median_s(lambda: _sklearn(g1.weights, "arpack"), r_sk)
                if have_pyamg:
                    res[f"sklearn_amg_s_{tag}"], za = _median_s(lambda: _sklearn(g1.weights, "amg"), r_sk)
                    if ref is not None:
                        res[f"sklearn_amg_subspace_angle_deg_{tag}"] = float(
                            subspace_angles_deg(za, ref.vectors, g1.degree).max())
            res[f"bottomup_s_{tag}"] = _median_s(lambda: bottom_up(v1), max(1, reps // 2))[0]
    if "sklearn_arpack_s_20k" in res:
        ours = res["eigenmap_s_20k"]
        sk = [res[k] for k in ("sklearn_arpack_s_20k", "sklearn_amg_s_20k") if k in res]
        res["eigenmap_speedup_vs_sklearn"] = min(sk) / ours
        res["eigenmap_speedup_vs_sklearn_arpack"] = res["sklearn_arpack_s_20k"] / ours
        if "sklearn_amg_s_20k" in res:
            res["eigenmap_speedup_vs_sklearn_amg"] = res["sklearn_amg_s_20k"] / ours


def run(quick: bool = False) -> dict:
    OUT.mkdir(parents=True, exist_ok=True)
    res: dict = {}
    for part in (_speed, _accuracy, _failures, _hull):
        t0 = time.perf_counter()
        part(quick, res)
        print(f"   {part.__name__[1:]}: {time.perf_counter() - t0:.1f} s", flush=True)
    return res


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=1))
