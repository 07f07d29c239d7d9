"""Joint-centre files: ``joints.csv`` (DESIGN.md) and OpenSim / Pose2Sim ``.trc``.

``joints.csv``: header ``frame,joint,x,y,z``, one row per frame and joint, world metres
(the calibration's frame, Z up).  A joint that a frame lacks (tracking failed) is written
with empty coordinates so that the scorer counts it as missing.

``.trc``: OpenSim's marker format, in metres, in OpenSim's Y-up frame obtained from our
Z-up world by the same axis cycle Pose2Sim uses (trc X = world Y, trc Y = world Z,
trc Z = world X), so that files from both tools line up in OpenSim.
"""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

from ..errors import MocapError

__all__ = ["JointsFileError", "JOINTS", "write_joints_csv", "read_joints_csv", "write_trc", "read_trc", "atomic_write_text"]

class JointsFileError(MocapError):
    """A joints.csv / .trc file cannot be read."""


#: Joint names in the order of every (F, 15, 3) joint array (DESIGN.md).
JOINTS = ("pelvis", "neck", "head", "r_shoulder", "r_elbow", "r_wrist", "l_shoulder", "l_elbow",
          "l_wrist", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle")

#: Bones drawn between joint centres (indices into JOINTS).
SKELETON_EDGES = ((0, 1), (1, 2), (1, 3), (3, 4), (4, 5), (1, 6), (6, 7), (7, 8),
                  (0, 9), (9, 10), (10, 11), (0, 12), (12, 13), (13, 14))


def atomic_write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` via a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "w", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise MocapError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def _check(frames, joints_fj3, names):
    frames = np.asarray(frames, dtype=np.int64).reshape(-1)
    J = np.asarray(joints_fj3, dtype=np.float64)
    if J.ndim != 3 or J.shape[2] != 3 or J.shape[0] != frames.size or J.shape[1] != len(names):
        raise MocapError(f"joint array must be (frames={frames.size}, joints={len(names)}, 3); got {J.shape}")
    return frames, J


def write_joints_csv(path, frames, joints_fj3, names=JOINTS) -> Path:
    """Write joints (F, J, 3) world metres for the given frame numbers; NaN = missing."""
    frames, J = _check(frames, joints_fj3, names)
    lines = ["frame,joint,x,y,z"]
    for fi, fr in enumerate(frames):
        for ji, n in enumerate(names):
            p = J[fi, ji]
            if np.all(np.isfinite(p)):
                lines.append(f"{fr},{n},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}")
            else:
                lines.append(f"{fr},{n},,,")
    return atomic_write_text(path, "\n".join(lines) + "\n")


def read_joints_csv(path, names=JOINTS) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``joints.csv`` -> (frames (F,), joints (F, J, 3)) with NaN for missing.

    Rows naming an unknown joint are ignored; empty coordinates mean missing.  Raises
    :class:`JointsFileError` (naming the file and the line) for anything else: not a CSV
    with the header ``frame,joint,x,y,z``, a frame that is not a whole number, a
    coordinate that is not a number, a row with too few fields.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        raise JointsFileError(f"{path}: joints file not found") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise JointsFileError(f"{path}: cannot read the joints file ({exc}); expected a UTF-8 CSV "
                              f"with the header 'frame,joint,x,y,z'") from None
    if not rows or not {"frame", "joint", "x", "y", "z"} <= set(rows[0]):
        raise JointsFileError(f"{path}: expected a header 'frame,joint,x,y,z' and at least one row")
    index = {n: i for i, n in enumerate(names)}
    parsed, seen = [], set()
    for line, r in enumerate(rows, start=2):
        fr, joint = r.get("frame"), r.get("joint")
        if fr is None or joint is None or any(r.get(c) is None for c in "xyz"):
            raise JointsFileError(f"{path}: line {line} has fewer than 5 fields (frame,joint,x,y,z)")
        try:
            fv = float(fr)
        except ValueError:
            raise JointsFileError(f"{path}: line {line}: frame {fr!r} is not a number") from None
        if not math.isfinite(fv) or fv != int(fv) or not 0 <= fv < 2 ** 62:
            raise JointsFileError(f"{path}: line {line}: frame {fr!r} is not a whole number >= 0")
        seen.add(int(fv))
        j = index.get(joint.strip())
        if j is None:
            continue
        vals = [r[c].strip() for c in "xyz"]
        if all(v == "" for v in vals):
            xyz = None
        else:
            try:
                xyz = [float(v) for v in vals]
            except ValueError:
                raise JointsFileError(f"{path}: line {line}: coordinates {vals} are not numbers "
                                      f"(leave all three empty for a missing joint)") from None
        parsed.append((int(fv), j, xyz))
    frames = sorted(seen)
    fpos = {fr: i for i, fr in enumerate(frames)}
    J = np.full((len(frames), len(names), 3), np.nan)
    for fr, j, xyz in parsed:
        if xyz is not None:
            J[fpos[fr], j] = xyz
    return np.array(frames, dtype=np.int64), J


_ZUP_TO_TRC = np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], dtype=np.float64)


def write_trc(path, frames, joints_fj3, fps: float, names=JOINTS) -> Path:
    """Write an OpenSim ``.trc`` (metres, Y up, see the module docstring)."""
    frames, J = _check(frames, joints_fj3, names)
    if not (fps > 0 and math.isfinite(fps)):
        raise MocapError(f"frame rate must be positive, got {fps}")
    path = Path(path)
    Y = J @ _ZUP_TO_TRC.T
    n = len(names)
    start = int(frames[0]) + 1 if frames.size else 1
    head = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{fps:.2f}\t{fps:.2f}\t{frames.size}\t{n}\tm\t{fps:.2f}\t{start}\t{frames.size}",
        "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(n)),
        "",
    ]
    body = []
    for fi, fr in enumerate(frames):
        vals = "\t".join("" if not np.isfinite(v) else f"{v:.6f}" for v in Y[fi].reshape(-1))
        body.append(f"{int(fr) + 1}\t{fr / fps:.6f}\t{vals}")
    return atomic_write_text(path, "\n".join(head + body) + "\n")


def read_trc(path) -> tuple[list[str], np.ndarray, np.ndarray, float]:
    """Read a ``.trc`` written by :func:`write_trc` -> (names, frames, joints Z-up, fps).

    Raises :class:`JointsFileError` (naming the file and the line) for a file that is not
    such a ``.trc``: a missing header line, a bad frame rate, a row of the wrong length or
    with values that are not numbers.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise JointsFileError(f"{path}: TRC file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise JointsFileError(f"{path}: cannot read the TRC file ({exc})") from None
    if len(lines) < 5 or not lines[0].startswith("PathFileType") or not lines[3].startswith("Frame#"):
        raise JointsFileError(f"{path}: not a TRC file (expected 'PathFileType' on line 1, the rates "
                              f"on line 3 and 'Frame#' on line 4, as write_trc and OpenSim write)")
    try:
        fps = float(lines[2].split("\t")[0])
    except ValueError:
        raise JointsFileError(f"{path}: line 3: the data rate {lines[2].split(chr(9))[0]!r} is not a number") from None
    if not (math.isfinite(fps) and fps > 0):
        raise JointsFileError(f"{path}: line 3: the data rate must be a positive number, got {fps}")
    names = [n for n in lines[3].split("\t")[2:] if n]
    if not names:
        raise JointsFileError(f"{path}: line 4 names no marker")
    frames, data = [], []
    width = 3 * len(names)
    for no, ln in enumerate(lines[5:], start=6):
        if not ln.strip():
            continue
        parts = ln.split("\t")
        vals = parts[2:2 + width]
        if len(parts) < 2 or len(vals) < width:
            raise JointsFileError(f"{path}: line {no} has {max(len(parts) - 2, 0)} coordinates, expected "
                                  f"{width} ({len(names)} markers x 3)")
        try:
            fr = int(parts[0])
            if not 1 <= fr < 2 ** 62:
                raise ValueError(fr)
            row = [float(v) if v.strip() else np.nan for v in vals]
        except ValueError:
            raise JointsFileError(f"{path}: line {no}: the frame number or a coordinate is not a number") from None
        frames.append(fr - 1)
        data.append(row)
    head = lines[2].split("\t")
    try:
        declared = int(head[2]) if len(head) > 2 and head[2].strip() else None
    except ValueError:
        declared = None
    if declared is not None and declared != len(frames):
        raise JointsFileError(f"{path}: line 3 says {declared} frames but the file holds {len(frames)}; "
                              f"the file is truncated or was edited: write it again")
    Y = np.array(data, dtype=np.float64).reshape(len(frames), len(names), 3)
    return names, np.array(frames, dtype=np.int64), Y @ _ZUP_TO_TRC, fps
