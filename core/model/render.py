"""Z-buffered triangle rasteriser, interpolation, shading and synthetic backgrounds.

Section 4 of the paper registers pixels to body segments: "convert each body segment
into a triangular mesh and project it onto each image ... compute the 3-D coordinates of
all the pixels belonging to that segment by interpolation".  :func:`rasterize` does the
projection with a z-buffer (which segment is visible at each pixel, its depth and the
barycentric coordinates of the pixel in the visible triangle); :func:`interpolate` turns
those into per-pixel 3-D points (or any other per-vertex attribute).  The same raster
makes synthetic takes: :func:`shade` paints a textured, Lambert-lit body over a
:func:`textured_background`, optionally with a :func:`soft_shadow`.

Conventions
-----------
* Pixels: OpenCV's, the centre of the top-left pixel is (0, 0); a pixel is covered by a
  triangle when its centre is inside it.  Pixel centres exactly on an edge go to the
  triangle on the edge's top / left side (the usual top-left rule), decided with the
  same floating-point numbers for both triangles that share the edge, so a closed mesh
  leaves neither cracks nor doubly covered pixels.
* Winding: faces are counter-clockwise seen from outside (outward normals).  In the
  OpenCV image (y down) a front face therefore has a negative signed area
  ``(b - a) x (c - a)``; back faces are culled unless ``cull_backfaces=False``.
* Depth: camera-frame z in metres (``Camera.depth``); perspective-correct interpolation
  uses ``1/z``, which is exact for a pinhole camera.
* Lens distortion: vertices go through ``Camera.project`` (distortion included) and the
  edges between them are drawn straight in the distorted image; for the small
  triangles of a body mesh the error is far below a pixel.
* Near plane: a triangle with any vertex closer than ``near`` metres (or behind the
  camera) is dropped whole, not clipped.  With lens distortion, a triangle with a vertex
  beyond the radius where the distortion polynomial stops growing monotonically (it
  folds back there and projections are meaningless) is dropped too.

Colour images are RGB, ``uint8``; convert with ``cv2.cvtColor(img, cv2.COLOR_RGB2BGR)``
before ``cv2.imwrite``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np

from ..io.camera import Camera

__all__ = [
    "Raster",
    "rasterize",
    "interpolate",
    "interpolate_pixels",
    "render_labels",
    "merge_meshes",
    "vertex_normals",
    "procedural_texture",
    "shade",
    "textured_background",
    "soft_shadow",
]

_DEFAULT_MAX_FRAGMENTS = 2_000_000


# ---------------------------------------------------------------------------- result
@dataclass(frozen=True, eq=False)
class Raster:
    """The visible triangle at every pixel of one camera image.

    Attributes
    ----------
    label : (H, W) int16 array
        ``face_labels`` of the visible face; -1 for background.
    depth : (H, W) float32 array
        Camera-frame z of the visible surface in metres; ``inf`` for background.
    face : (H, W) int32 array
        Index (into ``faces_f3``) of the visible face; -1 for background.
    bary : (H, W, 3) float32 array
        Perspective-correct barycentric coordinates of the pixel centre in the visible
        face (weights of its three vertices, summing to 1); 0 for background.
    """

    label: np.ndarray
    depth: np.ndarray
    face: np.ndarray
    bary: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: pixels covered by any face."""
        return self.face >= 0

    @property
    def size(self) -> tuple[int, int]:
        """Image ``(width, height)`` in pixels."""
        return (self.face.shape[1], self.face.shape[0])


# ------------------------------------------------------------------- preparation
@dataclass(frozen=True, eq=False)
class _Prepared:
    """Projected, culled faces, ready to be cut into row spans.

    Per-edge fields are tuples of three (M,) arrays, edge i being the one opposite
    vertex i (column arrays: NumPy gathers them much faster than (M, 3) rows).
    """

    face_index: np.ndarray  # (M,) int64 index into the caller's faces
    ax: tuple  # canonical start of the edge, pixels
    ay: tuple
    dx: tuple  # canonical edge vector (dy = 1, dx = 0 for horizontal edges)
    dy: tuple
    sa: tuple  # +-1: the span bound is sa * floor(sa * t) + (lo or hi)
    lo: tuple  # 0 or 1 for a lower (left) bound; -inf for none
    hi: tuple  # 0 or -1 for an upper (right) bound; +inf for none
    qg: tuple  # q_i(x, y) = qg + qh x + qk y = barycentric_i / depth_i / sum(...)
    qh: tuple
    qk: tuple
    x0: np.ndarray  # (M,) int64 pixel bounding box, clipped to the image
    x1: np.ndarray
    y0: np.ndarray
    y1: np.ndarray


