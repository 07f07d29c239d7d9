import json

import cv2
import numpy as np
import pytest

from mocap.core.model import synthetic as S
from mocap.core.model.body_model import BodyModel, Pose
from mocap.core.model.anthropometry import default_model
from mocap.core.errors import MocapError
from mocap.core.io.joints import read_joints_csv
from mocap.core.io.take import open_take


def test_ring_rig_sees_the_capture_area():
    rig = S.ring_rig(8)
    assert len(rig) == 8
    # every camera sees a 2 m tall person standing anywhere within 0.5 m of the centre
    pts = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (0.0, 2.0)])
    for cam in rig:
        assert np.all(cam.depth(pts) > 2.0)
        assert cam.in_image(cam.project(pts)).all(), cam.name
        assert 3.0 < np.linalg.norm(cam.center[:2]) < 4.0


@pytest.mark.parametrize("kind", S.MOTIONS)
def test_motion_moves_every_joint_smoothly_with_feet_on_the_floor(kind):
    model = default_model(1.75)
    fps = 30.0
    poses = S.motion(model, 90 if kind != "walk" else 120, fps, kind)
    rot = np.stack([p.rotations for p in poses])
    from scipy.spatial.transform import Rotation

    # how far each joint turns away from its first-frame rotation over the take
    span = np.array([np.degrees((Rotation.from_rotvec(rot[0, i]).inv() * Rotation.from_rotvec(rot[:, i]))
                                .magnitude().max()) for i in range(rot.shape[1])])
    names = [s.name for s in model.segments]
    # the exercise moves every joint (the trunk's yaw included) by at least a few degrees;
    # the others move at least the limbs
    must = names if kind == "exercise" else [n for n in names if n.split("_", 1)[-1] in
                                            ("upper_arm", "forearm", "thigh", "shank", "foot")]
    moved = dict(zip(names, span))
    assert all(moved[n] > 3.0 for n in must), {n: round(float(moved[n]), 1) for n in must}
    J = np.stack([model.joints(p) for p in poses])
    speed = np.linalg.norm(np.diff(J, axis=0), axis=2) * fps
    assert speed.max() < 5.0  # m/s (a fast hand or a swinging foot): no jumps between frames
    # the lowest point of the body touches the floor in every frame, nothing goes below it
    lowest = np.array([S.body_mesh(model, p)[0][:, 2].min() for p in poses])
    assert np.all(lowest > -0.005) and np.all(lowest < 0.01)
    assert np.all(J[:, 2, 2] > 1.0)  # the head stays up: no somersaults


def test_rounded_box_mesh_is_closed_and_outward():
    V, F = S._rounded_box_mesh(0.4, 0.06, 0.05)
    # closed: every edge is shared by exactly two faces, in opposite directions
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    fwd = {tuple(x) for x in e}
    assert len(fwd) == len(e) and all((b, a) in fwd for a, b in fwd)
    # outward: the signed volume is positive and close to the box-ish solid's
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    assert 0.7 * (0.4 * np.pi * 0.06 * 0.05) < vol < 0.4 * 4 * 0.06 * 0.05


def test_small_take_round_trip(tmp_path):
    spec = S.TakeSpec(n_cameras=3, size=(160, 120), frames=3, seed=3)
    out = S.make_take(tmp_path / "take", spec)
    assert not (tmp_path / "take.partial").exists()
    take = open_take(out)
    assert take.frame_count == 3 and len(take.rig) == 3 and take.fps == 30.0
    assert take.plates is not None and len(take.plates) == 3
    gt = out / "ground_truth"
    model = BodyModel.load_json(gt / "model.json")
    poses = [Pose.from_dict(p) for p in json.loads((gt / "poses.json").read_text())["poses"]]
    frames, J = read_joints_csv(gt / "joints.csv")
    assert np.array_equal(frames, [0, 1, 2])
    assert np.allclose(J, np.stack([model.joints(p) for p in poses]), atol=1e-6)
    for f, images in take.frames():
        for cam, img in zip(take.rig, images):
            lab = cv2.imread(str(gt / "labels" / cam.name / f"{f:06d}.png"), cv2.IMREAD_UNCHANGED)
            assert lab.shape == (120, 160)
            fg = lab > 0
            assert 0.02 < fg.mean() < 0.6
            # the pelvis projects onto a trunk pixel (label 1 = segment 0) or a thigh
            u, v = np.rint(cam.project(J[f, :1])[0]).astype(int)
            assert lab[v, u] in (1, 10, 13)
            # the image differs from the plate on the body, hardly anywhere else
            plate = take.plate(cam.name).astype(int)
            diff = np.abs(img.astype(int) - plate).max(axis=2)
            assert np.median(diff[fg]) > 15
            assert np.percentile(diff[~fg], 50) < 12


def test_capsule_body_is_outside_the_model_family():
    model = default_model(1.7)
    pose = model.standing_pose()
    V1, F1, L1, _ = S.body_mesh(model, pose, "superquadric")
    V2, F2, L2, _ = S.body_mesh(model, pose, "capsules")
    cam = S.ring_rig(8)[0]
    from mocap.core.model.render import rasterize

    m1 = rasterize(cam, V1, F1, L1).mask
    m2 = rasterize(cam, V2, F2, L2).mask
    iou = (m1 & m2).sum() / (m1 | m2).sum()
    assert 0.5 < iou < 0.95  # the same person, but not the same shape


def test_bad_spec_rejected():
    with pytest.raises(MocapError, match="cameras"):
        S.TakeSpec(n_cameras=0)
    with pytest.raises(MocapError, match="motion"):
        S.TakeSpec(motion="dance")
    with pytest.raises(MocapError, match="stature"):
        S.TakeSpec(stature_m=3.0)
