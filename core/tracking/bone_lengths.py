"""Bone lengths from the silhouettes of many frames (beyond the paper).

The paper's acquisition (Section 3) takes the joint locations from the bottom-up
skeletons of the key frames.  On a real, clothed body the visual hull hardly shows a
straight limb's elbow or knee, and the chain cues put them far off (on the shared
realistic takes elbows 94 mm out along the upper arm, hips 62 mm low; see
``benchmarks/bench_dev_acquisition.py``), and bottom-up registers few frames of a
range-of-motion take at all.  Where a limb is bent, though, the silhouettes say where
its joint is: a model whose upper arm is too long cannot fit a bent arm's outline in
every camera.

So here, analysis by synthesis over the frames the acquisition examined:

1. **registration by the model** (:func:`register_frames`): each frame gets the pose
   that best explains its silhouettes, the best of the tracker's heading search from
   the hull's centre refined with its hull limb search (:meth:`Tracker.search`,
   :func:`improve_first_pose`) and, where bottom-up registered the frame, of the pose
   fitted to its skeleton's joints; no chain topology is needed.  A frame counts when
   the model's mean silhouette IoU reaches ``min_confidence``; the others are rejected
   with that reason;
2. **profiles** (:func:`profile_lengths`): the stature and, one group at a time, each
   bone's length (both sides together) is tried at ``2 * steps + 1`` lengths around the
   current one (``2 * later_steps + 1`` in later rounds); at every trial each registered
   frame's pose is re-fitted to its silhouettes (started from the fit at the trial next
   to it towards the current length, as :func:`mocap.core.acquisition.bone_profile.profile_bone_lengths` does for
   the voxel error) and scored by the model-silhouette IoU; the vertex of the
   least-squares parabola through the mean IoUs gives the length.  A later round
   repeats this at a third of the step.  Frames where the limb is straight hardly
   change with its length; the bent ones decide.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..errors import ConfigError
from ..model.body_model import SEGMENTS, BodyModel, Pose

__all__ = ["BoneLengthConfig", "BoneLengthFit", "register_frames", "profile_lengths", "fit_bone_lengths",
           "choose_start", "BONE_CHILDREN"]

_SEG = {name: i for i, name in enumerate(SEGMENTS)}

#: a bone -> the segments whose joint offsets are its length (both sides)
BONE_CHILDREN = {
    "upper_arm": ("r_forearm", "l_forearm"),
    "forearm": ("r_hand", "l_hand"),
    "thigh": ("r_shank", "l_shank"),
    "shank": ("r_foot", "l_foot"),
    "neck": ("head",),
}


#: what may be profiled besides BONE_CHILDREN
_PSEUDO = ("ankle_height", "trunk", "stature")


@dataclass(frozen=True)
class BoneLengthConfig:
    """[bone_lengths]: the body model's stature and bone lengths fitted to the
    silhouettes of the frames the acquisition examined (:mod:`mocap.core.tracking.bone_lengths`)."""

    #: fit the lengths after the acquisition (also the fallback average body's)
    enabled: bool = True
    #: frames fitted, spread over those the acquisition examined
    frames: int = 20
    #: the fewest frames registered by the model; with fewer the lengths are kept
    min_frames: int = 5
    #: a frame is registered by the model when its mean silhouette IoU reaches this
    min_confidence: float = 0.55
    #: profiled, in this order: "ankle_height" (the soles' depth below the ankles: shoes),
    #: "trunk" (the neck and shoulders up the trunk), "stature" (every bone scaled) and
    #: bones of BONE_CHILDREN
    bones: tuple[str, ...] = ("ankle_height", "thigh", "shank", "upper_arm", "forearm")
    #: hold the stature at the visual hull's height (the mean of the most frames within
    #: 2 cm of each other where the registered poses say those frames stand upright, else
    #: each frame's height scaled by how much its pose shortens the model:
    #: :func:`mocap.core.acquisition.stage.stature_from_hull_and_poses`): the model is set to it
    #: after the registration, and a change of the soles, shanks or thighs is taken
    #: back from the trunk, so that the silhouettes split the measured height between
    #: them (the IoU alone let the model grow 4-7 cm taller, bending to fit)
    hull_stature: bool = True
    #: fit the girths to the silhouettes' widths (:func:`mocap.core.tracking.refinement.refine_girths`)
    #: before the frames are judged registered and before each round: a model thinner
    #: than the clothed body would be lengthened into the silhouette wherever that adds
    #: overlap, and the average body's IoU on a heavier subject stays low at any pose
    girths: bool = True
    #: the first round's step between trial lengths, metres (a third of it each round after)
    step_m: float = 0.03
    #: trials each side of the current length
    steps: int = 2
    #: trials each side in the rounds after the first (their steps are a third as long:
    #: the first round's parabola has put each length within about a step of its best)
    later_steps: int = 1
    #: profile rounds
    rounds: int = 2
    #: solver iterations per frame and trial length
    iterations: int = 4
    #: no bone changes by more than this in all, metres
    max_change_m: float = 0.15
    #: the given model (the key-frame acquisition's) is the profiles' start over the
    #: average body only where its frames' IoUs are higher by this many standard errors
    #: of their paired differences (:func:`choose_start`; 0: the higher mean IoU)
    start_margin_se: float = 2.0

    def __post_init__(self):
        object.__setattr__(self, "bones", tuple(self.bones))
        bad = [b for b in self.bones if b not in _PSEUDO and b not in BONE_CHILDREN]
        if bad:
            raise ConfigError(f"[bone_lengths] bones: unknown {', '.join(map(repr, bad))}; valid: "
                              f"{', '.join(map(repr, _PSEUDO + tuple(BONE_CHILDREN)))}")
        if not 1 <= self.min_frames <= self.frames:
            raise ConfigError(f"[bone_lengths] need 1 <= min_frames <= frames, got {self.min_frames} and {self.frames}")
        if not self.start_margin_se >= 0:
            raise ConfigError(f"[bone_lengths] start_margin_se must be >= 0 standard errors, got {self.start_margin_se}")
        if not 0 <= self.min_confidence < 1:
            raise ConfigError(f"[bone_lengths] min_confidence must be in [0, 1), got {self.min_confidence}")
        if not (self.step_m > 0 and self.steps >= 1 and self.later_steps >= 1 and self.rounds >= 1
                and self.iterations >= 1):
            raise ConfigError("[bone_lengths] need step_m > 0 metres and steps, later_steps, rounds, iterations >= 1, "
                              f"got {self.step_m}, {self.steps}, {self.later_steps}, {self.rounds}, {self.iterations}")
        if not self.max_change_m > 0:
            raise ConfigError(f"[bone_lengths] max_change_m must be > 0 metres, got {self.max_change_m}")


@dataclass
class BoneLengthFit:
    """What :func:`fit_bone_lengths` did.

    ``model``: the fitted model (``initial_model`` where nothing was fitted);
    ``frames``: take frame numbers tried; ``confidences``: their mean silhouette IoU at
    the end (at the start for frames not registered); ``registered``: which counted;
    ``changes_m``: bone -> length change (stature: height change), metres;
    ``profiles``: (bone, round) -> (trial changes, mean IoUs); ``message``: one line.
    """

    model: BodyModel
    initial_model: BodyModel
    frames: list = field(default_factory=list)
    confidences: list = field(default_factory=list)
    registered: list = field(default_factory=list)
    changes_m: dict = field(default_factory=dict)
    profiles: dict = field(default_factory=dict)
    poses: list = field(default_factory=list)
    message: str = ""

    @property
    def n_registered(self) -> int:
        return int(sum(self.registered))

    def summary_dict(self) -> dict:
        return {"frames": [int(f) for f in self.frames], "registered": [bool(r) for r in self.registered],
                "confidences": [round(float(c), 4) for c in self.confidences],
                "changes_mm": {k: round(1000 * v, 1) for k, v in self.changes_m.items()},
                "stature_m": round(float(self.model.stature), 4), "message": self.message,
                "poses": [None if p is None else p.to_dict() for p in self.poses]}


# --------------------------------------------------------------------------------------
# one frame's fit


class _Frame:
    """One frame's silhouettes at the tracker's working scale, its images, hull voxels and
    bottom-up result."""

    def __init__(self, tracker, fr):
        self.frame = int(fr.frame)
        self.images = fr.images
        self.raw_masks = fr.masks
        self.masks = tracker._usable(fr.masks)
        self.voxels = fr.voxels
        self.bottom_up = fr.bottom_up


def _iou(model: BodyModel, tracker, pose: Pose, masks) -> float:
    """Mean model-silhouette IoU over the usable cameras (:func:`pose_confidence` without
    its worst-segment part: a smooth score of the whole model)."""
    from .solver import model_masks, pose_confidence

    return pose_confidence(model_masks(model, tracker.rig, pose, tracker.config), masks)


class _FloorTerm:
    """No surface point below the floor: a one-sided residual (floor - z) / ``scale_m``
    for the model's surface samples under ``floor_z_m``.  A silhouette does not say how
    far down a foot reaches (the floor shadow and the shoe's sole touch it), and without
    this the fits sank the feet 2-5 cm into the floor, more so the longer the legs."""

    name = "floor"
    huber = 1e9

    def __init__(self, samples, floor_z_m: float, scale_m: float = 0.005):
        self.samples, self.floor, self.scale = samples, float(floor_z_m), float(scale_m)

    def restart(self) -> None:
        pass

    def residuals(self, posed):
        S = self.samples
        z = posed.world(S.segment, S.local)[:, 2]
        low = np.flatnonzero(z < self.floor)
        X, dX = posed.world_jacobian(S.segment[low], S.local[low])
        return (self.floor - X[:, 2]) / self.scale, -dX[:, 2, :] / self.scale


def _fit(model: BodyModel, tracker, fr: _Frame, pose: Pose, iterations: int,
         floor_z_m: float | None = 0.0) -> tuple[Pose, float]:
    """``pose`` re-fitted to one frame's silhouettes (the silhouette cue, and the floor
    where ``floor_z_m`` is not None), and its mean silhouette IoU."""
    from .cues import FrameData
    from .cues.silhouette import SilhouetteCue
    from .solver import solve_pose

    fd = FrameData(tracker.rig, model, tracker.config, pose, None, None, None, None, fr.masks, None,
                   tracker.samples, fr.frame, tracker.projector)
    term = SilhouetteCue(tracker.config).prepare(fd)
    if term is not None:
        terms = [term] if floor_z_m is None else [term, _FloorTerm(tracker.samples, floor_z_m)]
        pose = solve_pose(model, pose, terms, pose, tracker.config, iterations)
    return pose, _iou(model, tracker, pose, fr.masks)


def register_frames(model: BodyModel, rig, frames: Sequence, tracking_config, *, progress=None
                    ) -> tuple[list[Pose | None], list[float]]:
    """The pose of ``model`` that best explains each frame's silhouettes (a
    :class:`mocap.core.bottomup.frames.FrameResult` each: images, masks, voxels and
    optionally bottom_up), with its mean silhouette IoU; (None, 0) for a frame without
    voxels.  Candidates: the heading search from the hull's centre, and the pose fitted to
    a registered bottom-up skeleton; each refined with the hull limb search."""
    from .limb_search import improve_first_pose
    from .tracker import Tracker, initial_pose_from_joints

    tr = Tracker(model, rig, tracking_config)
    poses, confs = [], []
    for fr in frames:
        f = _Frame(tr, fr)
        cands = []
        if f.voxels is not None and getattr(f.voxels, "count", 0):
            p, c = tr.search(f.images, f.raw_masks, f.voxels, frame=f.frame)
            if p is not None:
                cands.append(improve_first_pose(tr, p, c, f.images, f.raw_masks, f.voxels, f.frame)[0])
            bu = f.bottom_up
            if bu is not None and getattr(bu, "ok", False):
                p0 = initial_pose_from_joints(model, bu.joints)
                p, c = tr.refine(p0, f.images, f.raw_masks, frame=f.frame)
                cands.append(improve_first_pose(tr, p, c, f.images, f.raw_masks, f.voxels, f.frame)[0])
        scored = [(p, _iou(model, tr, p, f.masks)) for p in cands]
        best = max(scored, key=lambda pc: pc[1]) if scored else (None, 0.0)
        poses.append(best[0])
        confs.append(float(best[1]))
        if progress:
            progress(1)
    return poses, confs


# --------------------------------------------------------------------------------------
# profiles


def lengthened(model: BodyModel, bone: str, dl_m: float) -> BodyModel:
    """``model`` with ``bone`` (a key of :data:`BONE_CHILDREN`, both sides) ``dl_m``
    metres longer; with "stature": every joint offset scaled so that the standing height
    grows by about ``dl_m`` (the radii kept); with "trunk": the neck and shoulders
    ``dl_m`` higher up the trunk; with "ankle_height": the soles ``dl_m``
    lower below the ankles (a shoe's sole; the feet's vertical radius)."""
    from ..acquisition.skeleton_fit import model_with_offsets

    if bone == "ankle_height":
        from ..acquisition.shape_fit import with_foot_height
        from ..model.anthropometry import ANTHROPOMETRIC_RATIOS

        # between a barefoot ankle's height and that plus a thick shoe's sole
        bare = ANTHROPOMETRIC_RATIOS["ankle_height"] * model.stature
        return with_foot_height(model, float(np.clip(ankle_height(model) + dl_m, 0.8 * bare, bare + 0.04)))
    o = np.array(model.offset_array)
    if bone == "stature":
        o *= 1.0 + dl_m / model.stature
        o[0] = model.offset_array[0]
    elif bone == "trunk":
        # the neck and the shoulders up the trunk's axis, the hips where they are
        for name in ("neck", "r_upper_arm", "l_upper_arm"):
            o[_SEG[name], 2] += dl_m
    else:
        for name in BONE_CHILDREN[bone]:
            k = _SEG[name]
            n = float(np.linalg.norm(o[k]))
            o[k] *= 1.0 + dl_m / max(n, 1e-9)
    return model_with_offsets(model, o)


#: bones whose length is part of the standing height below the trunk
_BELOW_TRUNK = ("ankle_height", "shank", "thigh")


def _trial(model: BodyModel, bone: str, dl_m: float, keep_stature: bool) -> BodyModel:
    """:func:`lengthened`, and with ``keep_stature`` a bone below the trunk's change
    taken back from the trunk (the neck and shoulders lowered by as much)."""
    m = lengthened(model, bone, dl_m)
    if keep_stature and bone in _BELOW_TRUNK:
        # what the bone really gained (the soles' depth is bounded)
        got = ankle_height(m) - ankle_height(model) if bone == "ankle_height" else dl_m
        m = lengthened(m, "trunk", -got)
    return m


def ankle_height(model: BodyModel) -> float:
    """How far the right sole lies below the right ankle at rest, metres."""
    from ..model.superquadric import SuperQuadric

    i = _SEG["r_foot"]
    unit = model.segments[i].shape
    return float(model.shape_array[i, 1] * SuperQuadric(1.0, 1.0, unit.z0, unit.d, unit.s).max_profile)


def _vertex(deltas: np.ndarray, scores: np.ndarray) -> float:
    """The change at the maximum of the least-squares parabola through (deltas, scores),
    within the trials' range; the best trial where the parabola opens upwards."""
    a2, a1, _ = np.polyfit(deltas, scores, 2)
    if a2 < 0:
        return float(np.clip(-a1 / (2.0 * a2), deltas[0], deltas[-1]))
    return float(deltas[int(np.argmax(scores))])


