"""Which part of a frame's visual hull is the subject, and how well a model explains a mask.

The visual hull of a real take holds every person in the capture volume (the Pose2Sim
demo's Trial_2 has a second person walking around the subject) and stray blobs.  The
paper tracks one subject; this module picks it out after carving:

* the hull's 26-connected components are labelled;
* "person-sized" components have at least ``min_person_m3`` of volume and a vertical
  extent of at least ``min_person_height_m``;
* the subject is the component that continues the previous frame's subject (most shared
  voxels, else the nearest centroid), or at the start the person-sized component nearest
  the capture volume's centre (``centre_xy``);
* small components within ``attach_m`` of it are kept with it (a hand the hull carved off
  the arm; up to ``fragment_max_m3``), and so are those whose centre lies within
  ``reach_m`` of its axis; other persons are dropped;
* **touching**: another person-sized component comes within ``touch_m`` of the subject,
  or the subject's component grew beyond ``merge_ratio`` times the previous subject (two
  people touching are one component).  In the second case the subject's voxels are cut to
  those within ``follow_m`` of the previous subject, and the frame is flagged: the tracker
  should lower its confidence or skip the correction step there.
* **split**: a component wider than ``split_span_m`` may be two people joined by a bridge
  (an arm reaching out, phantom voxels: 4 cameras carve little between two people 0.8 m
  apart).  People stand, so their voxels stack into columns at least ``split_column_m``
  tall; a bridge is a thin horizontal slab.  When the footprint of the tall columns
  falls apart into regions more than ``split_gap_m`` apart, each of at least
  ``split_area_m2``, each voxel goes to the nearest region, and the subject is the part
  that continues the previous subject (else the one nearest the anchor); the frame is
  flagged touching.

Also here, for the quantitative checks that need no ground truth:
:func:`silhouette_model_iou` (a mask against a rendered model label image) and
:func:`hull_mask` / :func:`hull_silhouette_iou` (the hull projected into a camera against
its mask).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .voxels import Voxels

__all__ = ["SubjectSelection", "select_subject", "silhouette_model_iou", "hull_mask",
           "hull_silhouette_iou", "label_components", "subject_masks", "subject_masks_reference"]

_STRUCT_26 = np.ones((3, 3, 3), dtype=bool)


@dataclass(frozen=True, eq=False)
class SubjectSelection:
    """The subject's voxels in one frame and what else was there.

    Attributes
    ----------
    voxels : Voxels
        The subject (empty when the hull holds no person-sized component and no previous).
    touching : bool
        Another person touches the subject, or is nearer than ``touch_m`` (flag the frame).
    n_people : int
        Person-sized components in the hull (a merged pair counts as 2).
    n_components : int
        All 26-connected components of the hull.
    dropped_voxels : int
        Voxels of the hull not given to the subject.
    gap_m : float
        Smallest distance between the subject and another person-sized component, metres
        (inf when there is none; 0 when merged).
    reason : str
        How the subject was chosen (one line).
    """

    voxels: Voxels
    touching: bool
    n_people: int
    n_components: int
    dropped_voxels: int
    gap_m: float
    reason: str


def label_components(voxels: Voxels):
    """26-connected components: ``(labels (N,) int in 1..n, n, lo (3,) int)``; ``lo`` is the
    bounding-box corner the labelling grid starts at."""
    from scipy import ndimage

    if voxels.count == 0:
        return np.zeros(0, int), 0, np.zeros(3, int)
    lo = voxels.indices.min(axis=0)
    local = voxels.indices - lo
    grid = np.zeros(tuple(local.max(axis=0) + 1), dtype=bool)
    grid[local[:, 0], local[:, 1], local[:, 2]] = True
    lab, n = ndimage.label(grid, structure=_STRUCT_26)
    return lab[local[:, 0], local[:, 1], local[:, 2]], int(n), lo


def _gap_m(voxels: Voxels, a: np.ndarray, b: np.ndarray) -> float:
    """Smallest distance (metres) between the voxel sets ``a`` and ``b`` (boolean selectors)."""
    from scipy.spatial import cKDTree

    if not a.any() or not b.any():
        return math.inf
    d, _ = cKDTree(voxels.indices[a]).query(voxels.indices[b], k=1)
    return float(max(d.min() - 1.0, 0.0) * voxels.voxel_size)


def _keys(ijk: np.ndarray, shape) -> np.ndarray:
    nx, ny, nz = shape
    return (ijk[:, 0].astype(np.int64) * ny + ijk[:, 1]) * nz + ijk[:, 2]


def select_subject(voxels: Voxels, previous=None, *, centre_xy=None,
                   min_person_m3: float = 0.02, min_person_height_m: float = 1.0,
                   attach_m: float = 0.12, touch_m: float = 0.06, merge_ratio: float = 1.6,
                   follow_m: float = 0.15, reach_m: float = 0.5, split_span_m: float = 1.2,
                   split_column_m: float = 0.2, split_gap_m: float = 0.12,
                   split_area_m2: float = 0.015, fragment_max_m3: float = 0.008) -> SubjectSelection:
    """The subject's part of one frame's hull (see the module docstring).

    Parameters
    ----------
    voxels : Voxels
        The frame's visual hull.
    previous : SubjectSelection or Voxels, optional
        The previous frame's selection (or just the subject's voxels, same grid), for
        continuity.  A merge with another person is only considered when the previous
        selection saw two or more people (a bare Voxels counts as one).
    centre_xy : (2,) array, optional
        Where the subject is expected without ``previous`` (metres): e.g. the capture
        volume's centre; default the centre of the hull's bounding box.
    min_person_m3, min_person_height_m : float
        What counts as a person-sized component (volume in cubic metres, vertical extent).
    attach_m : float
        Smaller components within this distance of the subject belong to it, if they
        are no larger than ``fragment_max_m3`` (a hand, a forearm; not another person's
        shoulders that a phantom bridge brought near).
    touch_m : float
        Another person within this distance flags the frame as touching.
    merge_ratio : float
        The subject's component larger than this times the previous subject: two people
        merged; the subject is cut to the voxels within ``follow_m`` of the previous one.
    follow_m : float
        How far (metres) the subject may move from the previous frame's voxels when cut
        out of a merged component.
    reach_m : float
        Components whose centroid lies within this horizontal distance of the subject's
        axis are its fragments (a hull whose trunk was carved away falls apart into head,
        arms and legs); without a person-sized component, the largest component this
        close to the anchor (previous subject, else ``centre_xy``) is the subject's core.
    split_span_m, split_column_m, split_gap_m, split_area_m2 : float
        Splitting two joined people (see the module docstring): the horizontal extent
        (metres) that triggers the test, the height of a column of voxels that counts as
        a standing body, the horizontal gap between two bodies' column footprints, and
        the smallest footprint (square metres).

    Returns
    -------
    SubjectSelection
    """
    prev_people = 1
    if isinstance(previous, SubjectSelection):
        prev_people = previous.n_people
        previous = previous.voxels
    empty = Voxels(voxels.origin, voxels.voxel_size, np.zeros((0, 3), np.int32), voxels.grid_shape)
    if voxels.count == 0:
        return SubjectSelection(empty, False, 0, 0, 0, math.inf, "empty hull")
    lab, n, _ = label_components(voxels)
    counts = np.bincount(lab, minlength=n + 1)
    vs = voxels.voxel_size
    z = voxels.indices[:, 2]
    zmin = np.full(n + 1, np.iinfo(np.int64).max)
    zmax = np.full(n + 1, -1)
    np.minimum.at(zmin, lab, z)
    np.maximum.at(zmax, lab, z)
    height = (zmax - zmin + 1) * vs
    person = (counts * vs ** 3 >= min_person_m3) & (height >= min_person_height_m)
    person[0] = False
    people = np.flatnonzero(person)
    C = voxels.centres
    cent = np.zeros((n + 1, 3))
    np.add.at(cent, lab, C)
    cent /= np.maximum(counts, 1)[:, None]

    merged = False
    if previous is not None and previous.count:
        anchor = previous.centres.mean(axis=0)[:2]
        shared = np.isin(_keys(voxels.indices, voxels.grid_shape), _keys(previous.indices, previous.grid_shape))
        overlap = np.bincount(lab[shared], minlength=n + 1)
        overlap[0] = 0
        near = np.flatnonzero(np.linalg.norm(cent[:, :2] - anchor, axis=1) <= reach_m)
        near = near[near > 0]
        if people.size and overlap[people].max() > 0:
            s = int(people[np.argmax(overlap[people])])
            reason = f"the person continuing the previous subject ({overlap[s]} shared voxels)"
        elif people.size:
            # the subject moved clear of its previous voxels (key poses far apart, a
            # fast step): the nearest person, not a stray blob that happens to overlap
            s = int(people[np.argmin(np.linalg.norm(cent[people, :2] - anchor, axis=1))])
            reason = "the person nearest the previous subject (no shared voxels)"
        elif overlap.max() > 0:
            s = int(np.argmax(overlap))
            reason = f"the component continuing the previous subject ({overlap[s]} shared voxels)"
        elif near.size:
            s = int(near[np.argmin(np.linalg.norm(cent[near, :2] - anchor, axis=1))])
            reason = "the component nearest the previous subject"
        else:
            cand = people if people.size else np.arange(1, n + 1)
            s = int(cand[np.argmin(np.linalg.norm(cent[cand, :2] - anchor, axis=1))])
            reason = "nearest to the previous subject"
        merged = (prev_people >= 2 and person[s] and counts[s] > merge_ratio * max(previous.count, 1)
                  and previous.count * vs ** 3 >= min_person_m3 and len(people) < prev_people)
    else:
        if centre_xy is None:
            lo, hi = voxels.bounds()
            centre_xy = 0.5 * (np.asarray(lo)[:2] + np.asarray(hi)[:2])
        anchor = np.asarray(centre_xy, float)[:2]
        if people.size:
            s = int(people[np.argmin(np.linalg.norm(cent[people, :2] - anchor, axis=1))])
            reason = "the person-sized component nearest the centre"
        else:
            near = np.flatnonzero(np.linalg.norm(cent[:, :2] - anchor, axis=1) <= reach_m)
            near = near[near > 0]
            s = int(near[np.argmax(counts[near])]) if near.size else int(np.argmax(counts[1:])) + 1
            reason = "no person-sized component: the largest near the centre"
    sel = lab == s
    split = False
    if not merged:
        parts = _split_people(voxels, sel, split_span_m, split_column_m, split_gap_m, split_area_m2)
        if parts is not None:
            if previous is not None and previous.count:
                pk = _keys(previous.indices, previous.grid_shape)
                score = [np.isin(_keys(voxels.indices[p], voxels.grid_shape), pk).sum() for p in parts]
                if max(score) == 0:
                    score = [-np.linalg.norm(C[p, :2].mean(0) - anchor) for p in parts]
            else:
                score = [-np.linalg.norm(C[p, :2].mean(0) - anchor) for p in parts]
            keep = parts[int(np.argmax(score))]
            sel = np.zeros_like(sel)
            sel[keep] = True
            split = True
            reason += f"; split from {len(parts) - 1} other person(s) joined to it"
    if merged:
        from scipy.spatial import cKDTree

        d, _ = cKDTree(previous.centres).query(C[sel], k=1)
        keep_idx = np.flatnonzero(sel)[d <= follow_m + 0.5 * vs]
        sel = np.zeros_like(sel)
        sel[keep_idx] = True
        reason += f"; merged with another person ({counts[s]} voxels vs {previous.count} before): cut"
    others = [p for p in people if p != s]
    gap = 0.0 if merged else math.inf
    if not merged and others:
        gap = min(_gap_m(voxels, sel, lab == p) for p in others)
    # fragments of the subject: small components near it (a carved-off hand), or, on a
    # hull that lost the trunk, the pieces within reach_m of its axis
    small = [q for q in range(1, n + 1) if q != s and not person[q]]
    if small and sel.any():
        from scipy.spatial import cKDTree

        axis_xy = C[sel, :2].mean(axis=0)
        tree = cKDTree(voxels.indices[sel])
        other_xy = [cent[p, :2] for p in others]
        for q in small:
            if other_xy and min(np.linalg.norm(cent[q, :2] - o) for o in other_xy) < \
                    np.linalg.norm(cent[q, :2] - axis_xy):
                continue  # nearer another person: theirs
            if np.linalg.norm(cent[q, :2] - axis_xy) <= reach_m:
                sel |= lab == q
                continue
            if counts[q] * vs ** 3 > fragment_max_m3:
                continue  # too big for a carved-off hand so far out: someone else's
            d, _ = tree.query(voxels.indices[lab == q], k=1)
            if (d.min() - 1.0) * vs <= attach_m:
                sel |= lab == q
    touching = merged or split or gap <= touch_m
    n_people = len(people) + (1 if merged or split else 0)
    if split:
        gap = 0.0
    out = voxels.subset(sel)
    return SubjectSelection(out, bool(touching), int(n_people), int(n), int(voxels.count - out.count),
                            float(gap), reason)


def _split_people(voxels: Voxels, sel: np.ndarray, span_m: float, column_m: float, gap_m: float,
                  area_m2: float):
    """Index arrays (into ``voxels``) of the people in the component ``sel``, or None when
    it holds one (see :func:`select_subject`'s ``split_*`` parameters).

    People stand: their voxels stack into tall columns (a torso, hips over legs), while
    an arm or a phantom bridge between two people is a thin horizontal slab.  The
    footprint of the columns at least ``column_m`` tall falls apart into one region per
    person; each voxel goes to the nearest region (horizontally)."""
    from scipy import ndimage
    from scipy.spatial import cKDTree

    vs = voxels.voxel_size
    ijk = voxels.indices[sel]
    lo, hi = ijk.min(axis=0), ijk.max(axis=0)
    if max(hi[0] - lo[0], hi[1] - lo[1]) * vs < span_m:
        return None
    xy = ijk[:, :2] - lo[:2]
    height = np.zeros(tuple(hi[:2] - lo[:2] + 1), np.int32)
    np.add.at(height, (xy[:, 0], xy[:, 1]), 1)
    tall = height * vs >= column_m
    gap = max(0, int(round(gap_m / vs)))
    # regions nearer than gap_m are one (a leg beside the torso, a hull with a crack)
    joined = ndimage.binary_dilation(tall, iterations=gap // 2) if gap >= 2 else tall
    lab, n = ndimage.label(joined, structure=np.ones((3, 3), bool))
    lab = np.where(tall, lab, 0)
    if n < 2:
        return None
    area = np.bincount(lab.ravel(), minlength=n + 1) * vs * vs
    big = [k for k in range(1, n + 1) if area[k] >= area_m2]
    if len(big) < 2:
        return None
    cells = [np.argwhere(lab == k) for k in big]
    tree = cKDTree(np.concatenate(cells))
    owner = np.concatenate([np.full(len(c), i) for i, c in enumerate(cells)])
    _, nearest = tree.query(xy, k=1)
    who = owner[nearest]
    idx = np.flatnonzero(sel)
    return [idx[who == g] for g in range(len(big))]


# --------------------------------------------------------------------------- measures


def silhouette_model_iou(mask, rendered_label) -> float:
    """IoU of a silhouette ``mask`` (H, W bool) and a rendered model (label image, 0 =
    background; or a bool mask) of the same size; 1.0 when both are empty."""
    a = np.asarray(mask, bool)
    b = np.asarray(rendered_label) > 0
    if a.shape != b.shape:
        raise ValueError(f"silhouette_model_iou: mask {a.shape} and rendering {b.shape} differ in size")
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b)) / union


def hull_mask(camera, voxels: Voxels) -> np.ndarray:
    """(H, W) bool: the voxels projected into ``camera``, each a square of its footprint
    at its own depth (cube of edge ``voxel_size`` seen face on), i.e. the hull's
    silhouette up to a fraction of a voxel."""
    import cv2

    w, h = camera.size
    out = np.zeros((h, w), np.uint8)
    if voxels.count == 0:
        return out.astype(bool)
    ui, rad = _footprint(camera, voxels)
    # bucket by radius so each bucket is one dilation
    for rr in np.unique(rad):
        sel = rad == rr
        layer = np.zeros((h, w), np.uint8)
        layer[ui[sel, 1], ui[sel, 0]] = 1
        if rr > 0:
            layer = cv2.dilate(layer, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * rr + 1,) * 2))
        out |= layer
    return out.astype(bool)


def _footprint(camera, voxels: Voxels):
    """The voxels' squares in ``camera`` as :func:`hull_mask` draws them: pixel centres
    (n, 2) int64 and half-widths (n,) of those inside the image."""
    w, h = camera.size
    P = voxels.centres
    z = camera.depth(P)
    front = z > 0.05
    P, z = P[front], z[front]
    uv = camera.project(P)
    r = 0.5 * camera.K[0, 0] * voxels.voxel_size / z       # half footprint, pixels
    rad = np.clip(np.round(r).astype(int), 0, 40)
    ui = np.rint(uv).astype(np.int64)
    ok = (ui[:, 0] >= 0) & (ui[:, 0] < w) & (ui[:, 1] >= 0) & (ui[:, 1] < h)
    return ui[ok], rad[ok]


def _hull_mask_in(camera, voxels: Voxels, grow: int):
    """:func:`hull_mask` inside the box of the voxels' squares widened by ``grow`` pixels
    (clipped to the image): ``(y0, x0, mask)``, the mask uint8 0/1 of the box; the mask is
    0 outside it.  None when no voxel is seen.  The same pixels as :func:`hull_mask`: every
    square lies inside the box, and a dilation ignores what is beyond the box's edge."""
    import cv2

    w, h = camera.size
    if voxels.count == 0:
        return None
    ui, rad = _footprint(camera, voxels)
    if ui.size == 0:
        return None
    x0 = max(int((ui[:, 0] - rad).min()) - grow, 0)
    y0 = max(int((ui[:, 1] - rad).min()) - grow, 0)
    x1 = min(int((ui[:, 0] + rad).max()) + grow + 1, w)
    y1 = min(int((ui[:, 1] + rad).max()) + grow + 1, h)
    out = np.zeros((y1 - y0, x1 - x0), np.uint8)
    for rr in np.unique(rad):
        sel = rad == rr
        layer = np.zeros_like(out)
        layer[ui[sel, 1] - y0, ui[sel, 0] - x0] = 1
        if rr > 0:
            layer = cv2.dilate(layer, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * rr + 1,) * 2))
        out |= layer
    return y0, x0, out


