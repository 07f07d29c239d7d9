"""[acquisition] settings are validated (acquisition.config)."""
from __future__ import annotations

import pytest

from mocap.core.acquisition.config import AcquisitionConfig
from mocap.core.errors import ConfigError


def test_config_is_validated():
    with pytest.raises(ConfigError):
        AcquisitionConfig(min_key_frames=30, n_key_frames=20)
    with pytest.raises(ConfigError):
        AcquisitionConfig(frame_stride=0)
    for bad in ({"outside_weight": 1.5}, {"tight_deg": 0.0}, {"joint_zone": -1.0},
                {"robust_voxels": -0.1}, {"voxel_joint_max_move_m": float("nan")}):
        with pytest.raises(ConfigError):
            AcquisitionConfig(**bad)


def test_joint_method_thresholds_are_validated():
    for bad in ({"axes_elbows_min": -1}, {"floor_ankles_min": -1}):
        with pytest.raises(ConfigError):
            AcquisitionConfig(**bad)