def profile_lengths(model: BodyModel, rig, frames: Sequence, poses: Sequence[Pose], config: BoneLengthConfig,
                    tracking_config, *, floor_z_m: float | None = 0.0, progress=None
                    ) -> tuple[BodyModel, list[Pose], dict, dict]:
    """The stature and bone lengths (``config.bones``, in order, ``config.rounds``
    rounds) at the maximum of the mean model-silhouette IoU over ``frames`` (with their
    ``poses``), each frame's pose re-fitted at every trial.  Returns (model, the poses
    re-fitted to it, {bone: total change metres}, {(bone, round): (deltas, mean IoUs)})."""
    from .tracker import Tracker

    poses = list(poses)
    changes = {b: 0.0 for b in config.bones}
    profiles = {}
    # the masks at the working scale, the same for every trial model
    fr_ = [_Frame(Tracker(model, rig, tracking_config), fr) for fr in frames]
    for rnd in range(config.rounds):
        if config.girths:
            from .refinement import refine_girths

            model, _scales, _n = refine_girths(model, poses, rig, [fr.masks for fr in frames])
        step = config.step_m / 3 ** rnd
        mid = config.steps if rnd == 0 else config.later_steps
        deltas = step * np.arange(-mid, mid + 1)
        for bone in config.bones:
            trials = [_trial(model, bone, float(d), config.hull_stature) for d in deltas]
            trackers = [Tracker(m, rig, tracking_config) for m in trials]
            fitted: dict = {}
            scores = np.zeros(len(deltas))
            # continuation: from the current length outwards, each trial started from the
            # poses fitted at the trial next to it on the inside
            for j in sorted(range(len(deltas)), key=lambda j: abs(j - mid)):
                start = poses if j == mid else fitted[j - 1 if j > mid else j + 1]
                out = [_fit(trials[j], trackers[j], f, p, config.iterations, floor_z_m) for f, p in zip(fr_, start)]
                fitted[j] = [p for p, _ in out]
                scores[j] = float(np.mean([c for _, c in out]))
            dl = _vertex(deltas, scores)
            lim = config.max_change_m
            dl = float(np.clip(changes[bone] + dl, -lim, lim) - changes[bone])
            profiles[(bone, rnd)] = (deltas.copy(), scores.copy())
            if abs(dl) > 1e-6:
                model = _trial(model, bone, dl, config.hull_stature)
                changes[bone] += dl
                near = int(np.argmin(np.abs(deltas - dl)))
                poses = fitted[near]
            if progress:
                progress(1)
    return model, poses, changes, profiles