def _validate(vertices_v3, faces_f3, face_labels_f):
    V = np.asarray(vertices_v3, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {V.shape}")
    if not np.all(np.isfinite(V)):
        raise ValueError("vertices contain NaN or infinite values")
    F = np.asarray(faces_f3)
    if F.ndim != 2 or F.shape[1] != 3 or (F.size and not np.issubdtype(F.dtype, np.integer)):
        raise ValueError(f"faces must be an integer array of shape (F, 3), got {F.shape} {F.dtype}")
    F = F.astype(np.int64, copy=False)
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise ValueError(f"face indices must lie in [0, {len(V)}), got [{F.min()}, {F.max()}]")
    L = np.asarray(face_labels_f)
    if L.shape != (len(F),):
        raise ValueError(f"face_labels must have shape ({len(F)},), got {L.shape}")
    if L.size and (not np.issubdtype(L.dtype, np.integer) or L.min() < -1 or L.max() > 32767):
        raise ValueError("face_labels must be integers in [-1, 32767] (they are stored as int16)")
    return V, F, L.astype(np.int16, copy=False)


def _distortion_radius(camera: Camera) -> float:
    """Largest normalised undistorted radius up to which the lens model maps radii
    monotonically (inf if it does so out to r = 100, i.e. 89.4 degrees).

    Beyond that radius the distortion polynomial folds back and projected vertices are
    meaningless, so faces touching such vertices are dropped.
    """
    r = np.concatenate([np.linspace(0, 2, 201)[1:], np.geomspace(2, 100, 200)[1:]])
    bad = np.zeros(len(r), dtype=bool)
    for d in ([1, 0], [0, 1], [-1, 0], [0, -1], [0.7071, 0.7071], [-0.7071, 0.7071],
              [0.7071, -0.7071], [-0.7071, -0.7071]):
        xy = camera.distort(np.outer(r, d))
        rd = xy @ np.asarray(d)  # radius along the sampled direction
        bad[1:] |= np.diff(rd) <= 0
        bad |= ~np.isfinite(rd)
    idx = np.flatnonzero(bad)
    return float(r[idx[0] - 1]) if idx.size else np.inf


def _min3(a, b, c):
    return np.minimum(np.minimum(a, b), c)


def _max3(a, b, c):
    return np.maximum(np.maximum(a, b), c)


def _prepare(camera: Camera, V: np.ndarray, F: np.ndarray, cull: bool, near: float) -> _Prepared:
    w, h = camera.size
    z = camera.depth(V)
    uv = camera.project(V)
    ok_v = z >= near
    if camera.has_distortion:
        rmax = _distortion_radius(camera)
        if np.isfinite(rmax):
            Pc = camera.world_to_camera(V)
            zs = np.where(ok_v, z, 1.0)
            ok_v &= np.hypot(Pc[:, 0], Pc[:, 1]) < rmax * zs
    u_v = np.ascontiguousarray(uv[:, 0])
    v_v = np.ascontiguousarray(uv[:, 1])
    Ft = np.ascontiguousarray(F.T)  # (3, F)
    keep = ok_v[Ft[0]] & ok_v[Ft[1]] & ok_v[Ft[2]]
    u = [u_v[Ft[i]] for i in range(3)]
    v = [v_v[Ft[i]] for i in range(3)]
    area2 = (u[1] - u[0]) * (v[2] - v[0]) - (v[1] - v[0]) * (u[2] - u[0])
    # front faces (outward normal towards the camera) have negative area in y-down pixels
    keep &= (area2 < 0) if cull else (area2 != 0)
    keep &= np.isfinite(area2)
    x0 = np.maximum(np.ceil(_min3(*u)), 0)
    x1 = np.minimum(np.floor(_max3(*u)), w - 1)
    y0 = np.maximum(np.ceil(_min3(*v)), 0)
    y1 = np.minimum(np.floor(_max3(*v)), h - 1)
    keep &= (x0 <= x1) & (y0 <= y1)
    fi = np.flatnonzero(keep)
    u = [a[fi] for a in u]
    v = [a[fi] for a in v]
    sgn = np.sign(area2[fi])
    x0, x1, y0, y1 = (a[fi] for a in (x0, x1, y0, y1))  # float, integer-valued

    # Edge i is opposite vertex i, from vertex i+1 to vertex i+2.  Its endpoints are put
    # in a canonical (lexicographic) order, so that the two faces sharing it compute
    # bit-identical span ends and differ only in which side they keep.
    inv_abs = 1.0 / np.abs(area2[fi])
    fields = {k: [] for k in ("ax", "ay", "dx", "dy", "sa", "lo", "hi", "qg", "qh", "qk")}
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        pax, pay, pbx, pby = u[j], v[j], u[k], v[k]
        swap = (pax > pbx) | ((pax == pbx) & (pay > pby))
        cax = np.where(swap, pbx, pax)
        cay = np.where(swap, pby, pay)
        cdx = np.where(swap, pax, pbx) - cax
        cdy = np.where(swap, pay, pby) - cay
        s = np.where(swap, -sgn, sgn)
        # E'(p) = s * (dx * (py - ay) - dy * (px - ax)) is >= 0 inside.  The edge seen
        # with the inside on its positive side runs along d' = s * (dx, dy); it is a top
        # edge (horizontal, inside below) when d' points +x, a left edge when d' points
        # up (-y).  Pixel centres on an edge belong to its face only for top / left
        # edges; the face on the other side sees -d', so exactly one of the two owns them.
        ddx, ddy = s * cdx, s * cdy
        tl = (ddy < 0) | ((ddy == 0) & (ddx > 0))
        # On row y the edge crosses x = t = ax + dx (y - ay) / dy.  E' grows with x when
        # -s dy > 0: then it is a lower bound, x >= t (tl: ceil(t)) or x > t (floor(t) + 1);
        # otherwise an upper bound, x <= t (tl: floor(t)) or x < t (ceil(t) - 1).
        # ceil(t) = -floor(-t), so every bound is sa * floor(sa * t) + offset.
        horiz = cdy == 0
        lower = (-s * cdy) > 0
        upper = (-s * cdy) < 0
        fields["sa"].append(np.where(lower != tl, 1.0, -1.0))
        fields["lo"].append(np.where(lower, np.where(tl, 0.0, 1.0), -np.inf))
        fields["hi"].append(np.where(upper, np.where(tl, 0.0, -1.0), np.inf))
        # A horizontal edge bounds rows, not columns: its own row is kept only if it is
        # a top edge (the face is then below it).  It lies on the first or last row.
        drop = horiz & ~tl & (cay == np.floor(cay))
        y0 = np.where(drop & (cay == y0), y0 + 1, y0)
        y1 = np.where(drop & (cay == y1), y1 - 1, y1)
        fields["ax"].append(cax)
        fields["ay"].append(cay)
        fields["dx"].append(np.where(horiz, 0.0, cdx))
        fields["dy"].append(np.where(horiz, 1.0, cdy))
        # perspective-correct interpolation: lambda_i / z_i is affine in (x, y)
        c = s * inv_abs * (1.0 / z[Ft[i][fi]])
        fields["qh"].append(-c * cdy)
        fields["qk"].append(c * cdx)
        fields["qg"].append(c * (cdy * cax - cdx * cay))
    return _Prepared(fi, **{k: tuple(val) for k, val in fields.items()},
                     x0=x0, x1=x1, y0=y0, y1=y1)


def _fragments(prep: _Prepared, max_fragments: int) -> Iterator[tuple[np.ndarray, ...]]:
    """Yield ``(x, y, face_index, depth, (b0, b1, b2))`` for every covered (pixel, face)
    pair, in chunks of at most about ``max_fragments`` candidate pixels.

    Each face is walked row by row: on pixel row y its edges give an exact span of pixel
    centres ``[xl, xr]`` (ties by the top-left rule), so no pixel outside the triangle is
    ever touched.
    """
    M = len(prep.face_index)
    if M == 0:
        return
    rows = np.maximum(prep.y1 - prep.y0 + 1, 0).astype(np.int64)
    bound = rows * (prep.x1 - prep.x0 + 1).astype(np.int64)  # bounding-box area
    csum = np.cumsum(bound)
    start = 0
    while start < M:
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + max_fragments, side="right"))
        stop = max(stop, start + 1)
        yield from _chunk(prep, start, stop, rows[start:stop])
        start = stop


