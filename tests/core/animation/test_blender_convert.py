"""OpenCV <-> Blender conventions, checked numerically (no Blender needed)."""
from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap.core.animation import blender_convert as bc
from mocap.core.io.camera import Camera, look_at

ROOT = Path(__file__).resolve().parents[3]


def _random_camera(rng, name="c", size=(648, 484)) -> Camera:
    """A camera with fx != fy, an off-centre principal point, looking at the volume."""
    W, H = size
    eye = rng.uniform(-4, 4, 3)
    eye[2] = rng.uniform(0.5, 3.0)
    cam = look_at(name, eye, rng.uniform(-0.5, 0.5, 3) + [0, 0, 1.0], size=size,
                  fov_x_deg=rng.uniform(40, 90))
    K = cam.K.copy()
    K[1, 1] *= rng.uniform(0.9, 1.1)
    K[0, 2] += rng.uniform(-0.08, 0.08) * W
    K[1, 2] += rng.uniform(-0.08, 0.08) * H
    return Camera(name, size, K, np.zeros(0), cam.R, cam.t)


@pytest.mark.parametrize("size", [(648, 484), (1088, 1920), (640, 640), (1920, 1080)])
def test_blender_view_reproduces_opencv_projection(size):
    rng = np.random.default_rng(1)
    for k in range(20):
        cam = _random_camera(rng, f"c{k}", size)
        b = bc.camera_to_blender(cam)
        P = rng.uniform([-1, -1, 0], [1, 1, 2], (200, 3))
        view = bc.blender_view(b, P)
        uv_blender = bc.view_to_pixels(view[:, :2], b.resolution)
        np.testing.assert_allclose(uv_blender, cam.project(P), atol=1e-8)
        np.testing.assert_allclose(view[:, 2], cam.depth(P), atol=1e-12)
        assert b.sensor_fit == "HORIZONTAL"
        assert min(b.pixel_aspect) == 1.0 and max(b.pixel_aspect) >= 1.0


def test_intrinsics_round_trip_and_properties():
    rng = np.random.default_rng(2)
    for _ in range(50):
        cam = _random_camera(rng)
        b = bc.camera_to_blender(cam, sensor_width_mm=rng.uniform(10, 50))
        K = bc.blender_to_intrinsics(b.lens_mm, b.sensor_width_mm, b.sensor_height_mm, b.sensor_fit,
                                     b.shift_x, b.shift_y, b.resolution, b.pixel_aspect)
        np.testing.assert_allclose(K, cam.K, rtol=1e-12, atol=1e-9)
        assert b.fx == pytest.approx(cam.K[0, 0], rel=1e-12)
        assert b.fy == pytest.approx(cam.K[1, 1], rel=1e-12)
        back = bc.camera_from_blender(b)
        np.testing.assert_allclose(back.R, cam.R, atol=1e-12)
        np.testing.assert_allclose(back.t, cam.t, atol=1e-12)


def test_centred_principal_point_has_zero_shift_and_known_lens():
    # 60 deg horizontal field of view on a 36 mm sensor: lens = 18 / tan(30 deg)
    cam = look_at("c", (3, 0, 1), (0, 0, 1), size=(640, 480), fov_x_deg=60.0)
    b = bc.camera_to_blender(cam)
    assert b.shift_x == pytest.approx(0.0, abs=1e-15)
    assert b.shift_y == pytest.approx(0.0, abs=1e-15)
    assert b.lens_mm == pytest.approx(18.0 / math.tan(math.radians(30.0)), rel=1e-12)
    assert b.pixel_aspect == (1.0, 1.0)
    # a principal point one pixel right of the centre shifts the view left by 1/W
    K = cam.K.copy()
    K[0, 2] += 1.0
    b2 = bc.camera_to_blender(Camera("c", cam.size, K, (), cam.R, cam.t))
    assert b2.shift_x == pytest.approx(-1.0 / 640)


