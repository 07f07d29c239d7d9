"""Super-quadric shapes from voxels (acquisition.shape_fit)."""
from __future__ import annotations

import numpy as np
import pytest

from mocap.core.acquisition.config import AcquisitionConfig
from mocap.core.acquisition.frame_voxels import FrameVoxels, plane_residuals, profile_a, radial_residuals
from mocap.core.acquisition.shape_fit import fit_shapes, with_foot_height
from mocap.core.model.body_model import JOINTS
from mocap.core.model.body_model import Pose
from mocap.core.model.anthropometry import default_model


def test_taper_pull_is_anchored_to_the_average_body_and_does_not_drift():
    """Phantom volume at the distal end of a shank (the hull's crook, the other leg) turns
    a free taper into a shank that widens towards the ankle, with x0 shrunk.  The weak
    pull towards the average body's taper gives the same answer round after round of the
    pose <-> shape loop; a pull towards the previous round's taper (what the loop did
    before) lets it drift further every round, and x0 with it."""
    model = default_model(1.75)
    pose = model.standing_pose()
    mesh = model.mesh(pose)
    i = 10                                                   # r_shank
    sel = mesh.vertex_segment == i
    P, loc = mesh.vertices[sel], mesh.vertex_local[sel]
    z0 = model.shape_array[i, 2]
    # widen the lower 45 % of the shank outward from its axis by up to 2.5 cm
    t = np.clip((loc[:, 2] / z0 - 0.55) / 0.45, 0.0, 1.0)
    T = model.forward_kinematics(pose)[i]
    radial = loc.copy()
    radial[:, 2] = 0.0
    radial /= np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
    P = P + (radial * (0.025 * t)[:, None]) @ T[:3, :3].T
    fv = FrameVoxels(P, np.zeros(len(P), int), np.full(len(P), i))
    ref = model.shape_array
    w = AcquisitionConfig().taper_weight

    def rounds(anchor):
        m, s = model, []
        for _ in range(5):
            m = fit_shapes(m, [fv], [pose], 0.0, init=False, ref=ref if anchor else None,
                              taper_weight=w)
            s.append(m.shape_array[i, 4])
        return m.shape_array[i], np.array(s)

    (anchored, s_a), (drifting, s_d) = rounds(True), rounds(False)
    assert s_a[0] > ref[i, 4] + 0.3                          # the phantom does move it
    assert np.ptp(s_a) < 0.02                                # ... once, not every round
    assert s_d[-1] > s_d[0] + 0.1                            # the old pull drifts
    assert np.all(np.abs(anchored[:2] / ref[i, :2] - 1) < 0.12), anchored
    assert np.all(anchored[:2] > drifting[:2] + 0.001), (anchored, drifting)


def test_tangent_planes_fit_the_limb_inside_the_hulls_polygon():
    """Four cameras around a vertical thigh carve its cross-section into the octagon of
    their silhouette planes, which touches the ellipse only at the middle of its sides.
    Fitted along each voxel's own direction the corners make the radii too large; along
    the normals of the planes that bound the voxels (``tangent_planes``) the fit finds the
    true radii."""
    model = default_model(1.75)
    pose = model.standing_pose()
    i = 9                                                    # r_thigh
    x0, y0, z0, d, s = model.shape_array[i]
    T = model.forward_kinematics(pose)[i]
    zs = np.linspace(0.25, 0.75, 12) * z0
    phis = np.radians(np.arange(0, 360, 45))                 # the 8 planes' normals
    loc, nrm = [], []
    for z in zs:
        a = float(profile_a(np.array([z]), z0, d, s)[0])
        n = np.stack([np.cos(phis), np.sin(phis)], axis=1)
        hgt = a * np.hypot(x0 * n[:, 0], y0 * n[:, 1])       # each plane's distance
        for k in range(8):
            # the octagon's side k: from its corner with side k-1 to that with side k+1
            def corner(j, m):
                M = np.stack([n[j], n[m]])
                return np.linalg.solve(M, [hgt[j], hgt[m]])
            c0, c1 = corner(k, (k - 1) % 8), corner(k, (k + 1) % 8)
            for t in np.linspace(0.0, 1.0, 9):
                p = (1 - t) * c0 + t * c1
                loc.append([p[0], p[1], z])
                nrm.append([n[k, 0], n[k, 1], 0.0])
    loc, nrm = np.array(loc), np.array(nrm)
    P = loc @ T[:3, :3].T + T[:3, 3]
    fv = FrameVoxels(P, np.full(len(P), 4), np.full(len(P), i), normal=nrm @ T[:3, :3].T)
    ref = model.shape_array
    start = model.with_shape_array(np.where(np.arange(15)[:, None] == i, ref * [1.1, 0.9, 1, 1, 1], ref))
    fit = {pl: fit_shapes(start, [fv], [pose], 0.0, init=False, ref=ref, planes=pl).shape_array[i]
           for pl in (False, True)}
    assert np.all(np.abs(fit[True][:2] / ref[i, :2] - 1) < 0.01), fit[True]
    assert np.all(fit[False][:2] / ref[i, :2] - 1 > 0.02), fit[False]
    # the planes' residual is exact on every side of the octagon; the radial one is not
    r_pl = plane_residuals(loc, ref[i], nrm[:, :2])
    assert np.abs(r_pl).max() < 1e-9
    assert radial_residuals(loc, ref[i]).max() > 0.05 * x0


def test_soles_lie_the_floor_ankle_height_below_the_ankles():
    """``foot_height_m`` sets each foot's vertical radius so that its sole lies that far
    below the ankle at rest, and each shank's lower end (the heel) down to that sole."""
    from mocap.core.model.body_model import JOINTS
    mdl = default_model(1.75)
    sh = mdl.shape_array
    sh[[11, 14], 1] *= 0.85                                  # feet fitted too thin
    sh[[10, 13], 2] -= 0.02                                  # heels short of the sole
    thin = mdl.with_shape_array(sh)
    assert thin.stature < mdl.stature - 0.005
    for h in (0.06, 0.075):
        m = with_foot_height(thin, h)
        pose = Pose.zero()
        T = m.forward_kinematics(pose)
        top, bot = m._rest_extents()
        for shank, foot, ankle in ((10, 11, "r_ankle"), (13, 14, "l_ankle")):
            z = m.joints(pose)[JOINTS.index(ankle), 2]
            assert z - bot[foot] == pytest.approx(h, abs=1e-9)
            assert z - bot[shank] == pytest.approx(h, abs=1e-9)
            assert np.allclose(T[foot, :3, 3], m.joints(pose)[JOINTS.index(ankle)])
    assert with_foot_height(mdl, 0.039 * 1.75).stature == pytest.approx(mdl.stature, abs=1e-9)
    assert with_foot_height(thin, None) is thin
