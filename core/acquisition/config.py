"""Settings of model acquisition (``[acquisition]`` in mocap.toml) and its error.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import ConfigError, MocapError

__all__ = ['AcquisitionConfig', 'AcquisitionError']


class AcquisitionError(MocapError):
    """Model acquisition cannot proceed (too few usable key frames, bad input)."""

#: the segment whose offset is a profiled bone: the profile re-fits the rotations of the
#: bone and this child and scores their voxels only (a bent joint moves the child's
#: voxels across it as the bone lengthens; the end segment further on, a hand or a foot,
#: is a poor super-quadric whose pose has many local minima of similar cost, and scoring
#: it made the heaviest subject's upper arm come out 5 mm longer)
_PROFILE_CHILD = {"upper_arm": "forearm", "forearm": "hand", "thigh": "shank", "shank": "foot"}


# --------------------------------------------------------------------------------------
# Configuration and result
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class AcquisitionConfig:
    """[acquisition]: the body model from key frames (paper Section 3, Figures 7, 9, 10)."""

    #: key frames to use (registered frames, spread in time and pose; the paper: 20)
    n_key_frames: int = 20
    #: fewer usable key frames than this is an error
    min_key_frames: int = 5
    #: statures searched: the limb-length estimate +- this fraction
    stature_search_frac: float = 0.08
    #: number of statures searched
    stature_steps: int = 9
    #: skeleton-model fitting: pose <-> joint locations rounds (at most)
    skeleton_iterations: int = 10
    #: voxel-model fitting: pose <-> super-quadric rounds (at most)
    shape_iterations: int = 5
    #: stop a loop when the RMS residual improves by less than this, metres
    tolerance_m: float = 0.0002
    #: a key-frame bone more than this fraction off the bone's median length: its distal
    #: joint is not used (a limb cut short or run long by bottom-up)
    bone_outlier_frac: float = 0.15
    #: ankles of flat feet on the floor (heel down: some floor contact behind the ankle)
    #: at the anthropometric ankle height above it (the visual hull swells above the
    #: feet and lifts the bottom-up ankles; a raised heel lifts the ankle for real), and
    #: the model's soles that far below its ankles (fit_voxel_model's ``foot_height_m``)
    floor_ankles: bool = True
    #: fit the shoulder joints' positions in the trunk (false: keep the anthropometric
    #: prior at the subject's stature; bottom-up places shoulders too far out along the arm)
    fit_shoulders: bool = False
    #: weight of the bottom-up shoulder joints in the skeleton-model fit (others: 1)
    shoulder_weight: float = 0.2
    #: one length per left/right pair of bones (upper arm, forearm, thigh, shank)
    symmetric: bool = True
    #: boundary voxel centres lie this many voxels inside the surface (they are kept when
    #: their centre is inside the body)
    surface_offset_voxels: float = 0.5
    #: also refine the joint locations in the voxel-model fit (the bottom-up skeleton's
    #: joints can be biased; the voxels of bent limbs say where the joints are)
    voxel_joints: bool = True
    #: voxel-model fit: the voxels within this many radii of an elbow, knee, wrist,
    #: ankle, shoulder or hip (where two segments' voxels mix) are not fitted
    joint_zone: float = 1.0
    #: voxel-model fit: each joint location moves at most this far from the skeleton
    #: model's, metres (a straight limb's joint is seen only through its pinch; 0: no limit)
    voxel_joint_max_move_m: float = 0.01
    #: voxel-model fit: the joint locations' step from the skeleton model's, scaled by
    #: this (over-relaxation: > 1 speeds up the slow pose <-> joints alternation)
    voxel_joint_relax: float = 1.5
    #: acquire_prepared: fit the voxel model with the hull loss (the visual hull is a
    #: superset of the body: it bounds the body only where a silhouette edge does)
    hull_loss: bool = True
    #: hull loss: weight of residuals outside the model of voxels where no silhouette
    #: edge bounds the body in the voxel's direction
    outside_weight: float = 0.1
    #: hull loss: a voxel is on the body's surface where a camera's silhouette edge bounds
    #: the body within this angle of the voxel's direction from its segment's axis
    tight_deg: float = 20.0
    #: hull loss: scale of the Cauchy loss on residuals outside the model, voxels (the
    #: hull's phantom volume is a heavy tail of voxels far outside the body)
    robust_voxels: float = 0.5
    #: hull loss: pull (metres of residual per unit of log(y0 / x0)) towards the average
    #: body's cross-section shape, for directions no silhouette bounds
    aspect_weight: float = 0.003
    #: voxel-model fit: bones ("upper_arm", "forearm", "thigh", "shank") whose lengths
    #: are set at the minimum of the voxel-model error over the length, the bone's and
    #: its child segment's poses re-fitted at each trial length
    #: (:func:`profile_bone_lengths`), trials ``profile_step_m`` apart, two each way
    profile_bones: tuple[str, ...] = ("upper_arm",)
    profile_step_m: float = 0.01
    #: how many times the profile and the round after it are done (the benchmark's
    #: heaviest upper arm: +13.5 mm without, +9.7 after one, +5 .. +6.5 after two)
    profile_rounds: int = 2
    #: voxel-model fit: pull (metres of residual per unit of taper s) towards the
    #: average body's taper of each segment (0.002 left the benchmark's heaviest shanks
    #: at taper -0.1 instead of -0.45, their radii 10-12 % small, once the raised feet's
    #: shanks were posed right; 0.006: radii within 8 %)
    taper_weight: float = 0.006
    #: hull loss: a limb's tight voxel's residual is its distance from the segment's axis
    #: along the normal of the silhouette plane that bounds it, less the cross-section's
    #: extent that way (false: along the voxel's own direction, which overestimates the
    #: radii at the corners of the polygon that a few cameras' planes make around a limb)
    tangent_planes: bool = True
    #: boundary voxel centres lie surface_offset_voxels x the largest component (along the
    #: grid's axes) of the surface's normal inside it (a voxel has an empty face neighbour
    #: where its centre is less than that deep); false: surface_offset_voxels everywhere,
    #: which holds only under faces of the grid (0.29 voxel under a diagonal plane)
    depth_from_normal: bool = True
    #: acquire_take: run bottom-up on every n-th frame of the take (a take of fewer
    #: than 4 x n_key_frames frames is examined whole: see :meth:`frames_to_examine`)
    frame_stride: int = 2
    #: acquire_take: examine at most this many frames (0 = all)
    max_frames: int = 0
    #: acquire_take: key frames drawn in the report (model over the voxels and images)
    report_frames: int = 4
    #: acquire_prepared: with fewer registered frames than min_key_frames, use the average
    #: body (default_model) at the stature measured from the subject's hull height instead
    #: of failing (said in the summary: "default model"); false (the default): raise
    #: AcquisitionError, saying how many frames registered and why the others did not
    fallback_default_model: bool = False
    #: with ``floor_ankles`` and at least this many key-frame ankles put above the floor
    #: (flat feet), the other ankles (raised feet) give the poses only the shank's
    #: direction, not its length (:func:`direction_only_ankles`); 0: all used as joints
    floor_ankles_min: int = 4
    #: a key-frame distal joint dropped by ``bone_outlier_frac`` still gives its bone's
    #: direction to the key frame's pose (a stand-in at the model's bone length; the bone
    #: lengths are not fitted to it): a limb whose distal joint is lost is not left
    #: straight by the pose fit (a raised leg's shank, a hand lost to the trunk).  Off by
    #: default: on the benchmark's subjects it fixes a raised leg's shank (radius error
    #: 0.36 -> 0.10, thigh 21 -> 2 mm) but the stature then comes out up to 18 mm short
    #: (small biases of every part that a misfitted shank used to hide)
    outlier_directions: bool = False
    #: key-frame elbows placed by a pinch or bend of the arm's chain give the poses only
    #: the upper arm's direction (not its length) where at least this many key-frame
    #: elbows were placed where the upper arm's and the forearm's axes meet (the pinch /
    #: bend elbows lie 1-4 cm too far down the arm: the chain starts below the shoulder,
    #: where the arm leaves the trunk); 0: always used as joints
    axes_elbows_min: int = 4
    #: weight an "axes" elbow (where the two segments' axes meet) by sin^2 of the arm's
    #: bend in the skeleton-model fit (its error along the arm grows as cot(bend))
    elbow_bend_weights: bool = True

    def frames_to_examine(self, frames) -> list:
        """The frames of a take's selection that bottom-up examines for key frames.

        Every ``frame_stride``-th frame, but never a stride that leaves fewer than
        2 x ``n_key_frames`` frames to choose from: a short take (a capture session's
        20 static key poses) is examined whole.  At most ``max_frames`` (0 = all).
        """
        frames = list(frames)
        stride = min(self.frame_stride, max(1, len(frames) // (2 * self.n_key_frames)))
        frames = frames[::stride]
        return frames[:self.max_frames] if self.max_frames else frames

    def __post_init__(self):
        if self.n_key_frames < 1:
            raise ConfigError(f"[acquisition] n_key_frames must be >= 1, got {self.n_key_frames}")
        if not 1 <= self.min_key_frames <= self.n_key_frames:
            raise ConfigError("[acquisition] need 1 <= min_key_frames <= n_key_frames, got "
                              f"{self.min_key_frames} and {self.n_key_frames}")
        if not 0 <= self.stature_search_frac < 0.5:
            raise ConfigError(f"[acquisition] stature_search_frac must be in [0, 0.5), got {self.stature_search_frac}")
        if self.stature_steps < 1:
            raise ConfigError(f"[acquisition] stature_steps must be >= 1, got {self.stature_steps}")
        for name in ("skeleton_iterations", "shape_iterations", "report_frames", "max_frames",
                     "axes_elbows_min", "floor_ankles_min", "profile_rounds"):
            if getattr(self, name) < 0:
                raise ConfigError(f"[acquisition] {name} must be >= 0, got {getattr(self, name)}")
        if self.frame_stride < 1:
            raise ConfigError(f"[acquisition] frame_stride must be >= 1, got {self.frame_stride}")
        if self.tolerance_m < 0:
            raise ConfigError(f"[acquisition] tolerance_m must be >= 0, got {self.tolerance_m}")
        for name in ("joint_zone", "voxel_joint_max_move_m", "robust_voxels", "aspect_weight",
                     "taper_weight", "profile_step_m"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"[acquisition] {name} must be >= 0, got {getattr(self, name)}")
        bad = [b for b in self.profile_bones if b not in _PROFILE_CHILD]
        if bad:
            raise ConfigError(f"[acquisition] profile_bones: unknown bone(s) {bad}; "
                              f"choose from {sorted(_PROFILE_CHILD)}")
        if self.profile_bones and not self.profile_step_m > 0:
            raise ConfigError(f"[acquisition] profile_step_m must be > 0, got {self.profile_step_m}")
        if not self.voxel_joint_relax > 0:
            raise ConfigError(f"[acquisition] voxel_joint_relax must be > 0, got {self.voxel_joint_relax}")
        if not 0 <= self.outside_weight <= 1:
            raise ConfigError(f"[acquisition] outside_weight must be in [0, 1], got {self.outside_weight}")
        if not 0 < self.tight_deg <= 90:
            raise ConfigError(f"[acquisition] tight_deg must be in (0, 90] degrees, got {self.tight_deg}")