def test_blender_sensor_fits_follow_blender_rules():
    # AUTO on a portrait image fits the *height* but still uses sensor_width.
    K = bc.blender_to_intrinsics(50.0, 36.0, 24.0, "AUTO", 0.0, 0.0, (1080, 1920))
    assert K[0, 0] == pytest.approx(50.0 * 1920 / 36.0)
    assert K[1, 1] == pytest.approx(K[0, 0])
    np.testing.assert_allclose(K[:2, 2], [(1080 - 1) / 2, (1920 - 1) / 2])
    # AUTO on a landscape image equals HORIZONTAL
    a = bc.blender_to_intrinsics(35.0, 36.0, 24.0, "AUTO", 0.1, -0.05, (1920, 1080))
    h = bc.blender_to_intrinsics(35.0, 36.0, 24.0, "HORIZONTAL", 0.1, -0.05, (1920, 1080))
    np.testing.assert_allclose(a, h)
    # VERTICAL uses sensor_height over the image height; shift in units of the height
    v = bc.blender_to_intrinsics(35.0, 36.0, 24.0, "VERTICAL", 0.1, 0.0, (1920, 1080))
    assert v[1, 1] == pytest.approx(35.0 * 1080 / 24.0)
    assert v[0, 2] == pytest.approx((1920 - 1) / 2 - 0.1 * 1080)
    # non-square pixels: pixel aspect (1, 2) halves fy
    p = bc.blender_to_intrinsics(35.0, 36.0, 24.0, "HORIZONTAL", 0.0, 0.0, (1000, 500), (1.0, 2.0))
    assert p[1, 1] == pytest.approx(p[0, 0] / 2.0)
    with pytest.raises(ValueError):
        bc.blender_to_intrinsics(35.0, 36.0, 24.0, "DIAGONAL", 0, 0, (10, 10))


def test_matrix_world_axes():
    cam = look_at("c", (2.0, -3.0, 1.5), (0, 0, 1), size=(640, 480))
    M = bc.matrix_world_from_opencv(cam.R, cam.t)
    np.testing.assert_allclose(M[:3, 3], cam.center, atol=1e-12)
    # Blender cameras look down their local -Z; OpenCV's optical axis is camera +z
    np.testing.assert_allclose(-M[:3, 2], cam.axis, atol=1e-12)
    # Blender's +Y is up in the image: OpenCV's -y
    np.testing.assert_allclose(M[:3, 1], -cam.R[1], atol=1e-12)
    assert np.linalg.det(M[:3, :3]) == pytest.approx(1.0)
    # object scale is ignored on the way back
    S = M.copy()
    S[:3, :3] *= 2.5
    R, t = bc.matrix_world_to_opencv(S)
    np.testing.assert_allclose(R, cam.R, atol=1e-12)
    np.testing.assert_allclose(t, cam.t, atol=1e-12)


def test_view_pixel_conventions():
    size = (640, 480)
    # frame corners: view (0, 1) is the top-left corner = pixel (-0.5, -0.5)
    np.testing.assert_allclose(bc.view_to_pixels([[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]], size),
                               [[-0.5, -0.5], [639.5, 479.5], [319.5, 239.5]])
    uv = np.random.default_rng(3).uniform(-10, 700, (100, 2))
    np.testing.assert_allclose(bc.view_to_pixels(bc.pixels_to_view(uv, size), size), uv, atol=1e-9)


def test_skew_is_reported_not_converted():
    cam = look_at("c", (3, 0, 1), (0, 0, 1), size=(640, 480))
    K = cam.K.copy()
    K[0, 1] = 2.0
    b = bc.camera_to_blender(Camera("c", cam.size, K, (), cam.R, cam.t))
    assert b.skew == 2.0
    assert b.skew_error_px() == pytest.approx(2.0 * 240 / K[1, 1])


@pytest.mark.parametrize("fps,expected", [(30, (30, 1.0)), (25.0, (25, 1.0)), (29.97, (30, 1.001)),
                                          (30000 / 1001, (30, 1.001)), (59.94, (60, 1.001)),
                                          (23.976, (24, 1.001))])
def test_fps_to_blender(fps, expected):
    f, base = bc.fps_to_blender(fps)
    assert (f, base) == (expected[0], pytest.approx(expected[1]))
    assert f / base == pytest.approx(fps, rel=2e-4)