def _chunk(prep: _Prepared, start: int, stop: int, rows: np.ndarray):
    R = int(rows.sum())
    if R == 0:
        return
    rf = np.repeat(np.arange(start, stop), rows)  # (R,) face of each (face, row) pair
    first = np.cumsum(rows) - rows
    y = np.take(prep.y0, rf) + (np.arange(R) - np.repeat(first, rows))  # (R,) float
    xl = np.take(prep.x0, rf)
    xr = np.take(prep.x1, rf)
    for i in range(3):
        t = np.take(prep.ax[i], rf) + np.take(prep.dx[i], rf) * (y - np.take(prep.ay[i], rf)) \
            / np.take(prep.dy[i], rf)
        sa = np.take(prep.sa[i], rf)
        b = sa * np.floor(sa * t)
        np.maximum(xl, b + np.take(prep.lo[i], rf), out=xl)
        np.minimum(xr, b + np.take(prep.hi[i], rf), out=xr)
    n = np.maximum(xr - xl + 1, 0).astype(np.int64)
    N = int(n.sum())
    if N == 0:
        return
    rid = np.repeat(np.arange(R), n)
    px = np.arange(N) - np.repeat(np.cumsum(n) - n - xl.astype(np.int64), n)
    pxf = px.astype(np.float64)
    f = np.take(rf, rid)
    q = []
    for i in range(3):
        qa = np.take(prep.qg[i], rf) + np.take(prep.qk[i], rf) * y  # per row
        q.append(np.take(qa, rid) + np.take(prep.qh[i], f) * pxf)
    depth = 1.0 / (q[0] + q[1] + q[2])
    bary = tuple(qi * depth for qi in q)
    yield px, np.take(y, rid).astype(np.int64), np.take(prep.face_index, f), depth, bary