def fit_bone_lengths(model: BodyModel, rig, frames: Sequence, config: BoneLengthConfig, tracking_config, *,
                     floor_z_m: float | None = 0.0, alternatives: Sequence[BodyModel] = (),
                     progress=None) -> BoneLengthFit:
    """Register ``frames`` by ``model`` (:func:`register_frames`) and profile the stature
    and bone lengths over the registered ones (:func:`profile_lengths`).  With fewer than
    ``config.min_frames`` registered frames the model is kept and the message says why.
    ``floor_z_m``: the floor's height (no surface point below it; None: no floor).
    ``alternatives``: other starting models (e.g. the average body beside the key-frame
    acquisition's): each is fitted to the frames from the registered poses, and the
    profiles start from whichever explains the silhouettes best (mean IoU).
    Runs on one BLAS thread: the same lengths run to run (and faster on a busy machine).
    ``progress``: called with a number of steps (total :func:`progress_steps`)."""
    from ..bottomup.eigenspace import blas_limit

    with blas_limit(1):
        return _fit_bone_lengths(model, rig, list(frames), config, tracking_config, floor_z_m, list(alternatives),
                                 progress)


def _fit_bone_lengths(model, rig, frames, config, tracking_config, floor_z_m, alternatives, progress):
    from .tracker import Tracker

    numbers = [int(fr.frame) for fr in frames]
    initial = model
    stature = None
    poses, confs = register_frames(model, rig, frames, tracking_config, progress=progress)
    registered_with = model
    if config.hull_stature:
        from ..acquisition.stage import stature_from_hull_and_poses

        heights = [float(np.ptp(np.asarray(fr.voxels.centres)[:, 2]) + fr.voxels.voxel_size)
                   if fr.voxels is not None and getattr(fr.voxels, "count", 0) else np.nan for fr in frames]
        if np.isfinite(heights).any():
            extents = [np.nan if p is None else float(np.ptp(np.concatenate(model.segment_extents(p))))
                       for p in poses]
            stature = stature_from_hull_and_poses(heights, extents, model.stature)

    def at_stature(m):
        for _ in range(3 if stature is not None else 0):  # the radii stay: height grows a little less
            m = lengthened(m, "stature", stature - m.stature)
        return m

    model = at_stature(model)
    starts = [(model, list(poses), list(confs))]
    for alt in alternatives:
        starts.append((at_stature(alt), list(poses), list(confs)))
    scored = []
    for k, (m, ps, cs) in enumerate(starts):
        if floor_z_m is not None or m is not registered_with:
            # the registration's poses know no floor (nor the other model): settle them
            tr = Tracker(m, rig, tracking_config)
            for i, (fr, p) in enumerate(zip(frames, ps)):
                if p is not None:
                    ps[i], cs[i] = _fit(m, tr, _Frame(tr, fr), p, 2 * config.iterations, floor_z_m)
        if config.girths:
            # compared with their girths fitted alike (a model whose radii came from the
            # hull's voxels is not better placed for it), and registered with them: the
            # average body on a clothed or heavier subject, or on silhouettes that hold
            # clutter (footage without plates), explains them poorly at any pose
            from .refinement import refine_girths

            have = [i for i, p in enumerate(ps) if p is not None]
            m, _s, _n = refine_girths(m, [ps[i] for i in have], rig, [frames[i].masks for i in have])
            tr = Tracker(m, rig, tracking_config)
            for i in have:
                ps[i], cs[i] = _fit(m, tr, _Frame(tr, frames[i]), ps[i], config.iterations, floor_z_m)
            starts[k] = (m, ps, cs)
        got = [c for p, c in zip(ps, cs) if p is not None]
        scored.append(float(np.mean(got)) if got else 0.0)
    pick = choose_start(starts, scored, config.start_margin_se)
    model, poses, confs = starts[pick]
    ok = [p is not None and c >= config.min_confidence for p, c in zip(poses, confs)]
    fit = BoneLengthFit(model=initial, initial_model=initial, frames=numbers, confidences=confs, registered=ok,
                        poses=poses)
    n = sum(ok)
    if n < config.min_frames:
        fit.message = (f"bone lengths kept: {n} of {len(frames)} frames registered by the model "
                       f"(silhouette IoU >= {config.min_confidence}), {config.min_frames} needed")
        return fit
    use = [i for i, k in enumerate(ok) if k]
    new, fitted, changes, profiles = profile_lengths(model, rig, [frames[i] for i in use], [poses[i] for i in use],
                                                     config, tracking_config, floor_z_m=floor_z_m, progress=progress)
    tr = Tracker(new, rig, tracking_config)
    for i, p in zip(use, fitted):
        confs[i] = _iou(new, tr, p, _Frame(tr, frames[i]).masks)
        poses[i] = p
    fit.model, fit.changes_m, fit.profiles, fit.confidences, fit.poses = new, changes, profiles, confs, poses
    if stature is not None:
        fit.changes_m = {"stature": stature - initial.stature, **changes}
    parts = ", ".join(f"{k} {1000 * v:+.0f}" for k, v in fit.changes_m.items())
    held = f"; stature {1000 * stature:.0f} mm from the hull" if stature is not None else ""
    if len(starts) > 1:
        held += f"; started from {'the given model' if pick == 0 else f'alternative {pick}'} (start IoUs " + \
            "/".join(f"{v:.3f}" for v in scored) + ")"
    fit.message = (f"bone lengths fitted to the silhouettes of {n} of {len(frames)} frames "
                   f"(mean IoU {np.mean([confs[i] for i in use]):.3f}{held}): {parts} mm")
    return fit


