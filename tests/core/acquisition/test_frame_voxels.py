"""Key-frame voxels, silhouette edges, tight voxels and the radial residual (acquisition.frame_voxels)."""
from __future__ import annotations

import numpy as np
import pytest

from mocap.core.acquisition.frame_voxels import (FrameVoxels, _boundary, robust_hull_loss, _tight,
                                                 tight_planes, voxel_depths, radial_residuals,
                                                 silhouette_edges)
from mocap.core.model.body_model import Pose
from mocap.core.model.superquadric import SuperQuadric
from mocap.core.model.anthropometry import default_model
from mocap.core.bottomup.registration import voxelize_body


def test_radial_residuals_match_the_exact_surface_distance():
    sq = SuperQuadric(0.05, 0.035, 0.4, 4.0, -0.4)
    rng = np.random.default_rng(0)
    z = rng.uniform(0.15, 0.85, 400) * sq.z0
    th = rng.uniform(0, 2 * np.pi, 400)
    a = sq.profile(z)
    on = np.stack([a * sq.x0 * np.cos(th), a * sq.y0 * np.sin(th), z], axis=1)
    r = radial_residuals(on, sq.params)
    assert np.abs(r).max() < 1e-9
    assert np.abs(sq.distance(on)).max() < 1e-4
    # moved 5 mm out (or in) along the radius: the radial residual is +-5 mm, the exact
    # distance a little less (the surface is not perpendicular to the radius)
    u = on[:, :2] / np.linalg.norm(on[:, :2], axis=1, keepdims=True)
    for delta in (0.005, -0.005):
        p = on.copy()
        p[:, :2] += delta * u
        r = radial_residuals(p, sq.params)
        exact = sq.distance(p)
        assert np.allclose(r, delta, atol=1e-9)
        assert np.all(np.sign(exact) == np.sign(delta))
        assert np.all(np.abs(exact) <= abs(delta) + 1e-6) and np.all(np.abs(exact) > 0.5 * abs(delta))
    # the offset (boundary voxel centres lie inside the surface) adds to the distance
    assert np.allclose(radial_residuals(on, sq.params, 0.01), 0.01)


def test_silhouette_edges_mark_the_rim_not_the_front():
    """A sphere seen by one camera: voxels on its rim (perpendicular to the view) project
    onto the silhouette's edge, those on the cap facing the camera well inside it."""
    from mocap.core.io.camera import look_at

    cam = look_at("c", eye=(0.0, -4.0, 0.0), target=(0.0, 0.0, 0.0), size=(320, 240), fov_x_deg=40.0)
    R = 0.3
    h, w = 240, 320
    vv, uu = np.mgrid[0:h, 0:w]
    o, d = cam.rays(np.stack([uu.ravel(), vv.ravel()], axis=1).astype(float))
    t = -(o @ d.T)                                   # closest approach of each ray to the centre
    dist = np.linalg.norm(o[None] + t[:, None] * d, axis=1)
    mask = (dist < R).reshape(h, w)
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    rim = np.stack([R * np.cos(ang), np.zeros_like(ang), R * np.sin(ang)], axis=1) * 0.98
    front = np.array([[0.0, -R * 0.98, 0.0], [0.05, -0.27, 0.05], [-0.05, -0.27, -0.05]])
    e = silhouette_edges(np.vstack([rim, front]), 0.02, [cam], [mask])
    assert e.shape == (27, 1)
    assert e[:24, 0].all() and not e[24:, 0].any()
    # a camera skipped (a degenerate mask) bounds nothing
    assert not silhouette_edges(rim, 0.02, [cam], [mask], skip={"c"}).any()


def test_tight_only_where_a_silhouette_bounds_the_limb():
    """A ring of cameras at a thigh's height: around a vertical thigh every direction is
    bounded by some camera's silhouette; around a horizontal one only up and down."""
    model = default_model(1.75)
    ring = np.array([[4 * np.cos(a), 4 * np.sin(a), 0.6] for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)])
    i = 9                                                    # r_thigh
    for horizontal in (False, True):
        pose = model.standing_pose()
        rot = pose.rotations.copy()
        if horizontal:
            # the body lying on its side along world x: turn the trunk by 90 deg about y
            from mocap.core.model.rotations import matrix_to_rotvec, rotvec_to_matrix
            rest0 = model.segments[0].rest
            W = rotvec_to_matrix(np.array([0.0, np.pi / 2, 0.0])) @ rest0 @ rotvec_to_matrix(rot[0])
            rot[0] = matrix_to_rotvec(rest0.T @ W)
        pose = Pose(np.zeros(3), rot)
        T = model.forward_kinematics(pose)
        c = T[i, :3, 3] + 0.2 * T[i, :3, 2]
        a = T[i, :3, 2]
        assert (abs(a[2]) < 0.1) if horizontal else (abs(a[2]) > 0.9)
        # directions perpendicular to the axis: world z (or y) and the other horizontal one
        dirs = [np.cross(a, [1.0, 0, 0]), np.cross(a, [0, 1.0, 0]), np.cross(a, [0, 0, 1.0])]
        dirs = [v / np.linalg.norm(v) for v in dirs if np.linalg.norm(v) > 0.5]
        P = np.array([c + 0.06 * v for v in dirs])
        fv = FrameVoxels(P, np.full(len(P), 4), np.full(len(P), i),
                         edge=np.ones((len(P), len(ring)), dtype=bool), centres=ring + [0, 0, c[2] - 0.6])
        tight = _tight(model, pose, fv, np.cos(np.radians(20.0)))
        if not horizontal:
            assert tight.all()
        else:
            vert = np.array([abs(v[2]) > 0.9 for v in dirs])
            assert vert.any() and (~vert).any()
            assert tight[vert].all() and not tight[~vert].any()
    # without silhouettes (exact voxels) every voxel counts as the surface
    assert _tight(model, pose, FrameVoxels(P, np.zeros(len(P), int), np.full(len(P), i)), 0.9).all()


