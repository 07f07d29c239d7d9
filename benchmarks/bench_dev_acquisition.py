"""Model acquisition on the realistic development takes (``../shared/takes/*_acquisition``).

Each shared acquisition take (a clothed, skinned human mesh in 20 static key poses, 8
cameras at 648 x 484, background plates) goes through ``mocap acquire``'s code path
(:func:`core.run.run.acquire_to`: the key-frame acquisition, the bone lengths fitted to
the silhouettes, the girths of an average body refined) with the default configuration,
no fallback:

* ``acq_dev_registered_<take>``: frames registered (of those examined,
  ``acq_dev_examined_<take>``): by the model's fit to the silhouettes
  (:mod:`core.tracking.bone_lengths`) where it ran, else by bottom-up;
  ``acq_dev_registered_min``: the fewest over the takes;
  ``acq_dev_bottomup_registered_<take>``: those bottom-up registered;
  ``acq_dev_registered_right_<take>``: registered frames whose pose is right (mean joint
  error under 100 mm against ``ground_truth/joints.csv``, or under 100 mm with left and
  right swapped: the silhouettes cannot tell them apart, and either gives the lengths);
* ``acq_dev_stature_error_mm_<take>``, ``acq_dev_stature_error_max_mm``: |acquired stature -
  ``ground_truth/subject.json`` height|;
* ``acq_dev_bone_error_max_mm_<take>``, ``acq_dev_bone_error_max_mm``: the worst of the
  measured lengths (upper arm, forearm, thigh, shank on both sides, shoulder and hip widths,
  pelvis to neck, neck to head centre) between the acquired model's rest joints and
  ``subject.json``'s segment lengths; ``acq_dev_bone_error_mean_mm``: their mean;
* ``acq_dev_seconds_per_take``: the slowest take's wall time;
* where the bottom-up skeletons come from (the joints the skeleton fit starts from), over
  the registered frames of both takes against ``ground_truth/joints.csv``:
  ``acq_dev_bu_joint_error_mm`` (median distance over all joints), the median signed
  error along the bone (proximal to distal; > 0: too far out along the limb)
  ``acq_dev_bu_along_bias_mm_<elbow|wrist|knee|ankle>`` (both sides pooled), the median
  height error of the hips ``acq_dev_bu_hip_height_bias_mm`` and the median distance of
  the shoulders ``acq_dev_bu_shoulder_error_mm``.

A take whose acquisition stops (too few registered frames) gives its registered count and
NaN for the model's figures, so the table shows where it stands.

Girths: ``subject.json`` gives no radii, only the factor its subject's widths were scaled by
(``girth``) from one mesh that every subject's lengths scale uniformly with the height, so
the girths are scored between subjects.  For each pair of acquired models and each segment
whose girth the acquisition fits (trunk, upper arms, forearms, thighs, shanks) the ratio of
their mean radii (:meth:`SuperQuadric.mean_radius`), over the ratio of the true heights, is
compared with the ratio of the true girth factors:
``acq_dev_girth_error_frac_<segment>`` the worst |measured / true - 1| over the pairs,
``acq_dev_girth_error_max_frac`` the worst segment (NaN with fewer than two models).
Skipped (no figures) where ``../shared/takes`` is absent.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from mocap.core.acquisition.config import AcquisitionError  # noqa: E402
from mocap.core.run.run import acquire_to  # noqa: E402
from mocap.core.model.body_model import Pose  # noqa: E402
from mocap.core.io.joints import JOINTS  # noqa: E402

TAKES = ROOT.parent / "shared" / "takes"
#: mocap acquire's outputs per take (model.json, summary.txt, report/), kept to look at
OUT = ROOT / "out" / "dev_acquisition"

#: subject.json segment -> the two of our 15 joints whose distance it is
LENGTHS = {
    "right_upper_arm": ("r_shoulder", "r_elbow"), "left_upper_arm": ("l_shoulder", "l_elbow"),
    "right_forearm": ("r_elbow", "r_wrist"), "left_forearm": ("l_elbow", "l_wrist"),
    "right_thigh": ("r_hip", "r_knee"), "left_thigh": ("l_hip", "l_knee"),
    "right_shin": ("r_knee", "r_ankle"), "left_shin": ("l_knee", "l_ankle"),
    "shoulder_width": ("r_shoulder", "l_shoulder"), "hip_width": ("r_hip", "l_hip"),
    "pelvis_to_neck": ("pelvis", "neck"), "neck_to_head_centre": ("neck", "head"),
}


#: the segments whose girths the acquisition fits to the silhouettes (both sides)
GIRTH_SEGMENTS = ("trunk", "upper_arm", "forearm", "thigh", "shank")


def girth_ratio_errors(subjects: dict) -> dict:
    """Worst |measured / true - 1| over the pairs of ``subjects`` (name -> (BodyModel,
    subject.json dict)) of each GIRTH_SEGMENTS' girth ratio: the mean radii's ratio over
    the true heights' ratio against the true girth factors' ratio."""
    from mocap.core.model.body_model import SEGMENTS

    names = sorted(subjects)
    worst = {g: math.nan for g in GIRTH_SEGMENTS}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            (ma, ta), (mb, tb) = subjects[a], subjects[b]
            true = ta["girth"] / tb["girth"]
            scale = ta["height_m"] / tb["height_m"]
            for g in GIRTH_SEGMENTS:
                for k, seg in enumerate(SEGMENTS):
                    if seg == g or seg.endswith("_" + g):
                        ratio = ma.segments[k].shape.mean_radius() / mb.segments[k].shape.mean_radius()
                        err = abs(ratio / scale / true - 1.0)
                        worst[g] = err if math.isnan(worst[g]) else max(worst[g], err)
    return worst


def model_lengths(model) -> dict:
    """The LENGTHS of a body model at its rest pose, metres."""
    J = model.joints(Pose.zero())
    return {k: float(np.linalg.norm(J[JOINTS.index(a)] - J[JOINTS.index(b)])) for k, (a, b) in LENGTHS.items()}


def score_take(take: Path) -> dict:
    truth = json.loads((take / "ground_truth" / "subject.json").read_text())
    name = take.name.removesuffix("_acquisition")
    out: dict = {}
    t0 = time.perf_counter()
    out_dir = OUT / take.name
    try:
        acq, _path = acquire_to(take, out_dir)
        info = json.loads((out_dir / "acquisition.json").read_text())
        from mocap.core.model.body_model import BodyModel

        model = BodyModel.load_json(Path(_path))
    except AcquisitionError as exc:
        # "... found N of M frames." is the count the user sees
        import re

        m = re.search(r"found (\d+) of (\d+) frames", str(exc))
        out[f"acq_dev_registered_{name}"] = int(m.group(1)) if m else 0
        out[f"acq_dev_examined_{name}"] = int(m.group(2)) if m else 0
        acq = None
    out[f"acq_dev_seconds_{name}"] = time.perf_counter() - t0
    if acq is None:
        out[f"acq_dev_stature_error_mm_{name}"] = math.nan
        out[f"acq_dev_bone_error_max_mm_{name}"] = math.nan
        out[f"acq_dev_bone_error_mean_mm_{name}"] = math.nan
        return out
    out[f"acq_dev_bottomup_registered_{name}"] = int(acq.n_registered)
    out[f"acq_dev_registered_{name}"] = int(acq.n_registered)
    out[f"acq_dev_examined_{name}"] = int(acq.n_frames)
    bl = info.get("bone_lengths")
    if bl is not None:
        out[f"acq_dev_registered_{name}"] = int(sum(bl["registered"]))
        out[f"acq_dev_registered_right_{name}"] = registered_right(take, model, bl)
    out[f"acq_dev_stature_error_mm_{name}"] = 1000 * abs(model.stature - truth["height_m"])
    ours = model_lengths(model)
    err = {k: 1000 * abs(ours[k] - truth["segment_lengths_m"][k]) for k in LENGTHS}
    worst = max(err, key=err.get)
    out[f"acq_dev_bone_error_max_mm_{name}"] = err[worst]
    out[f"acq_dev_bone_error_worst_{name}"] = worst
    out[f"acq_dev_bone_error_mean_mm_{name}"] = float(np.mean(list(err.values())))
    out["_bu"] = bottom_up_joint_errors(take, acq)
    out["_model"] = (model, truth)
    return out


def registered_right(take: Path, model, bl: dict) -> int:
    """How many of the frames the silhouettes registered have the right pose: the fitted
    model's joints within 100 mm on average of the truth, as they are or with left and
    right swapped.  The fit's poses are re-made here from ``bl`` (acquisition.json's
    "bone_lengths"): its ``poses`` key holds them."""
    truth = read_truth_joints(take)
    swap = [JOINTS.index(n.replace("r_", "#").replace("l_", "r_").replace("#", "l_")) for n in JOINTS]
    n = 0
    for f, ok, p in zip(bl["frames"], bl["registered"], bl.get("poses", [])):
        if not ok or p is None or f not in truth:
            continue
        J = model.joints(Pose.from_dict(p))
        e = min(np.linalg.norm(J - truth[f], axis=1).mean(), np.linalg.norm(J[swap] - truth[f], axis=1).mean())
        n += int(e < 0.1)
    return n


#: (proximal, distal) joints of the limbs whose distal joint's along-bone bias is reported
ALONG = {"elbow": (("r_shoulder", "r_elbow"), ("l_shoulder", "l_elbow")),
         "wrist": (("r_elbow", "r_wrist"), ("l_elbow", "l_wrist")),
         "knee": (("r_hip", "r_knee"), ("l_hip", "l_knee")),
         "ankle": (("r_knee", "r_ankle"), ("l_knee", "l_ankle"))}


def read_truth_joints(take: Path) -> dict:
    """frame -> (15, 3) ground-truth joints in JOINTS order, world metres."""
    rows: dict = {}
    with open(take / "ground_truth" / "joints.csv") as f:
        next(f)
        for line in f:
            fr, j, x, y, z = line.strip().split(",")
            rows.setdefault(int(fr), {})[j] = (float(x), float(y), float(z))
    return {fr: np.array([d[n] for n in JOINTS]) for fr, d in rows.items()}


def bottom_up_joint_errors(take: Path, acq) -> dict:
    """Per-joint errors of the bottom-up skeletons of the registered frames (lists, metres)."""
    from mocap.core.run.config import load_config

    truth = read_truth_joints(take)
    examined = load_config().acquisition.frames_to_examine(sorted(truth))
    out: dict = {"all": [], "hip_z": [], "shoulder": [], **{k: [] for k in ALONG}}
    for fr, res in zip(examined, getattr(acq, "_results", [])):
        if res is None or not res.ok or fr not in truth:
            continue
        J, G = np.asarray(res.joints, dtype=np.float64), truth[fr]
        ok = np.all(np.isfinite(J), axis=1)
        out["all"] += np.linalg.norm(J - G, axis=1)[ok].tolist()
        for side in ("r_", "l_"):
            i = JOINTS.index(side + "hip")
            if ok[i]:
                out["hip_z"].append(J[i, 2] - G[i, 2])
            i = JOINTS.index(side + "shoulder")
            if ok[i]:
                out["shoulder"].append(float(np.linalg.norm(J[i] - G[i])))
        for k, pairs in ALONG.items():
            for a, b in pairs:
                ia, ib = JOINTS.index(a), JOINTS.index(b)
                u = G[ib] - G[ia]
                if ok[ib] and np.linalg.norm(u) > 0:
                    out[k].append(float(np.dot(J[ib] - G[ib], u / np.linalg.norm(u))))
    return out


def run(quick: bool = False) -> dict:
    takes = sorted(p for p in TAKES.glob("*_acquisition") if (p / "ground_truth" / "subject.json").is_file()) \
        if TAKES.is_dir() else []
    if not takes:
        print("   no ../shared/takes/*_acquisition: skipped")
        return {}
    res: dict = {}
    bu: dict = {}
    models: dict = {}
    for take in takes[:1] if quick else takes:
        r = score_take(take)
        for k, v in r.pop("_bu", {}).items():
            bu.setdefault(k, []).extend(v)
        if "_model" in r:
            models[take.name] = r.pop("_model")
        res.update(r)
    names = [t.name.removesuffix("_acquisition") for t in (takes[:1] if quick else takes)]

    def worst(prefix, fn=max):
        vals = [res[f"{prefix}_{n}"] for n in names]
        return math.nan if any(math.isnan(v) for v in vals) else fn(vals)

    res["acq_dev_registered_min"] = min(res[f"acq_dev_registered_{n}"] for n in names)
    res["acq_dev_stature_error_max_mm"] = worst("acq_dev_stature_error_mm")
    res["acq_dev_bone_error_max_mm"] = worst("acq_dev_bone_error_max_mm")
    res["acq_dev_bone_error_mean_mm"] = worst("acq_dev_bone_error_mean_mm", lambda v: float(np.mean(v)))
    res["acq_dev_seconds_per_take"] = max(res[f"acq_dev_seconds_{n}"] for n in names)
    girth = girth_ratio_errors(models)
    for g, v in girth.items():
        res[f"acq_dev_girth_error_frac_{g}"] = v
    res["acq_dev_girth_error_max_frac"] = math.nan if any(math.isnan(v) for v in girth.values()) \
        else max(girth.values())

    def med(v):
        return float(np.median(v) * 1000) if v else math.nan

    if bu:
        res["acq_dev_bu_joint_error_mm"] = med(bu["all"])
        res["acq_dev_bu_hip_height_bias_mm"] = med(bu["hip_z"])
        res["acq_dev_bu_shoulder_error_mm"] = med(bu["shoulder"])
        for k in ALONG:
            res[f"acq_dev_bu_along_bias_mm_{k}"] = med(bu[k])
    return res


if __name__ == "__main__":
    for k, v in run("--quick" in sys.argv).items():
        print(f"{k:<44} {v}")