def subject_masks(rig, masks, hull: Voxels, subject: Voxels, *, margin_px: int = 3,
                  reach_frac: float = 0.015) -> list:
    """The silhouettes cut to the subject: what the tracker should explain.

    In each camera (masks at the cameras' sizes, bool (H, W)):

    * the 8-connected components of the mask that do not touch the subject's projected
      hull (:func:`hull_mask`, dilated by ``margin_px``) are dropped (false foreground the
      carving removed: mats, window frames, another camera's shadow);
    * the pixels where the rest of the hull (``hull`` minus ``subject``: another person,
      stray blobs) projects, and the subject does not, are cleared (a second person
      overlapping the subject in the image stays out of the subject's silhouette);
    * what is left is cut to within ``reach_frac`` of the image height of the subject's
      projected hull (0: no cut): a floor shadow or a mat joined to a foot, a doorframe
      joined to a shoulder are one component with the subject, but no other camera
      saw them there.

    A mask of ``None`` (an unusable camera) stays None; with an empty ``subject`` the
    masks are returned unchanged.

    With the cut (``reach_frac`` > 0), everything but the components' labelling works in
    the box of the subject's projected hull widened by ``margin_px`` + the reach (nothing
    outside it can survive the cut): the same masks as :func:`subject_masks_reference`,
    the whole-image version, in about a third of its time on the shared takes.
    """
    import cv2

    if subject is None or subject.count == 0:
        return list(masks)
    if not (reach_frac > 0 and all(m is None or int(round(reach_frac * np.asarray(m).shape[0])) > margin_px
                                   for m in masks)):
        return subject_masks_reference(rig, masks, hull, subject, margin_px=margin_px, reach_frac=reach_frac)
    other = _other_voxels(hull, subject)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1,) * 2)
    out = []
    for cam, m in zip(rig, masks):
        if m is None:
            out.append(None)
            continue
        m = np.asarray(m, bool)
        reach = int(round(reach_frac * m.shape[0]))
        cut_full = np.zeros(m.shape, bool)
        box = _hull_mask_in(cam, subject, margin_px + reach)
        if box is None:
            out.append(cut_full)
            continue
        y0, x0, hm = box
        sl = (slice(y0, y0 + hm.shape[0]), slice(x0, x0 + hm.shape[1]))
        near = cv2.dilate(hm, k) > 0
        n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
        lab = lab[sl]
        keep = np.zeros(n, bool)
        keep[np.unique(lab[near & m[sl]])] = True
        keep[0] = False
        cut = keep[lab]
        if other is not None:
            cut &= ~(hull_mask(cam, other)[sl] & ~near)
        ring = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach + 1,) * 2)
        cut &= cv2.dilate(near.astype(np.uint8), ring) > 0
        cut_full[sl] = cut
        out.append(cut_full)
    return out


