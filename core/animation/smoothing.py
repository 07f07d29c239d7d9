"""Temporal smoothing of tracked poses: a zero-lag Butterworth, or a one-euro filter.

Tracking estimates every frame on its own, so its poses jitter from frame to frame.
:func:`smooth_poses` filters the pose *parameters* (not the joint centres), so that the
smoothed poses still belong to the body model and every output (``joints.csv``,
``poses.json``, the Blender action and its exports) agrees:

* the root translation is filtered per axis;
* each segment's rotation is filtered as a unit quaternion made hemisphere-continuous
  from frame to frame (``dot(q_t, q_t-1) >= 0``, a continuous representation; the
  filtered 4-vector is normalised again), then written back as a rotation vector;
* frames whose status is ``"failed"`` carry no measurement (their joints are NaN; the
  run holds the nearest good pose there): runs of at most ``max_gap_frames`` failed
  frames are bridged for the filter (translation linearly, rotations by normalised
  linear quaternion interpolation) and the filter runs over the bridge; longer gaps (and
  gaps in the frame numbers) split the take into pieces filtered on their own.  Failed
  frames keep their poses either way.

``method = "butterworth"`` (default, offline): ``scipy.signal.butter`` + ``sosfiltfilt``,
as Pose2Sim filters its 3-D points: a Butterworth low-pass of order ``order / 2`` run
forward and backward, so the phase lag cancels and the overall order is ``order``
(``order`` must be even; at ``cutoff_hz`` the overall gain is 1/2).
``method = "one_euro"`` (Casiez et al., CHI 2012): causal, for live use; its cutoff
rises with the speed (``one_euro_min_cutoff_hz + one_euro_beta * |speed|``), so slow
motion is smoothed hard and fast motion lags little.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..errors import ConfigError

__all__ = ["SmoothingConfig", "smooth_poses", "smooth_array", "one_euro", "valid_mask",
           "rotvecs_to_continuous_quats", "quats_to_rotvecs"]

METHODS = ("butterworth", "one_euro")


@dataclass(frozen=True)
class SmoothingConfig:
    """[smoothing]: temporal filtering of the tracked poses before they are written."""

    #: filter the poses before writing joints.csv / poses.json / joints.trc
    enabled: bool = True
    #: "butterworth" (zero-lag, offline) or "one_euro" (causal, live)
    method: str = "butterworth"
    #: Butterworth cutoff frequency, Hz
    cutoff_hz: float = 6.0
    #: overall order of the forward-backward Butterworth (even; each pass has order/2)
    order: int = 4
    #: longest run of failed frames bridged by interpolation for the filter
    max_gap_frames: int = 10
    #: one-euro filter: cutoff at rest (Hz), speed coefficient (s/unit), derivative cutoff (Hz)
    one_euro_min_cutoff_hz: float = 6.0
    one_euro_beta: float = 5.0
    one_euro_d_cutoff_hz: float = 1.0

    def __post_init__(self):
        if self.method not in METHODS:
            raise ConfigError(f"[smoothing] method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if not (math.isfinite(self.cutoff_hz) and self.cutoff_hz > 0):
            raise ConfigError(f"[smoothing] cutoff_hz must be > 0, got {self.cutoff_hz}")
        if self.order < 2 or self.order % 2:
            raise ConfigError(f"[smoothing] order must be an even number >= 2, got {self.order}")
        if self.max_gap_frames < 0:
            raise ConfigError(f"[smoothing] max_gap_frames must be >= 0, got {self.max_gap_frames}")
        for k in ("one_euro_min_cutoff_hz", "one_euro_d_cutoff_hz"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"[smoothing] {k} must be > 0, got {v}")
        if not (math.isfinite(self.one_euro_beta) and self.one_euro_beta >= 0):
            raise ConfigError(f"[smoothing] one_euro_beta must be >= 0, got {self.one_euro_beta}")


# --------------------------------------------------------------------------------------
# rotations <-> a continuous representation
# --------------------------------------------------------------------------------------

def rotvecs_to_continuous_quats(rotvec_f3) -> np.ndarray:
    """(F, ..., 3) rotation vectors -> (F, ..., 4) unit quaternions (w, x, y, z), each
    in the hemisphere of the previous frame's (``dot >= 0``)."""
    from scipy.spatial.transform import Rotation

    rv = np.array(rotvec_f3, dtype=np.float64)
    q = Rotation.from_rotvec(rv.reshape(-1, 3)).as_quat()[:, [3, 0, 1, 2]].reshape(rv.shape[:-1] + (4,))
    if len(q) > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        sign = np.concatenate([np.ones((1,) + dots.shape[1:]), np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)])
        q = q * sign[..., None]
    return q


def quats_to_rotvecs(quat_f4) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z; normalised here) -> (..., 3) rotation vectors with
    angles in [0, pi]."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(quat_f4, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return Rotation.from_quat(q.reshape(-1, 4)[:, [1, 2, 3, 0]]).as_rotvec().reshape(q.shape[:-1] + (3,))


# --------------------------------------------------------------------------------------
# filters on arrays
# --------------------------------------------------------------------------------------

