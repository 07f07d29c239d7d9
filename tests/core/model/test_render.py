"""Tests of the z-buffered rasteriser against analytic answers and a slow reference."""
import cv2
import numpy as np
import pytest
from scipy.spatial import Delaunay

from mocap.core.io.camera import Camera, look_at
from mocap.core.model.render import (Raster, _fragments, _prepare, interpolate, interpolate_pixels,
                                     merge_meshes, procedural_texture, rasterize, render_labels, shade,
                                     soft_shadow, textured_background, vertex_normals)


# ------------------------------------------------------------------------- meshes
def uv_sphere(centre, radius, n_lon=64, n_lat=32, R=np.eye(3)):
    """Closed UV sphere, counter-clockwise seen from outside (outward normals)."""
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = np.arange(n_lon) * 2 * np.pi / n_lon
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    V = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    south = len(V) - 1
    i = np.arange(n_lat - 2)[:, None]
    j = np.arange(n_lon)[None, :]
    a = 1 + i * n_lon + j
    b = 1 + (i + 1) * n_lon + j
    c = 1 + (i + 1) * n_lon + (j + 1) % n_lon
    d = 1 + i * n_lon + (j + 1) % n_lon
    quads = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    jj = np.arange(n_lon)
    top = np.stack([np.zeros(n_lon, int), 1 + jj, 1 + (jj + 1) % n_lon], -1)
    last = 1 + (n_lat - 2) * n_lon
    bottom = np.stack([np.full(n_lon, south), last + (jj + 1) % n_lon, last + jj], -1)
    F = np.concatenate([top, quads, bottom])
    return (V * radius) @ np.asarray(R).T + np.asarray(centre, float), F


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_sphere_helper_is_closed_and_outward():
    V, F = uv_sphere([0, 0, 0], 1.0)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.all((n * V[F].mean(1)).sum(1) > 0)
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # every edge shared by exactly two faces


# --------------------------------------------------------------------- analytic
def _camera_dirs(cam):
    """Camera-frame ray directions (x, y, 1) of all pixel centres, (H, W, 3)."""
    w, h = cam.size
    ys, xs = np.mgrid[0:h, 0:w]
    uv1 = np.stack([xs, ys, np.ones_like(xs)], -1).astype(float)
    return uv1 @ np.linalg.inv(cam.K).T


def _inside_cone(cam, centre_world, r):
    """Pixels whose centre ray meets the sphere (the exact silhouette), (H, W) bool."""
    C = cam.world_to_camera(np.asarray(centre_world, float)[None])[0]
    d = _camera_dirs(cam)
    cosang = (d @ C) / (np.linalg.norm(d, axis=-1) * np.linalg.norm(C))
    return cosang > np.sqrt(1 - r * r / (C @ C))


def _ellipse_area(cam, centre_world, r):
    """Area (px^2) of the image of the cone tangent to the sphere (a conic)."""
    C = cam.world_to_camera(np.asarray(centre_world, float)[None])[0]
    M = np.outer(C, C) - (C @ C - r * r) * np.eye(3)
    Kinv = np.linalg.inv(cam.K)
    Q = Kinv.T @ M @ Kinv
    return np.pi * abs(np.linalg.det(Q)) / np.linalg.det(Q[:2, :2]) ** 1.5


def _sphere_depth(cam, centre_world, r):
    """Analytic camera-frame depth of the first ray-sphere hit per pixel (inf: miss)."""
    C = cam.world_to_camera(np.asarray(centre_world, float)[None])[0]
    d = _camera_dirs(cam)  # z component 1, so the ray parameter is the depth
    a = (d * d).sum(-1)
    b = d @ C
    disc = b * b - a * (C @ C - r * r)
    with np.errstate(invalid="ignore"):
        t = (b - np.sqrt(disc)) / a
    return np.where(disc > 0, t, np.inf)


CAM = look_at("c", [0.0, -3.0, 1.0], [0.0, 0.0, 1.0])  # 648 x 484, fov 60 deg
D = 3.0
RADIUS = 0.2


@pytest.fixture(scope="module")
def sphere():
    return uv_sphere([0.0, 0.0, 1.0], RADIUS)


