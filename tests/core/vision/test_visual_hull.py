"""Visual hull: the coarse-to-fine carver against the plain reference and a known solid.

The ground-truth solid is a union of ellipsoids shaped like a person; its masks are made
by casting the ray through every pixel centre against the ellipsoids (exact, analytic),
so "inside the body" is known exactly for every voxel centre.
"""
from __future__ import annotations

import numpy as np
import pytest

from mocap.core.io.camera import Rig, look_at
from mocap.core.errors import ConfigError, MocapError
from mocap.core.vision.visual_hull import (CaptureVolume, HullCarver, HullConfig, HullError, SilhouetteError,
                                           carve_reference, default_min_views)
from mocap.core.vision.voxels import Voxels

SIZE = (324, 242)
VOXEL = 0.025


# --------------------------------------------------------------- synthetic scene
def _ring(n=8, size=SIZE, radius=3.5, fov=60.0, extra=()):
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + 0.2
        eye = (radius * np.cos(a), radius * np.sin(a), 1.6 + 0.6 * (i % 2))
        dist = (-0.05, 0.01, 0.0, 0.0) if i % 3 == 0 else ()   # some cameras with distortion
        cams.append(look_at(f"cam{i}", eye, (0.0, 0.0, 0.95), size=size, fov_x_deg=fov, dist=dist))
    return Rig(tuple(cams) + tuple(extra))


def _axes(direction):
    z = np.asarray(direction, float)
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)      # columns: the ellipsoid's axes


def _limb(p0, p1, r):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    return (p0 + p1) / 2, _axes(p1 - p0), (r, r, np.linalg.norm(p1 - p0) / 2 + 0.3 * r)


def body(shift=(0.0, 0.0, 0.0)):
    """(centre, axes (3, 3) columns, semi-axes) of 14 ellipsoids: trunk, head, limbs, feet."""
    E = [((0, 0, 1.30), np.eye(3), (0.17, 0.11, 0.28)),
         ((0, 0, 0.98), np.eye(3), (0.16, 0.11, 0.12)),
         ((0, 0, 1.68), np.eye(3), (0.085, 0.10, 0.115)),
         _limb((0, 0, 1.50), (0, 0, 1.60), 0.05),
         _limb((0.19, 0, 1.50), (0.30, 0.05, 1.22), 0.05),
         _limb((0.30, 0.05, 1.22), (0.42, -0.10, 1.05), 0.04),
         _limb((-0.19, 0, 1.50), (-0.42, 0, 1.35), 0.05),
         _limb((-0.42, 0, 1.35), (-0.68, 0, 1.40), 0.04),
         _limb((0.09, 0, 0.92), (0.12, -0.05, 0.50), 0.075),
         _limb((0.12, -0.05, 0.50), (0.13, 0.02, 0.10), 0.055),
         _limb((-0.09, 0, 0.92), (-0.14, 0.08, 0.50), 0.075),
         _limb((-0.14, 0.08, 0.50), (-0.15, 0.15, 0.10), 0.055),
         _limb((0.13, 0.02, 0.05), (0.14, -0.16, 0.05), 0.045),
         _limb((-0.15, 0.15, 0.05), (-0.16, -0.03, 0.05), 0.045)]
    s = np.asarray(shift, float)
    return [(np.asarray(c, float) + s, np.asarray(R, float), np.asarray(ax, float)) for c, R, ax in E]


def inside(E, P):
    P = np.asarray(P, float)
    out = np.zeros(len(P), bool)
    for c, R, ax in E:
        q = ((P - c) @ R) / ax
        out |= np.einsum("ij,ij->i", q, q) <= 1.0
    return out