def test_fps_to_blender_arbitrary_and_invalid():
    f, base = bc.fps_to_blender(12.5)
    assert f == 13 and f / base == pytest.approx(12.5, rel=1e-12)
    with pytest.raises(bc.MocapError):
        bc.fps_to_blender(0.0)


# ------------------------------------------------------------------ quaternions
def _scipy_wxyz(rot: Rotation) -> np.ndarray:
    q = rot.as_quat()                 # x, y, z, w
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def test_quaternion_conversions_match_scipy():
    rng = np.random.default_rng(4)
    rv = rng.normal(size=(500, 3)) * 1.5
    rv[:5] = [[0, 0, 0], [1e-12, 0, 0], [math.pi, 0, 0], [0, math.pi, 0], [0, 0, -math.pi]]
    rot = Rotation.from_rotvec(rv)
    q = bc.rotvecs_to_quaternions(rv)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    ref = _scipy_wxyz(rot)
    same = np.abs(np.sum(q * ref, axis=1))
    np.testing.assert_allclose(same, 1.0, atol=1e-12)
    qm = bc.matrices_to_quaternions(rot.as_matrix())
    assert np.all(qm[:, 0] >= 0)
    np.testing.assert_allclose(np.abs(np.sum(qm * ref, axis=1)), 1.0, atol=1e-10)
    np.testing.assert_allclose(bc.quaternions_to_matrices(q), rot.as_matrix(), atol=1e-12)
    # batch shapes are kept
    assert bc.matrices_to_quaternions(rot.as_matrix().reshape(50, 10, 3, 3)).shape == (50, 10, 4)


def test_make_continuous_flips_signs_only():
    rng = np.random.default_rng(5)
    # a smooth rotation path sampled per frame, two bones, signs scrambled
    t = np.linspace(0, 6 * np.pi, 300)
    rv = np.stack([np.stack([np.sin(t), np.cos(0.7 * t), 0.5 * t], -1),
                   np.stack([0.1 * t, np.zeros_like(t), np.sin(2 * t)], -1)], axis=1)
    q = bc.rotvecs_to_quaternions(rv)
    scrambled = q * rng.choice([-1.0, 1.0], size=q.shape[:2])[..., None]
    c = bc.make_continuous(scrambled, axis=0)
    dots = np.sum(c[1:] * c[:-1], axis=-1)
    assert dots.min() > 0.9                       # no hemisphere jump between frames
    np.testing.assert_allclose(np.abs(np.sum(c * q, axis=-1)), 1.0, atol=1e-12)  # same rotations
    np.testing.assert_array_equal(c[0], scrambled[0])
    assert (np.sum(scrambled[1:] * scrambled[:-1], axis=-1) < 0).any()  # the test had flips to fix