@pytest.fixture(scope="module")
def sphere_raster(sphere):
    V, F = sphere
    return rasterize(CAM, V, F, np.zeros(len(F), int))


def test_raster_types_and_background(sphere_raster):
    r = sphere_raster
    h, w = 484, 648
    assert isinstance(r, Raster) and r.size == (w, h)
    assert r.label.shape == (h, w) and r.label.dtype == np.int16
    assert r.depth.dtype == np.float32 and r.face.dtype == np.int32
    assert r.bary.shape == (h, w, 3) and r.bary.dtype == np.float32
    bg = ~r.mask
    assert np.all(r.label[bg] == -1) and np.all(np.isinf(r.depth[bg])) and np.all(r.face[bg] == -1)
    assert np.all(r.label[r.mask] == 0)
    b = r.bary[r.mask]
    assert np.allclose(b.sum(1), 1, atol=1e-5) and b.min() > -1e-5


def test_on_axis_sphere_disc_area_and_depth(sphere_raster):
    r = sphere_raster
    f = CAM.K[0, 0]
    rho = f * RADIUS / np.sqrt(D * D - RADIUS * RADIUS)
    area = r.mask.sum()
    assert abs(area / (np.pi * rho * rho) - 1) < 0.01
    # depth at the image centre
    cx, cy = CAM.K[0, 2], CAM.K[1, 2]
    assert abs(r.depth[int(round(cy)), int(round(cx))] - (D - RADIUS)) < 1e-3
    # and over the inner disc, against the analytic ray-sphere depth
    ys, xs = np.mgrid[0:484, 0:648]
    inner = np.hypot(xs - cx, ys - cy) < 0.8 * rho
    z = _sphere_depth(CAM, [0, 0, 1.0], RADIUS)
    assert np.abs(r.depth[inner] - z[inner]).max() < 1e-3


def test_silhouette_lies_between_inscribed_and_circumscribed_cones(sphere_raster):
    # the polyhedron is inscribed in the sphere and contains a sphere of radius
    # R cos^2(pi / 64): pixel-centre sampling must respect both bounds exactly
    m = sphere_raster.mask
    outer = _inside_cone(CAM, [0, 0, 1.0], RADIUS)
    inner = _inside_cone(CAM, [0, 0, 1.0], RADIUS * np.cos(np.pi / 64) ** 2)
    assert not np.any(m & ~outer)
    assert np.all(m[inner])


@pytest.mark.parametrize("centre", [[0.9, 0.4, 1.6], [-1.2, 1.0, 0.3]])
def test_off_axis_sphere_is_the_analytic_ellipse(centre):
    rng = np.random.default_rng(5)
    V, F = uv_sphere(centre, 0.25, R=random_rotation(rng))
    r = rasterize(CAM, V, F, np.zeros(len(F), int))
    area = r.mask.sum()
    ell = _ellipse_area(CAM, centre, 0.25)
    # sanity: the conic's area agrees with the cone test, so both analytic answers match
    assert abs(_inside_cone(CAM, centre, 0.25).sum() / ell - 1) < 0.005
    assert abs(area / ell - 1) < 0.015
    assert not np.any(r.mask & ~_inside_cone(CAM, centre, 0.25))
    assert np.all(r.mask[_inside_cone(CAM, centre, 0.25 * np.cos(np.pi / 64) ** 2)])


def test_interpolated_points_lie_on_sphere_and_reproject(sphere, sphere_raster):
    V, F = sphere
    r = sphere_raster
    X = interpolate(r, V, F)
    assert X.shape == (484, 648, 3)
    assert np.all(np.isnan(X[~r.mask]))
    P = X[r.mask]
    radius_err = np.abs(np.linalg.norm(P - [0, 0, 1.0], axis=1) - RADIUS)
    assert radius_err.max() < 1e-3
    ys, xs = np.nonzero(r.mask)
    assert np.abs(CAM.project(P) - np.stack([xs, ys], 1)).max() < 0.01
    # depth agrees with the camera depth of the interpolated point
    assert np.abs(CAM.depth(P) - r.depth[r.mask]).max() < 1e-5
    # the sparse form gives the same numbers
    rows, cols, vals = interpolate_pixels(r, V, F)
    assert np.array_equal(rows, ys) and np.array_equal(cols, xs) and np.allclose(vals, P)
    half = np.zeros_like(r.mask)
    half[:, :324] = True
    rows, cols, vals = interpolate_pixels(r, V, F, mask=half)
    assert len(rows) == (r.mask & half).sum() and cols.max() < 324
    # 1-D attributes come back as (H, W)
    zz = interpolate(r, V[:, 2], F)
    assert zz.shape == (484, 648) and np.allclose(zz[r.mask], P[:, 2])