def _other_voxels(hull: Voxels, subject: Voxels):
    """``hull`` minus ``subject`` (same grid), or None when nothing is left."""
    if hull is None or hull.count <= subject.count:
        return None
    gs = np.asarray(hull.grid_shape, np.int64)

    def key(ix):
        ix = np.asarray(ix, np.int64)
        return (ix[:, 0] * gs[1] + ix[:, 1]) * gs[2] + ix[:, 2]
    rest = ~np.isin(key(hull.indices), key(subject.indices))
    return hull.subset(rest) if rest.any() else None


def subject_masks_reference(rig, masks, hull: Voxels, subject: Voxels, *, margin_px: int = 3,
                            reach_frac: float = 0.015) -> list:
    """:func:`subject_masks` on whole images, as first written: the reference that the
    boxed version is tested against, and the path without the cut (``reach_frac`` 0).
    """
    import cv2

    if subject is None or subject.count == 0:
        return list(masks)
    other = None
    if hull is not None and hull.count > subject.count:
        gs = np.asarray(hull.grid_shape, np.int64)

        def key(ix):
            ix = np.asarray(ix, np.int64)
            return (ix[:, 0] * gs[1] + ix[:, 1]) * gs[2] + ix[:, 2]
        rest = ~np.isin(key(hull.indices), key(subject.indices))
        if rest.any():
            other = hull.subset(rest)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1,) * 2)
    out = []
    for cam, m in zip(rig, masks):
        if m is None:
            out.append(None)
            continue
        m = np.asarray(m, bool)
        near = cv2.dilate(hull_mask(cam, subject).astype(np.uint8), k) > 0
        n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
        keep = np.zeros(n, bool)
        keep[np.unique(lab[near & m])] = True
        keep[0] = False
        cut = keep[lab]
        if other is not None:
            cut &= ~(hull_mask(cam, other) & ~near)
        reach = int(round(reach_frac * m.shape[0]))
        if reach_frac > 0 and reach > margin_px:
            ring = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach + 1,) * 2)
            cut &= cv2.dilate(near.astype(np.uint8), ring) > 0
        out.append(cut)
    return out


def hull_silhouette_iou(camera, voxels: Voxels, mask) -> float:
    """IoU between the hull projected into ``camera`` (:func:`hull_mask`) and its silhouette
    ``mask``: how well the carved shape explains that camera's mask (1 = exactly)."""
    return silhouette_model_iou(np.asarray(mask, bool), hull_mask(camera, voxels))