def choose_start(starts, scored, margin_se: float) -> int:
    """Which start the profiles begin from: the best mean IoU (``scored``), except that the
    given model (index 0) must beat the best alternative (the average body, a prior) by
    ``margin_se`` standard errors of the frames' paired IoU differences.  The key-frame
    acquisition's lengths come from bottom-up joints with biases of several centimetres
    on clothed bodies; where the silhouettes explain both starts alike they do not
    vouch for them, and the prior is the safer start."""
    pick = int(np.argmax(scored))
    if pick != 0 or len(starts) < 2 or margin_se <= 0:
        return pick
    alt = 1 + int(np.argmax(scored[1:]))
    d = np.array([a - b for pa, a, pb, b in zip(starts[0][1], starts[0][2], starts[alt][1], starts[alt][2])
                  if pa is not None and pb is not None])
    if d.size < 2:
        return pick
    se = float(np.std(d, ddof=1) / np.sqrt(d.size))
    return 0 if float(np.mean(d)) > margin_se * se else alt


def progress_steps(n_frames: int, config: BoneLengthConfig) -> int:
    """Steps :func:`fit_bone_lengths` reports: one per frame registered, one per bone and round."""
    return n_frames + len(config.bones) * config.rounds


def spread(items: Sequence, n: int) -> list:
    """At most ``n`` of ``items``, spread evenly (first and last kept)."""
    items = list(items)
    if len(items) <= n:
        return items
    idx = np.unique(np.rint(np.linspace(0, len(items) - 1, n)).astype(int))
    return [items[i] for i in idx]