def test_backface_culling_leaves_closed_silhouette_unchanged(sphere, sphere_raster):
    V, F = sphere
    r2 = rasterize(CAM, V, F, np.zeros(len(F), int), cull_backfaces=False)
    assert np.array_equal(r2.mask, sphere_raster.mask)
    assert np.array_equal(r2.face, sphere_raster.face)  # the z-buffer hides the back anyway
    # culling keeps exactly the faces that face the camera
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    toward = (fn * (CAM.center - V[F[:, 0]])).sum(1) > 0
    assert np.all(toward[np.unique(sphere_raster.face[sphere_raster.mask])])
    # with the winding reversed, culling shows the inside of the far half
    r3 = rasterize(CAM, V, F[:, ::-1], np.zeros(len(F), int))
    assert np.array_equal(r3.mask, sphere_raster.mask)
    cy, cx = int(round(CAM.K[1, 2])), int(round(CAM.K[0, 2]))
    assert abs(r3.depth[cy, cx] - (D + RADIUS)) < 1e-3


def test_closed_mesh_leaves_no_holes():
    rng = np.random.default_rng(11)
    for k in range(4):
        dist = [0.0] * 5 if k < 2 else rng.normal(0, [0.1, 0.02, 0.002, 0.002, 0.005])
        cam = look_at("c", [0.3 * k, -2.5, 1.0 + 0.2 * k], [0, 0, 1.0], dist=dist)
        centre = rng.uniform([-0.6, -0.3, 0.5], [0.6, 0.3, 1.5])
        V, F = uv_sphere(centre, 0.35, 48, 24, R=random_rotation(rng))
        r = rasterize(cam, V, F, np.zeros(len(F), int))
        m = r.mask.astype(np.uint8)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        assert len(contours) == 1
        filled = np.zeros_like(m)
        cv2.drawContours(filled, contours, -1, 1, thickness=-1)
        assert int((filled.astype(bool) & ~r.mask).sum()) == 0
        # the front faces of a convex closed mesh tile its silhouette: every covered
        # pixel centre is claimed by exactly one front face (no cracks, no overlaps)
        w, h = cam.size
        count = np.zeros(w * h, int)
        for px, py, *_ in _fragments(_prepare(cam, V, F, True, 0.05), 10**7):
            count += np.bincount(py * w + px, minlength=w * h)
        assert np.array_equal(count.reshape(h, w), r.mask.astype(int))