# ----------------------------------------------------------------------- rasterise
def rasterize(camera: Camera, vertices_v3, faces_f3, face_labels_f, *,
              cull_backfaces: bool = True, near: float = 0.05,
              max_fragments: int = _DEFAULT_MAX_FRAGMENTS) -> Raster:
    """Project a triangle mesh into ``camera`` with a z-buffer (Section 4).

    Parameters
    ----------
    camera : Camera
        The camera (its ``size`` gives the raster size ``(W, H)``).
    vertices_v3 : (V, 3) array
        Vertex positions in world metres.
    faces_f3 : (F, 3) int array
        Vertex indices, counter-clockwise seen from outside.
    face_labels_f : (F,) int array
        Label of each face (e.g. its body segment), in [-1, 32767].  A face labelled -1
        still hides what is behind it (``face`` and ``depth`` are set) but shows label -1.
    cull_backfaces : bool
        Drop faces whose outward normal points away from the camera.  For a closed
        mesh this changes nothing visible and halves the work.
    near : float
        Near plane in metres; a face with any vertex closer is dropped (not clipped).
    max_fragments : int
        Work is done in chunks of about this many candidate pixels to bound memory
        (about 200 bytes each); at least one image's worth is always allowed.

    Returns
    -------
    Raster
        Visible label, depth (metres), face and perspective-correct barycentric
        coordinates per pixel.

    Notes
    -----
    Fully vectorised: faces are cut into (face, pixel row) spans, spans into pixels, and
    the z-buffer is resolved with ``np.minimum.at`` on a 64-bit key (float32 depth bits,
    then face index, so equal depths go to the lower face index).
    """
    V, F, L = _validate(vertices_v3, faces_f3, face_labels_f)
    if not near > 0:
        raise ValueError(f"near must be positive (metres), got {near}")
    w, h = camera.size
    prep = _prepare(camera, V, F, bool(cull_backfaces), float(near))
    # z-buffer keys, only over the rows that faces touch
    row0 = int(prep.y0.min()) if len(prep.face_index) else 0
    row1 = int(prep.y1.max()) + 1 if len(prep.face_index) else 0
    best = np.full(max(row1 - row0, 0) * w, np.iinfo(np.int64).max, dtype=np.int64)
    off = row0 * w
    face = np.full(w * h, -1, dtype=np.int32)
    depth = np.full(w * h, np.inf, dtype=np.float32)
    bary = np.zeros((w * h, 3), dtype=np.float32)
    limit = max(int(max_fragments), w * h)
    for px, py, fidx, z, b in _fragments(prep, limit):
        pix = py * w + px
        z32 = z.astype(np.float32)
        key = (z32.view(np.int32).astype(np.int64) << 31) | fidx
        np.minimum.at(best, pix - off, key)
        win = key == best[pix - off]
        if not win.all():
            pix, fidx, z32, b = pix[win], fidx[win], z32[win], [bi[win] for bi in b]
        face[pix] = fidx
        depth[pix] = z32
        for i in range(3):
            bary[pix, i] = b[i]
    face = face.reshape(h, w)
    label = np.full((h, w), -1, dtype=np.int16)
    m = face >= 0
    label[m] = L[face[m]]
    bary = bary.reshape(h, w, 3)
    return Raster(label=label, depth=depth.reshape(h, w), face=face, bary=bary)


def interpolate(raster: Raster, vertex_attr_vk, faces_f3, *, fill: float = np.nan,
                dtype=np.float64) -> np.ndarray:
    """Interpolate a per-vertex attribute at every covered pixel (Section 4).

    Parameters
    ----------
    raster : Raster
        From :func:`rasterize` with the same ``faces_f3``.
    vertex_attr_vk : (V, k) or (V,) array
        Per-vertex values: world vertices give per-pixel 3-D points (metres), local
        segment coordinates give texture coordinates.
    faces_f3 : (F, 3) int array
        The faces that were rasterised.
    fill : float
        Value for background pixels.

    Returns
    -------
    (H, W, k) or (H, W) array
        Perspective-correct interpolation of the visible face's vertex values.
    """
    A = np.asarray(vertex_attr_vk, dtype=np.float64)
    squeeze = A.ndim == 1
    if squeeze:
        A = A[:, None]
    F = np.asarray(faces_f3, dtype=np.int64)
    h, w = raster.face.shape
    out = np.full((h, w, A.shape[1]), fill, dtype=dtype)
    m = raster.face >= 0
    tri = F[raster.face[m]]
    b = raster.bary[m].astype(np.float64)
    out[m] = (b[:, 0:1] * A[tri[:, 0]] + b[:, 1:2] * A[tri[:, 1]] + b[:, 2:3] * A[tri[:, 2]])
    return out[..., 0] if squeeze else out


