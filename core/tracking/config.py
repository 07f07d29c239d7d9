"""Settings of the tracker (``[tracking]`` in mocap.toml), its statuses and its error."""
from __future__ import annotations

from dataclasses import dataclass

from .cues import available_cues
from ..errors import ConfigError, MocapError

STATUSES = ("tracked", "reinitialised", "uncertain", "failed")


class TrackingError(MocapError):
    """Tracking cannot start or continue (no first pose, bad input)."""


@dataclass(frozen=True)
class TrackingConfig:
    """[tracking]: the tracker (paper Section 4)."""

    #: cues to use, by name (core.tracking.cues registry): "displacement" predicts, "silhouette" and
    #: "motion_residue" correct (the residue is off by default: on the synthetic
    #: benchmark takes it made the joints 1.4-1.7 mm worse, see benchmarks/bench_tracking.py)
    cues: tuple[str, ...] = ("displacement", "silhouette")
    #: the tracker works on the images resized by this factor (flow, silhouettes, residue)
    work_scale: float = 0.5
    #: render the model at this fraction of the working size to register pixels
    render_scale: float = 1.0
    #: mesh resolution of each segment for rendering and silhouette samples
    mesh_around: int = 16
    mesh_along: int = 10
    #: registered pixels kept per segment per camera
    pixels_per_segment: int = 25
    #: DIS optical-flow preset: "ultrafast", "fast" or "medium"
    flow_preset: str = "ultrafast"
    #: finest pyramid level of the flow (0 = full working size; -1 = the preset's own)
    flow_finest_scale: int = 1
    #: flow is computed in the body's bounding box widened by this, working pixels
    flow_margin_px: float = 24.0
    #: pixels whose flow is farther than this from their segment's affine model are dropped
    flow_outlier_px: float = 1.5
    #: masks with fewer interior pixels use their affine model instead of the raw flow
    flow_min_pixels: int = 12
    #: noise of a displacement, pixels
    flow_sigma_px: float = 1.0
    #: Gaussian smoothing of the grey images for the motion residue, pixels
    smooth_sigma_px: float = 1.0
    #: noise of the motion residue, grey levels
    residue_sigma: float = 6.0
    #: surface points tested against each silhouette, and outline points per camera
    silhouette_points: int = 200
    outline_points: int = 100
    #: noise of the silhouette distances, pixels
    silhouette_sigma_px: float = 1.0
    #: weight of outline coverage relative to the inside term
    coverage_weight: float = 1.0
    #: outline points are matched to the model's rim again every this many iterations
    rematch_every: int = 2
    #: outline points farther than this from the model's rim are not matched, pixels
    coverage_max_px: float = 30.0
    #: rim points: |cos| between surface normal and camera ray below this
    rim_cos: float = 0.3
    #: Huber threshold of every cue, in its noise units
    huber: float = 3.0
    #: Gauss-Newton iterations of the prediction and of the correction
    predict_iterations: int = 3
    #: the prediction starts from (and its prior is towards) the pose at t moved on by
    #: this fraction of the last step's motion (a constant-velocity motion model that
    #: does not lag a fast limb or a turn); 0 = from the pose at t (the default: see
    #: mocap.toml for what 1 measured)
    velocity_prior: float = 0.0
    correct_iterations: int = 3
    #: motion prior: whitened residual per radian (and per 0.1 m) of departure from the
    #: prediction (correction) or from the pose at t (prediction)
    prior_weight: float = 3.0
    #: the shoulder girdle: let each shoulder joint move from its rest place in the
    #: trunk (Pose.shoulder_shift), as the clavicle and scapula move it when the arms
    #: rise or reach; off = a rigid trunk (the paper's model, the default: see
    #: mocap.toml for what it measured)
    shoulder_girdle: bool = False
    #: the girdle's prior: standard deviation of each shoulder's shift about its rest
    #: up-down (the shoulder rises some 5-10 cm with the arm overhead), forward-back and
    #: sideways (the clavicle keeps the shoulder's distance from the sternum), metres
    shoulder_shift_sd_m: float = 0.03
    shoulder_shift_forward_sd_m: float = 0.01
    shoulder_shift_lateral_sd_m: float = 0.01
    #: below this confidence (mean silhouette IoU) a frame is re-initialised or failed
    min_confidence: float = 0.7
    #: try the bottom-up stages when the confidence drops
    reinitialise: bool = True
    #: when the bottom-up stages give no pose: search headings of the standing model at
    #: the visual hull's centre, fitted to the silhouettes (0 = never)
    search_headings: int = 8
    #: Gauss-Newton iterations per heading of that search
    search_iterations: int = 25
    #: frames between two such searches while the track stays lost
    search_every: int = 10
    #: the search's best heading faces the way the face is seen (core.tracking.facing): where the
    #: head's skin, camera by camera, says the body is the other way round (correlation
    #: below -face_min_r) the best heading facing the other way wins if its cue agrees
    face_cue: bool = True
    #: how decisive that cue must be (a correlation over the cameras, 0..1)
    face_min_r: float = 0.4
    #: while the poses are "uncertain" (below min_confidence, above min_pose_confidence),
    #: frames between two re-initialisation attempts after one that found nothing (on
    #: real footage every frame is uncertain and bottom-up keeps failing: half the time)
    reinit_every: int = 10
    #: in a frame below min_confidence, try each upper arm and thigh turned by this many
    #: degrees (forwards, backwards, out, in), refined, and keep what explains the
    #: silhouettes better (a limb the local correction cannot reach: an arm raised fast);
    #: 0 = off
    limb_search_deg: float = 0.0
    #: in a frame still below min_confidence after the limb searches, try the trunk turned
    #: about its long axis over the legs by +-1 and +-2 times this many degrees, refined,
    #: keep what explains the silhouettes better and search the limbs' hull hypotheses again
    #: from it (hips and shoulders turned apart, which the one rigid trunk cannot follow: a
    #: kick); 0 = off (see mocap.toml for what 20 measured)
    trunk_search_deg: float = 0.0
    #: Gauss-Newton iterations per such limb candidate (and per hull limb hypothesis)
    limb_search_iterations: int = 2
    #: every frame, move each limb to where the visual hull's part that the rest of the
    #: model does not explain is (core.tracking.limb_search), refined, kept where it explains the
    #: silhouettes better; directions tried per bone; the margin (m) by which the other
    #: segments explain hull voxels; the least gain of explained voxels that is refined,
    #: as a fraction of the limb's (upper and lower segment) volume
    hull_limb_search: bool = True
    hull_limb_directions: int = 200
    hull_limb_margin_m: float = 0.03
    hull_limb_min_gain: float = 0.25
    #: a camera's mask with fewer foreground pixels than this is unusable this frame
    min_mask_pixels: int = 150
    #: a pose below min_confidence but with at least this confidence is "uncertain"
    #: (kept, and a first pose starts the track; re-initialisation keeps being tried),
    #: lower is "failed"; real footage with poor silhouettes; 1.0 = never "uncertain"
    min_pose_confidence: float = 0.3
    #: track(): carve every frame's hull, pick the subject (core.vision.subject.select_subject,
    #: chained frame to frame) and cut the masks to it (core.vision.subject.subject_masks: false
    #: foreground and other persons out); frames where another person touches the subject
    #: get the flag "touching" in poses.json
    subject_masks: bool = True
    #: track(): when the track only holds (``steady_frames`` frames in a row at
    #: min_confidence or more) after a poorer start, or after a re-initialisation, the
    #: start is tracked again backwards from there (until the backward track meets the
    #: forward one: every joint within half restart_jump_m), and those frames take its
    #: poses unless their mean confidence is more than 0.01 lower (a wrong first pose,
    #: e.g. the body turned the wrong way round, that a re-initialisation corrected
    #: later); 0 = off
    steady_frames: int = 8
    #: with steady_frames: the first step whose searches moved a joint by more than this
    #: (metres; the scorer's "lost" distance: a limb that far off was lost), or the last
    #: of the jumps that follow it each within steady_frames steps, is a restart point
    #: too, when the track holds from there and was poorer before; 0 = off
    restart_jump_m: float = 0.15

    def __post_init__(self):
        known = available_cues()
        bad = [c for c in self.cues if c not in known]
        if bad:
            raise ConfigError(f"[tracking] cues: unknown cue(s) {', '.join(bad)}; "
                              f"registered cues: {', '.join(known)}")
        if not self.cues:
            raise ConfigError("[tracking] cues: choose at least one cue")
        if not 0.1 <= self.render_scale <= 1.0:
            raise ConfigError(f"[tracking] render_scale must be in [0.1, 1], got {self.render_scale}")
        if not 0 <= self.face_min_r <= 1:
            raise ConfigError(f"[tracking] face_min_r must be in [0, 1], got {self.face_min_r}")
        if not 0.1 <= self.work_scale <= 1.0:
            raise ConfigError(f"[tracking] work_scale must be in [0.1, 1], got {self.work_scale}")
        if self.flow_preset not in ("ultrafast", "fast", "medium"):
            raise ConfigError(f"[tracking] flow_preset must be ultrafast, fast or medium, got {self.flow_preset!r}")
        for k in ("mesh_around", "mesh_along", "pixels_per_segment", "silhouette_points", "outline_points"):
            if getattr(self, k) < 3:
                raise ConfigError(f"[tracking] {k} must be >= 3, got {getattr(self, k)}")
        for k in ("flow_sigma_px", "residue_sigma", "silhouette_sigma_px", "huber", "smooth_sigma_px",
                  "flow_outlier_px"):
            if not getattr(self, k) > 0:
                raise ConfigError(f"[tracking] {k} must be > 0, got {getattr(self, k)}")
        if self.predict_iterations < 0 or self.correct_iterations < 0:
            raise ConfigError("[tracking] iteration counts must be >= 0")
        if self.prior_weight < 0 or self.coverage_weight < 0:
            raise ConfigError("[tracking] weights must be >= 0")
        for k in ("shoulder_shift_sd_m", "shoulder_shift_forward_sd_m", "shoulder_shift_lateral_sd_m"):
            if not getattr(self, k) > 0:
                raise ConfigError(f"[tracking] {k} must be > 0, got {getattr(self, k)}")
        if not 0 <= self.min_confidence <= 1:
            raise ConfigError(f"[tracking] min_confidence must be in [0, 1], got {self.min_confidence}")
        if not 0 <= self.velocity_prior <= 1.5:
            raise ConfigError(f"[tracking] velocity_prior must be in [0, 1.5], got {self.velocity_prior}")
        if self.restart_jump_m < 0:
            raise ConfigError(f"[tracking] restart_jump_m must be >= 0 (0 = off), got {self.restart_jump_m}")
        if self.steady_frames < 0:
            raise ConfigError(f"[tracking] steady_frames must be >= 0 (0 = off), got {self.steady_frames}")

    def stages(self) -> dict[str, list[str]]:
        known = available_cues()
        return {s: [c for c in self.cues if known[c] == s] for s in ("predict", "correct")}