def test_distorted_silhouette_matches_projected_tangent_circle():
    cam = look_at("d", [0.0, -3.0, 1.0], [0.0, 0.0, 1.0], dist=[-0.25, 0.08, 0.001, -0.001, 0.0])
    centre = np.array([0.7, 0.3, 1.5])
    rad = 0.25
    V, F = uv_sphere(centre, rad, 96, 48)
    r = rasterize(cam, V, F, np.zeros(len(F), int))
    # tangent circle of the cone from the optical centre, projected with distortion
    c = centre - cam.center
    L = np.linalg.norm(c)
    n = c / L
    e1 = np.cross(n, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    a = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    ring = (cam.center + n * (L - rad * rad / L)
            + rad * np.sqrt(L * L - rad * rad) / L * (np.outer(np.cos(a), e1) + np.outer(np.sin(a), e2)))
    uv = cam.project(ring)
    poly_area = 0.5 * abs(np.dot(uv[:, 0], np.roll(uv[:, 1], 1)) - np.dot(uv[:, 1], np.roll(uv[:, 0], 1)))
    assert abs(r.mask.sum() / poly_area - 1) < 0.01
    # interpolated points still land on their pixels to a small fraction of a pixel
    X = interpolate(r, V, F)
    ys, xs = np.nonzero(r.mask)
    assert np.abs(cam.project(X[r.mask]) - np.stack([xs, ys], 1)).max() < 0.05


def test_faces_beyond_the_distortion_fold_are_dropped():
    # k1 = -0.5: r (1 - 0.5 r^2) stops growing at r = sqrt(2/3) = 0.816, and folds back
    # into the image beyond it
    cam = Camera("k", (200, 200), np.array([[100.0, 0, 99.5], [0, 100.0, 99.5], [0, 0, 1]]),
                 dist=[-0.5, 0, 0, 0, 0])
    inside = np.array([[0.0, 0.0, 1], [0.3, 0.05, 1], [0.1, 0.3, 1]])
    beyond = np.array([[0.0, 0.0, 1], [1.4, 0.0, 1], [0.0, 1.4, 1]])  # r = 1.4 maps to r_d = 0.028
    for tri, drawn in ((inside, True), (beyond, False)):
        r = rasterize(cam, tri, np.array([[0, 2, 1]]), np.array([0]), cull_backfaces=False)
        assert r.mask.any() == drawn


def test_nearer_mesh_wins_the_z_buffer():
    near_c, far_c = np.array([0.1, -0.5, 1.0]), np.array([-0.15, 0.5, 1.1])
    A = uv_sphere(near_c, 0.25, 48, 24)
    B = uv_sphere(far_c, 0.4, 48, 24)
    for order in ([A, B], [B, A]):
        labels = [7, 3] if order[0] is A else [3, 7]
        r = render_labels(CAM, order, labels)
        in_a = _inside_cone(CAM, near_c, 0.25 * np.cos(np.pi / 48) ** 2)
        in_b = _inside_cone(CAM, far_c, 0.4 * np.cos(np.pi / 48) ** 2)
        assert (in_a & in_b).sum() > 1000  # they overlap in the image
        assert np.all(r.label[in_a] == 7)
        assert np.all(r.label[in_b & ~_inside_cone(CAM, near_c, 0.25)] == 3)
        za = _sphere_depth(CAM, near_c, 0.25)
        both = _inside_cone(CAM, near_c, 0.7 * 0.25) & in_b  # away from A's limb
        assert both.sum() > 500
        assert np.abs(r.depth[both] - za[both]).max() < 2e-3
        assert np.all(r.depth[both] < _sphere_depth(CAM, far_c, 0.4)[both])
    V, F, L = merge_meshes([A, B], [7, 3])
    assert len(V) == len(A[0]) + len(B[0]) and set(np.unique(L)) == {3, 7}


def test_near_plane_drops_triangles_partly_behind():
    cam = look_at("n", [0, 0, 0], [0, 1, 0], size=(64, 48))
    V = np.array([[-0.2, 1.0, -0.1], [0.2, 1.0, -0.1], [0.0, 1.0, 0.2],   # in front
                  [-0.2, 1.0, 0.0], [0.2, 1.0, 0.0], [0.0, -0.5, 0.1]])   # one vertex behind
    F = np.array([[0, 1, 2], [3, 4, 5]])
    r = rasterize(cam, V, F, np.array([0, 1]), cull_backfaces=False)
    assert r.mask.any() and set(np.unique(r.label[r.mask])) == {0}
    r = rasterize(cam, V, F, np.array([0, 1]), cull_backfaces=False, near=1.5)
    assert not r.mask.any()


def test_large_triangles_and_chunking_give_the_same_raster():
    # five full-screen quads at different depths, the nearest one in the middle, tilted
    cam = look_at("w", [0, 0, 1.0], [0, 1, 1.0], size=(160, 120))
    Vs, Fs = [], []
    depths = [3.0, 2.0, 0.6, 1.2, 2.5]
    for k, y in enumerate(depths):
        quad = np.array([[-20, y - 0.2, -20], [20, y + 0.2, -20], [20, y + 0.2, 20], [-20, y - 0.2, 20]])
        Vs.append(quad)
        Fs.append(np.array([[0, 1, 2], [0, 2, 3]]))
    V, F, L = merge_meshes(list(zip(Vs, Fs)))
    full = rasterize(cam, V, F, L, cull_backfaces=False, max_fragments=10**8)
    assert full.mask.all() and np.all(full.label == 2)
    # analytic depth on the tilted plane y = 0.6 + 0.01 x (world), camera at (0, 0, 1)
    o, d = cam.rays(np.stack(np.meshgrid(np.arange(160), np.arange(120)), -1).reshape(-1, 2))
    t = 0.6 / (d[:, 1] - 0.01 * d[:, 0])
    z = cam.depth(o + t[:, None] * d).reshape(120, 160)
    assert np.abs(full.depth - z).max() < 1e-5
    prep = _prepare(cam, V, F, False, 0.05)
    chunks = list(_fragments(prep, 160 * 120))
    assert len(chunks) >= 4  # really split, the small chunk bound is honoured
    chunked = rasterize(cam, V, F, L, cull_backfaces=False, max_fragments=1)
    for a, b in [(full.label, chunked.label), (full.face, chunked.face), (full.depth, chunked.depth),
                 (full.bary, chunked.bary)]:
        assert np.array_equal(a, b)


def test_tie_rule_covers_every_pixel_exactly_once():
    # f = 1 and principal point 0: integer vertex coordinates land exactly on pixel
    # centres, so many edges pass through pixel centres
    cam = Camera("t", (40, 30), np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]))
    rng = np.random.default_rng(3)
    pts = np.unique(rng.integers(2, 37, (60, 2)), axis=0)
    pts = np.vstack([pts, [[2, 2], [37, 2], [37, 27], [2, 27]]])
    pts = np.clip(pts, [2, 2], [37, 27])
    pts = np.unique(pts, axis=0)
    tri = Delaunay(pts.astype(float)).simplices
    V = np.column_stack([pts, np.ones(len(pts))]).astype(float)
    a, b, c = (V[tri[:, i], :2] for i in range(3))
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    tri = np.where((area > 0)[:, None], tri[:, ::-1], tri)  # make every face front-facing
    prep = _prepare(cam, V, tri, True, 0.05)
    assert len(prep.face_index) == len(tri)
    count = np.zeros((30, 40), int)
    for px, py, *_ in _fragments(prep, 10**6):
        np.add.at(count, (py, px), 1)
    # the hull is the square [2, 37] x [2, 27]: top-left rule -> [2, 37) x [2, 27)
    expect = np.zeros((30, 40), int)
    expect[2:27, 2:37] = 1
    assert np.array_equal(count, expect)


