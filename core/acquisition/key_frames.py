"""Key frames for acquisition (paper Section 3, acquisition step 1): frames whose
registration succeeded, spread in time and in pose.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..model.body_model import JOINTS
from .pose_fit import _J

__all__ = ['select_key_frames']


# --------------------------------------------------------------------------------------
# Key frames
# --------------------------------------------------------------------------------------

def _pose_feature(J: np.ndarray) -> np.ndarray:
    """Heading-free pose descriptor: joints relative to the pelvis in a frame turned with
    the hips (x: right -> left hip, z: world up)."""
    p = J[_J["pelvis"]]
    lr = J[_J["l_hip"]] - J[_J["r_hip"]]
    lr[2] = 0.0
    x = lr / max(np.linalg.norm(lr), 1e-9)
    z = np.array([0.0, 0.0, 1.0])
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return ((J - p) @ R.T).ravel()


def select_key_frames(results: Sequence, n: int) -> list[int]:
    """Up to ``n`` registered frames, spread in time and in pose.

    Farthest-point sampling over a descriptor that joins the frame's (heading-free)
    skeleton, in metres, and its time, scaled so that the whole take spans 1 m.

    Parameters
    ----------
    results : sequence of BottomUpResult (or None)
    n : int

    Returns
    -------
    Sorted indices into ``results`` of the chosen frames.
    """
    ok = [i for i, r in enumerate(results)
          if r is not None and r.ok and r.skeleton is not None and np.all(np.isfinite(r.joints))]
    if len(ok) <= n:
        return ok
    F = np.stack([_pose_feature(results[i].joints) for i in ok])
    t = np.asarray(ok, dtype=float)
    t = (t - t.min()) / max(t.max() - t.min(), 1.0)
    F = np.concatenate([F / math.sqrt(len(JOINTS)), t[:, None]], axis=1)
    chosen = [0]
    d = np.linalg.norm(F - F[0], axis=1)
    while len(chosen) < n:
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(F - F[k], axis=1))
    return sorted(ok[k] for k in chosen)
