"""Headings of the hip and shoulder lines (core.model.angles.line_heading_deg)."""
import numpy as np
import pytest

from mocap.core.model.angles import LINES, heading_error_deg, line_heading_deg, trunk_twist_deg
from mocap.core.model.anthropometry import default_model
from mocap.core.model.body_model import JOINTS, Pose


def _turned(model, deg):
    return model.joints(Pose.zero((0.3, -0.2, 0.0)).with_rotation("trunk", [0.0, 0.0, np.radians(deg)]))


def _shoulders_twisted(J, frame: int, deg: float):
    """``J`` with frame ``frame``'s shoulders turned ``deg`` degrees about the neck (a twist)."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    neck = J[frame, JOINTS.index("neck")]
    for n in ("r_shoulder", "l_shoulder"):
        J[frame, JOINTS.index(n)] = neck + Rz @ (J[frame, JOINTS.index(n)] - neck)
    return J


def test_rest_lines_run_along_x_and_follow_a_turn_of_the_body():
    model = default_model(1.7)
    J = np.stack([_turned(model, d) for d in (0.0, 30.0, -120.0, 179.0)])
    for line in LINES:
        np.testing.assert_allclose(line_heading_deg(J, line), [0.0, 30.0, -120.0, 179.0], atol=1e-9)


def test_twist_is_the_difference_of_the_two_lines():
    # the second frame's shoulders turned 25 degrees further about the neck (a twist)
    J = _shoulders_twisted(_turned(default_model(1.7), 10.0)[None].repeat(2, axis=0), 1, 25.0)
    np.testing.assert_allclose(line_heading_deg(J, "hips"), [10.0, 10.0], atol=1e-9)
    np.testing.assert_allclose(line_heading_deg(J, "shoulders"), [10.0, 35.0], atol=1e-9)


def test_heading_error_wraps_and_keeps_missing_joints_missing():
    model = default_model(1.7)
    pred = np.stack([_turned(model, 179.0), _turned(model, 5.0), _turned(model, 0.0)])
    truth = np.stack([_turned(model, -179.0), _turned(model, -10.0), _turned(model, 0.0)])
    truth[2, JOINTS.index("l_hip")] = np.nan
    err = heading_error_deg(pred, truth, "hips")
    np.testing.assert_allclose(err[:2], [-2.0, 15.0], atol=1e-9)
    assert np.isnan(err[2])


def test_unknown_line_is_refused():
    with pytest.raises(ValueError, match="unknown line 'knees'"):
        line_heading_deg(np.zeros((1, 15, 3)), "knees")


def test_trunk_twist_of_a_rigid_trunk_is_zero_and_wraps():
    model = default_model(1.7)
    J = np.stack([_turned(model, d) for d in (0.0, 170.0)])
    np.testing.assert_allclose(trunk_twist_deg(J), [0.0, 0.0], atol=1e-9)
    J = _shoulders_twisted(J, 1, 20.0)
    # 170 + 20 = 190 for the shoulders: a twist of +20, not -340
    np.testing.assert_allclose(trunk_twist_deg(J), [0.0, 20.0], atol=1e-9)