def test_empty_input_and_bad_arguments():
    cam = look_at("e", [0, -2, 1], [0, 0, 1], size=(32, 24))
    r = rasterize(cam, np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros(0, int))
    assert not r.mask.any() and r.size == (32, 24)
    V, F = uv_sphere([0, 0, 1], 0.3, 8, 4)
    with pytest.raises(ValueError, match="face indices"):
        rasterize(cam, V, F + len(V), np.zeros(len(F), int))
    with pytest.raises(ValueError, match="face_labels"):
        rasterize(cam, V, F, np.zeros(len(F) - 1, int))
    with pytest.raises(ValueError, match="int16"):
        rasterize(cam, V, F, np.full(len(F), 40000))
    with pytest.raises(ValueError, match="NaN"):
        rasterize(cam, np.full_like(V, np.nan), F, np.zeros(len(F), int))
    with pytest.raises(ValueError, match="near"):
        rasterize(cam, V, F, np.zeros(len(F), int), near=0)
    # render_labels numbers meshes by position unless told
    r = render_labels(cam, [(V, F)])
    assert set(np.unique(r.label)) == {-1, 0}


# ------------------------------------------------------------- slow reference
def reference_rasterize(cam, V, F, L, cull=True, near=0.05):
    """Plain loops over pixels and faces (tiny images only)."""
    uv = cam.project(V)
    z = cam.depth(V)
    w, h = cam.size
    label = np.full((h, w), -1)
    face = np.full((h, w), -1)
    depth = np.full((h, w), np.inf)
    bary = np.zeros((h, w, 3))
    tie = np.zeros((h, w), bool)
    for y in range(h):
        for x in range(w):
            for fi in range(len(F)):
                i0, i1, i2 = F[fi]
                if min(z[i0], z[i1], z[i2]) < near:
                    continue
                p = [uv[i0], uv[i1], uv[i2]]
                area = (p[1][0] - p[0][0]) * (p[2][1] - p[0][1]) - (p[1][1] - p[0][1]) * (p[2][0] - p[0][0])
                if area == 0 or (cull and area > 0):
                    continue
                wts = []
                for k in range(3):
                    a, b = p[(k + 1) % 3], p[(k + 2) % 3]
                    e = (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0])
                    wts.append(e if area > 0 else -e)
                if min(wts) < 0:
                    continue
                if min(abs(e) for e in wts) < 1e-9 * abs(area):
                    tie[y, x] = True
                lam = [e / sum(wts) for e in wts]
                q = [lam[k] / z[F[fi][k]] for k in range(3)]
                d = 1.0 / sum(q)
                if d < depth[y, x]:
                    depth[y, x] = d
                    face[y, x] = fi
                    label[y, x] = L[fi]
                    bary[y, x] = [qq * d for qq in q]
    return label, face, depth, bary, tie


