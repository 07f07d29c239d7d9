"""Key-frame choice (acquisition.key_frames)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mocap.core.acquisition.key_frames import select_key_frames
from mocap.core.model.anthropometry import default_model
from mocap.core.bottomup.registration import key_poses


def _fake(ok: bool, joints=None, reason=""):
    return SimpleNamespace(ok=ok, reason=reason, skeleton=object() if ok else None,
                           joints=joints if joints is not None else np.full((15, 3), np.nan))


def test_select_key_frames_spreads_over_time_and_pose(model):
    poses = key_poses(model, 6, seed=4)
    res = []
    for i in range(60):
        if i % 7 == 3:
            res.append(_fake(False, reason="a limb touches the trunk"))
        else:
            # long runs of one pose: the chosen frames must cover all six poses
            res.append(_fake(True, model.joints(poses[(i // 10) % 6])))
    keys = select_key_frames(res, 6)
    assert keys == sorted(keys) and len(keys) == 6
    assert all(res[k].ok for k in keys)
    assert sorted({k // 10 for k in keys}) == list(range(6))
    assert select_key_frames(res[:5], 20) == [0, 1, 2, 4]