# ------------------------------------------------------------------ bones
def test_vec_roll_matches_blender_conventions():
    # Bone along +Y with roll 0 is the identity; along +Z: X = +X, Z = -Y (Blender's).
    np.testing.assert_allclose(bc.vec_roll_to_matrix([0, 1, 0], 0.0), np.eye(3), atol=1e-15)
    np.testing.assert_allclose(bc.vec_roll_to_matrix([0, 0, 2.0], 0.0),
                               [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)
    # Along -Y (the singular direction) Blender uses the symmetry about Z.
    np.testing.assert_allclose(bc.vec_roll_to_matrix([0, -1, 0], 0.0), np.diag([-1, -1, 1]), atol=1e-15)
    # roll turns the bone about its own Y axis, positive = right-handed
    M = bc.vec_roll_to_matrix([0, 1, 0], math.pi / 2)
    np.testing.assert_allclose(M[:, 0], [0, 0, -1], atol=1e-15)


def test_vec_roll_round_trip():
    rng = np.random.default_rng(6)
    vec = rng.normal(size=(400, 3))
    vec[:3] = [[0, -1, 0], [1e-5, -1, 0], [0, -1, 3e-3]]        # near the singularity
    roll = rng.uniform(-math.pi, math.pi, 400)
    M = bc.vec_roll_to_matrix(vec, roll)
    I = np.broadcast_to(np.eye(3), M.shape)
    # within ~6 deg of -Y Blender's series expansion is orthonormal only to ~1e-5
    near = 1.0 + vec[:, 1] / np.linalg.norm(vec, axis=1) <= 6.1e-3
    assert near[:3].all()
    MMt = M @ np.swapaxes(M, 1, 2)
    np.testing.assert_allclose(MMt[~near], I[~near], atol=1e-12)
    np.testing.assert_allclose(MMt[near], I[near], atol=1e-4)
    np.testing.assert_allclose(np.linalg.det(M), 1.0, atol=1e-4)
    unit = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    np.testing.assert_allclose(M[~near, :, 1], unit[~near], atol=1e-12)
    np.testing.assert_allclose(M[near, :, 1], unit[near], atol=1e-4)   # Blender snaps to -Y
    v2, r2 = bc.matrix_to_vec_roll(M)
    d = np.angle(np.exp(1j * (r2 - roll)))
    np.testing.assert_allclose(d[~near], 0.0, atol=1e-9)
    np.testing.assert_allclose(d[near][2:], 0.0, atol=1e-4)
    np.testing.assert_allclose(bc.vec_roll_to_matrix(v2, r2), M, atol=1e-5)


def test_bone_from_segment_is_a_rotation():
    B = bc.BONE_FROM_SEGMENT
    np.testing.assert_allclose(B @ B.T, np.eye(3))
    assert np.linalg.det(B) == pytest.approx(1.0)


def test_bone_names_are_rigify_style_and_mirror():
    from mocap.core.model.body_model import SEGMENTS

    names = [bc.bone_name(s) for s in SEGMENTS]
    assert len(set(names)) == len(SEGMENTS)
    for n in ("spine", "neck", "head", "upper_arm.L", "forearm.R", "hand.L", "thigh.R", "shin.L", "foot.R"):
        assert n in names
    for s in SEGMENTS:
        if s.startswith("l_"):
            r = bc.bone_name("r_" + s[2:])
            assert bc.bone_name(s) == r[:-2] + ".L" and r.endswith(".R")
    assert bc.SEGMENT_OF_BONE["shin.L"] == "l_shank"


@pytest.fixture(scope="module")
def model():
    from mocap.core.model.anthropometry import default_model

    return default_model(1.78, 1.0)


def _random_poses(model, n, seed):
    rng = np.random.default_rng(seed)
    tr = rng.uniform(-1, 1, (n, 3))
    rv = rng.normal(scale=0.8, size=(n, len(model.segments), 3))
    return tr, rv


def test_bone_rest_of_default_model(model):
    rest_root = model.standing_pose().root_translation
    br = bc.bone_rest(model, rest_root)
    from mocap.core.model.body_model import Pose

    T = model.forward_kinematics(Pose(rest_root, np.zeros((15, 3))))
    np.testing.assert_allclose(br.heads, T[:, :3, 3], atol=1e-12)
    idx = {n: i for i, n in enumerate(br.names)}
    # chains are connected; limbs hang from the trunk unconnected
    for child in ("neck", "head", "forearm.L", "hand.R", "shin.L", "foot.R"):
        assert br.connected[idx[child]], child
    for child in ("spine", "upper_arm.L", "upper_arm.R", "thigh.L", "thigh.R"):
        assert not br.connected[idx[child]], child
    for i, p in enumerate(br.parents):
        if br.connected[i]:
            np.testing.assert_allclose(br.heads[i], br.tails[p], atol=1e-12)
    # the spine ends at the base of the neck, the head bone spans the head segment
    np.testing.assert_allclose(br.tails[idx["spine"]], br.heads[idx["neck"]], atol=1e-12)
    head_len = np.linalg.norm(br.tails[idx["head"]] - br.heads[idx["head"]])
    assert head_len == pytest.approx(model.segments[2].shape.z0)
    # rest matrices: Y along head -> tail, and head/tail/roll give the same matrix back
    d = br.tails - br.heads
    np.testing.assert_allclose(br.matrices[:, :3, 1], d / np.linalg.norm(d, axis=1, keepdims=True),
                               atol=1e-12)
    np.testing.assert_allclose(bc.vec_roll_to_matrix(d, br.rolls), br.matrices[:, :3, :3], atol=1e-9)
    # the right thigh hangs down: bone Y = -Z, bone X = segment x = +X
    th = br.matrices[idx["thigh.R"], :3, :3]
    np.testing.assert_allclose(th[:, 1], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(th[:, 0], [1, 0, 0], atol=1e-12)


def _blender_pose_eval(br: bc.BoneRest, loc, quat, bone_loc=None):
    """Blender's pose evaluation: P_i = P_parent @ B_parent^-1 @ B_i @ T(loc_i) R(q_i)
    (``loc`` the root's, ``bone_loc`` (B, 3) every unconnected bone's)."""
    n = len(br.names)
    R = bc.quaternions_to_matrices(quat)
    P = np.zeros((n, 4, 4))
    for i in range(n):
        basis = np.eye(4)
        basis[:3, :3] = R[i]
        if bone_loc is not None and not br.connected[i]:
            basis[:3, 3] = bone_loc[i]
        if i == 0:
            basis[:3, 3] = loc
            P[i] = br.matrices[i] @ basis
        else:
            p = br.parents[i]
            P[i] = P[p] @ np.linalg.inv(br.matrices[p]) @ br.matrices[i] @ basis
    return P


def test_pose_channels_reproduce_forward_kinematics(model):
    rest_root = model.standing_pose().root_translation
    br = bc.bone_rest(model, rest_root)
    tr, rv = _random_poses(model, 25, seed=7)
    ch = bc.pose_channels(model, tr, rv, rest_root)
    assert ch.location.shape == (25, 3) and ch.quaternion.shape == (25, 15, 4)
    T = model.forward_kinematics_batch(tr, rv)
    for f in range(25):
        P = _blender_pose_eval(br, ch.location[f], ch.quaternion[f])
        np.testing.assert_allclose(P[:, :3, 3], T[f, :, :3, 3], atol=1e-12)
        np.testing.assert_allclose(P[:, :3, :3], T[f, :, :3, :3] @ bc.BONE_FROM_SEGMENT, atol=1e-12)


def test_pose_channels_move_the_upper_arms_by_the_shoulder_shift(model):
    rest_root = model.standing_pose().root_translation
    br = bc.bone_rest(model, rest_root)
    tr, rv = _random_poses(model, 12, seed=3)
    shift = np.random.default_rng(4).normal(scale=0.04, size=(12, 2, 3))
    ch = bc.pose_channels(model, tr, rv, rest_root, shift)
    assert ch.bone_location.shape == (12, 15, 3)
    moved = [i for i in range(15) if np.any(ch.bone_location[:, i] != 0)]
    assert moved == [0, 3, 6]                      # the root and the two upper arms
    T = model.forward_kinematics_batch(tr, rv, shift)
    T0 = model.forward_kinematics_batch(tr, rv)
    assert np.abs(T[:, 4, :3, 3] - T0[:, 4, :3, 3]).max() > 0.01   # the shift moves the elbows
    for f in range(12):
        P = _blender_pose_eval(br, ch.location[f], ch.quaternion[f], ch.bone_location[f])
        np.testing.assert_allclose(P[:, :3, 3], T[f, :, :3, 3], atol=1e-12)
        np.testing.assert_allclose(P[:, :3, :3], T[f, :, :3, :3] @ bc.BONE_FROM_SEGMENT, atol=1e-12)
    with pytest.raises(bc.MocapError):
        bc.pose_channels(model, tr, rv, rest_root, shift[:, :1])


def test_pose_channels_are_continuous(model):
    # slow spin of the trunk through several turns: rotation vectors wrap at pi
    n = 200
    ang = np.linspace(0, 5 * np.pi, n)
    rv = np.zeros((n, 15, 3))
    rv[:, 0, 2] = np.angle(np.exp(1j * ang))       # wrapped to (-pi, pi]
    ch = bc.pose_channels(model, np.zeros((n, 3)), rv)
    dots = np.sum(ch.quaternion[1:] * ch.quaternion[:-1], axis=-1)
    assert dots.min() > 0.99
    assert ch.quaternion[0, :, 0].min() >= 0


def test_pose_channels_rejects_bad_shapes(model):
    with pytest.raises(bc.MocapError):
        bc.pose_channels(model, np.zeros((3, 3)), np.zeros((4, 15, 3)))


# ------------------------------------------------------------------ BVH axes
def _parse_bvh(text):
    """Tiny BVH reader: joints (name, parent, offset, channels) and the motion array."""
    joints, stack, motion = [], [], []
    lines = iter(text.splitlines())
    for line in lines:
        s = line.split()
        if not s:
            continue
        if s[0] in ("ROOT", "JOINT"):
            joints.append({"name": s[1], "parent": stack[-1] if stack else -1})
        elif s[0] == "End":
            joints.append({"name": None, "parent": stack[-1]})
        elif s[0] == "{":
            stack.append(len(joints) - 1)
        elif s[0] == "}":
            stack.pop()
        elif s[0] == "OFFSET":
            joints[-1]["offset"] = np.array(s[1:4], dtype=float)
        elif s[0] == "CHANNELS":
            joints[-1]["channels"] = s[2:]
        elif s[0] == "MOTION":
            next(lines)
            next(lines)
            motion = [np.array(l.split(), dtype=float) for l in lines if l.strip()]
            break
    return joints, np.array(motion)


def _bvh_positions(text):
    """World positions (F, J, 3) of every joint and end site."""
    joints, motion = _parse_bvh(text)
    out = np.zeros((len(motion), len(joints), 3))
    for f, row in enumerate(motion):
        k = 0
        G = [None] * len(joints)
        for j, jt in enumerate(joints):
            M = np.eye(4)
            M[:3, 3] = jt["offset"]
            R = np.eye(3)
            for ch in jt.get("channels", []):
                v = row[k]
                k += 1
                if ch.endswith("position"):
                    M[:3, 3] = M[:3, 3] + v * np.eye(3)["XYZ".index(ch[0])] - (
                        jt["offset"] * np.eye(3)["XYZ".index(ch[0])] if jt["parent"] == -1 else 0)
                else:
                    R = R @ Rotation.from_euler(ch[0].lower(), v, degrees=True).as_matrix()
            M[:3, :3] = R
            G[j] = M if jt["parent"] == -1 else G[jt["parent"]] @ M
            out[f, j] = G[j][:3, 3]
    return out


_BVH_Z_UP = """HIERARCHY
ROOT spine
{
\tOFFSET 0.100000 0.200000 1.000000
\tCHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
\tJOINT arm
\t{
\t\tOFFSET 0.300000 0.000000 0.400000
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0.000000 -0.250000 0.100000
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.033333
0.1 0.2 1.0 0 0 0 0 0 0
0.5 -0.3 1.1 10 20 30 -40 50 60
-0.2 0.7 0.9 -90 45 170 5 -80 33
"""


def test_bvh_y_up_rewrite_is_a_rigid_axis_change():
    before = _bvh_positions(_BVH_Z_UP)
    text = bc.bvh_z_up_to_y_up(_BVH_Z_UP)
    after = _bvh_positions(text)
    A = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=float)    # Blender -> BVH Y-up
    np.testing.assert_allclose(after, before @ A.T, atol=2e-6)
    assert "CHANNELS 3 Yrotation Xrotation Zrotation" in text        # Z->Y, X->X, Y->Z
    assert "Frames: 3" in text


def test_bvh_rewrite_rejects_inconsistent_files():
    bad = _BVH_Z_UP.replace("0.1 0.2 1.0 0 0 0 0 0 0", "0.1 0.2 1.0 0 0 0")
    with pytest.raises(bc.MocapError, match="values"):
        bc.bvh_z_up_to_y_up(bad)


# ------------------------------------------------------------------ purity
def test_core_modules_never_import_blender():
    for name in ("animation/blender_convert.py", "model/poses.py"):
        tree = ast.parse((ROOT / "core" / name).read_text())
        for node in ast.walk(tree):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mods = [node.module or ""]
            for m in mods:
                assert m.split(".")[0] not in ("bpy", "mathutils", "bpy_extras"), (name, m)