@pytest.mark.parametrize("cull", [True, False])
def test_agrees_with_slow_reference(cull):
    rng = np.random.default_rng(21)
    cam = look_at("s", [0, -2.0, 1.0], [0, 0, 1.0], size=(36, 28), dist=[-0.1, 0.01, 0, 0, 0])
    n = 40
    centres = rng.uniform([-0.8, -0.5, 0.4], [0.8, 0.8, 1.6], (n, 1, 3))
    V = (centres + rng.normal(0, 0.4, (n, 3, 3))).reshape(-1, 3)
    V[:3, 1] = [-1.9, -2.5, -1.7]  # one face crosses the near plane
    F = np.arange(3 * n).reshape(n, 3)
    L = rng.integers(0, 5, n)
    r = rasterize(cam, V, F, L, cull_backfaces=cull)
    label, face, depth, bary, tie = reference_rasterize(cam, V, F, L, cull)
    assert (face >= 0).sum() > 400 and not tie.any()
    assert len(np.unique(face[face >= 0])) > 10
    assert np.array_equal(r.face, face)
    assert np.array_equal(r.label, label)
    cov = face >= 0
    assert np.allclose(r.depth[cov], depth[cov], rtol=1e-6)
    assert np.allclose(r.bary[cov], bary[cov], atol=1e-5)


# ------------------------------------------------------------------------ shading
def test_vertex_normals_of_sphere_are_radial(sphere):
    V, F = sphere
    n = vertex_normals(V, F)
    radial = (V - [0, 0, 1.0]) / RADIUS
    assert np.abs((n * radial).sum(1) - 1).max() < 1e-3


def test_shade_lambert_background_and_noise(sphere, sphere_raster):
    V, F = sphere
    r = sphere_raster
    rng = np.random.default_rng(0)
    bg = textured_background(r.size, rng)
    light = CAM.center - np.array([0, 0, 1.0])  # light from the camera
    img = shade(r, F, V, albedo_per_label=[[0.8, 0.6, 0.4]], texture=None, background=bg,
                light_dir=light, ambient=0.2)
    assert img.shape == bg.shape and img.dtype == np.uint8
    assert np.array_equal(img[~r.mask], bg[~r.mask])
    # Lambert: against the analytic sphere normal, within 2 grey levels
    X = interpolate(r, V, F)[r.mask]
    nrm = (X - [0, 0, 1.0]) / RADIUS
    cosine = np.clip(nrm @ (light / np.linalg.norm(light)), 0, None)
    expect = 255 * np.array([0.8, 0.6, 0.4]) * (0.2 + 0.8 * cosine[:, None])
    assert np.abs(img[r.mask].astype(float) - expect).max() <= 2.0
    # Gaussian sensor noise with the asked sigma
    noisy = shade(r, F, V, albedo_per_label=[[0.5, 0.5, 0.5]], texture=None, background=bg,
                  light_dir=light, noise_sigma=4.0, rng=np.random.default_rng(1))
    clean = shade(r, F, V, albedo_per_label=[[0.5, 0.5, 0.5]], texture=None, background=bg,
                  light_dir=light)
    diff = noisy.astype(float) - clean
    inner = (clean > 20) & (clean < 235)
    assert abs(diff[inner].std() - 4.0) < 0.2
    with pytest.raises(ValueError):
        shade(r, F, V, noise_sigma=2.0)


