"""Tests of the super-quadric body model (paper Section 2.1) against analytic answers."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from mocap.core.model.anthropometry import ANTHROPOMETRIC_RATIOS, HEEL_FRACTION, default_model
from mocap.core.model.angles import JOINT_ANGLES, joint_angles_deg
from mocap.core.model.body_model import JOINTS, PARENTS, REST_ROTATIONS, SEGMENTS, BodyModel, Pose, Segment
from mocap.core.model.superquadric import BodyModelError, SuperQuadric
from mocap.core.model.rotations import matrix_to_rotvec, rotvec_to_matrix
from mocap.core.errors import MocapError

J = {name: i for i, name in enumerate(JOINTS)}
S = {name: i for i, name in enumerate(SEGMENTS)}


# ----------------------------------------------------------------------------- helpers

def mesh_volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def surface_samples(sq: SuperQuadric, n_sigma: int, n_theta: int, rng=None):
    """Points exactly on the surface (side, plus the caps for d = inf)."""
    sig = np.linspace(0.0, 1.0, n_sigma)
    a, t = sq._side_a(sig), sq._side_t(sig)
    th = np.linspace(0.0, 2 * np.pi, n_theta, endpoint=False)
    P = np.stack([a[:, None] * sq.x0 * np.cos(th), a[:, None] * sq.y0 * np.sin(th),
                  np.repeat((sq.z0 * t)[:, None], n_theta, 1)], -1).reshape(-1, 3)
    if math.isinf(sq.d) and rng is not None:
        r = np.sqrt(rng.uniform(0, 1, 150_000))
        ph = rng.uniform(0, 2 * np.pi, 150_000)
        for zz, aa in ((0.0, sq._side_a(np.array([0.0]))[0]),
                       (sq.z0, sq._side_a(np.array([1.0]))[0])):
            disc = np.stack([aa * sq.x0 * r * np.cos(ph), aa * sq.y0 * r * np.sin(ph),
                             np.full_like(r, zz)], -1)
            P = np.concatenate([P, disc])
    return P


def vertex_normals(V, F):
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    vn = np.zeros_like(V)
    for k in range(3):
        np.add.at(vn, F[:, k], n)
    return vn / np.linalg.norm(vn, axis=1, keepdims=True)


def _surf(sq, sig, th):
    a, t = sq._side_a(sig), sq._side_t(sig)
    return np.stack([a * sq.x0 * np.cos(th), a * sq.y0 * np.sin(th), sq.z0 * t], -1)


def dense_distance(sq: SuperQuadric, X, ns=401, nt=240, refine=6):
    """Reference unsigned distance from X to the surface, independent of distance():
    the nearest point of a dense (sigma, theta) grid of surface points (KD-tree), then a
    5x finer grid over +-1.2 cells around it; for d = inf also the flat caps, exactly."""
    sig = np.linspace(0, 1, ns)
    th = np.linspace(0, 2 * np.pi, nt, endpoint=False)
    Sg, Tg = np.meshgrid(sig, th, indexing="ij")
    _, idx = cKDTree(_surf(sq, Sg.ravel(), Tg.ravel())).query(X)
    off = np.linspace(-1.2, 1.2, 2 * refine + 1)
    ds, dt = np.meshgrid(off / (ns - 1), off * 2 * np.pi / nt, indexing="ij")
    ss = np.clip(Sg.ravel()[idx][:, None] + ds.ravel(), 0, 1)
    tt = Tg.ravel()[idx][:, None] + dt.ravel()
    best = np.linalg.norm(_surf(sq, ss, tt) - X[:, None, :], axis=2).min(axis=1)
    if math.isinf(sq.d):
        for zz, sg in ((0.0, 0.0), (sq.z0, 1.0)):
            a = sq._side_a(np.array([sg]))[0]
            on_disc = np.hypot(X[:, 0] / (a * sq.x0), X[:, 1] / (a * sq.y0)) <= 1
            best = np.where(on_disc, np.minimum(best, np.abs(X[:, 2] - zz)), best)
    return best


def random_pose(rng, scale=0.6, root=(0.3, -0.2, 1.0)):
    return Pose(np.array(root), rng.normal(0, scale, (15, 3)))


# ----------------------------------------------------------------------- super-quadric

def test_ellipsoid_special_case():
    x0, y0, z0 = 0.11, 0.07, 0.42
    sq = SuperQuadric(x0, y0, z0, d=2, s=0)
    rng = np.random.default_rng(0)
    # points of the analytic ellipsoid centred at z0/2 with semi-axes x0, y0, z0/2
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    P = u * [x0, y0, z0 / 2] + [0, 0, z0 / 2]
    assert np.abs(sq.implicit(P)).max() < 1e-12
    assert np.abs(sq.distance(P)).max() < 1e-9
    assert np.all(sq.inside((P - [0, 0, z0 / 2]) * 0.99 + [0, 0, z0 / 2]))
    assert not np.any(sq.inside((P - [0, 0, z0 / 2]) * 1.01 + [0, 0, z0 / 2]))
    # the implicit function is the ellipsoid's own
    Q = rng.uniform(-0.3, 0.6, (2000, 3))
    ell = (Q[:, 0] / x0) ** 2 + (Q[:, 1] / y0) ** 2 + ((Q[:, 2] - z0 / 2) / (z0 / 2)) ** 2 - 1
    np.testing.assert_allclose(sq.implicit(Q), ell, atol=1e-12)
    assert sq.volume() == pytest.approx(4 / 3 * np.pi * x0 * y0 * z0 / 2, rel=1e-12)


def test_cylinder_special_case():
    x0, y0, z0 = 0.06, 0.04, 0.3
    sq = SuperQuadric(x0, y0, z0, d=math.inf, s=0)
    z = np.linspace(0, z0, 101)
    np.testing.assert_allclose(sq.profile(z), 1.0)          # ends included: flat caps
    assert np.all(sq.profile(np.array([-1e-6, z0 + 1e-6])) == 0)
    th = np.linspace(0, 2 * np.pi, 50)
    side = np.stack([x0 * np.cos(th), y0 * np.sin(th), np.full_like(th, 0.1)], -1)
    assert np.abs(sq.implicit(side)).max() < 1e-12
    caps = np.array([[0.01, 0.01, 0.0], [-0.02, 0.0, z0]])
    assert np.all(sq.implicit(caps) == 0)
    assert np.all(sq.distance(caps) == 0)
    assert not np.any(sq.inside(np.array([[0, 0, -1e-6], [0, 0, z0 + 1e-6]])))
    assert sq.inside(np.array([[0.0, 0.0, 1e-6]]))[0]
    assert sq.volume() == pytest.approx(np.pi * x0 * y0 * z0, rel=1e-12)
    assert sq.mean_radius() == pytest.approx(math.sqrt(x0 * y0), rel=1e-12)
    # exact distances of a cylinder: to the side and to the caps
    assert sq.distance(np.array([[x0 + 0.02, 0, 0.15]]))[0] == pytest.approx(0.02, abs=1e-9)
    assert sq.distance(np.array([[0.01, 0, -0.03]]))[0] == pytest.approx(0.03, abs=1e-9)
    assert sq.distance(np.array([[0.0, 0.0, 0.15]]))[0] == pytest.approx(-y0, abs=1e-9)


def test_taper_minus_one_with_flat_profile_is_what_the_equation_says():
    # The paper calls d = inf, s = -1 a right elliptic cone.  Its equation gives
    # a(z)^2 = 1 - z/z0 (the taper is linear in area): an elliptic paraboloid with
    # volume pi x0 y0 z0 / 2.  We implement the equation; this pins that down.
    x0, y0, z0 = 0.05, 0.03, 0.2
    sq = SuperQuadric(x0, y0, z0, d=math.inf, s=-1)
    z = np.linspace(0, z0, 41)
    np.testing.assert_allclose(sq.profile(z) ** 2, 1 - z / z0, atol=1e-14)
    assert sq.volume() == pytest.approx(np.pi * x0 * y0 * z0 / 2, rel=1e-12)
    V, F = sq.mesh(96, 64)
    assert mesh_volume(V, F) == pytest.approx(sq.volume(), rel=3e-3)


@pytest.mark.parametrize("d,s", [(2.0, 0.0), (2.5, -0.3), (4.0, -0.5), (7.3, 0.4),
                                 (1.5, 0.9), (math.inf, 0.2), (12.0, -1.0)])
def test_profile_equation_and_volume(d, s):
    x0, y0, z0 = 0.05, 0.045, 0.3
    sq = SuperQuadric(x0, y0, z0, d, s)
    z = np.linspace(0.001, z0 - 0.001, 57)
    t = z / z0
    rhs = (1 + s * t) * (1 - (np.abs(1 - 2 * t) ** d if math.isfinite(d) else 0.0))
    np.testing.assert_allclose(sq.profile(z) ** 2, rhs, rtol=1e-12, atol=1e-15)
    a2 = lambda tt: float(sq.profile(np.array([tt * z0]))[0] ** 2)
    numeric = np.pi * x0 * y0 * z0 * quad(a2, 0, 1, limit=200, points=[0.5])[0]
    assert sq.volume() == pytest.approx(numeric, rel=1e-7)
    # the mean cross-section, sampled along the axis, is pi times the mean radius squared
    area = np.pi * x0 * y0 * sq.profile(np.linspace(0, z0, 200001)) ** 2
    assert np.pi * sq.mean_radius() ** 2 == pytest.approx(area.mean(), rel=1e-4)
    V, F = sq.mesh()
    assert mesh_volume(V, F) == pytest.approx(sq.volume(), rel=0.03)
    V, F = sq.mesh(96, 64)
    assert mesh_volume(V, F) == pytest.approx(sq.volume(), rel=2e-3)


@pytest.mark.parametrize("d", [3.0, math.inf])
def test_mesh_closed_outward_on_surface(d):
    sq = SuperQuadric(0.05, 0.035, 0.25, d, -0.4)
    V, F = sq.mesh(24, 16)
    nv = 24 * (16 - 1) + 2 if math.isfinite(d) else 24 * (16 + 1) + 2
    assert V.shape == (nv, 3) and F.shape[1] == 3 and F.dtype.kind == "i"
    assert np.abs(sq.implicit(V)).max() < 1e-12                 # vertices on the surface
    # watertight and consistently wound: every directed edge once, with its reverse once
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    codes = e[:, 0] * len(V) + e[:, 1]
    assert len(np.unique(codes)) == len(codes)
    assert set(codes) == set(e[:, 1] * len(V) + e[:, 0])
    assert len(np.unique(F)) == len(V)
    # Euler characteristic of a sphere
    assert len(V) - len(codes) // 2 + len(F) == 2
    # outward: each face's normal points away from the axis point at its height
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    cen = V[F].mean(axis=1)
    axis_pt = np.stack([np.zeros(len(F)), np.zeros(len(F)), np.clip(cen[:, 2], 0.02, 0.23)], 1)
    assert np.all(np.einsum("ij,ij->i", n, cen - axis_pt) > 0)
    assert mesh_volume(V, F) > 0


def test_support_matches_dense_surface():
    rng = np.random.default_rng(4)
    for sq in (SuperQuadric(0.05, 0.03, 0.3, 3.0, -0.6), SuperQuadric(0.04, 0.06, 0.2, math.inf, 0.5)):
        P = surface_samples(sq, 1200, 480)
        v = rng.normal(size=(25, 3))
        dense = (P @ v.T).max(axis=0)
        assert np.all(sq.support(v) >= dense - 1e-12)             # a maximum over the surface
        np.testing.assert_allclose(sq.support(v), dense, atol=3e-5)
        assert sq.support(np.array([0.0, 0.0, 1.0])) == pytest.approx(sq.z0)


@pytest.mark.parametrize("sq", [
    SuperQuadric(0.05, 0.05, 0.30, 4.0, -0.5),      # circular limb
    SuperQuadric(0.05, 0.0425, 0.30, 4.0, -0.4),    # flattened limb (x0/y0 = 0.85)
    SuperQuadric(0.045, 0.04, 0.28, 2.0, 0.0),      # ellipsoid
    SuperQuadric(0.05, 0.042, 0.30, math.inf, 0.0),  # cylinder with caps
    SuperQuadric(0.05, 0.045, 0.30, 10.0, -0.3),    # box-like ends
    default_model().segments[S["r_hand"]].shape,    # x0/y0 = 0.35
    default_model().segments[S["l_foot"]].shape,
], ids=["circle", "flat", "ellipsoid", "cylinder", "d10", "hand", "foot"])
def test_distance_against_dense_surface(sq):
    rng = np.random.default_rng(7)
    X = rng.uniform([-sq.x0 - 0.06, -sq.y0 - 0.06, -0.06],
                    [sq.x0 + 0.06, sq.y0 + 0.06, sq.z0 + 0.06], (5000, 3))
    truth = np.where(sq.inside(X), -1.0, 1.0) * dense_distance(sq, X)
    near = np.abs(truth) < 0.05
    X, truth = X[near], truth[near]
    d = sq.distance(X)
    assert np.array_equal(np.sign(d), np.sign(truth))
    err = d - truth
    assert np.abs(err).max() < 0.5e-3               # metres (the reference: about 0.1 mm)
    assert np.percentile(np.abs(err), 99) < 0.05e-3
    assert (np.abs(d) - np.abs(truth)).min() > -0.3e-3      # never an under-estimate
    # far away it stays close too
    Y = rng.uniform(-0.6, 0.6, (1000, 3))
    far = dense_distance(sq, Y)
    assert np.abs(np.abs(sq.distance(Y)) - far).max() < 2e-3
    # exactly zero on the surface
    sig = rng.uniform(0, 1, 3000)
    th = rng.uniform(0, 2 * np.pi, 3000)
    assert np.abs(sq.distance(_surf(sq, sig, th))).max() < 1e-9


def test_distance_of_a_sphere_is_exact():
    r = 0.07
    sq = SuperQuadric(r, r, 2 * r, 2.0, 0.0)
    rng = np.random.default_rng(2)
    X = rng.uniform(-0.15, 0.3, (5000, 3))
    exact = np.linalg.norm(X - [0, 0, r], axis=1) - r
    np.testing.assert_allclose(sq.distance(X), exact, atol=1e-7)


@pytest.mark.parametrize("kwargs", [dict(x0=-0.1, y0=0.1, z0=0.1), dict(x0=0.1, y0=0.1, z0=0.0),
                                    dict(x0=0.1, y0=0.1, z0=0.1, d=0.0),
                                    dict(x0=0.1, y0=0.1, z0=0.1, s=-1.5),
                                    dict(x0="wide", y0=0.1, z0=0.1)])
def test_superquadric_validation(kwargs):
    with pytest.raises(BodyModelError):
        SuperQuadric(**kwargs)
    assert issubclass(BodyModelError, MocapError)


# ----------------------------------------------------------------------------- rotations

def test_rotation_helpers_round_trip():
    rng = np.random.default_rng(1)
    rv = rng.normal(0, 1, (4, 5, 3))
    R = rotvec_to_matrix(rv)
    assert R.shape == (4, 5, 3, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-12)
    back = matrix_to_rotvec(R)
    np.testing.assert_allclose(rotvec_to_matrix(back), R, atol=1e-12)
    np.testing.assert_allclose(rotvec_to_matrix([0, 0, np.pi / 2]) @ [1, 0, 0], [0, 1, 0],
                               atol=1e-15)


def test_rest_rotations_give_the_documented_axes():
    m = default_model()
    W = m.forward_kinematics(Pose.zero())[:, :3, :3]
    np.testing.assert_array_equal(W[S["trunk"]], np.eye(3))
    np.testing.assert_allclose(W[S["r_upper_arm"]][:, 2], [-1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(W[S["l_hand"]][:, 2], [1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(W[S["r_thigh"]][:, 2], [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(W[S["l_shank"]][:, 2], [0, 0, -1], atol=1e-15)
    for foot in ("r_foot", "l_foot"):
        np.testing.assert_allclose(W[S[foot]], np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]),
                                   atol=1e-15)
    for i in range(15):
        np.testing.assert_allclose(np.linalg.det(REST_ROTATIONS[i]), 1.0)


# ------------------------------------------------------------------------ default model

@pytest.mark.parametrize("H,build", [(1.75, 1.0), (1.60, 0.85), (1.92, 1.25)])
def test_default_model_stature(H, build):
    m = default_model(H, build)
    assert abs(m.stature - H) < 1e-3
    assert [s.name for s in m.segments] == list(SEGMENTS)
    assert [s.parent for s in m.segments] == list(PARENTS)


def test_default_model_rest_joints():
    H = 1.75
    m = default_model(H)
    R = ANTHROPOMETRIC_RATIOS
    pose = m.standing_pose()
    P = m.joints(pose)
    # standing on z = 0: heights are fractions of the stature
    for name, key in (("r_ankle", "ankle_height"), ("l_knee", "knee_height"),
                      ("r_hip", "hip_height"), ("pelvis", "hip_height"),
                      ("l_shoulder", "shoulder_height"), ("r_wrist", "shoulder_height"),
                      ("neck", "neck_base_height")):
        assert P[J[name], 2] == pytest.approx(R[key] * H, abs=1e-9), name
    assert P[J["head"], 2] == pytest.approx((1 - R["head_height"] / 2) * H, abs=1e-9)
    # left/right mirror symmetry about the x = 0 plane
    for side in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
        r, l = P[J["r_" + side]], P[J["l_" + side]]
        np.testing.assert_allclose(r * [-1, 1, 1], l, atol=1e-12)
        assert r[0] < 0 < l[0]                                   # right is -X
    for mid in ("pelvis", "neck", "head"):
        assert P[J[mid], 0] == pytest.approx(0, abs=1e-12)
    dist = lambda a, b: np.linalg.norm(P[J[a]] - P[J[b]])
    # joint centres lie inside the body (segments overlap at the joints), so the
    # shoulder joints sit inside the trunk's side and the hip joints at 55% of the
    # bitrochanteric breadth
    assert 0.7 * R["shoulder_width"] * H < dist("r_shoulder", "l_shoulder") <= R["shoulder_width"] * H
    assert dist("r_hip", "l_hip") == pytest.approx(0.55 * R["hip_width"] * H)
    assert np.all(m.inside(pose, P) >= 0), dict(zip(JOINTS, m.inside(pose, P)))
    assert dist("l_shoulder", "l_elbow") == pytest.approx(R["upper_arm_length"] * H)
    assert dist("r_elbow", "r_wrist") == pytest.approx(R["forearm_length"] * H)
    assert dist("l_hip", "l_knee") == pytest.approx(R["thigh_length"] * H)
    assert dist("r_knee", "r_ankle") == pytest.approx(R["shank_length"] * H)
    # T-pose: the arms are horizontal along X
    assert P[J["r_elbow"], 2] == pytest.approx(P[J["r_shoulder"], 2])
    assert P[J["l_wrist"], 0] > P[J["l_elbow"], 0] > P[J["l_shoulder"], 0]
    # feet point forward (-Y) and their soles touch the ground
    T = m.forward_kinematics(pose)
    toe = T[S["r_foot"], :3, 3] + T[S["r_foot"], :3, 2] * m.segments[S["r_foot"]].shape.z0
    assert toe[1] == pytest.approx(P[J["r_ankle"], 1] - (1 - HEEL_FRACTION) * R["foot_length"] * H)
    # the heel: behind and below the ankle, inside the shank's lower end, which reaches
    # down to the sole
    heel = P[J["r_ankle"]] + [0.0, 0.02, -0.03]
    assert m.inside(pose, heel[None])[0] >= 0
    shank_bottom = T[S["r_shank"], :3, 3] + T[S["r_shank"], :3, 2] * m.segments[S["r_shank"]].shape.z0
    assert shank_bottom[2] == pytest.approx(0.0, abs=1e-9)
    V = m.mesh(pose, 96, 64).vertices
    assert -1e-9 < V[:, 2].min() < 2e-4
    assert V[:, 2].max() == pytest.approx(H, abs=1e-9)
    # lengths
    assert m.segment_lengths["r_hand"] == pytest.approx(R["hand_length"] * H)
    assert m.bone_lengths["l_thigh"] == pytest.approx(R["thigh_length"] * H)
    # the trunk bone runs from the trunk origin (0.045 H below the hip joints) to the neck base
    assert m.bone_lengths["trunk"] == pytest.approx((R["neck_base_height"] - R["hip_height"] + 0.045) * H)


def test_build_changes_girth_not_lengths():
    thin, heavy = default_model(1.8, 0.85), default_model(1.8, 1.25)
    np.testing.assert_allclose(thin.offset_array, heavy.offset_array)
    assert heavy.segments[S["r_thigh"]].shape.x0 == pytest.approx(
        thin.segments[S["r_thigh"]].shape.x0 * 1.25 / 0.85)
    vol = lambda m: sum(s.shape.volume() for s in m.segments)
    assert vol(heavy) > 1.5 * vol(thin)
    with pytest.raises(BodyModelError):
        default_model(3.5)
    with pytest.raises(BodyModelError):
        default_model(1.7, build=0.1)


# -------------------------------------------------------------------- forward kinematics

def test_forearm_rotation_moves_wrist_around_elbow():
    m = default_model()
    L = m.bone_lengths["r_forearm"]
    p0 = Pose.zero((0.0, 0.0, 1.0))
    p1 = p0.with_rotation("r_forearm", [np.pi / 2, 0, 0])
    J0, J1 = m.joints(p0), m.joints(p1)
    elbow, w0, w1 = J0[J["r_elbow"]], J0[J["r_wrist"]], J1[J["r_wrist"]]
    np.testing.assert_allclose(J1[J["r_elbow"]], elbow, atol=1e-15)
    assert np.linalg.norm(w1 - elbow) == pytest.approx(L)
    assert np.linalg.norm(w1 - w0) == pytest.approx(np.sqrt(2) * L)
    np.testing.assert_allclose(w1 - elbow, [0, -L, 0], atol=1e-12)   # forearm now forward
    # only the forearm's descendants moved
    moved = np.linalg.norm(J1 - J0, axis=1) > 1e-12
    assert set(np.array(JOINTS)[moved]) == {"r_wrist"}


def test_parent_rotation_carries_children():
    m = default_model()
    rng = np.random.default_rng(3)
    base = random_pose(rng, 0.4)
    T0 = m.forward_kinematics(base)
    R = rng.normal(0, 0.5, 3)
    T1 = m.forward_kinematics(base.with_rotation("l_upper_arm", R))
    arm = [S["l_upper_arm"], S["l_forearm"], S["l_hand"]]
    # poses of the forearm and hand relative to the upper arm are unchanged
    for i in arm[1:]:
        rel0 = np.linalg.inv(T0[arm[0]]) @ T0[i]
        rel1 = np.linalg.inv(T1[arm[0]]) @ T1[i]
        np.testing.assert_allclose(rel1, rel0, atol=1e-12)
    # the shoulder stays, everything else outside the arm is untouched
    np.testing.assert_allclose(T1[arm[0], :3, 3], T0[arm[0], :3, 3], atol=1e-15)
    others = [i for i in range(15) if i not in arm]
    np.testing.assert_array_equal(T1[others], T0[others])
    # the composition rule: W_child = W_parent @ rest @ expm(r)
    i = S["l_upper_arm"]
    np.testing.assert_allclose(T1[i, :3, :3], T1[0, :3, :3] @ REST_ROTATIONS[i] @ rotvec_to_matrix(R),
                               atol=1e-12)


def test_root_motion_is_rigid():
    m = default_model()
    rng = np.random.default_rng(5)
    base = random_pose(rng, 0.3, root=(0, 0, 0))
    Rroot = rng.normal(0, 0.7, 3)
    t = np.array([0.4, -1.2, 0.9])
    rot = np.array(base.rotations)
    # a global rotation G applied before the trunk's own rotation r0: expm(r0') = G expm(r0)
    G = Rotation.from_rotvec(Rroot)
    rot[0] = (G * Rotation.from_rotvec(rot[0])).as_rotvec()
    moved = Pose(t, rot)
    np.testing.assert_allclose(m.joints(moved), m.joints(base) @ G.as_matrix().T + t, atol=1e-12)
    # zero pose: the trunk origin is at the root translation, the pelvis straight above it
    T0 = m.forward_kinematics(Pose.zero(t))
    np.testing.assert_allclose(T0[0, :3, 3], t, atol=1e-15)
    np.testing.assert_allclose(m.joints(Pose.zero(t))[J["pelvis"]][:2], t[:2], atol=1e-12)


def test_batch_fk_matches_single():
    m = default_model()
    rng = np.random.default_rng(6)
    poses = [random_pose(rng) for _ in range(4)]
    Tb = m.forward_kinematics_batch(np.stack([p.root_translation for p in poses]),
                                    np.stack([p.rotations for p in poses]))
    Jb = m.joints_batch(np.stack([p.root_translation for p in poses]),
                        np.stack([p.rotations for p in poses]))
    for k, p in enumerate(poses):
        np.testing.assert_allclose(Tb[k], m.forward_kinematics(p), atol=1e-14)
        np.testing.assert_allclose(Jb[k], m.joints(p), atol=1e-14)


# --------------------------------------------------------------------- mesh and inside

def test_body_mesh_consistency():
    m = default_model()
    pose = random_pose(np.random.default_rng(8))
    bm = m.mesh(pose, 20, 12)
    v, f, fs, vl, vs = bm                                        # unpacks as a tuple
    T = m.forward_kinematics(pose)
    np.testing.assert_allclose(np.einsum("vij,vj->vi", T[vs, :3, :3], vl) + T[vs, :3, 3], v,
                               atol=1e-12)
    assert np.array_equal(vs[f[:, 0]], fs) and np.array_equal(vs[f[:, 2]], fs)
    for i, seg in enumerate(m.segments):
        sub = f[fs == i]
        assert mesh_volume(v, sub) == pytest.approx(seg.shape.volume(), rel=0.04)
        assert np.abs(seg.shape.implicit(vl[vs == i])).max() < 1e-12


def test_inside_agrees_with_mesh_and_brute_force():
    m = default_model(1.7, 1.1)
    pose = random_pose(np.random.default_rng(9), 0.5)
    bm = m.mesh(pose, 24, 16)
    n = vertex_normals(bm.vertices, bm.faces)
    eps = 0.003
    pin, pout = bm.vertices - eps * n, bm.vertices + eps * n
    seg_in, seg_out = m.inside(pose, pin), m.inside(pose, pout)
    assert np.all(seg_in >= 0)
    T = m.forward_kinematics(pose)

    def brute(points):
        inside_any = np.zeros(len(points), bool)
        own = []
        for i, s in enumerate(m.segments):
            loc = (points - T[i, :3, 3]) @ T[i, :3, :3]
            own.append(s.shape.inside(loc))
            inside_any |= own[-1]
        return inside_any, np.array(own)

    any_out, own_out = brute(pout)
    assert np.array_equal(seg_out >= 0, any_out)
    # pushed outward, a vertex leaves its own segment
    assert not np.any(own_out[bm.vertex_segment, np.arange(len(pout))])
    # pushed inward it lies in its own segment; where it is in no other, inside() says so
    _, own_in = brute(pin)
    assert np.all(own_in[bm.vertex_segment, np.arange(len(pin))])
    alone = own_in.sum(axis=0) == 1
    assert alone.mean() > 0.7
    assert np.array_equal(seg_in[alone], bm.vertex_segment[alone])
    # random points in the body's box
    rng = np.random.default_rng(10)
    lo, hi = bm.vertices.min(0) - 0.05, bm.vertices.max(0) + 0.05
    X = rng.uniform(lo, hi, (50_000, 3))
    got = m.inside(pose, X)
    any_x, own_x = brute(X)
    assert np.array_equal(got >= 0, any_x)
    hit = got >= 0
    assert np.all(own_x[got[hit], np.flatnonzero(hit)])


def test_surface_distance_union():
    m = default_model()
    pose = random_pose(np.random.default_rng(11), 0.4)
    T = m.forward_kinematics(pose)
    rng = np.random.default_rng(12)
    bm = m.mesh(pose, 16, 10)
    X = np.concatenate([rng.uniform(bm.vertices.min(0) - 0.3, bm.vertices.max(0) + 0.3, (20_000, 3)),
                        bm.vertices + rng.normal(0, 0.02, bm.vertices.shape)])
    d = m.surface_distance(pose, X)
    brute = np.min([s.shape.distance((X - T[i, :3, 3]) @ T[i, :3, :3])
                    for i, s in enumerate(m.segments)], axis=0)
    np.testing.assert_allclose(d, brute, atol=1e-12)        # the pruning loses nothing
    assert np.array_equal(d < 0, m.inside(pose, X) >= 0)
    # mesh vertices are on the surface, or inside another segment where segments overlap
    dv = m.surface_distance(pose, bm.vertices)
    assert np.all(dv <= 1e-9)
    assert np.median(np.abs(dv)) < 1e-9


# ------------------------------------------------------------------------ serialisation

def test_json_round_trip_exact(tmp_path):
    rng = np.random.default_rng(13)
    base = default_model(1.81, 1.07)
    shapes = base.shape_array * rng.uniform(0.9, 1.1, (15, 5))
    shapes[:, 4] = np.clip(shapes[:, 4], -1, 1)
    shapes[3, 3] = math.inf
    m = base.with_shape_array(shapes)
    segs = list(m.segments)
    segs[4] = Segment(segs[4].name, segs[4].parent, segs[4].offset + rng.normal(0, 0.01, 3),
                      segs[4].rest @ rotvec_to_matrix(rng.normal(0, 0.1, 3)), segs[4].shape)
    m = BodyModel(tuple(segs))
    path = tmp_path / "model.json"
    m.save_json(path)
    back = BodyModel.load_json(path)
    assert back == m
    for a, b in zip(back.segments, m.segments):
        assert a.offset.tobytes() == b.offset.tobytes() and a.rest.tobytes() == b.rest.tobytes()
        assert a.shape == b.shape
    assert math.isinf(back.segments[3].shape.d)
    json.loads(path.read_text())                                   # strict JSON (no Infinity)
    assert "Infinity" not in path.read_text()
    assert BodyModel.from_dict(m.to_dict()) == m
    pose = random_pose(rng)
    assert Pose.from_dict(json.loads(json.dumps(pose.to_dict()))) == pose
    # a broken file gives an actionable error naming it
    bad = tmp_path / "bad.json"
    bad.write_text('{"segments": [{"name": "trunk"}]}')
    with pytest.raises(BodyModelError, match="bad.json"):
        BodyModel.load_json(bad)
    with pytest.raises(BodyModelError, match="does not exist"):
        BodyModel.load_json(tmp_path / "missing.json")


def test_model_validation():
    m = default_model()
    segs = list(m.segments)
    with pytest.raises(BodyModelError):
        BodyModel(tuple(segs[:14]))
    segs[1], segs[2] = segs[2], segs[1]
    with pytest.raises(BodyModelError):
        BodyModel(tuple(segs))
    with pytest.raises(BodyModelError):
        Segment("neck", 0, [0, 0, 1], np.diag([1.0, 1.0, -1.0]), m.segments[1].shape)
    with pytest.raises(BodyModelError):
        Pose(np.zeros(3), np.zeros((14, 3)))


# ---------------------------------------------------------------------------- joint angles

def test_joint_angles_zero_pose():
    ang = joint_angles_deg(Pose.zero())
    assert list(ang) == list(JOINT_ANGLES) and len(ang) == 24 and len(set(ang)) == 24
    assert all(v == 0.0 for v in ang.values())


def test_joint_angles_known_values():
    p = Pose.zero()
    ang = joint_angles_deg(p.with_rotation("r_forearm", [np.radians(35), 0, 0]))
    assert ang["r_elbow_flexion"] == pytest.approx(35)
    assert sum(abs(v) for k, v in ang.items() if k != "r_elbow_flexion") < 1e-9
    # a composite shoulder rotation is decomposed X-Y-Z
    a, b, c = 20.0, -15.0, 40.0
    rv = Rotation.from_euler("XYZ", [a, b, c], degrees=True).as_rotvec()
    ang = joint_angles_deg(p.with_rotation("r_upper_arm", rv))
    assert (ang["r_shoulder_flexion"], ang["r_shoulder_abduction"],
            ang["r_shoulder_internal_rotation"]) == pytest.approx((a, b, -c))
    ang = joint_angles_deg(p.with_rotation("l_upper_arm", rv))
    assert (ang["l_shoulder_flexion"], ang["l_shoulder_abduction"],
            ang["l_shoulder_internal_rotation"]) == pytest.approx((a, -b, c))
    # the trunk is decomposed heading first
    rv = Rotation.from_euler("ZXY", [170.0, 12.0, -7.0], degrees=True).as_rotvec()
    ang = joint_angles_deg(p.with_rotation("trunk", rv))
    assert (ang["trunk_rotation"], ang["trunk_flexion"], ang["trunk_lateral_bend"]) == \
        pytest.approx((170.0, 12.0, -7.0))


def _moved(model, pose, joint, seg_rot):
    """World displacement of a joint when one segment gets a rotation vector."""
    seg, rv = seg_rot
    return model.joints(pose.with_rotation(seg, rv))[J[joint]] - model.joints(pose)[J[joint]]


def _toe(model, pose, foot):
    T = model.forward_kinematics(pose)
    i = S[foot]
    return T[i, :3, 3] + T[i, :3, 2] * model.segments[i].shape.z0


@pytest.mark.parametrize("side,sx", [("r", -1.0), ("l", 1.0)])
def test_joint_angle_signs_are_anatomical(side, sx):
    """Positive angles move the limbs the way their names say, mirrored left/right."""
    m = default_model()
    p = Pose.zero()
    q = 0.3

    def angle_and_move(seg, axis, joint):
        rv = np.zeros(3)
        rv[axis] = q
        pose = p.with_rotation(seg, rv)
        return joint_angles_deg(pose), m.joints(pose)[J[joint]] - m.joints(p)[J[joint]], pose

    # shoulder horizontal flexion: the elbow moves forward (-Y)
    for axis in range(2):
        ang, mv, _ = angle_and_move(f"{side}_upper_arm", axis, f"{side}_elbow")
        if axis == 0:
            assert ang[f"{side}_shoulder_flexion"] > 0 and mv[1] < 0
        else:  # abduction: positive raises the elbow
            a = ang[f"{side}_shoulder_abduction"]
            assert np.sign(a) == np.sign(mv[2]) and abs(a) == pytest.approx(np.degrees(q))
    # internal rotation turns a forward-bent forearm down
    bent = p.with_rotation(f"{side}_forearm", [np.pi / 2, 0, 0])
    for sgn in (1.0, -1.0):
        pose = bent.with_rotation(f"{side}_upper_arm", [0, 0, sgn * q])
        ang = joint_angles_deg(pose)
        dz = m.joints(pose)[J[f"{side}_wrist"], 2] - m.joints(bent)[J[f"{side}_wrist"], 2]
        assert np.sign(ang[f"{side}_shoulder_internal_rotation"]) == -np.sign(dz)
    # elbow flexion: the wrist moves forward
    ang, mv, _ = angle_and_move(f"{side}_forearm", 0, f"{side}_wrist")
    assert ang[f"{side}_elbow_flexion"] > 0 and mv[1] < 0
    # hip flexion: the knee moves forward; abduction: away from the midline
    def angle(seg, rv, name):
        return joint_angles_deg(p.with_rotation(f"{side}_{seg}", rv))[f"{side}_{name}"]

    for sgn in (1.0, -1.0):
        rv = [sgn * q, 0, 0]
        mv = _moved(m, p, f"{side}_knee", (f"{side}_thigh", rv))
        assert np.sign(angle("thigh", rv, "hip_flexion")) == -np.sign(mv[1])
        rv = [0, sgn * q, 0]
        mv = _moved(m, p, f"{side}_knee", (f"{side}_thigh", rv))
        assert np.sign(angle("thigh", rv, "hip_abduction")) == np.sign(mv[0] * sx)
        # internal rotation: the toes turn towards the midline
        rv = [0, 0, sgn * q]
        pose = p.with_rotation(f"{side}_thigh", rv)
        toe_dx = (_toe(m, pose, f"{side}_foot") - _toe(m, p, f"{side}_foot"))[0]
        assert np.sign(angle("thigh", rv, "hip_internal_rotation")) == -np.sign(toe_dx * sx)
        # knee flexion: the ankle moves backward (+Y); dorsiflexion: the toes go up
        rv = [sgn * q, 0, 0]
        mv = _moved(m, p, f"{side}_ankle", (f"{side}_shank", rv))
        assert np.sign(angle("shank", rv, "knee_flexion")) == np.sign(mv[1])
        pose = p.with_rotation(f"{side}_foot", rv)
        toe_dz = (_toe(m, pose, f"{side}_foot") - _toe(m, p, f"{side}_foot"))[2]
        assert np.sign(angle("foot", rv, "ankle_dorsiflexion")) == np.sign(toe_dz)


def test_trunk_and_neck_angle_signs():
    m = default_model()
    p = Pose.zero()
    for seg, joint in (("trunk", "neck"), ("neck", "head")):
        names = (f"{seg}_flexion", f"{seg}_lateral_bend", f"{seg}_rotation")
        # flexion about x moves the joint above forward (-Y); lateral bend about y to +X
        mv = _moved(m, p, joint, (seg, [0.3, 0, 0]))
        assert joint_angles_deg(p.with_rotation(seg, [0.3, 0, 0]))[names[0]] > 0 and mv[1] < 0
        mv = _moved(m, p, joint, (seg, [0, 0.3, 0]))
        assert joint_angles_deg(p.with_rotation(seg, [0, 0.3, 0]))[names[1]] > 0 and mv[0] > 0
        rot = joint_angles_deg(p.with_rotation(seg, [0, 0, 0.3]))[names[2]]
        assert rot == pytest.approx(np.degrees(0.3))
    # trunk rotation +: turning to the subject's left, the left shoulder moves back (+Y)
    mv = _moved(m, p, "l_shoulder", ("trunk", [0, 0, 0.3]))
    assert mv[1] > 0


def test_shoulder_shift_moves_each_arm_in_the_trunk_frame_and_nothing_else():
    model = default_model(1.75)
    rng = np.random.default_rng(5)
    rot = rng.normal(scale=0.5, size=(15, 3))
    rigid = Pose(np.array([0.3, -0.2, 0.9]), rot)
    shift = np.array([[0.01, -0.02, 0.04], [0.0, 0.03, -0.01]])
    moved = Pose(rigid.root_translation, rot, shift)
    T0, T1 = model.forward_kinematics(rigid), model.forward_kinematics(moved)
    W_trunk = T0[S["trunk"], :3, :3]
    for side, segs in ((0, ("r_upper_arm", "r_forearm", "r_hand")), (1, ("l_upper_arm", "l_forearm", "l_hand"))):
        for name in segs:                      # the whole arm moves rigidly by the trunk-frame shift
            np.testing.assert_allclose(T1[S[name], :3, 3] - T0[S[name], :3, 3], W_trunk @ shift[side], atol=1e-12)
            np.testing.assert_array_equal(T1[S[name], :3, :3], T0[S[name], :3, :3])
    others = [i for i in range(15) if SEGMENTS[i].split("_")[-1] not in ("arm", "forearm", "hand")]
    np.testing.assert_array_equal(T1[others], T0[others])
    # the batch call, the pose's dict round trip and equality carry it
    Tb = model.forward_kinematics_batch(rigid.root_translation[None], rot[None], shift[None])[0]
    np.testing.assert_array_equal(Tb, T1)
    assert Pose.from_dict(moved.to_dict()) == moved and moved != rigid
    assert Pose.from_dict({"root_translation": [0, 0, 0], "rotations": rot.tolist()}).shoulder_shift.sum() == 0
    np.testing.assert_array_equal(moved.with_rotation(3, [0.1, 0, 0]).shoulder_shift, shift)
    np.testing.assert_array_equal(moved.with_translation([0, 0, 1]).shoulder_shift, shift)
    with pytest.raises(BodyModelError, match="shoulder_shift"):
        Pose(rigid.root_translation, rot, np.zeros(3))