def _butter_piece(x: np.ndarray, fps: float, cfg: SmoothingConfig) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    nyq = 0.5 * fps
    if cfg.cutoff_hz >= nyq:
        return x
    sos = butter(cfg.order // 2, cfg.cutoff_hz / nyq, btype="low", output="sos")
    n = len(x)
    padlen = min(3 * (2 * len(sos) + 1), n - 1)
    if n < 4:
        return x
    return sosfiltfilt(sos, x, axis=0, padlen=padlen)


def one_euro(x_f, fps: float, *, min_cutoff_hz: float = 1.0, beta: float = 0.5,
             d_cutoff_hz: float = 1.0) -> np.ndarray:
    """The one-euro filter (Casiez, Roussel & Vogel 2012) along axis 0 of ``x_f`` (F, ...).

    Causal: frame t uses frames <= t only.  Each component's cutoff is
    ``min_cutoff_hz + beta * |dx/dt|`` (its own speed, low-passed at ``d_cutoff_hz``)."""
    x = np.asarray(x_f, dtype=np.float64)
    out = np.empty_like(x)
    if len(x) == 0:
        return out
    dt = 1.0 / float(fps)

    def alpha(cutoff):
        tau = 1.0 / (2.0 * np.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    prev = x[0].copy()
    dprev = np.zeros_like(prev)
    out[0] = prev
    a_d = alpha(d_cutoff_hz)
    for t in range(1, len(x)):
        d = (x[t] - prev) / dt
        dprev = dprev + a_d * (d - dprev)
        a = alpha(min_cutoff_hz + beta * np.abs(dprev))
        prev = prev + a * (x[t] - prev)
        out[t] = prev
    return out


def _filter_piece(x: np.ndarray, fps: float, cfg: SmoothingConfig) -> np.ndarray:
    if cfg.method == "one_euro":
        return one_euro(x, fps, min_cutoff_hz=cfg.one_euro_min_cutoff_hz, beta=cfg.one_euro_beta,
                        d_cutoff_hz=cfg.one_euro_d_cutoff_hz)
    return _butter_piece(x, fps, cfg)


def _pieces(frames: np.ndarray, valid: np.ndarray, max_gap: int):
    """[(lo, hi)] index ranges (hi exclusive) to filter as one: they start and end on a
    valid frame, contain consecutive frame numbers and no run of more than ``max_gap``
    invalid frames."""
    out = []
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return out
    lo = prev = idx[0]
    for i in idx[1:]:
        gap = i - prev - 1
        if gap > max_gap or np.any(np.diff(frames[prev:i + 1]) != 1):
            out.append((lo, prev + 1))
            lo = i
        prev = i
    out.append((lo, prev + 1))
    return out


def _bridge(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear interpolation over the invalid rows of ``x`` (F, ...) between valid ones
    (the piece starts and ends valid)."""
    if valid.all():
        return x
    t = np.arange(len(x))
    good = np.flatnonzero(valid)
    flat = x.reshape(len(x), -1).copy()
    for k in range(flat.shape[1]):
        flat[~valid, k] = np.interp(t[~valid], good, flat[good, k])
    return flat.reshape(x.shape)


def smooth_array(x_f, fps: float, config: SmoothingConfig = SmoothingConfig(), *, valid=None,
                 frames=None) -> np.ndarray:
    """Filter ``x_f`` (F, ...) along its frames with ``config``'s filter.

    Rows where ``valid`` is False are bridged (gaps of up to ``max_gap_frames``) or split
    the signal; they are returned unchanged.  ``frames`` (F,) take frame numbers: a jump
    in them splits the signal too."""
    x = np.asarray(x_f, dtype=np.float64)
    n = len(x)
    valid = np.ones(n, bool) if valid is None else np.asarray(valid, bool)
    frames = np.arange(n) if frames is None else np.asarray(frames)
    out = x.copy()
    for lo, hi in _pieces(frames, valid, config.max_gap_frames):
        v = valid[lo:hi]
        y = _filter_piece(_bridge(x[lo:hi], v), fps, config)
        out[lo:hi][v] = y[v]
    return out


# --------------------------------------------------------------------------------------
# poses
# --------------------------------------------------------------------------------------

def valid_mask(seq) -> np.ndarray:
    """(F,) bool: the frames of a PoseSequence that hold a measured pose (status not
    "failed")."""
    if seq.status is None:
        return np.ones(len(seq), bool)
    return np.array([s != "failed" for s in seq.status], bool)


def smooth_poses(seq, config: SmoothingConfig = SmoothingConfig()):
    """A copy of ``seq`` (:class:`~.poses_io.PoseSequence`) with its root translation and
    every segment's rotation filtered (see the module docstring); ``config.enabled`` is
    not consulted here (the caller decides)."""
    valid = valid_mask(seq)
    fps = float(seq.fps)
    frames = np.asarray(seq.frames)
    tr = smooth_array(seq.root_translation, fps, config, valid=valid, frames=frames)
    rv = np.array(seq.rotations)
    q = rotvecs_to_continuous_quats(rv)
    # bridging interpolates the continuous quaternions: keep failed frames' holds in the
    # hemisphere chain (they are copies of good poses, so they never flip it wrongly)
    qs = smooth_array(q, fps, config, valid=valid, frames=frames)
    rot = quats_to_rotvecs(qs)
    rot[~valid] = rv[~valid]
    tr[~valid] = np.asarray(seq.root_translation)[~valid]
    sh = smooth_array(np.asarray(seq.shoulder_shift).reshape(len(seq), 6), fps, config,
                      valid=valid, frames=frames).reshape(-1, 2, 3)
    sh[~valid] = np.asarray(seq.shoulder_shift)[~valid]
    return replace(seq, root_translation=tr, rotations=rot, shoulder_shift=sh)

