"""core.animation.smoothing and core.animation.contacts: filters on pose parameters, foot contacts, locking."""
import numpy as np
import pytest

from mocap.core.model.anthropometry import default_model
from mocap.core.run.config import load_config
from mocap.core.animation.contacts import ContactsConfig, detect_contacts, lock_feet, two_bone_ik
from mocap.core.errors import ConfigError
from mocap.core.model.poses import PoseSequence, read_poses_json, write_poses_json
from mocap.core.animation.smoothing import (SmoothingConfig, one_euro, quats_to_rotvecs,
                                            rotvecs_to_continuous_quats, smooth_array, smooth_poses)


def _walkish(n=90, seed=0, noise=0.02):
    """A pose sequence: the trunk turning past +-pi (rotation vectors wrap there), arms
    swinging, plus white noise on every parameter."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 30.0
    m = default_model()
    base = m.standing_pose()
    tr = np.repeat(base.root_translation[None], n, axis=0)
    tr[:, 0] += 0.5 * t
    rot = np.zeros((n, 15, 3))
    rot[:, 0, 2] = np.pi - 0.3 + 0.6 * t / t[-1]         # crosses pi
    rot[:, 3, 0] = 0.6 * np.sin(2 * np.pi * t)
    rot[:, 9, 0] = 0.4 * np.sin(2 * np.pi * t)
    clean = PoseSequence(np.arange(n), tr, rot, None, fps=30.0)
    noisy = PoseSequence(np.arange(n), tr + rng.normal(0, noise, tr.shape), rot + rng.normal(0, noise, rot.shape),
                         None, fps=30.0)
    return m, clean, noisy


def _joints(m, s):
    return m.joints_batch(s.root_translation, s.rotations)


def test_butterworth_reduces_noise_and_keeps_the_wrap_past_pi():
    m, clean, noisy = _walkish()
    sm = smooth_poses(noisy)
    e_raw = np.linalg.norm(_joints(m, noisy) - _joints(m, clean), axis=-1).mean()
    e_sm = np.linalg.norm(_joints(m, sm) - _joints(m, clean), axis=-1).mean()
    assert e_sm < 0.6 * e_raw
    # no joint jumps where the trunk's rotation vector wraps from +pi to -pi
    step = lambda s: np.linalg.norm(np.diff(_joints(m, s), axis=0), axis=-1).max()
    assert step(sm) < step(clean) + 0.02


def test_zero_lag_on_a_slow_sine():
    t = np.arange(300) / 30.0
    x = np.sin(2 * np.pi * 0.5 * t)[:, None]
    y = smooth_array(x, 30.0, SmoothingConfig(cutoff_hz=6.0))
    assert np.abs(y - x)[30:-30].max() < 1e-3          # no lag, no attenuation at 0.5 Hz
    lag = one_euro(x, 30.0, min_cutoff_hz=1.0, beta=0.0)
    assert np.abs(lag - x)[30:].max() > 0.05            # the causal filter lags


def test_failed_frames_are_bridged_and_kept():
    m, clean, noisy = _walkish()
    status = ["tracked"] * len(noisy)
    for i in range(40, 44):
        status[i] = "failed"
    tr = np.array(noisy.root_translation)
    tr[40:44] = tr[39]                                  # the run holds the last good pose
    seq = PoseSequence(noisy.frames, tr, noisy.rotations, None, fps=30.0, status=status)
    sm = smooth_poses(seq)
    np.testing.assert_array_equal(sm.root_translation[40:44], tr[40:44])
    # the hold did not drag the frames next to it
    assert np.abs(sm.root_translation[38, 0] - clean.root_translation[38, 0]) < 0.03


def test_quaternions_continuous_and_round_trip():
    rv = np.array([[0, 0, np.pi - 0.01], [0, 0, -np.pi + 0.01]])
    q = rotvecs_to_continuous_quats(rv)
    assert np.dot(q[0], q[1]) > 0.99
    back = quats_to_rotvecs(q)
    np.testing.assert_allclose(np.abs(back[:, 2]), np.pi - 0.01, atol=1e-9)


def test_config_sections_validate():
    cfg = load_config(overrides=["smoothing.cutoff_hz=8", "contacts.lock_feet=false"])
    assert cfg.smoothing.cutoff_hz == 8.0 and cfg.contacts.lock_feet is False
    with pytest.raises(ConfigError, match="order"):
        load_config(overrides=["smoothing.order=3"])
    with pytest.raises(ConfigError, match="unknown key"):
        load_config(overrides=["smoothing.cutof_hz=3"])
    with pytest.raises(ConfigError, match="exit thresholds"):
        load_config(overrides=["contacts.exit_height_m=0.01"])


def _stepping(n=90):
    """The right foot planted for frames 0-39, lifted and swung 40-59, planted again."""
    m = default_model()
    base = m.standing_pose()
    rot = np.zeros((n, 15, 3))
    t = np.arange(n)
    swing = (t >= 40) & (t < 60)
    rot[swing, 9, 0] = -0.6 * np.sin(np.pi * (t[swing] - 40) / 20)    # thigh forward
    rot[swing, 10, 0] = 1.0 * np.sin(np.pi * (t[swing] - 40) / 20)    # knee bends
    tr = np.repeat(base.root_translation[None], n, axis=0)
    return m, PoseSequence(np.arange(n), tr, rot, None, fps=30.0)


def test_detects_the_swing_and_locks_a_jittering_foot():
    m, seq = _stepping()
    J = _joints(m, seq)
    c = detect_contacts(J, 30.0)
    assert c[:38, 0].all() and not c[47:55, 0].any() and c[65:, 0].all()
    assert c[:, 1].all()                                    # the left foot never moves
    rng = np.random.default_rng(1)
    rot = np.array(seq.rotations)
    rot[:, 9] += rng.normal(0, 0.01, (len(seq), 3))        # hip jitter slides the foot
    jit = PoseSequence(seq.frames, seq.root_translation, rot, None, fps=30.0)
    locked = lock_feet(m, jit, c, ContactsConfig(lock_cutoff_hz=0.0))
    Ja, Jl = _joints(m, jit), _joints(m, locked)
    slide = lambda J: np.linalg.norm(np.diff(J[5:35, 11, :2], axis=0), axis=-1).mean()
    assert slide(Jl) < 0.1 * slide(Ja)
    # the swing is untouched away from the blend
    off = np.flatnonzero(~c[:, 0])
    mid = off[ContactsConfig().blend_frames:-ContactsConfig().blend_frames]
    assert mid.size and np.allclose(Jl[mid], Ja[mid], atol=1e-12)


@pytest.mark.parametrize("bend", [True, False])
def test_two_bone_ik_reaches(bend):
    hip, knee, ankle = np.array([0, 0, 1.0]), np.array([0, -0.05, 0.55]), np.array([0, 0, 0.1])
    target = np.array([0.03, 0.02, 0.13])
    Rk, Rh = two_bone_ik(hip, knee, ankle, target, np.array([1.0, 0, 0]), np.array([0, -1.0, 0]), bend=bend)
    a = hip + Rh @ (knee - hip) + Rh @ Rk @ (ankle - knee)
    if bend:
        np.testing.assert_allclose(a, target, atol=1e-9)
    else:                                                   # the direction is reached
        d = (a - hip) / np.linalg.norm(a - hip)
        np.testing.assert_allclose(d, (target - hip) / np.linalg.norm(target - hip), atol=1e-9)


def test_contacts_round_trip_in_poses_json(tmp_path):
    m, seq = _stepping(20)
    c = np.zeros((20, 2), bool)
    c[3:9, 0] = True
    from dataclasses import replace

    p = write_poses_json(tmp_path / "poses.json", replace(seq, contacts=c))
    back = read_poses_json(p)
    np.testing.assert_array_equal(back.contacts, c)
    assert read_poses_json(write_poses_json(tmp_path / "b.json", seq)).contacts is None
