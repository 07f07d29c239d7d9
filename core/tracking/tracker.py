"""Tracking the pose frame to frame with motion and spatial cues (paper Section 4, Fig. 8).

For each step t -> t+1 (:class:`Tracker.step`):

1. **register** pixels to body segments at t: the model's meshes at the pose of t are
   rasterised into every camera (:func:`register_pixels`, at ``render_scale``), which gives
   per-pixel segment labels and, by interpolation inside each triangle, the 3-D point seen
   at each pixel; a sample of each segment's pixels is kept, in the segment's own frame;
2. **predict** the pose at t+1 from the motion cues (``stage = "predict"``, by default the
   pixel displacement of every segment mask in every camera,
   :mod:`~mocap.core.tracking.cues.displacement`): Gauss-Newton on the linearised projection of
   the articulated model, the Kalman-like prediction, started from (and with its prior
   towards) the pose at t moved on by the last step's motion (``velocity_prior``);
3. **correct** the prediction with the spatial cues at t+1 (``stage = "correct"``: the
   silhouette distance and coverage, :mod:`~mocap.core.tracking.cues.silhouette`, and optionally
   each segment's motion residue, :mod:`~mocap.core.tracking.cues.motion_residue`, off by default
   because it made the synthetic benchmark worse), i.e. minimise the per-segment,
   per-camera energy; a weak motion prior keeps directions that no cue sees (a hand's
   twist) at the prediction;
4. score the result: the **confidence** is the smaller of the mean IoU between the model
   rendered at the new pose and the silhouettes and the worst segment's fraction of
   surface points inside them (0 when no camera has a usable mask); below
   ``min_confidence`` the tracker tries to **re-initialise** from the bottom-up stages
   (skeleton -> :func:`mocap.core.acquisition.pose_fit.fit_pose_to_joints` -> silhouette
   refinement), failing that from a heading search of the standing model at the visual
   hull's centre (:meth:`Tracker.search`), and keeps whichever pose explains the
   silhouettes better, but not a re-initialisation that turns the body round (more than
   90 degrees from the tracked heading) unless the face says so
   (:meth:`Tracker._turned_round_unseen`: a front/back mirror image casts nearly the same
   silhouettes and can score higher).

The first pose comes from the same two sources (the paper set it by hand): :func:`track`
tries them on the first frames until one fits, and tracks the frames before it backwards.
Each frame gets a status: ``"tracked"``, ``"reinitialised"``, ``"uncertain"`` (confidence
below ``min_confidence`` but at least ``min_pose_confidence``, nothing better found: the
pose is kept and tracking goes on from it; real footage with poor silhouettes) or
``"failed"`` (lower still).  Priors: a weak motion prior (``prior_weight``: the
correction stays near the prediction in directions no cue sees, such as a hand's twist);
no joint limits (the paper, Section 5.3, found restricting joints fragile).  Every frame
each limb is also tried where the visual hull's part that the rest of the model leaves
unexplained is (:mod:`~mocap.core.tracking.limb_search`, ``hull_limb_search``): the way back for
a limb that the flow lost or that started folded into the trunk's silhouette.  In a frame
still below ``min_confidence`` after that, the trunk can also be tried turned about its
long axis over the legs (``trunk_search_deg``, off by default,
:func:`~mocap.core.tracking.limb_search.turn_trunk`): hips and shoulders that turn apart (a
kick) leave the one rigid trunk's heading behind.

Entry points: :func:`track` (a prepared take -> :class:`TrackResult`), :func:`track_iter`
(the same as a generator, one :class:`StepResult` per frame), :func:`track_take` (a take
folder -> ``joints.csv``, ``poses.json``, ``joints.trc`` and a ``report/``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

import numpy as np

from ..model.body_model import SEGMENTS, BodyModel, Pose
from .cues import FrameData, PosedModel, RigProjector, apply_increment, make_cue
from ..bottomup.eigenspace import blas_limit
from ..errors import MocapError
from ..model.poses import PoseSequence
from .config import STATUSES, TrackingConfig, TrackingError
from .solver import model_masks, pose_confidence, pose_offset, register_pixels, solve_pose, surface_samples

__all__ = ['TrackingConfig', 'TrackingError', 'Continuation', 'StepResult', 'TrackResult', 'Tracker', 'register_pixels', 'surface_samples', 'model_masks', 'track_iter', 'track', 'STATUSES']


# ------------------------------------------------------------------------ the tracker
@dataclass(frozen=True, eq=False)
class StepResult:
    """One tracked frame.

    Attributes
    ----------
    frame : int
    pose : Pose
    joints : (15, 3) array, world metres (NaN before the first pose)
    confidence : float in [0, 1]
    status : str, one of :data:`STATUSES`
    predicted : Pose or None, the prediction before correction
    seconds : dict, time per part of the step
    """

    frame: int
    pose: Pose
    joints: np.ndarray
    confidence: float
    status: str
    predicted: Pose | None = None
    seconds: dict = field(default_factory=dict)
    #: metres: the largest joint move this step's searches made (0: none, or a
    #: re-initialisation); a large one brought back a limb the track had lost
    search_jump_m: float = 0.0


def _gray(images):
    import cv2

    return [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) if im.ndim == 3 else np.asarray(im, np.uint8) for im in images]


def _smooth(gray, sigma):
    import cv2

    return [cv2.GaussianBlur(g.astype(np.float32), (0, 0), sigma) for g in gray]


class Tracker:
    """Frame-to-frame tracker of one take (holds the state between steps).

    Parameters
    ----------
    model : BodyModel
    rig : Rig
        Cameras at the size of the images passed to :meth:`start` / :meth:`step`.
    config : TrackingConfig
    """

    def __init__(self, model: BodyModel, rig, config: TrackingConfig = TrackingConfig()):
        self.model = model
        self.config = config
        self.scale = config.work_scale
        self.rig = rig if self.scale == 1.0 else rig.replace_cameras([c.scaled(self.scale) for c in rig])
        self.projector = RigProjector(self.rig)
        st = config.stages()
        self.predict_cues = [make_cue(n, config) for n in st["predict"]]
        self.correct_cues = [make_cue(n, config) for n in st["correct"]]
        self.samples = surface_samples(model, config.mesh_around, config.mesh_along)
        self.pose: Pose | None = None
        self._gray = self._smooth = self._reg = None
        self._last_search = -10 ** 9
        self._last_failed_reinit = -10 ** 9   # frame of the last re-initialisation that found nothing
        self._reinit_misses = 0               # such attempts in a row
        self._velocity = None                 # (48,) increments of the last step's motion
        self.last_frame: FrameData | None = None

    # -- inputs
    def _images(self, images):
        """Grey images at the working scale."""
        import cv2

        g = _gray(images)
        if self.scale == 1.0:
            return g
        return [cv2.resize(im, cam.size, interpolation=cv2.INTER_AREA) for im, cam in zip(g, self.rig)]

    def _usable(self, masks):
        """Masks at the working scale; None where a mask is missing or degenerate."""
        import cv2

        out = []
        for m, cam in zip(masks, self.rig):
            if m is None:
                out.append(None)
                continue
            m = np.asarray(m, dtype=bool)
            n = np.count_nonzero(m)
            if not self.config.min_mask_pixels <= n <= 0.6 * m.size:
                out.append(None)
                continue
            if self.scale != 1.0:
                m = cv2.resize(m.astype(np.uint8) * 255, cam.size, interpolation=cv2.INTER_AREA) > 127
            out.append(m)
        return out

    def _frame_data(self, frame, gray, smooth, masks, pose_prev):
        return FrameData(self.rig, self.model, self.config, pose_prev, self._gray, gray, self._smooth,
                         smooth, masks, self._reg, self.samples, frame, self.projector)

    def refine(self, pose: Pose, images, masks, *, frame: int = 0, iterations: int | None = None) -> tuple[Pose, float]:
        """Fit ``pose`` to one frame's silhouettes alone (no motion): for a first pose or
        a re-initialisation.  Returns (pose, confidence)."""
        masks = self._usable(masks)
        from .cues.silhouette import SilhouetteCue

        fd = FrameData(self.rig, self.model, self.config, pose, None, self._images(images), None, None, masks,
                       None, self.samples, frame, self.projector)
        term = SilhouetteCue(self.config).prepare(fd)
        if term is not None:
            n = iterations if iterations is not None else 3 * max(self.config.correct_iterations, 1)
            pose = solve_pose(self.model, pose, [term], pose, self.config, n)
        mm = model_masks(self.model, self.rig, pose, self.config)
        return pose, pose_confidence(mm, masks, self.projector, PosedModel.of(self.model, pose), self.samples)

    def search(self, images, masks, voxels, *, frame: int = 0) -> tuple[Pose | None, float]:
        """A first pose without the bottom-up stages: the standing model at the centre of
        the visual hull (``voxels``), turned to ``search_headings`` headings, each fitted to
        the silhouettes; the best fit (highest confidence) wins.  Returns (pose, confidence),
        (None, 0) without voxels."""
        cfg = self.config
        if voxels is None or getattr(voxels, "count", 0) == 0 or cfg.search_headings <= 0:
            return None, 0.0
        xy = np.asarray(voxels.centres)[:, :2].mean(axis=0)
        found = []
        for k in range(cfg.search_headings):
            start = self.model.standing_pose(xy, heading_rad=2 * np.pi * k / cfg.search_headings)
            found.append(self.refine(start, images, masks, frame=frame, iterations=cfg.search_iterations))
        best = max(found, key=lambda pc: pc[1])
        if cfg.face_cue:
            best = self._facing_the_face(best, found, images, masks)
        return best

    def _facing_the_face(self, best, found, images, masks):
        """``best``, or the most confident candidate turned the other way round when the
        face (core.tracking.facing) says ``best`` faces backwards and that one the right way: the
        silhouettes cannot tell a body from its front/back mirror image."""
        from .facing import face_score, front_of_joints
        from ..io.joints import JOINTS

        head = JOINTS.index("head")

        def head_and_front(pose):
            J = self.model.joints(pose)
            return J[head], front_of_joints(J)

        h_best, f_best = head_and_front(best[0])
        if not face_score(self.rig, images, masks, h_best, f_best) < -self.config.face_min_r:
            return best
        for pose, conf in sorted(found, key=lambda pc: -pc[1]):
            h, f = head_and_front(pose)
            # only the other way round is scored (the skin windows are the costly part)
            if f @ f_best < 0 and face_score(self.rig, images, masks, h, f) > self.config.face_min_r:
                return pose, conf
        return best

    def start(self, pose: Pose, images, *, frame: int = 0, before: Pose | None = None) -> None:
        """Set the pose of the first frame (and its images); ``before``: the pose of the
        frame before it, when known (the step from it is the motion the first prediction
        carries on)."""
        self.pose = pose
        self._velocity = None if before is None else pose_offset(before, pose)
        self._gray = self._images(images)
        self._smooth = _smooth(self._gray, self.config.smooth_sigma_px)
        self._reg, _ = register_pixels(self.model, self.rig, pose, self.config, seed=frame)

    def step(self, images, masks, *, frame: int = 0, bottom_up: Callable[[], object] | None = None,
             hull: Callable[[], object] | None = None) -> StepResult:
        """Track from the previous frame to this one (``images`` BGR, ``masks`` bool).

        ``bottom_up`` (optional) returns this frame's BottomUpResult on demand, for a
        re-initialisation when the confidence drops; ``hull`` its visual hull, for the
        heading search (:meth:`search`) when the bottom-up stages fail too.
        """
        if self.pose is None:
            raise TrackingError("Tracker.step before Tracker.start: give the tracker a first pose")
        cfg = self.config
        sec = {}
        t0 = time.perf_counter()
        gray = self._images(images)
        smooth = _smooth(gray, cfg.smooth_sigma_px)
        masks = self._usable(masks)
        prev = self.pose
        fd = self._frame_data(frame, gray, smooth, masks, prev)
        t1 = time.perf_counter()
        sec["images"] = t1 - t0
        terms = [t for t in (c.prepare(fd) for c in self.predict_cues) if t is not None]
        t2 = time.perf_counter()
        sec["prepare_predict"] = t2 - t1
        ref = prev
        if self._velocity is not None and cfg.velocity_prior > 0:
            ref = apply_increment(prev, cfg.velocity_prior * self._velocity)
        pred = solve_pose(self.model, ref, terms, ref, cfg, cfg.predict_iterations) if terms else ref
        t3 = time.perf_counter()
        sec["predict"] = t3 - t2
        terms = [t for t in (c.prepare(fd) for c in self.correct_cues) if t is not None]
        t4 = time.perf_counter()
        sec["prepare_correct"] = t4 - t3
        pose = solve_pose(self.model, pred, terms, pred, cfg, cfg.correct_iterations) if terms else pred
        t5 = time.perf_counter()
        sec["correct"] = t5 - t4
        reg, mm = register_pixels(self.model, self.rig, pose, cfg, seed=frame)
        conf = pose_confidence(mm, masks, self.projector, PosedModel.of(self.model, pose), self.samples)
        t6 = time.perf_counter()
        sec["render"] = t6 - t5
        if conf < cfg.min_confidence and cfg.limb_search_deg > 0 and terms:
            from .limb_search import turn_limbs

            pose, conf, reg, mm = turn_limbs(self, pose, conf, reg, mm, terms, masks, frame)
            sec["limb_search"] = time.perf_counter() - t6
            t6 = time.perf_counter()
        searched = pose
        if cfg.hull_limb_search and terms and hull is not None:
            from .limb_search import improve_limbs

            pose, conf, reg, mm = improve_limbs(self, pose, conf, reg, mm, terms, masks, frame, hull(), base=pred,
                                                iterations=cfg.correct_iterations)
            sec["hull_limb_search"] = time.perf_counter() - t6
            t6 = time.perf_counter()
        if conf < cfg.min_confidence and cfg.trunk_search_deg > 0 and terms:
            # still poorly explained after the limbs' searches: the trunk's heading
            from .limb_search import improve_limbs, turn_trunk

            turned = pose
            pose, conf, reg, mm = turn_trunk(self, pose, conf, reg, mm, terms, masks, frame)
            if pose is not turned and cfg.hull_limb_search and hull is not None:
                # the limbs' hull hypotheses again, from the turned trunk
                pose, conf, reg, mm = improve_limbs(self, pose, conf, reg, mm, terms, masks, frame, hull(),
                                                    iterations=cfg.correct_iterations)
            sec["trunk_search"] = time.perf_counter() - t6
            t6 = time.perf_counter()
        # segments that a search moved (the trunk's, the hull limb search's hypotheses)
        jumped = np.flatnonzero(np.any(np.asarray(pose.rotations) != np.asarray(searched.rotations), axis=1))
        jump_m = (float(np.max(np.linalg.norm(self.model.joints(pose) - self.model.joints(searched), axis=1)))
                  if jumped.size else 0.0)
        status = "tracked"
        if conf < cfg.min_confidence:
            status = "uncertain" if conf >= cfg.min_pose_confidence else "failed"
            # an "uncertain" pose (real footage whose silhouettes cannot be matched better)
            # tries the bottom-up stages again only reinit_every frames after an attempt
            # that found nothing, twice and four times that after two and three such
            # attempts since the last that found something; a "failed" one every frame
            wait = cfg.reinit_every * 2 ** min(max(self._reinit_misses - 1, 0), 2)
            backoff = status == "uncertain" and abs(frame - self._last_failed_reinit) < wait
            if cfg.reinitialise and not backoff:
                cand = self._reinitialise(pose, images, masks, bottom_up, frame) if bottom_up else None
                if (cand is None or cand[1] < cfg.min_confidence) and hull is not None \
                        and frame - self._last_search >= cfg.search_every:
                    self._last_search = frame
                    try:
                        found = self.search(images, masks, hull(), frame=frame)
                    except MocapError:
                        found = (None, 0.0)
                    if found[0] is not None and (cand is None or found[1] > cand[1]):
                        cand = found
                if cand is not None and cand[1] > conf and cand[1] >= cfg.min_confidence \
                        and not self._turned_round_unseen(pose, cand[0], images, masks):
                    pose, conf = cand
                    reg, mm = register_pixels(self.model, self.rig, pose, cfg, seed=frame)
                    status = "reinitialised"
                    self._reinit_misses = 0
                else:
                    self._last_failed_reinit = frame
                    self._reinit_misses += 1
            sec["reinitialise"] = time.perf_counter() - t6
        # the motion of this step, for the next prediction (not across a jump)
        self._velocity = None if status == "reinitialised" else pose_offset(prev, pose)
        if self._velocity is not None and jumped.size:
            self._velocity.reshape(-1)[(3 + 3 * jumped[:, None] + np.arange(3)).reshape(-1)] = 0.0
        self.last_frame = fd
        self.pose = pose
        self._gray, self._smooth, self._reg = gray, smooth, reg
        sec["total"] = time.perf_counter() - t0
        return StepResult(frame, pose, self.model.joints(pose), conf, status, pred, sec,
                          0.0 if status == "reinitialised" else jump_m)

    def _turned_round_unseen(self, pose: Pose, cand: Pose, images, masks) -> bool:
        """True when ``cand`` faces more than 90 degrees away from ``pose`` (no body turns
        round between two frames; a front/back mirror image casts nearly the same
        silhouettes, so a re-initialisation can score it higher) and the face
        (core.tracking.facing, ``face_cue``) does not say that ``pose`` faces backwards or
        ``cand`` the right way (``face_min_r``); False without the face cue."""
        if not self.config.face_cue:
            return False
        from .facing import face_score, front_of_joints
        from ..io.joints import JOINTS

        J0, J1 = self.model.joints(pose), self.model.joints(cand)
        f0, f1 = front_of_joints(J0), front_of_joints(J1)
        if not (np.all(np.isfinite(f0)) and np.all(np.isfinite(f1))) or f0 @ f1 >= 0:
            return False
        head = JOINTS.index("head")
        r = self.config.face_min_r
        if face_score(self.rig, images, masks, J0[head], f0) < -r:
            return False
        return not face_score(self.rig, images, masks, J1[head], f1) > r

    def _reinitialise(self, pose, images, masks, bottom_up, frame):
        try:
            bu = bottom_up()
        except MocapError:
            return None
        if bu is None or not getattr(bu, "ok", False):
            return None
        start = initial_pose_from_joints(self.model, bu.joints, initial=pose)
        return self.refine(start, images, masks, frame=frame)


def initial_pose_from_joints(model: BodyModel, joints_j3, *, initial: Pose | None = None) -> Pose:
    """A pose whose joint centres fit ``joints_j3`` (15, 3) (acquisition's skeleton fit)."""
    from ..acquisition.pose_fit import fit_pose_to_joints

    pose, _rms = fit_pose_to_joints(model, np.asarray(joints_j3, dtype=np.float64), initial=initial)
    return pose


# ------------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class TrackResult:
    """A tracked take.

    Attributes
    ----------
    poses : PoseSequence (with per-frame confidence and status)
    joints : (F, 15, 3) array, world metres (NaN for frames before the first pose)
    confidence : (F,) array in [0, 1]
    status : tuple of str, one of :data:`STATUSES` per frame
    timings : dict, seconds per part summed over the frames, plus "frames" and "wall"
    """

    poses: PoseSequence
    joints: np.ndarray
    confidence: np.ndarray
    status: tuple
    timings: dict

    @property
    def frames(self) -> np.ndarray:
        return self.poses.frames

    @property
    def fps(self) -> float:
        """Frames per second of the whole run (images read, silhouettes, hull, tracking)."""
        return self.timings.get("frames", 0) / max(self.timings.get("wall", 0.0), 1e-9)

    def summary_dict(self) -> dict:
        """Counts per status, confidence and speed (for summary.json and the CLI)."""
        counts = {k: int(sum(s == k for s in self.status)) for k in STATUSES}
        conf = np.asarray(self.confidence, dtype=float)
        line = (f"{len(self.status)} frames: " + ", ".join(f"{v} {k}" for k, v in counts.items() if v)
                + f"; mean confidence {float(np.nanmean(conf)) if conf.size else 0.0:.2f}, {self.fps:.1f} frames/s")
        return {"frames": len(self.status), "status": counts,
                "confidence_mean": float(np.nanmean(conf)) if conf.size else 0.0,
                "confidence_min": float(np.nanmin(conf)) if conf.size else 0.0,
                "fps": round(self.fps, 2), "line": line}

    def summary(self) -> str:
        return "tracking: " + self.summary_dict()["line"]


@dataclass(frozen=True)
class FrameInput:
    """What :func:`track_iter` needs per frame: BGR images, bool masks (None: unusable),
    and optionally callables returning the frame's BottomUpResult and its visual hull
    (both only computed when the tracker needs a new first pose)."""

    frame: int
    images: list
    masks: list
    bottom_up: Callable[[], object] | None = None
    hull: Callable[[], object] | None = None     # the frame's Voxels, on demand
    flags: tuple = ()                             # e.g. ("touching",), into poses.json


@dataclass(frozen=True, eq=False)
class Continuation:
    """Where an earlier track of the same take stopped, for a track that goes on from
    there as if it had not stopped (a run tracked in checkpointed chunks,
    :mod:`mocap.core.run.resume`): ``pose`` was tracked at ``frame``, the frame just
    before the ones to track now; ``before`` is the pose of the frame before that, whose
    step to ``pose`` is the motion the next prediction carries on (None: no motion known,
    e.g. ``pose`` was a re-initialisation)."""

    frame: int
    pose: Pose
    before: Pose | None = None


def track_iter(model: BodyModel, rig, frames: Iterable[FrameInput], config: TrackingConfig = TrackingConfig(),
               *, initial_pose: Pose | None = None, follow: Continuation | None = None) -> Iterator[StepResult]:
    """Track a sequence of frames; yields one :class:`StepResult` per frame.

    Without ``initial_pose`` the first pose comes from the bottom-up stages: each frame's
    ``bottom_up()`` is tried until one registers (earlier frames are "failed" with NaN
    joints and confidence 0).  With ``follow`` the first of ``frames`` is its frame: the
    tracker starts from its pose and images there (that frame is not refined and yields
    nothing), and every later frame is a step from the one before.
    """
    tracker = Tracker(model, rig, config)
    nan_j = np.full((len(SEGMENTS), 3), np.nan)
    frames = iter(frames)
    if follow is not None:
        fi = next(frames, None)
        if fi is None or int(fi.frame) != int(follow.frame):
            raise TrackingError(f"a continued track must begin at frame {follow.frame}, the frame it follows")
        tracker.start(follow.pose, fi.images, frame=fi.frame, before=follow.before)
    for fi in frames:
        with blas_limit(1):
            res = _track_one(tracker, model, fi, initial_pose, nan_j)
        if res is not None:
            yield res


def _track_one(tracker: Tracker, model: BodyModel, fi: FrameInput, initial_pose, nan_j):
    if tracker.pose is None:
        t0 = time.perf_counter()
        pose = initial_pose
        status = "tracked"
        if pose is None:
            bu = None
            if fi.bottom_up is not None:
                try:
                    bu = fi.bottom_up()
                except MocapError:
                    bu = None
            if bu is not None and getattr(bu, "ok", False):
                pose = initial_pose_from_joints(model, bu.joints)
                pose, conf = tracker.refine(pose, fi.images, fi.masks, frame=fi.frame)
            else:
                conf = 0.0
            if (pose is None or conf < tracker.config.min_confidence) and fi.hull is not None:
                try:
                    found = tracker.search(fi.images, fi.masks, fi.hull(), frame=fi.frame)
                except MocapError:
                    found = (None, 0.0)
                if found[0] is not None and found[1] > conf:
                    pose, conf = found
            cfg = tracker.config
            if pose is not None and conf < cfg.min_confidence and cfg.hull_limb_search and fi.hull is not None:
                from .limb_search import improve_first_pose

                pose, conf = improve_first_pose(tracker, pose, conf, fi.images, fi.masks, fi.hull(), fi.frame)
            need = min(cfg.min_confidence, cfg.min_pose_confidence)
            if pose is None or conf < need:
                return StepResult(fi.frame, model.standing_pose(), nan_j, 0.0, "failed", None,
                                  {"total": time.perf_counter() - t0})
            status = "reinitialised" if conf >= tracker.config.min_confidence else "uncertain"
            tracker.start(pose, fi.images, frame=fi.frame)
            return StepResult(fi.frame, pose, model.joints(pose), conf, status, None,
                              {"total": time.perf_counter() - t0})
        pose, conf = tracker.refine(pose, fi.images, fi.masks, frame=fi.frame)
        tracker.start(pose, fi.images, frame=fi.frame)
        return StepResult(fi.frame, pose, model.joints(pose), conf, status, None,
                          {"total": time.perf_counter() - t0})
    return tracker.step(fi.images, fi.masks, frame=fi.frame, bottom_up=fi.bottom_up, hull=fi.hull)


def collect(steps: list[StepResult], fps: float, wall: float, flags: dict | None = None) -> TrackResult:
    """Pack step results into a :class:`TrackResult` (frames before the first pose take
    the first pose, with confidence 0).  ``flags``: take frame -> tuple of flag names
    (e.g. "touching"), written per frame into poses.json."""
    if not steps:
        raise TrackingError("no frames were tracked")
    first_ok = next((i for i, s in enumerate(steps) if np.all(np.isfinite(s.joints))), None)
    if first_ok is None:
        raise TrackingError("the tracker never found a first pose: the bottom-up stages registered no "
                            "frame; check the silhouettes (mocap run writes them) or pass an initial pose")
    poses = [s.pose if i >= first_ok else steps[first_ok].pose for i, s in enumerate(steps)]
    conf = np.array([s.confidence for s in steps])
    status = tuple(s.status for s in steps)
    fl = None
    if flags is not None:
        fl = tuple(tuple(flags.get(int(s.frame), ())) for s in steps)
    seq = PoseSequence.from_poses(poses, frames=[s.frame for s in steps], fps=fps, confidence=conf,
                                  status=status, flags=fl)
    timings: dict = {}
    for s in steps:
        for k, v in s.seconds.items():
            timings[k] = timings.get(k, 0.0) + v
    timings["frames"] = len(steps)
    timings["wall"] = wall
    return TrackResult(seq, np.stack([s.joints for s in steps]), conf, status, timings)


def track(prep, model: BodyModel, config: TrackingConfig = TrackingConfig(), *, initial_pose: Pose | None = None,
          progress=False, frames=None, overlap: bool = True, follow: Continuation | None = None) -> TrackResult:
    """Track a prepared take (:func:`mocap.core.vision.prepare.prepare_take`).

    ``progress``: True for a tqdm bar (frames/s), or a callback ``progress(fraction,
    message)`` (as :mod:`mocap.core.run` passes), or False.

    Silhouettes are computed from every frame; the visual hull and the bottom-up stages
    only for the first pose and for re-initialisations.  Without ``initial_pose`` the
    track starts at the first frame the bottom-up stages register, and the frames before
    it are then tracked backwards from there (the tracker is symmetric in time), so they
    get poses too instead of staying "failed".  Likewise a poor start that the track only
    recovers from later (``steady_frames``) is tracked again backwards from where the
    track holds (or from a re-initialisation after which it holds, :func:`restart_points`),
    until it meets the forward track (:func:`_track_back`), and kept unless that explains
    the silhouettes clearly worse.

    ``overlap``: the next frames' silhouettes, hull and subject masks are made in a
    background thread while the tracker works on the current frame (:func:`run_ahead`);
    the same results as without (False: one thread, the frames one after the other).

    ``follow`` (a :class:`Continuation`, not with ``initial_pose``): the track goes on
    from an earlier one that stopped at the frame before ``frames``: the tracker starts
    from that frame's pose and images (its subject found where that pose stands), the
    first frame is a step like any other, and nothing is tracked again backwards, so the
    poses join the earlier ones without the jump of a fresh start.
    """
    from ..bottomup.registration import bottom_up as run_bottom_up
    from ..io.frames import prefetch_frames, run_ahead
    from ..vision.silhouettes import segment_frames

    from ..vision.subject import select_subject, subject_masks

    bu_cfg = prep.config.bottom_up
    vol = prep.carver.volume
    centre = 0.5 * (np.asarray(vol.lo[:2]) + np.asarray(vol.hi[:2]))
    frame_list = list(prep.frames if frames is None else frames)
    if follow is not None and initial_pose is not None:
        raise TrackingError("track: give initial_pose or follow, not both")
    seconds = {"read": 0.0, "silhouettes": 0.0, "hull": 0.0, "bottom_up": 0.0}
    # what the frames' producer (inputs(), perhaps in its own thread) measures
    made = {"read": 0.0, "silhouettes": 0.0, "hull": 0.0}

    flags: dict = {}

    def lazy(masks, voxels=None):
        # the visual hull and the bottom-up stages only run when the tracker asks
        cache = {} if voxels is None else {"voxels": voxels}

        def hull():
            if "voxels" not in cache:
                t0 = time.perf_counter()
                vox = prep.carver.carve_frame(masks, allow_empty=True).voxels
                if vox.count:
                    # the subject's part of the hull (as core.bottomup.frames.frame_stages cuts it)
                    vox = select_subject(vox, None, centre_xy=centre).voxels
                cache["voxels"] = vox
                seconds["hull"] += time.perf_counter() - t0
            return cache["voxels"]

        def bu():
            v = hull()
            t1 = time.perf_counter()
            out = (run_bottom_up(v, config=bu_cfg, max_voxels=prep.config.visual_hull.max_voxels)
                   if v.count else None)
            seconds["bottom_up"] += time.perf_counter() - t1
            return out
        return bu, hull

    def inputs(order, start_xy=None):
        prev_sel = None
        t0 = time.perf_counter()
        # the next frames decode in a thread while this one is tracked ("read" = waiting)
        for f, imgs in prefetch_frames(prep.take, order, prep.scale):
            t1 = time.perf_counter()
            masks = list(segment_frames(prep.models, imgs).masks)
            made["read"] += t1 - t0
            made["silhouettes"] += time.perf_counter() - t1
            subject, fl = None, ()
            if config.subject_masks:
                t2 = time.perf_counter()
                full = prep.carver.carve_frame(masks, allow_empty=True).voxels
                if full.count:
                    sel = select_subject(full, prev_sel, centre_xy=centre if start_xy is None else start_xy)
                    prev_sel, subject = sel, sel.voxels
                    fl = ("touching",) if sel.touching else ()
                    masks = subject_masks(prep.rig, masks, full, subject)
                else:
                    subject = full
                made["hull"] += time.perf_counter() - t2
            flags.setdefault(int(f), fl)
            yield FrameInput(f, imgs, masks, *lazy(masks, subject), flags=fl)
            t0 = time.perf_counter()

    def frames_in(order, start_xy=None):
        return run_ahead(inputs(order, start_xy), depth=2) if overlap else inputs(order, start_xy)

    if follow is None:
        it = track_iter(model, prep.rig, frames_in(frame_list), config, initial_pose=initial_pose)
    else:
        # the subject of the followed frame: the one standing where its pose's pelvis is
        it = track_iter(model, prep.rig, frames_in([follow.frame] + frame_list, model.joints(follow.pose)[0, :2]),
                        config, follow=follow)
    bar = None
    report = progress if callable(progress) else None
    if progress and report is None:
        from tqdm import tqdm

        bar = tqdm(total=len(frame_list), desc="tracking", unit="frame")
    steps = []
    t0 = time.perf_counter()
    for s in it:
        steps.append(s)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(conf=f"{s.confidence:.2f}", status=s.status, refresh=False)
        if report is not None:
            fps = len(steps) / max(time.perf_counter() - t0, 1e-9)
            report(len(steps) / max(len(frame_list), 1),
                   f"tracking frame {s.frame}: {s.status}, confidence {s.confidence:.2f}, {fps:.1f} frames/s")
    first = next((i for i, s in enumerate(steps) if np.all(np.isfinite(s.joints))), None)
    if first is not None and first > 0 and follow is None:
        # backwards from the first pose to the start of the take
        back = list(track_iter(model, prep.rig, frames_in(frame_list[first::-1]), config,
                               initial_pose=steps[first].pose))
        for k, s in enumerate(back[1:], start=1):
            steps[first - k] = s
            if bar is not None:
                bar.set_postfix(conf=f"{s.confidence:.2f}", status=f"{s.status} (backwards)", refresh=True)
    for k in restart_points(steps, config.min_confidence, config.steady_frames if follow is None else 0,
                            jump_m=config.restart_jump_m)[:2]:
        # the start tracked again backwards from where the track holds, until the two
        # tracks meet (the same poses from there on: the rest is not tracked again, and
        # an earlier restart point is still tried); kept unless it explains the
        # silhouettes clearly worse (it joins the rest of the take without the jump of a
        # re-initialisation)
        back, met = _track_back(model, prep.rig, frames_in(frame_list[k::-1]), config, steps, k,
                                0.5 * config.restart_jump_m)
        if back and (len(back) == k or met) and (np.mean([s.confidence for s in back])
                                                 >= np.mean([s.confidence for s in steps[k - len(back):k]]) - 0.01):
            for j, s in enumerate(back, start=1):
                steps[k - j] = s
            if bar is not None:
                bar.set_postfix(conf=f"{steps[k - len(back)].confidence:.2f}", status="start tracked backwards",
                                refresh=True)
            if not met:
                break
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close()
    res = collect(steps, prep.take.fps, wall, flags if config.subject_masks else None)
    for k, v in made.items():
        seconds[k] += v
    res.timings.update(seconds)
    # frames/s without decoding the image files (which depends on the storage format)
    res.timings["wall_without_read"] = wall - seconds["read"]
    return res


def _track_back(model, rig, frames, config, steps, k: int, meet_m: float) -> tuple[list, bool]:
    """Track ``frames`` (step ``k``'s frame, then the ones before it, latest first) from
    ``steps[k]``'s pose.  Returns the backward steps of the frames before ``k`` (latest
    first) and whether the track stopped where it met the forward one: a step whose joints
    all lie within ``meet_m`` metres of the forward step of its frame (not included;
    ``meet_m`` 0: never, every frame is tracked)."""
    it = track_iter(model, rig, frames, config, initial_pose=steps[k].pose)
    out: list = []
    try:
        next(it, None)                        # frame k itself, refined again
        for i, s in enumerate(it, start=1):
            fwd = steps[k - i].joints
            if meet_m > 0 and np.all(np.isfinite(s.joints)) and np.all(np.isfinite(fwd)) and \
                    float(np.linalg.norm(s.joints - fwd, axis=1).max()) < meet_m:
                return out, True
            out.append(s)
        return out, False
    finally:
        it.close()
        close = getattr(frames, "close", None)
        if close is not None:
            close()


def restart_points(steps, min_confidence: float, run: int, *, jump_m: float = 0.0) -> list[int]:
    """Where the start of a track is worth tracking again backwards, latest first: the
    step indices ``k > 0`` from which ``run`` steps in a row have a pose with confidence
    >= ``min_confidence``, the steps before having a lower mean confidence, and that are
    either the first such index (the track holds from there after a poorer start), a
    re-initialisation (status "reinitialised": the tracker replaced its pose, e.g. a body
    turned the wrong way round, and the poses before it may be wrong as well) or, with
    ``jump_m`` > 0, the first step whose searches moved a joint by more than ``jump_m``
    metres (``search_jump_m``: a limb of the first pose that the track carried wrong until
    the hull limb search brought it back, e.g. an arm upside down), or the last of the
    jumps that follow it each within ``run`` steps of the one before (the track did not
    hold in between: the searches brought back one limb after another).  Empty when
    ``run`` is 0."""
    if run <= 0:
        return []
    conf = np.array([s.confidence for s in steps], float)
    ok = np.array([bool(np.all(np.isfinite(s.joints))) and s.confidence >= min_confidence for s in steps])
    status = [getattr(s, "status", "") for s in steps]
    holds = [i for i in range(len(steps) - run + 1) if ok[i:i + run].all()]
    jumps = [i for i, s in enumerate(steps) if i > 0 and jump_m > 0 and getattr(s, "search_jump_m", 0.0) > jump_m]
    # the start's jumps: the first and each that follows the one before within ``run``
    # steps (the track did not hold in between: each search brought back another limb)
    first_jump = jumps[0] if jumps else None
    for j in jumps[1:]:
        if j - first_jump >= run:
            break
        first_jump = j
    out = [i for n, i in enumerate(holds)
           if i > 0 and (n == 0 or status[i] == "reinitialised" or i == first_jump)
           and conf[:i].mean() < conf[i:i + run].mean()]
    return out[::-1]
