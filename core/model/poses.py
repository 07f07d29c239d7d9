"""``poses.json``: a sequence of body-model poses, one per frame (DESIGN.md, "Outputs").

Format (one JSON object; arrays, not one object per frame, so that a 300-frame take
reads in milliseconds)::

    {
      "format": "mocap.poses", "version": 1,
      "fps": 30.0,                       # frames per second of the take
      "segments": ["trunk", ...],        # core.model.body_model.SEGMENTS, the rotation order
      "frames": [0, 1, 2, ...],          # take frame numbers (0 = first frame), increasing
      "root_translation": [[x, y, z], ...],            # metres, one per frame
      "rotations": [[[rx, ry, rz] x 15], ...],         # rotation vectors, radians
      "confidence": [1.0, ...],          # optional, per frame, 0..1
      "status": ["tracked", ...],        # optional, per frame: "tracked",
                                         # "reinitialised", "uncertain" (posed, low
                                         # confidence) or "failed" (the tracker's)
      "flags": [[], ["touching"], ...],  # optional, per frame: a list of flag names
                                         # (FLAGS; "touching": another person touches
                                         # the subject), empty when none
      "contacts": {"r_foot": [0, 1, ...], "l_foot": [...]},
                                         # optional, per foot (CONTACT_FEET) and frame:
                                         # 1 = the foot is planted (core.animation.contacts)
      "shoulder_shift": [[[x, y, z], [x, y, z]], ...]
                                         # optional, per frame: the right and left
                                         # shoulders' shift from rest, trunk frame, metres
    }

``flags``, ``contacts`` and ``shoulder_shift`` were added without a version change:
readers that do not know them ignore them, and files without them read as none
(``PoseSequence.flags`` / ``PoseSequence.contacts`` None, shoulder shifts zero).

``root_translation``, ``rotations`` and ``shoulder_shift`` are
:class:`~.body_model.Pose` fields per frame.
Every problem raises :class:`PosesError` naming the file and what is wrong.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .body_model import SEGMENTS, Pose
from ..errors import MocapError
from ..io.joints import atomic_write_text

__all__ = ["PoseSequence", "PosesError", "read_poses_json", "write_poses_json", "STATUSES", "FLAGS",
           "CONTACT_FEET"]

#: The per-frame status values a tracker writes.
STATUSES = ("tracked", "reinitialised", "uncertain", "failed")

#: The per-frame flags a tracker may set ("touching": another person touches the subject
#: or is nearer than core.vision.subject's touch distance; its silhouette was cut away).
FLAGS = ("touching",)

#: The feet of ``contacts`` (the last axis of ``PoseSequence.contacts``).
CONTACT_FEET = ("r_foot", "l_foot")

_FORMAT = "mocap.poses"
_VERSION = 1


class PosesError(MocapError):
    """A poses file or pose sequence is invalid."""


@dataclass(frozen=True, eq=False)
class PoseSequence:
    """Poses of a take, frame by frame.

    Attributes
    ----------
    frames : (F,) int array
        Take frame numbers (0-based), strictly increasing.
    root_translation : (F, 3) array
        Pose root translations, metres.
    rotations : (F, 15, 3) array
        Rotation vectors per segment, radians.
    confidence : (F,) array
        Per-frame confidence in [0, 1] (1 when not given).
    fps : float
        Frames per second.
    status : tuple of str, optional
        Per-frame tracking status, one of :data:`STATUSES` (None when not given).
    flags : tuple of tuple of str, optional
        Per-frame flags, each among :data:`FLAGS` (None when not given).
    contacts : (F, 2) bool array, optional
        Foot contacts per frame, :data:`CONTACT_FEET` order (None when not given).
    shoulder_shift : (F, 2, 3) array
        :attr:`Pose.shoulder_shift` per frame, metres (zeros when not given).
    """

    frames: np.ndarray
    root_translation: np.ndarray
    rotations: np.ndarray
    confidence: np.ndarray
    fps: float = 30.0
    status: tuple | None = None
    flags: tuple | None = None
    contacts: np.ndarray | None = None
    shoulder_shift: np.ndarray | None = None

    def __post_init__(self):
        fr = np.asarray(self.frames)
        if fr.ndim != 1 or fr.size == 0:
            raise PosesError(f"a pose sequence needs a non-empty 1-D list of frames, got shape {fr.shape}")
        if not np.all(np.isfinite(fr.astype(float))) or np.any(fr != np.round(fr)):
            raise PosesError("pose sequence frames must be integers")
        fr = fr.astype(np.int64)
        if np.any(np.diff(fr) <= 0):
            raise PosesError("pose sequence frames must be strictly increasing")
        n = fr.size
        tr = np.asarray(self.root_translation, dtype=np.float64)
        rv = np.asarray(self.rotations, dtype=np.float64)
        if tr.shape != (n, 3):
            raise PosesError(f"root_translation must be ({n}, 3) for {n} frames, got {tr.shape}")
        if rv.shape != (n, len(SEGMENTS), 3):
            raise PosesError(f"rotations must be ({n}, {len(SEGMENTS)}, 3), got {rv.shape}")
        sh = np.zeros((n, 2, 3)) if self.shoulder_shift is None else \
            np.asarray(self.shoulder_shift, dtype=np.float64)
        if sh.shape != (n, 2, 3):
            raise PosesError(f"shoulder_shift must be ({n}, 2, 3), got {sh.shape}")
        if not (np.all(np.isfinite(tr)) and np.all(np.isfinite(rv)) and np.all(np.isfinite(sh))):
            raise PosesError("pose sequence contains NaN or infinite values")
        conf = np.ones(n) if self.confidence is None else np.asarray(self.confidence, dtype=np.float64)
        if conf.shape != (n,):
            raise PosesError(f"confidence must have one value per frame ({n}), got {conf.shape}")
        fps = float(self.fps)
        if not (math.isfinite(fps) and fps > 0):
            raise PosesError(f"fps must be a positive number, got {self.fps!r}")
        if self.status is not None:
            st = tuple(str(v) for v in self.status)
            if len(st) != n:
                raise PosesError(f"status must have one value per frame ({n}), got {len(st)}")
            bad = sorted(set(st) - set(STATUSES))
            if bad:
                raise PosesError(f"status values {bad} are not among {list(STATUSES)}")
            object.__setattr__(self, "status", st)
        if self.flags is not None:
            if isinstance(self.flags, (str, bytes)):
                raise PosesError("flags must be a list of lists of flag names, one list per frame")
            fl = []
            for v in self.flags:
                if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
                    raise PosesError(f"flags must hold one list of flag names per frame, got {v!r}")
                fl.append(tuple(str(x) for x in v))
            if len(fl) != n:
                raise PosesError(f"flags must have one list per frame ({n}), got {len(fl)}")
            bad = sorted({x for v in fl for x in v} - set(FLAGS))
            if bad:
                raise PosesError(f"flag values {bad} are not among {list(FLAGS)}")
            object.__setattr__(self, "flags", tuple(fl))
        if self.contacts is not None:
            c = np.asarray(self.contacts)
            if c.shape != (n, len(CONTACT_FEET)):
                raise PosesError(f"contacts must be ({n}, {len(CONTACT_FEET)}), got {c.shape}")
            if not np.all((c == 0) | (c == 1)):
                raise PosesError("contacts must be 0/1 or booleans")
            c = c.astype(bool)
            c.setflags(write=False)
            object.__setattr__(self, "contacts", c)
        for name, arr in (("frames", fr), ("root_translation", tr), ("rotations", rv), ("confidence", conf),
                          ("shoulder_shift", sh)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "fps", fps)

    def __len__(self) -> int:
        return int(self.frames.size)

    def pose(self, i: int) -> Pose:
        """The :class:`Pose` of the i-th entry (not take frame ``i``)."""
        return Pose(self.root_translation[i], self.rotations[i], self.shoulder_shift[i])

    @property
    def contiguous(self) -> bool:
        """True when the frames are consecutive."""
        return bool(np.all(np.diff(self.frames) == 1))

    @classmethod
    def from_poses(cls, poses, frames=None, fps: float = 30.0, confidence=None, status=None,
                   flags=None) -> "PoseSequence":
        """Build from a list of :class:`Pose` (frames default to 0, 1, ...)."""
        poses = list(poses)
        if not poses:
            raise PosesError("a pose sequence needs at least one pose")
        frames = np.arange(len(poses)) if frames is None else np.asarray(frames)
        return cls(frames, np.stack([p.root_translation for p in poses]),
                   np.stack([p.rotations for p in poses]),
                   None if confidence is None else np.asarray(confidence), fps,
                   None if status is None else tuple(status),
                   None if flags is None else tuple(flags),
                   shoulder_shift=np.stack([p.shoulder_shift for p in poses]))

    def flagged(self, name: str) -> np.ndarray:
        """(F,) bool: the frames carrying flag ``name`` (all False without flags)."""
        if self.flags is None:
            return np.zeros(len(self), bool)
        return np.array([name in v for v in self.flags], bool)


def write_poses_json(path, seq: PoseSequence) -> Path:
    """Write ``seq`` to ``path`` (floats as ``repr``, so they read back exactly)."""
    data = {
        "format": _FORMAT, "version": _VERSION, "fps": seq.fps,
        "segments": list(SEGMENTS),
        "frames": [int(f) for f in seq.frames],
        "root_translation": seq.root_translation.tolist(),
        "rotations": seq.rotations.tolist(),
        "confidence": seq.confidence.tolist(),
    }
    if seq.status is not None:
        data["status"] = list(seq.status)
    if seq.flags is not None:
        data["flags"] = [list(v) for v in seq.flags]
    if seq.contacts is not None:
        data["contacts"] = {foot: [int(v) for v in seq.contacts[:, k]] for k, foot in enumerate(CONTACT_FEET)}
    if np.any(seq.shoulder_shift != 0):
        data["shoulder_shift"] = seq.shoulder_shift.tolist()
    return atomic_write_text(path, json.dumps(data, separators=(",", ":")) + "\n")


def read_poses_json(path) -> PoseSequence:
    """Read a ``poses.json`` written by :func:`write_poses_json` (or by hand, same layout)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PosesError(f"{path}: poses file not found; run tracking first or pass the "
                         f"poses.json it wrote") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PosesError(f"{path}: cannot read the poses file ({exc})") from None
    except json.JSONDecodeError as exc:
        raise PosesError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != _FORMAT:
        raise PosesError(f"{path}: not a poses file (expected \"format\": \"{_FORMAT}\")")
    if data.get("version") != _VERSION:
        raise PosesError(f"{path}: poses format version {data.get('version')!r}; this "
                         f"version of the tool reads version {_VERSION}")
    segs = data.get("segments", list(SEGMENTS))
    if list(segs) != list(SEGMENTS):
        raise PosesError(f"{path}: segments {segs} differ from the body model's "
                         f"{list(SEGMENTS)}")
    missing = [k for k in ("frames", "root_translation", "rotations") if k not in data]
    if missing:
        raise PosesError(f"{path}: missing {', '.join(missing)}")
    try:
        return PoseSequence(np.asarray(data["frames"]), np.asarray(data["root_translation"], dtype=float),
                            np.asarray(data["rotations"], dtype=float),
                            None if data.get("confidence") is None else np.asarray(data["confidence"], dtype=float),
                            data.get("fps", 30.0),
                            None if data.get("status") is None else tuple(data["status"]),
                            None if data.get("flags") is None else data["flags"],
                            _contacts(data.get("contacts")),
                            None if data.get("shoulder_shift") is None
                            else np.asarray(data["shoulder_shift"], dtype=float))
    except PosesError as exc:
        raise PosesError(f"{path}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise PosesError(f"{path}: malformed arrays ({exc})") from None


def _contacts(value):
    if value is None:
        return None
    if not isinstance(value, dict) or sorted(value) != sorted(CONTACT_FEET):
        raise PosesError(f"contacts must be an object with the lists {list(CONTACT_FEET)}")
    return np.stack([np.asarray(value[f]) for f in CONTACT_FEET], axis=1)