def test_hull_loss_bounds_the_pull_of_voxels_outside():
    r = np.array([-0.02, -0.005, 0.0, 0.005, 0.02, 0.2])
    assert np.array_equal(robust_hull_loss(r, None, 0.0), r)
    out = robust_hull_loss(r, None, 0.01)
    assert np.array_equal(out[:3], r[:3])                     # inside: least squares
    assert np.all(np.diff(out) > 0)                           # still monotonic
    assert out[5] < 0.03 and out[3] == pytest.approx(0.01 * np.sqrt(np.log1p(0.25)))
    w = robust_hull_loss(r, np.full(6, 0.1), 0.01)
    assert np.array_equal(w[:3], r[:3]) and np.allclose(w[3:], 0.1 * out[3:])


def test_tight_planes_give_the_bounding_cameras_plane():
    """The plane of a tight voxel is that of the camera whose n_c = axis x view is nearest
    the voxel's direction; a voxel no camera bounds gets none."""
    model = default_model(1.75)
    pose = model.standing_pose()
    i = 9
    T = model.forward_kinematics(pose)
    a, c = T[i, :3, 2], T[i, :3, 3] + 0.2 * T[i, :3, 2]
    cams = np.array([c + [0.0, -4.0, 0.0], c + [4.0, 0.0, 0.0]])   # front and side
    # beside the thigh (+x: the front camera's plane), behind it (+y: the side camera's),
    # at 45 deg (both planes 45 deg off), and +x on the side camera's edge only
    P = np.array([c + [0.07, 0, 0], c + [0, 0.07, 0], c + [0.05, 0.05, 0], c + [0.07, 0, 0]])
    edge = np.array([[True, True], [True, True], [True, True], [False, True]])
    fv = FrameVoxels(P, np.full(4, 4), np.full(4, i), edge=edge, centres=cams)
    tight, normal = tight_planes(model, pose, fv, np.cos(np.radians(20.0)))
    assert np.array_equal(tight, [True, True, False, False])
    for k, cam in ((0, 0), (1, 1)):
        nc = np.cross(a, P[k] - cams[cam])
        assert abs(abs(normal[k] @ (nc / np.linalg.norm(nc))) - 1) < 1e-9
    assert np.all(np.isnan(normal[2:]))
    assert np.array_equal(_tight(model, pose, fv, np.cos(np.radians(20.0))), tight)


def test_boundary_voxel_depth_follows_the_surface_normal():
    """Boundary voxel centres of a 2 cm voxelisation lie under a thigh's surface by about
    half a voxel times the largest grid component of the normal (a vertical thigh: faces
    and diagonals; a tilted one: less), not half a voxel everywhere."""
    from mocap.core.bottomup.registration import voxelize_body
    m = default_model(1.75)
    h = 0.02
    for rv in ([0.0, 0.0, 0.0], [0.6, 0.0, 0.5], [0.9, 0.4, 0.0]):
        p = m.standing_pose()
        rot = p.rotations.copy()
        rot[9] = rv
        pose = Pose(p.root_translation, rot)
        vox = voxelize_body(m, pose, h)[0]
        P = vox.centres[_boundary(vox)]
        T = m.forward_kinematics(pose)
        loc = (P - T[9, :3, 3]) @ T[9, :3, :3]
        sh = m.shape_array[9]
        r = radial_residuals(loc, sh, 0.0)
        sel = (loc[:, 2] > 0.3 * sh[2]) & (loc[:, 2] < 0.7 * sh[2]) & (np.abs(r) < 0.03)
        assert sel.sum() > 100
        true_depth = -r[sel].mean()
        fv = FrameVoxels(P[sel], np.zeros(sel.sum(), int), np.full(sel.sum(), 9))
        pred = voxel_depths(m, pose, fv, 0.5 * h).mean()
        assert abs(pred - true_depth) < 0.0008, (rv, pred, true_depth)
        assert 0.5 * h - true_depth > 0.0012, (rv, true_depth)