def render_masks(rig, E):
    """Pixel is foreground iff the ray through its centre meets an ellipsoid in front."""
    out = []
    for cam in rig:
        w, h = cam.size
        uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        o, d = cam.rays(np.stack([uu.ravel(), vv.ravel()], axis=1))
        hit = np.zeros(len(d), bool)
        for c, R, ax in E:
            oq = ((o - c) @ R) / ax
            dq = (d @ R) / ax
            a = np.einsum("ij,ij->i", dq, dq)
            b = 2.0 * dq @ oq
            disc = b * b - 4.0 * a * (oq @ oq - 1.0)
            far = (-b + np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
            hit |= (disc >= 0) & (far > 0)
        out.append(hit.reshape(h, w))
    return out


def keys(ijk, shape) -> set:
    """Grid indices (N, 3) -> set of flat cell numbers (fast set algebra in the tests)."""
    ijk = np.asarray(ijk).reshape(-1, 3)
    return set(np.ravel_multi_index(ijk.T, shape).tolist())


def as_set(v: Voxels) -> set:
    return keys(v.indices, v.grid_shape)


@pytest.fixture(scope="module")
def scene():
    rig = _ring()
    E = body()
    masks = render_masks(rig, E)
    vol = CaptureVolume(( -0.9, -0.7, 0.0), (0.9, 0.7, 1.9))
    origin, shape = vol.grid(VOXEL)
    ijk = np.indices(shape).reshape(3, -1).T
    truth = keys(ijk[inside(E, origin + ijk * VOXEL)], shape)
    carver = HullCarver(rig, vol, VOXEL)
    return dict(rig=rig, E=E, masks=masks, vol=vol, truth=truth, carver=carver)


@pytest.fixture(scope="module")
def carver_k1(scene):
    return HullCarver(scene["rig"], scene["vol"], VOXEL, k_missing=1)


# ----------------------------------------------------------------- correctness
def test_fast_equals_reference_and_contains_body(scene):
    fr = scene["carver"].carve_frame(scene["masks"])
    ref = carve_reference(scene["rig"], scene["vol"], VOXEL, scene["masks"])
    hull, truth = as_set(fr.voxels), scene["truth"]
    assert hull == as_set(ref)
    assert len(hull) == fr.voxels.count                       # no duplicates
    assert truth <= hull, f"{len(truth - hull)} voxels inside the body were carved"
    ratio = len(hull) / len(truth)
    print(f"\nhull {len(hull)} voxels, body {len(truth)}: over-estimate x{ratio:.3f}")
    assert 1.0 < ratio < 1.8
    assert fr.missing == () and len(fr.tested) == scene["carver"].levels


@pytest.mark.parametrize("levels", [1, 2, 5])
def test_levels_do_not_change_the_result(scene, levels):
    base = as_set(scene["carver"].carve(scene["masks"]))
    c = HullCarver(scene["rig"], scene["vol"], VOXEL, levels=levels)
    assert c.levels == levels
    assert as_set(c.carve(scene["masks"])) == base


def test_tolerance_is_what_makes_it_conservative(scene):
    """With the plain centre-pixel rule (tolerance 0) boundary voxels of the body are lost;
    the half-pixel (2x2) tolerance keeps them at a bounded cost, 1 px (3x3) costs more."""
    rig, vol, masks, truth = scene["rig"], scene["vol"], scene["masks"], scene["truth"]
    hulls = {}
    for t in (0.0, 0.5, 1.0):
        c = scene["carver"] if t == 0.5 else HullCarver(rig, vol, VOXEL, tolerance_px=t)
        hulls[t] = as_set(c.carve(masks))
        assert hulls[t] == as_set(carve_reference(rig, vol, VOXEL, masks, tolerance_px=t))
    lost = truth - hulls[0.0]
    assert len(lost) > 100
    assert truth <= hulls[0.5] <= hulls[1.0]
    assert hulls[0.0] <= hulls[1.0]
    cost05 = len(hulls[0.5]) / len(hulls[0.0])
    cost1 = len(hulls[1.0]) / len(hulls[0.0])
    print(f"\ntolerance 0 loses {len(lost)} of {len(truth)} body voxels; 0.5 px costs x{cost05:.3f} "
          f"voxels, 1 px x{cost1:.3f}")
    # 1 px at 3.5 m is 12 mm here (324 px wide images): half a 2.5 cm voxel
    assert 1.0 < cost05 < 1.3 and cost05 < cost1 < 1.7


def test_half_pixel_rule_on_straight_edges():
    """Silhouettes bounded by a straight, tilted image line at a random sub-pixel place:
    every voxel whose centre projects on the inside is kept by the 2x2 rule (and the
    centre-pixel rule loses some)."""
    size = (64, 48)
    cam = look_at("c", (0.0, -3.0, 0.5), (0.0, 0.0, 0.5), size=size, fov_x_deg=40.0)
    other = look_at("d", (-3.0, 0.0, 0.5), (0.0, 0.0, 0.5), size=size, fov_x_deg=40.0)
    rig = Rig((cam, other))
    vol = CaptureVolume((-0.3, -0.3, 0.3), (0.3, 0.3, 0.7))
    m_d = np.zeros((48, 64), bool)
    m_d[2:46, 2:62] = True                               # camera d sees the whole volume
    c05 = HullCarver(rig, vol, 0.01, min_views=2, levels=2)
    c0 = HullCarver(rig, vol, 0.01, min_views=2, levels=2, tolerance_px=0)
    origin, shape = vol.grid(0.01)
    ijk = np.indices(shape).reshape(3, -1).T
    uv = cam.project(origin + ijk * 0.01)
    seen = (c05.pixel_lut("c") >= 0).ravel() & (c05.pixel_lut("d") >= 0).ravel()
    vv, uu = np.mgrid[0:48, 0:64]
    rng = np.random.default_rng(2)
    lost0 = 0
    for _ in range(6):
        ang = rng.uniform(0, 2 * np.pi)
        n = np.array([np.cos(ang), np.sin(ang)])
        off = n @ [31.5, 23.5] + rng.uniform(-3, 3)       # line n . (u, v) = off near the centre
        m_c = (uu * n[0] + vv * n[1]) <= off              # pixel centres on the inside
        truth = keys(ijk[(uv @ n <= off) & seen], shape)
        assert truth <= as_set(c05.carve([m_c, m_d]))
        lost0 += len(truth - as_set(c0.carve([m_c, m_d])))
    assert lost0 > 0


@pytest.mark.parametrize("tol", [0.0, 0.5, 1.0])
def test_lut_matches_camera_project(scene, tol):
    c = scene["carver"] if tol == 0.5 else HullCarver(scene["rig"], scene["vol"], VOXEL, tolerance_px=tol)
    rng = np.random.default_rng(5)
    ijk = np.stack([rng.integers(0, s, 2000) for s in c.grid_shape], axis=1)
    P = c.origin + ijk * c.voxel_size
    n = int(2 * tol + 1)
    for cam in list(scene["rig"])[:3]:
        lut = c.pixel_lut(cam.name)
        assert lut.shape == c.grid_shape and lut.dtype == np.int32
        uv = cam.project(P)
        ui, vi = np.floor(uv[:, 0] + 0.5).astype(int), np.floor(uv[:, 1] + 0.5).astype(int)
        ok = (ui >= 0) & (ui < cam.width) & (vi >= 0) & (vi < cam.height) & (cam.depth(P) > 0)
        # the window's top-left pixel, moved inward at the image border
        su = np.clip(np.floor(uv[:, 0] + 0.5 - tol), 0, cam.width - n).astype(int)
        sv = np.clip(np.floor(uv[:, 1] + 0.5 - tol), 0, cam.height - n).astype(int)
        expect = np.where(ok, sv * cam.width + su, -1)
        np.testing.assert_array_equal(lut[tuple(ijk.T)], expect)
        if tol == 0:
            np.testing.assert_array_equal(lut[tuple(ijk.T)], np.where(ok, vi * cam.width + ui, -1))


def test_input_forms_agree(scene):
    c, masks, rig = scene["carver"], scene["masks"], scene["rig"]
    base = as_set(c.carve(masks))
    assert as_set(c.carve([m.astype(np.uint8) * 255 for m in masks])) == base
    assert as_set(c.carve(np.stack(masks))) == base
    assert as_set(c.carve({cam.name: m for cam, m in zip(rig, masks)})) == base
    assert as_set(c.carve([np.asfortranarray(m) for m in masks])) == base


def test_different_frames_independent(scene):
    """The carver keeps no state between frames: a moved body gives its own hull."""
    rig, c = scene["rig"], scene["carver"]
    E2 = body(shift=(0.25, -0.2, 0.0))
    h2 = c.carve(render_masks(rig, E2))
    assert inside(E2, h2.centres).sum() > 0.5 * h2.count
    assert as_set(c.carve(scene["masks"])) == as_set(carve_reference(rig, scene["vol"], VOXEL, scene["masks"]))


# ------------------------------------------------------------------ bad masks
def test_k_missing_tolerates_a_wiped_camera(scene, carver_k1):
    rig, vol, masks, truth = scene["rig"], scene["vol"], scene["masks"], scene["truth"]
    bad = list(masks)
    bad[3] = np.zeros_like(masks[3])
    with pytest.raises(SilhouetteError, match="cam3.*empty"):
        scene["carver"].carve(bad)
    fr = carver_k1.carve_frame(bad)
    assert fr.missing == ("cam3",) and "empty" in fr.reasons[0]
    hull = as_set(fr.voxels)
    assert truth <= hull
    assert hull == as_set(carve_reference(rig, vol, VOXEL, bad, k_missing=1))
    # the hull of the 7 remaining cameras: a superset of the 8-camera hull
    assert as_set(scene["carver"].carve(masks)) <= hull


def test_k_missing_tolerates_a_partly_wrong_mask(scene, carver_k1):
    """One camera loses the lower legs (a bad mask that is not degenerate)."""
    rig, vol, masks, truth = scene["rig"], scene["vol"], scene["masks"], scene["truth"]
    bad = list(masks)
    m = masks[5].copy()
    m[int(0.62 * SIZE[1]):, :] = False
    assert m.any() and (m != masks[5]).any()
    bad[5] = m
    h0 = as_set(scene["carver"].carve(bad))
    assert not truth <= h0                       # k = 0: the legs are carved away
    c1 = carver_k1
    h1 = as_set(c1.carve(bad))
    assert truth <= h1
    assert h1 == as_set(carve_reference(rig, vol, VOXEL, bad, k_missing=1))
    # every voxel of the k=1 hull is outside at most one camera's silhouette
    assert as_set(c1.carve(masks)) >= as_set(scene["carver"].carve(masks))


def test_full_mask_is_a_missing_view(scene, carver_k1):
    rig, vol, masks, truth = scene["rig"], scene["vol"], scene["masks"], scene["truth"]
    bad = list(masks)
    bad[0] = np.ones_like(masks[0])
    with pytest.raises(SilhouetteError, match="cam0.*100.0%"):
        scene["carver"].carve(bad)
    fr = carver_k1.carve_frame(bad)
    assert fr.missing == ("cam0",) and "max_fill" in fr.reasons[0]
    assert truth <= as_set(fr.voxels)
    bad[1] = np.zeros_like(masks[1])
    with pytest.raises(SilhouetteError, match="cam0.*cam1.*k_missing = 1"):
        carver_k1.carve(bad)


def test_wrong_masks_raise(scene):
    c, masks, rig = scene["carver"], scene["masks"], scene["rig"]
    bad = list(masks)
    bad[2] = masks[2][:-1]
    with pytest.raises(SilhouetteError, match=r"cam2.*\(241, 324\).*\(242, 324\)"):
        c.carve(bad)
    bad[2] = masks[2].T
    with pytest.raises(SilhouetteError, match="cam2"):
        c.carve(bad)
    with pytest.raises(SilhouetteError, match="7 silhouette masks for a rig of 8"):
        c.carve(masks[:7])
    with pytest.raises(SilhouetteError, match="cam4"):
        c.carve({cam.name: m for cam, m in zip(rig, masks) if cam.name != "cam4"})
    bad = list(masks)
    bad[1] = masks[1].astype(object)
    with pytest.raises(SilhouetteError, match="dtype"):
        c.carve(bad)
    with pytest.raises(SilhouetteError, match="every silhouette mask is empty"):
        c.carve([np.zeros_like(m) for m in masks])
    assert issubclass(SilhouetteError, HullError) and issubclass(HullError, MocapError)


def test_inconsistent_masks_never_give_a_silent_empty_hull(scene):
    c, masks = scene["carver"], scene["masks"]
    bad = [m.copy() for m in masks]
    h, w = masks[0].shape
    bad[0][:] = False
    bad[0][:20, :20] = True        # a blob in a corner, seen by no other camera
    with pytest.raises(HullError, match="empty"):
        c.carve(bad)
    v = c.carve(bad, allow_empty=True)
    assert v.count == 0 and v.grid_shape == c.grid_shape


def test_settings_are_validated(scene):
    rig, vol = scene["rig"], scene["vol"]
    with pytest.raises(HullError, match="k_missing"):
        HullCarver(rig, vol, VOXEL, k_missing=8)
    with pytest.raises(HullError, match="min_views"):
        HullCarver(rig, vol, VOXEL, min_views=9)
    with pytest.raises(HullError, match="outside"):
        HullCarver(rig, vol, VOXEL, outside="keep")
    with pytest.raises(HullError, match="voxel size"):
        HullCarver(rig, vol, -0.01)
    with pytest.raises(HullError, match="must exceed"):
        CaptureVolume((0, 0, 0), (1, 0, 1))
    assert default_min_views(8) == 4 and default_min_views(2) == 2 and default_min_views(1) == 1


# ------------------------------------------------------------- outside policy
def test_outside_policy():
    """A narrow camera sees only the middle of the volume: 'ignore' keeps the head and feet
    (the camera does not vote there), 'carve' removes everything it does not see."""
    narrow = look_at("narrow", (0.0, -3.5, 1.0), (0.0, 0.0, 1.0), size=SIZE, fov_x_deg=25.0)
    rig = _ring(n=6, extra=(narrow,))
    E = body()
    masks = render_masks(rig, E)
    vol = CaptureVolume((-0.8, -0.5, 0.0), (0.6, 0.5, 1.9))
    origin, shape = vol.grid(VOXEL)
    ijk = np.indices(shape).reshape(3, -1).T
    truth = keys(ijk[inside(E, origin + ijk * VOXEL)], shape)
    ign = HullCarver(rig, vol, VOXEL, outside="ignore")
    car = HullCarver(rig, vol, VOXEL, outside="carve", min_views=1)
    hi, hc = ign.carve(masks), car.carve(masks)
    assert as_set(hi) == as_set(carve_reference(rig, vol, VOXEL, masks, outside="ignore"))
    assert as_set(hc) == as_set(carve_reference(rig, vol, VOXEL, masks, outside="carve", min_views=1))
    assert truth <= as_set(hi)
    lut = car.pixel_lut("narrow")
    assert np.all(lut[tuple(hc.indices.T)] >= 0)          # 'carve': only what it sees
    assert np.any(lut[tuple(hi.indices.T)] < 0)           # 'ignore': more than it sees
    assert hc.centres[:, 2].max() < 1.7 < hi.centres[:, 2].max()
    k1 = HullCarver(rig, vol, VOXEL, outside="carve", min_views=1, k_missing=1, levels=3)
    assert as_set(k1.carve(masks)) == as_set(
        carve_reference(rig, vol, VOXEL, masks, outside="carve", min_views=1, k_missing=1))


def test_min_views_removes_poorly_seen_voxels():
    """A volume reaching far outside most cameras' views: voxels seen by fewer than
    min_views cameras never survive."""
    rig = _ring(n=6, fov=40.0)
    E = body()
    masks = render_masks(rig, E)
    vol = CaptureVolume((-2.0, -2.0, 0.0), (2.0, 2.0, 2.6))
    c = HullCarver(rig, vol, 0.05, min_views=5)
    v = c.carve(masks)
    seen = np.zeros(c.grid_shape, int)
    for cam in rig:
        seen += c.pixel_lut(cam) >= 0
    assert seen.min() < 5 and np.all(seen[tuple(v.indices.T)] >= 5)
    assert as_set(v) == as_set(carve_reference(rig, vol, 0.05, masks, min_views=5))


# -------------------------------------------------------------- capture volume
def _worst_views(rig, xy, heights=(0.0, 1.1, 2.2)):
    worst = np.full(len(xy), 99)
    for z in heights:
        P = np.concatenate([xy, np.full((len(xy), 1), z)], axis=1)
        worst = np.minimum(worst, sum((c.depth(P) > 0) & c.in_image(c.project(P)) for c in rig))
    return worst


def test_capture_volume_from_rig():
    rig = _ring()
    vol = CaptureVolume.from_rig(rig, floor_z=0.0, height=2.2)
    mv = 6                                              # default: 3/4 of 8 cameras
    assert vol.lo[2] == 0.0 and vol.hi[2] == pytest.approx(2.2)
    # it holds the body's footprint, and stays well inside the ring of cameras (r = 3.5 m)
    assert np.all(vol.lo[:2] < [-0.75, -0.25]) and np.all(vol.hi[:2] > [0.5, 0.25])
    assert np.all(np.abs(vol.lo[:2]) < 2.5) and np.all(np.abs(vol.hi[:2]) < 2.5)
    # no place just outside the box is seen by min_views cameras at all heights ...
    centre, half = (vol.lo[:2] + vol.hi[:2]) / 2, vol.size[:2] / 2 + 0.06
    t = np.linspace(-1, 1, 101)
    edge = np.concatenate([np.stack([t, np.full_like(t, s)], 1) for s in (-1, 1)]
                          + [np.stack([np.full_like(t, s), t], 1) for s in (-1, 1)])
    assert _worst_views(rig, centre + edge * half).max() < mv
    # ... and places seen that well reach the box's edges
    inner = _worst_views(rig, centre + edge * (vol.size[:2] / 2 - 0.15))
    assert inner.max() >= mv
    assert np.mean(_worst_views(rig, np.random.default_rng(0).uniform(vol.lo[:2], vol.hi[:2], (2000, 2))) >= mv) > 0.5
    strict = CaptureVolume.from_rig(rig, min_views=8, step=0.1)
    loose = CaptureVolume.from_rig(rig, min_views=4, step=0.1)
    assert np.all(strict.size[:2] < vol.size[:2]) and np.all(vol.size[:2] < loose.size[:2])
    small = CaptureVolume.from_rig(rig, max_size=1.0, step=0.1)
    assert np.all(small.size[:2] <= 1.0 + 1e-9)
    with pytest.raises(HullError, match="min_views"):
        CaptureVolume.from_rig(rig, min_views=9)
    up = Rig((look_at("up", (0, 0, 1), (0, 0.1, 5), size=SIZE),))
    with pytest.raises(HullError, match="floor"):
        CaptureVolume.from_rig(up, min_views=1)


def test_capture_volume_grid_and_around():
    vol = CaptureVolume.around((0.5, 0.0), (2.4, 2.4, 2.2))
    np.testing.assert_allclose(vol.lo, [-0.7, -1.2, 0.0])
    origin, shape = vol.grid(0.02)
    assert shape == (120, 120, 110)
    np.testing.assert_allclose(origin, vol.lo + 0.01)
    assert CaptureVolume((0, 0, 0), (1.0, 1.0, 1.0)).grid(0.3)[1] == (4, 4, 4)


def test_hull_config(scene):
    assert HullConfig().voxel_size_m == 0.02
    cfg = HullConfig(voxel_size_m=VOXEL, volume_m=(-0.9, -0.7, 0.0, 0.9, 0.7, 1.9), k_missing=0)
    c = HullCarver.from_config(scene["rig"], cfg)
    assert c.grid_shape == scene["carver"].grid_shape and c.tolerance_px == 0.5
    assert as_set(c.carve(scene["masks"])) == as_set(scene["carver"].carve(scene["masks"]))
    auto = HullCarver.from_config(scene["rig"], HullConfig(voxel_size_m=0.1, k_missing=1, height_m=2.0))
    assert auto.k_missing == 1 and auto.volume.lo[2] == 0.0
    # automatic k_missing (-1): one forgiven view with 10+ cameras, none with fewer
    assert HullConfig().k_missing == -1
    assert HullCarver.from_config(scene["rig"], HullConfig(voxel_size_m=0.1)).k_missing == (1 if len(scene["rig"]) >= 10 else 0)
    four = scene["rig"].replace_cameras(list(scene["rig"])[:4])
    assert HullCarver.from_config(four, HullConfig(voxel_size_m=0.1)).k_missing == 0
    with pytest.raises(HullError, match="GiB"):
        HullCarver(scene["rig"], CaptureVolume((-5, -5, 0), (5, 5, 3)), 0.005)
    with pytest.raises(ConfigError, match="voxel_size_m"):
        HullConfig(voxel_size_m=0)
    with pytest.raises(ConfigError, match="outside"):
        HullConfig(outside="nope")
    with pytest.raises(ConfigError, match="volume_m"):
        HullConfig(volume_m=(0.0, 1.0))
    from mocap.core.run.config import section_types
    assert section_types()["visual_hull"] is HullConfig


# -------------------------------------------------- the project's body model
def test_body_model_renders_are_contained():
    """The project's super-quadric body, rasterised by core.model.render, in its standing pose."""
    anthropometry = pytest.importorskip("mocap.core.model.anthropometry")
    render = pytest.importorskip("mocap.core.model.render")
    model = anthropometry.default_model()
    pose = model.standing_pose()
    mesh = model.mesh(pose)
    rig = _ring()
    masks = [render.rasterize(cam, mesh.vertices, mesh.faces, mesh.face_segment).mask for cam in rig]
    lo = mesh.vertices.min(axis=0) - 0.1
    hi = mesh.vertices.max(axis=0) + 0.1
    vol = CaptureVolume(lo, hi)
    c = HullCarver(rig, vol, VOXEL)
    v = c.carve(masks)
    origin, shape = vol.grid(VOXEL)
    ijk = np.indices(shape).reshape(3, -1).T
    body = ijk[model.inside(pose, origin + ijk * VOXEL) >= 0]
    truth = keys(body, shape)
    hull = as_set(v)
    # the masks come from the triangle mesh, whose faces lie up to ~1 mm inside the
    # analytic surface: a voxel centre closer than that to the surface may be missed
    lost = np.stack(np.unravel_index(np.array(sorted(truth - hull), dtype=np.int64), shape), axis=1)
    if len(lost):
        assert np.all(model.surface_distance(pose, origin + lost * VOXEL) > -0.001)
    ratio = len(hull) / len(truth)
    print(f"\nbody model: hull {len(hull)} voxels, body {len(truth)}: over-estimate x{ratio:.3f}")
    assert 1.0 < ratio < 1.8