def plot_profiles(fit: BoneLengthFit, path) -> None:
    """One panel per profiled bone: the mean silhouette IoU over the trial length
    changes of every round (mm, relative to the length the round started from, shifted
    by the change before it so that the rounds share one axis), the chosen change marked."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    bones = list(dict.fromkeys(b for b, _ in fit.profiles))
    fig, axes = plt.subplots(1, len(bones), figsize=(3.0 * len(bones), 2.8), squeeze=False)
    for ax, bone in zip(axes[0], bones):
        before = 0.0
        rounds = sorted(r for b, r in fit.profiles if b == bone)
        for r in rounds:
            d, s = fit.profiles[(bone, r)]
            ax.plot(1000 * (before + d), s, "o-", ms=3, label=f"round {r + 1}")
            # where this round moved the length: the parabola's vertex, as fitted
            before += _vertex(d, s)
        ax.axvline(1000 * fit.changes_m.get(bone, 0.0), color="k", lw=0.8, ls="--")
        ax.set_title(f"{bone}: {1000 * fit.changes_m.get(bone, 0.0):+.0f} mm", fontsize=9)
        ax.set_xlabel("length change (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("mean silhouette IoU", fontsize=8)
    axes[0][-1].legend(fontsize=7)
    fig.suptitle(fit.message, fontsize=8)
    fig.tight_layout()
    fig.savefig(str(path), dpi=110)
    plt.close(fig)