def interpolate_pixels(raster: Raster, vertex_attr_vk, faces_f3, mask=None):
    """Sparse :func:`interpolate`: only the covered pixels (optionally within ``mask``).

    Returns
    -------
    rows (N,) int, cols (N,) int, values (N, k) float64
        Pixel coordinates (the pixel centre is (cols, rows) in OpenCV's convention) and
        the interpolated attribute, in row-major pixel order.  Cheaper than the dense
        image when the body covers a small part of the frame (the tracker's case).
    """
    A = np.asarray(vertex_attr_vk, dtype=np.float64)
    if A.ndim == 1:
        A = A[:, None]
    F = np.asarray(faces_f3, dtype=np.int64)
    m = raster.face >= 0
    if mask is not None:
        m &= np.asarray(mask, dtype=bool)
    rows, cols = np.nonzero(m)
    fidx = raster.face[rows, cols]
    b = raster.bary[rows, cols].astype(np.float64)
    tri = F[fidx]
    vals = (b[:, 0:1] * A[tri[:, 0]] + b[:, 1:2] * A[tri[:, 1]] + b[:, 2:3] * A[tri[:, 2]])
    return rows, cols, vals


def merge_meshes(meshes: Sequence, labels: Sequence[int] | None = None):
    """Concatenate meshes into one.

    Parameters
    ----------
    meshes : sequence of (vertices (V_i, 3), faces (F_i, 3))
    labels : sequence of int, optional
        Label of each mesh; defaults to its position in ``meshes``.

    Returns
    -------
    vertices (V, 3), faces (F, 3) int64, face_labels (F,) int16
    """
    meshes = list(meshes)
    if labels is None:
        labels = range(len(meshes))
    labels = list(labels)
    if len(labels) != len(meshes):
        raise ValueError(f"{len(meshes)} meshes but {len(labels)} labels")
    Vs, Fs, Ls, off = [], [], [], 0
    for (Vi, Fi), li in zip(meshes, labels):
        Vi = np.asarray(Vi, dtype=np.float64).reshape(-1, 3)
        Fi = np.asarray(Fi, dtype=np.int64).reshape(-1, 3)
        Vs.append(Vi)
        Fs.append(Fi + off)
        Ls.append(np.full(len(Fi), li, dtype=np.int16))
        off += len(Vi)
    if not Vs:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int16)
    return np.concatenate(Vs), np.concatenate(Fs), np.concatenate(Ls)


def render_labels(camera: Camera, meshes: Sequence, labels: Sequence[int] | None = None,
                  **kwargs) -> Raster:
    """Rasterise several meshes, mesh ``i`` labelled ``labels[i]`` (default ``i``).

    ``meshes`` is a sequence of ``(vertices (V_i, 3) metres, faces (F_i, 3))``; keyword
    arguments go to :func:`rasterize`.  The per-segment masks are ``raster.label == i``;
    for :func:`interpolate`, use the merged arrays from :func:`merge_meshes`.
    """
    V, F, L = merge_meshes(meshes, labels)
    return rasterize(camera, V, F, L, **kwargs)


