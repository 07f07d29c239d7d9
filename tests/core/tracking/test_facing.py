"""Which way the subject faces, from the face's skin seen camera by camera."""
from __future__ import annotations

import cv2
import numpy as np

from mocap.core.model.anthropometry import default_model
from mocap.core.io.camera import look_at
from mocap.core.tracking.facing import face_score, front_of_joints, head_skin_fractions

HEAD = np.array([0.1, -0.2, 1.6])
SKIN_BGR, HAIR_BGR, WALL_BGR = (120, 160, 220), (40, 40, 60), (90, 110, 100)


def _rig(n=8):
    return [look_at(f"cam{i}", (3.0 * np.cos(a), 3.0 * np.sin(a), 1.8), (0.0, 0.0, 1.2), size=(320, 240))
            for i, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False))]


def _views(rig, front, skin=SKIN_BGR):
    """Each camera's image of a head at HEAD: a disc, skin where the camera is in front of
    the face (and a little to its sides), hair behind; its silhouette is the disc."""
    images, masks = [], []
    for cam in rig:
        im = np.full((240, 320, 3), WALL_BGR, np.uint8)
        m = np.zeros((240, 320), np.uint8)
        u, v = cam.project(HEAD[None])[0]
        r = int(round(0.1 * cam.K[0, 0] / np.linalg.norm(cam.center - HEAD)))
        d = (cam.center - HEAD)[:2]
        cos = d @ front[:2] / np.linalg.norm(d)
        cv2.circle(m, (int(round(u)), int(round(v))), r, 1, -1)
        cv2.circle(im, (int(round(u)), int(round(v))), r, HAIR_BGR, -1)
        if cos > -0.2:   # the face, seen more the more the camera faces it
            w = int(round(r * min(1.0, 0.5 + cos)))
            cv2.ellipse(im, (int(round(u)), int(round(v))), (max(w, 1), r), 0, 0, 360, skin, -1)
        images.append(im)
        masks.append(m > 0)
    return images, masks


def test_the_face_tells_front_from_back():
    rig = _rig()
    front = np.array([0.6, -0.8, 0.0])
    images, masks = _views(rig, front)
    fr = head_skin_fractions(rig, images, masks, HEAD)
    assert np.all(np.isfinite(fr)) and fr.max() > 0.8 and fr.min() == 0.0    # dark hair is not skin
    assert face_score(rig, images, masks, HEAD, front) > 0.8
    assert face_score(rig, images, masks, HEAD, -front) < -0.8
    # sideways, the cue is weak either way
    side = np.array([0.8, 0.6, 0.0])
    assert abs(face_score(rig, images, masks, HEAD, side)) < 0.5


def test_no_colour_no_skin_or_too_few_cameras_cannot_tell():
    rig = _rig()
    front = np.array([0.0, -1.0, 0.0])
    images, masks = _views(rig, front)
    grey = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in images]
    assert np.isnan(face_score(rig, grey, masks, HEAD, front))
    hooded, _ = _views(rig, front, skin=HAIR_BGR)
    assert np.isnan(face_score(rig, hooded, masks, HEAD, front))
    assert np.isnan(face_score(rig[:3], images[:3], masks[:3], HEAD, front))
    # a missing mask leaves that camera out, the others still tell
    masks[0] = None
    assert face_score(rig, images, masks, HEAD, front) > 0.8


def test_front_of_joints_follows_the_heading():
    model = default_model(1.75)
    for heading_deg in (0.0, 90.0, 200.0):
        a = np.radians(heading_deg)
        J = model.joints(model.standing_pose((0.0, 0.0), heading_rad=a))
        # at heading 0 the subject faces -Y; headings turn about +Z
        assert front_of_joints(J) @ np.array([np.sin(a), -np.cos(a), 0.0]) > 0.99


def test_a_head_without_hair_tells_nothing():
    """A skin-coloured head all round (a bald head, our synthetic bodies): the skin
    fractions barely change from camera to camera and their correlation with the heading
    would follow the lighting, so the cue abstains."""
    rig = _rig()
    front = np.array([0.0, -1.0, 0.0])
    images, masks = _views(rig, front)
    bald, _ = _views(rig, front)
    for im, m, k in zip(bald, masks, range(len(rig))):
        shade = 200 + 5 * k                                 # a little shading per camera
        im[m] = (int(0.55 * shade), int(0.72 * shade), shade)
    assert np.isnan(face_score(rig, bald, masks, HEAD, front))
    assert np.isnan(face_score(rig, bald, masks, HEAD, -front))


def test_a_reinitialisation_that_turns_the_body_round_needs_the_face():
    """Tracker._turned_round_unseen: a candidate facing more than 90 degrees away from the
    tracked pose is refused unless the face says the tracked pose faces backwards or the
    candidate the right way; a smaller turn, or the face cue off, is never refused."""
    from dataclasses import replace

    from mocap.core.io.joints import JOINTS
    from mocap.core.tracking.config import TrackingConfig
    from mocap.core.tracking.tracker import Tracker

    model = default_model(1.75, 1.0)
    rig = _rig()
    pose = model.standing_pose((0.1, -0.2), 0.3)
    back = model.standing_pose((0.1, -0.2), 0.3 + np.pi)
    turned = model.standing_pose((0.1, -0.2), 0.3 + np.deg2rad(60))
    J = model.joints(pose)
    head, front = J[JOINTS.index("head")], front_of_joints(J)

    def views(f):
        images, masks = [], []
        for cam in rig:
            im = np.full((240, 320, 3), WALL_BGR, np.uint8)
            m = np.zeros((240, 320), np.uint8)
            u, v = (int(round(x)) for x in cam.project(head[None])[0])
            r = int(round(0.1 * cam.K[0, 0] / np.linalg.norm(cam.center - head)))
            d = (cam.center - head)[:2]
            cos = d @ f[:2] / np.linalg.norm(d)
            cv2.circle(m, (u, v), r, 1, -1)
            cv2.circle(im, (u, v), r, HAIR_BGR, -1)
            if cos > -0.2:
                w = int(round(r * min(1.0, 0.5 + cos)))
                cv2.ellipse(im, (u, v), (max(w, 1), r), 0, 0, 360, SKIN_BGR, -1)
            images.append(im)
            masks.append(m > 0)
        return images, masks

    tr = Tracker.__new__(Tracker)           # only the model, the rig and the config are used
    tr.model, tr.rig, tr.config = model, rig, TrackingConfig()
    seen_front, seen_back = views(front), views(-front)
    assert face_score(rig, *seen_front, head, front) > 0.8     # the views say what they should
    assert tr._turned_round_unseen(pose, back, *seen_front)     # the face is where pose faces: refused
    assert not tr._turned_round_unseen(pose, back, *seen_back)  # the face says pose is backwards
    grey = [np.repeat(cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)[..., None], 3, 2) for im in seen_front[0]]
    assert tr._turned_round_unseen(pose, back, grey, seen_front[1])   # no face to tell: refused
    assert not tr._turned_round_unseen(pose, turned, *seen_front)     # 60 degrees: not a turnaround
    tr.config = replace(tr.config, face_cue=False)
    assert not tr._turned_round_unseen(pose, back, *seen_front)