def test_texture_moves_with_the_body(sphere):
    V, F = sphere
    local = V - [0, 0, 1.0]
    shift = 0.016  # metres along the camera x axis
    imgs = []
    for dx in (0.0, shift):
        Vm = V + CAM.R[0] * dx
        r = rasterize(CAM, Vm, F, np.zeros(len(F), int))
        imgs.append(cv2.cvtColor(shade(r, F, Vm, texture_coords_v3=local, light_dir=[0, -1, 0.3]),
                                 cv2.COLOR_RGB2GRAY))
        mask = r.mask
    assert imgs[0][mask].std() > 15  # there is texture to track
    flow = cv2.calcOpticalFlowFarneback(imgs[0], imgs[1], None, 0.5, 3, 15, 5, 5, 1.1, 0)
    inner = cv2.erode(mask.astype(np.uint8), np.ones((25, 25), np.uint8)).astype(bool)
    expect = CAM.K[0, 0] * shift / D
    assert abs(np.median(flow[inner, 0]) - expect) < 0.25
    assert abs(np.median(flow[inner, 1])) < 0.25


def test_procedural_texture_is_deterministic_and_varied():
    rng = np.random.default_rng(2)
    P = rng.uniform(-0.5, 0.5, (5000, 3))
    t = procedural_texture(P, seed=3)
    assert np.array_equal(t, procedural_texture(P, seed=3))
    assert not np.allclose(t, procedural_texture(P, seed=4))
    assert t.min() >= 0.6 - 1e-9 and t.max() <= 1.4 + 1e-9 and t.std() > 0.1


def test_textured_background_is_textured():
    bg, floor = textured_background((648, 484), np.random.default_rng(4), return_floor=True)
    assert bg.shape == (484, 648, 3) and bg.dtype == np.uint8
    assert np.array_equal(bg, textured_background((648, 484), np.random.default_rng(4)))
    assert floor[-1].all() and not floor[0].any()
    g = cv2.cvtColor(bg, cv2.COLOR_RGB2GRAY).astype(float)
    blocks = g[:480, :640].reshape(15, 32, 20, 32).std(axis=(1, 3))
    assert np.mean(blocks > 2.0) > 0.9  # no flat regions
    assert bg.reshape(-1, 3).std(0).min() > 10
    grey = textured_background((100, 80), np.random.default_rng(5), colour=False)
    assert np.array_equal(grey[..., 0], grey[..., 1]) and np.array_equal(grey[..., 0], grey[..., 2])


def test_soft_shadow_darkens_the_floor_near_the_feet():
    bg, floor = textured_background((200, 150), np.random.default_rng(6), return_floor=True)
    mask = np.zeros((150, 200), bool)
    mask[30:120, 90:110] = True  # a standing figure whose feet are at row 119
    out = soft_shadow(bg, mask, 0.5, offset=(8, 4), floor=floor)
    assert out.shape == bg.shape and out.dtype == np.uint8
    assert np.all(out <= bg)
    assert np.array_equal(out[~floor], bg[~floor])
    ratio = (out.astype(float) + 1) / (bg.astype(float) + 1)
    assert ratio[100:118, 100:116].mean() < 0.7  # dark behind the feet, shifted right
    assert ratio[:, :40].min() > 0.999  # far from the figure nothing changes
    assert np.array_equal(soft_shadow(bg, mask, 0.0), bg)