# -------------------------------------------------------------------------- shading
def vertex_normals(vertices_v3, faces_f3) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) of a counter-clockwise mesh."""
    V = np.asarray(vertices_v3, dtype=np.float64)
    F = np.asarray(faces_f3, dtype=np.int64)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # 2 * area * normal
    n = np.zeros_like(V)
    idx = F.reshape(-1)
    for c in range(3):
        n[:, c] = np.bincount(idx, weights=np.repeat(fn[:, c], 3), minlength=len(V))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)


def _hash01(ix, iy, iz, seed: int) -> np.ndarray:
    """Integer lattice coordinates -> pseudo-random floats in [0, 1) (vectorised)."""
    hsh = (ix.astype(np.uint32) * np.uint32(0x8DA6B343)
           ^ iy.astype(np.uint32) * np.uint32(0xD8163841)
           ^ iz.astype(np.uint32) * np.uint32(0xCB1AB31F)
           ^ np.uint32((seed * 0x9E3779B1) & 0xFFFFFFFF))
    hsh ^= hsh >> np.uint32(15)
    hsh *= np.uint32(0x2C1B3C6D)
    hsh ^= hsh >> np.uint32(12)
    hsh *= np.uint32(0x297A2D39)
    hsh ^= hsh >> np.uint32(15)
    return hsh.astype(np.float64) * (1.0 / 2**32)


def _value_noise(P: np.ndarray, cell: float, seed: int) -> np.ndarray:
    """Smooth 3-D value noise in [0, 1] with lattice spacing ``cell`` metres."""
    g = P / cell
    i0 = np.floor(g)
    fr = g - i0
    fr = fr * fr * (3 - 2 * fr)  # smoothstep
    i0 = i0.astype(np.int64)
    out = np.zeros(len(P))
    with np.errstate(over="ignore"):
        for cx in (0, 1):
            wx = fr[:, 0] if cx else 1 - fr[:, 0]
            for cy in (0, 1):
                wy = fr[:, 1] if cy else 1 - fr[:, 1]
                for cz in (0, 1):
                    wz = fr[:, 2] if cz else 1 - fr[:, 2]
                    out += wx * wy * wz * _hash01(i0[:, 0] + cx, i0[:, 1] + cy, i0[:, 2] + cz, seed)
    return out


def procedural_texture(coords_n3, *, seed: int = 0, cell: float = 0.05,
                       contrast: float = 0.4) -> np.ndarray:
    """A solid texture: brightness factor (N,) around 1 at 3-D points (metres).

    Two octaves of value noise (``cell`` and ``cell / 2.7`` metres) and two sine
    gratings; evaluated at local segment coordinates it moves with the body, which
    gives optical flow something to track.  Values lie in ``[1 - contrast, 1 + contrast]``.
    """
    P = np.asarray(coords_n3, dtype=np.float64).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(2, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ph = rng.uniform(0, 2 * np.pi, 2)
    t = (0.45 * _value_noise(P, cell, seed) + 0.3 * _value_noise(P, cell / 2.7, seed + 1)
         + 0.125 * (1 + np.sin(2 * np.pi * (P @ d[0]) / (1.6 * cell) + ph[0]))
         + 0.125 * (1 + np.sin(2 * np.pi * (P @ d[1]) / (0.9 * cell) + ph[1])))
    # t has mean ~0.5 and range [0, 1]; stretch its middle part
    t = np.clip((t - 0.5) * 1.8, -1, 1)
    return 1 + contrast * t


def _default_albedo(n: int) -> np.ndarray:
    rng = np.random.default_rng(12345)
    hue = (np.arange(n) * 0.61803398875) % 1.0
    base = 0.5 + 0.35 * np.cos(2 * np.pi * (hue[:, None] + np.array([0, 1 / 3, 2 / 3])))
    return np.clip(base * rng.uniform(0.8, 1.0, (n, 1)), 0.15, 0.9)


def shade(raster: Raster, faces_f3, vertices_v3, *, vertex_normals_v3=None,
          albedo_per_label=None, texture_coords_v3=None, texture="procedural",
          background=None, light_dir=(0.3, -0.5, 0.8), ambient: float = 0.35,
          noise_sigma: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """Paint a rasterised body: Lambert + ambient shading, solid texture, background,
    sensor noise.

    Parameters
    ----------
    raster : Raster
        From :func:`rasterize` with the same faces.
    faces_f3 : (F, 3) int array
    vertices_v3 : (V, 3) array
        World vertices (metres), for normals when ``vertex_normals_v3`` is not given.
    vertex_normals_v3 : (V, 3) array, optional
        World-frame unit normals; default :func:`vertex_normals` (smooth shading).
    albedo_per_label : (L, 3) array in [0, 1] or callable, optional
        RGB reflectance per label, or ``f(labels (N,), points (N, 3)) -> (N, 3)``.
        Default: a fixed distinct colour per label.
    texture_coords_v3 : (V, 3) array, optional
        Per-vertex coordinates that move with the body (e.g. segment-local metres);
        default the world vertices (the texture then swims over a moving body).
    texture : "procedural", callable or None
        ``f(coords (N, 3), labels (N,)) -> (N,)`` or ``(N, 3)`` brightness factors;
        "procedural" is :func:`procedural_texture` seeded by label; None: untextured.
    background : (H, W, 3) uint8 array, optional
        Image behind the body; default black.
    light_dir : (3,) array
        World direction towards the light (normalised here).
    ambient : float
        Fraction of light that reaches every surface, in [0, 1].
    noise_sigma : float
        Standard deviation of additive Gaussian sensor noise, grey levels, over the
        whole image; needs ``rng``.
    rng : numpy Generator, optional

    Returns
    -------
    (H, W, 3) uint8 RGB image
    """
    h, w = raster.face.shape
    if background is None:
        img = np.zeros((h, w, 3), dtype=np.float32)
    else:
        bg = np.asarray(background)
        if bg.shape != (h, w, 3):
            raise ValueError(f"background must have shape {(h, w, 3)}, got {bg.shape}")
        img = bg.astype(np.float32)
    if noise_sigma > 0 and rng is None:
        raise ValueError("noise_sigma > 0 needs rng=np.random.default_rng(seed)")
    m = raster.face >= 0
    if m.any():
        F = np.asarray(faces_f3, dtype=np.int64)
        Vw = np.asarray(vertices_v3, dtype=np.float64)
        labels = raster.label[m].astype(np.int64)
        tri = F[raster.face[m]]
        b = raster.bary[m].astype(np.float64)

        def interp(A):
            return (b[:, 0:1] * A[tri[:, 0]] + b[:, 1:2] * A[tri[:, 1]]
                    + b[:, 2:3] * A[tri[:, 2]])

        N = vertex_normals(Vw, F) if vertex_normals_v3 is None else np.asarray(vertex_normals_v3, float)
        n = interp(N)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        ld = np.asarray(light_dir, dtype=np.float64)
        ld = ld / np.linalg.norm(ld)
        light = ambient + (1 - ambient) * np.clip(n @ ld, 0, None)
        if callable(albedo_per_label):
            alb = np.asarray(albedo_per_label(labels, interp(Vw)), dtype=np.float64)
        else:
            table = (_default_albedo(int(labels.max()) + 1) if albedo_per_label is None
                     else np.asarray(albedo_per_label, dtype=np.float64).reshape(-1, 3))
            if labels.max() >= len(table) or labels.min() < 0:
                raise ValueError(f"albedo_per_label has {len(table)} rows but the raster holds "
                                 f"labels {labels.min()}..{labels.max()}")
            alb = table[labels]
        col = alb * light[:, None]
        if texture is not None:
            tc = interp(Vw if texture_coords_v3 is None else np.asarray(texture_coords_v3, float))
            if isinstance(texture, str):
                if texture != "procedural":
                    raise ValueError(f"texture must be 'procedural', a callable or None, got {texture!r}")
                tex = np.empty(len(tc))
                for lab in np.unique(labels):  # a handful of labels, not pixels
                    sel = labels == lab
                    tex[sel] = procedural_texture(tc[sel], seed=int(lab))
            else:
                tex = np.asarray(texture(tc, labels), dtype=np.float64)
            col = col * (tex[:, None] if tex.ndim == 1 else tex)
        img[m] = (255.0 * col).astype(np.float32)
    if noise_sigma > 0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_sigma)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------- backgrounds
def _blurred_noise(rng, h, w, sigma):
    import cv2

    n = rng.standard_normal((h, w)).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), sigma)
    return n / max(float(n.std()), 1e-6)


def textured_background(size, rng: np.random.Generator, colour: bool = True, *,
                        return_floor: bool = False):
    """A lab-like background plate: textured wall, perspective tiled floor, clutter.

    Parameters
    ----------
    size : (int, int)
        Image ``(width, height)`` in pixels.
    rng : numpy Generator
        Source of every random choice (fixed seed -> the same plate).
    colour : bool
        RGB when True; otherwise grey (three equal channels).
    return_floor : bool
        Also return the (H, W) bool floor mask (for :func:`soft_shadow`).

    Returns
    -------
    (H, W, 3) uint8 image, or (image, floor_mask) when ``return_floor``.
    """
    import cv2

    w, h = (int(v) for v in size)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    horizon = int(h * rng.uniform(0.38, 0.55))
    floor = yy >= horizon

    # wall: painted plaster with blotches and grain, vertical panel seams
    wall_col = rng.uniform(110, 200, 3).astype(np.float32)
    wall = wall_col * (1 + 0.10 * _blurred_noise(rng, h, w, 18)[..., None]
                       + 0.04 * _blurred_noise(rng, h, w, 1.2)[..., None])
    period = w / rng.uniform(3.5, 7.0)
    seam = (np.abs(((xx + rng.uniform(0, period)) % period) - period / 2) > period / 2 - 1.5)
    wall[seam] *= 0.8

    # floor: checker tiles in perspective around a vanishing point above the wall's
    # foot; tile contrast fades where tiles get smaller than a few pixels (no moire)
    xv = w * rng.uniform(0.3, 0.7)
    yv = horizon - h * rng.uniform(0.05, 0.25)
    dy = np.maximum(yy - yv, 1.0)
    kz = h * rng.uniform(4, 8)  # tile rows: gz = kz / dy
    kx = rng.uniform(4, 8)  # tile columns: gx = kx (x - xv) / dy
    gz = kz / dy
    gx = kx * (xx - xv) / dy + 1000
    tile_px = np.minimum(dy * dy / kz, dy / kx)  # tile size in pixels
    fade = np.clip((tile_px - 3) / 6, 0, 1)
    checker = ((np.floor(gx) + np.floor(gz)) % 2).astype(np.float32)
    checker = 0.5 + (checker - 0.5) * fade
    fz, fx = gz % 1, gx % 1
    grout = ((np.minimum(fz, 1 - fz) * dy * dy / kz < 0.8) | (np.minimum(fx, 1 - fx) * dy / kx < 0.8)) \
        & (fade > 0.5)
    c1 = rng.uniform(60, 170, 3).astype(np.float32)
    c2 = c1 * rng.uniform(0.6, 0.85)
    fl = c2 + (c1 - c2) * checker[..., None]
    fl *= 1 + 0.06 * _blurred_noise(rng, h, w, 3)[..., None]
    fl[grout] *= 0.75
    img = np.where(floor[..., None], fl, wall)
    # skirting board
    img[max(horizon - 6, 0):horizon] = rng.uniform(40, 90, 3)

    # clutter on the wall (posters, shelves) and on the floor (boxes)
    for _ in range(int(rng.integers(3, 7))):
        pw, ph = int(w * rng.uniform(0.05, 0.2)), int(h * rng.uniform(0.06, 0.22))
        x0 = int(rng.uniform(0, w - pw))
        y0 = int(rng.uniform(0, max(horizon - ph - 8, 1)))
        col = rng.uniform(20, 240, 3)
        patch = np.ones((ph, pw, 1), np.float32) * col
        kind = rng.integers(3)
        py, pxg = np.mgrid[0:ph, 0:pw]
        if kind == 0:
            patch *= (0.7 + 0.3 * (((py // 6) % 2) == 0))[..., None]
        elif kind == 1:
            patch *= (0.7 + 0.3 * (((py // 8 + pxg // 8) % 2) == 0))[..., None]
        else:
            patch *= (1 + 0.25 * np.clip(_blurred_noise(rng, ph, pw, 2.0), -2, 2))[..., None]
        img[y0:y0 + ph, x0:x0 + pw] = patch
        cv2.rectangle(img, (x0, y0), (x0 + pw - 1, y0 + ph - 1), (25, 25, 25), 1)
    for _ in range(int(rng.integers(2, 5))):
        bw, bh = int(w * rng.uniform(0.04, 0.12)), int(h * rng.uniform(0.04, 0.12))
        side = rng.choice([0.02, 0.8])  # boxes near the left or right border
        x0 = int(np.clip(w * (side + rng.uniform(0, 0.16)), 0, w - bw - 1))
        y1 = int(rng.uniform(horizon + bh, h))
        col = rng.uniform(30, 220, 3)
        top = np.array([[x0, y1 - bh], [x0 + bw, y1 - bh], [x0 + bw + bw // 4, y1 - bh - bh // 3],
                        [x0 + bw // 4, y1 - bh - bh // 3]], np.int32)
        cv2.rectangle(img, (x0, y1 - bh), (x0 + bw, y1), tuple(float(c) for c in col), -1)
        cv2.fillPoly(img, [top], tuple(float(c) * 1.2 for c in col))
        cv2.rectangle(img, (x0, y1 - bh), (x0 + bw, y1), (20, 20, 20), 1)

    # lens vignetting
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    img *= (1 - 0.12 * r2)[..., None]
    img = np.clip(img, 0, 255).astype(np.uint8)
    if not colour:
        g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        img = np.repeat(g[..., None], 3, axis=2)
    return (img, floor) if return_floor else img


def soft_shadow(background, mask, strength: float = 0.4, *, offset=(10.0, 6.0),
                squash: float = 0.35, blur_sigma: float = 6.0, floor=None) -> np.ndarray:
    """Darken a soft, offset copy of a silhouette on the floor of a background plate.

    The mask is squashed vertically about its lowest row (a shadow cast on the floor is
    foreshortened), shifted by ``offset`` = (dx, dy) pixels, blurred with a Gaussian of
    ``blur_sigma`` pixels and multiplied by ``floor`` (bool (H, W), default everywhere).
    Pixels are scaled by ``1 - strength * shadow``; nothing gets brighter.

    Returns
    -------
    (H, W, 3) or (H, W) uint8 image, like ``background``.
    """
    import cv2

    bg = np.asarray(background)
    m = np.asarray(mask).astype(np.float32)
    h, w = m.shape
    if bg.shape[:2] != (h, w):
        raise ValueError(f"mask {m.shape} and background {bg.shape[:2]} differ in size")
    if not 0 <= strength <= 1:
        raise ValueError(f"strength must lie in [0, 1], got {strength}")
    rows = np.flatnonzero(m.any(axis=1))
    if rows.size == 0 or strength == 0:
        return bg.copy()
    yb = float(rows[-1])
    dx, dy = offset
    A = np.array([[1.0, 0.0, dx], [0.0, squash, (1 - squash) * yb + dy]], dtype=np.float64)
    sh = cv2.warpAffine(m, A, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
    if blur_sigma > 0:
        sh = cv2.GaussianBlur(sh, (0, 0), blur_sigma)
    if floor is not None:
        sh *= np.asarray(floor, dtype=np.float32)
    factor = 1 - strength * np.clip(sh, 0, 1)
    out = bg.astype(np.float32) * (factor[..., None] if bg.ndim == 3 else factor)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
