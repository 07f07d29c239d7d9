"""core.vision.subject: picking the subject out of a multi-person hull, and the IoU measures."""
import numpy as np
import pytest

from mocap.core.io.camera import look_at
from mocap.core.vision.subject import hull_mask, hull_silhouette_iou, select_subject, silhouette_model_iou
from mocap.core.vision.voxels import Voxels

VS = 0.02
SHAPE = (150, 150, 100)
ORIGIN = np.array([-1.5, -1.5, 0.01])


def _box(lo_m, hi_m):
    """Grid indices of the cells whose centres lie in the box [lo, hi] (metres)."""
    lo = np.ceil((np.asarray(lo_m) - ORIGIN) / VS).astype(int)
    hi = np.floor((np.asarray(hi_m) - ORIGIN) / VS).astype(int)
    ax = [np.arange(a, b + 1) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)


def _vox(*parts):
    return Voxels(ORIGIN, VS, np.unique(np.concatenate(parts), axis=0), SHAPE)


def _person(x, y):
    """A 0.3 x 0.2 x 1.7 m block standing at (x, y)."""
    return _box((x - 0.15, y - 0.1, 0.02), (x + 0.15, y + 0.1, 1.7))


def test_two_people_apart_picks_the_central_one():
    subject, other = _person(0.0, 0.0), _person(0.8, 0.3)
    sel = select_subject(_vox(subject, other), centre_xy=(0.1, -0.1))
    assert sel.n_people == 2 and sel.n_components == 2
    assert not sel.touching
    assert sel.voxels.count == len(subject)
    assert abs(sel.voxels.centres[:, 0].mean()) < 0.02
    assert sel.dropped_voxels == len(other)
    assert 0.4 < sel.gap_m < 0.55   # 0.8 - 0.3 m between the blocks' faces, +- a voxel


def test_previous_frame_wins_over_the_centre():
    subject, other = _person(0.6, 0.0), _person(-0.1, 0.0)
    prev = _vox(_person(0.62, 0.0))
    sel = select_subject(_vox(subject, other), prev, centre_xy=(0.0, 0.0))
    assert abs(sel.voxels.centres[:, 0].mean() - 0.6) < 0.02
    assert "previous" in sel.reason


def test_a_subject_that_moved_clear_of_its_previous_voxels_is_not_a_stray_blob():
    # key poses 0.5 m apart share no voxel; a stray blob where the subject stood does
    prev = _vox(_person(0.16, -0.16))
    stray = _box((0.1, -0.2, 0.5), (0.14, -0.16, 0.56))
    sel = select_subject(_vox(_person(-0.26, 0.12), stray), prev, centre_xy=(0.0, 0.0))
    assert sel.voxels.count >= len(_person(-0.26, 0.12))
    assert abs(sel.voxels.centres[:, 0].mean() + 0.26) < 0.03
    assert "person nearest the previous subject" in sel.reason


def test_close_people_are_flagged_touching():
    subject, other = _person(0.0, 0.0), _person(0.34, 0.0)  # 4 cm between the faces
    sel = select_subject(_vox(subject, other), centre_xy=(0.0, 0.0))
    assert sel.n_people == 2
    assert sel.touching
    assert sel.voxels.count == len(subject)


def test_merged_people_are_cut_back_to_the_previous_subject():
    subject = _person(0.0, 0.0)
    other = _person(0.30, 0.0)  # faces meet: one component
    before = select_subject(_vox(subject, _person(0.8, 0.0)), centre_xy=(0, 0))
    assert before.n_people == 2
    # one person who grows (arms spread) is not a merge: nobody else was there
    assert not select_subject(_vox(subject, other), _vox(subject)).touching
    sel = select_subject(_vox(subject, other), before)
    assert sel.touching and sel.n_people == 2 and sel.gap_m == 0.0
    # the cut keeps the subject and at most follow_m (0.15 m) of the other block
    assert len(subject) <= sel.voxels.count <= len(subject) * 1.6
    assert sel.voxels.centres[:, 0].max() <= 0.15 + 0.15 + VS


def test_small_fragment_near_the_subject_is_kept_far_one_dropped():
    subject = _person(0.0, 0.0)
    hand = _box((0.22, -0.03, 1.0), (0.28, 0.03, 1.06))      # 6 cm off the block
    speck = _box((-1.0, -1.0, 0.5), (-0.96, -0.96, 0.54))    # far away
    sel = select_subject(_vox(subject, hand, speck), centre_xy=(0, 0))
    assert sel.voxels.count == len(subject) + len(hand)
    assert sel.n_people == 1 and not sel.touching and sel.gap_m == np.inf


def test_empty_hull():
    sel = select_subject(Voxels(ORIGIN, VS, np.zeros((0, 3), int), SHAPE))
    assert sel.voxels.count == 0 and sel.n_people == 0 and not sel.touching


def test_silhouette_model_iou_analytic():
    a = np.zeros((10, 10), bool)
    b = np.zeros((10, 10), np.uint8)
    a[:, :6] = True        # 60 pixels
    b[:, 4:] = 3           # 60 pixels, overlap 20
    assert silhouette_model_iou(a, b) == pytest.approx(20 / 100)
    assert silhouette_model_iou(np.zeros((4, 4), bool), np.zeros((4, 4))) == 1.0
    with pytest.raises(ValueError):
        silhouette_model_iou(a, b[:5])


def test_hull_mask_matches_the_projected_box():
    """A box of voxels seen face on projects to its outline, within about a voxel's
    footprint on each side."""
    cam = look_at("c", eye=(0.0, -4.0, 0.9), target=(0.0, 0.0, 0.9), size=(400, 400), fov_x_deg=40)
    box = _box((-0.3, -0.2, 0.4), (0.3, 0.2, 1.4))
    vox = _vox(box)
    m = hull_mask(cam, vox)
    # the box's front face (y = -0.2 - VS/2) and back face bound the projection
    corners = np.array([[x, y, z] for x in (-0.31, 0.31) for y in (-0.21, 0.21) for z in (0.39, 1.41)])
    uv = cam.project(corners)
    w_exp = uv[:, 0].max() - uv[:, 0].min()
    h_exp = uv[:, 1].max() - uv[:, 1].min()
    ys, xs = np.nonzero(m)
    foot = cam.K[0, 0] * VS / 3.8          # one voxel's footprint, pixels (~2.9)
    assert abs((xs.max() - xs.min() + 1) - w_exp) <= 2 * foot
    assert abs((ys.max() - ys.min() + 1) - h_exp) <= 2 * foot
    assert m[ys.min():ys.max() + 1, xs.min():xs.max() + 1].mean() > 0.97   # solid
    ref = np.zeros_like(m)
    ref[int(uv[:, 1].min()):int(uv[:, 1].max()) + 1, int(uv[:, 0].min()):int(uv[:, 0].max()) + 1] = True
    assert hull_silhouette_iou(cam, vox, ref) > 0.95


def test_subject_masks_drop_false_foreground_and_the_other_person():
    """A mask holding the subject, a second person and a blob the carving removed: the
    cut keeps the subject's pixels only."""
    from mocap.core.vision.subject import subject_masks

    cam = look_at("c", eye=(0.0, -5.0, 0.9), target=(0.0, 0.0, 0.9), size=(400, 300), fov_x_deg=60)
    subj, other = _vox(_person(0.0, 0.0)), _vox(_person(0.7, 0.0))
    full = _vox(_person(0.0, 0.0), _person(0.7, 0.0))
    ms, mo = hull_mask(cam, subj), hull_mask(cam, other)
    assert not (ms & mo).any()
    blob = np.zeros_like(ms)
    blob[5:25, 5:40] = True                        # false foreground, no voxel behind it
    mask = ms | mo | blob
    mask[:, 0] = True                              # joins the blob ... to nothing of the subject
    (cut,) = subject_masks([cam], [mask], full, subj)
    assert not (cut & blob).any() and not (cut & mo).any()
    np.testing.assert_array_equal(cut, ms)
    # the other person overlapping the subject in the image is cleared where only it projects
    joined = ms | mo
    joined[ms.nonzero()[0].max() - 5, :] = True    # a strip joining them in the image
    (cut2,) = subject_masks([cam], [joined], full, subj)
    assert (cut2 & mo).sum() == 0 and (cut2 & ms).sum() == ms.sum()
    # a shadow joined to the subject's foot: one component, but beyond the reach of the
    # projected hull it is cut (within the reach it stays: the hull can be a bit thin)
    rows = ms.nonzero()[0]
    foot_row, cols = rows.max(), ms[rows.max()].nonzero()[0]
    shadow = np.zeros_like(ms)
    shadow[foot_row - 2:foot_row + 40, cols.min():cols.max() + 60] = True
    (cut3,) = subject_masks([cam], [ms | shadow], full, subj)
    reach = int(round(0.015 * 300))
    assert cut3[ms].all()
    assert not cut3[foot_row + reach + 4:].any()
    assert cut3[foot_row + 1:foot_row + reach - 1, cols.min()].all()
    (cut4,) = subject_masks([cam], [ms | shadow], full, subj, reach_frac=0.0)
    assert cut4[foot_row + 30, cols.min()]
    # an unusable camera stays None, an empty subject leaves the masks as they are
    assert subject_masks([cam], [None], full, subj) == [None]
    assert subject_masks([cam], [mask], full, _vox(np.zeros((0, 3), int)))[0] is mask


def test_boxed_subject_masks_equal_the_whole_image_reference():
    """subject_masks works in the box round the subject's projected hull; the masks are
    the whole-image reference's, also with the subject cut by the image's edge, another
    person, noise blobs joined to the subject and far from it, and without the cut."""
    import cv2

    from mocap.core.vision.subject import subject_masks, subject_masks_reference

    rng = np.random.default_rng(7)
    cams = [look_at("a", eye=(0.0, -5.0, 0.9), target=(0.0, 0.0, 0.9), size=(400, 300), fov_x_deg=60),
            look_at("b", eye=(-3.0, -3.0, 1.5), target=(0.9, 0.3, 0.9), size=(320, 240), fov_x_deg=35),
            look_at("c", eye=(4.0, 1.0, 2.5), target=(0.0, 0.0, 0.5), size=(300, 300), fov_x_deg=50)]
    subj, other = _vox(_person(0.0, 0.0)), _vox(_person(0.7, 0.3))
    full = _vox(_person(0.0, 0.0), _person(0.7, 0.3))
    for trial in range(4):
        masks = []
        for cam in cams:
            m = hull_mask(cam, full) if trial % 2 else hull_mask(cam, subj)
            noise = (rng.random(m.shape) < 0.002).astype(np.uint8)
            noise = cv2.dilate(noise, np.ones((9, 9), np.uint8)) > 0
            masks.append(m | noise)
        hull = full if trial % 2 else subj
        for kw in ({}, {"margin_px": 1}, {"reach_frac": 0.05}, {"reach_frac": 0.0}):
            got = subject_masks(cams, masks, hull, subj, **kw)
            ref = subject_masks_reference(cams, masks, hull, subj, **kw)
            for g, r in zip(got, ref):
                np.testing.assert_array_equal(g, r)
    # a camera that sees none of the subject: empty, as in the reference
    away = look_at("d", eye=(0.0, -5.0, 0.9), target=(0.0, -10.0, 0.9), size=(200, 200), fov_x_deg=40)
    m = np.ones((200, 200), bool)
    (g,), (r,) = subject_masks([away], [m], full, subj), subject_masks_reference([away], [m], full, subj)
    np.testing.assert_array_equal(g, r)


def test_big_component_touching_far_from_the_axis_is_not_a_fragment():
    # another person's shoulders, carved off her body, touching the subject's arm tip
    subject = np.concatenate([_person(0.0, 0.0), _box((0.15, -0.05, 1.3), (0.8, 0.05, 1.4))])  # arm out
    shoulders = _box((0.84, -0.15, 1.1), (1.2, 0.15, 1.5))   # 0.02 m^3, 4 cm from the arm tip
    hand = _box((0.84, -0.04, 1.32), (0.9, 0.04, 1.38))       # a small piece, as close
    sel = select_subject(_vox(subject, shoulders), centre_xy=(0.0, 0.0))
    assert sel.voxels.count == len(np.unique(subject, axis=0))
    sel2 = select_subject(_vox(subject, hand), centre_xy=(0.0, 0.0))
    assert sel2.voxels.count == len(np.unique(np.concatenate([subject, hand]), axis=0))


def test_two_people_joined_by_a_bridge_are_split():
    a, b = _person(0.0, 0.0), _person(1.1, 0.0)
    bridge = _box((0.15, -0.03, 1.2), (0.95, 0.03, 1.26))      # phantom voxels between them
    sel = select_subject(_vox(a, b, bridge), centre_xy=(0.0, 0.0))
    assert sel.touching and sel.n_people == 2 and "split" in sel.reason
    x = sel.voxels.centres[:, 0]
    assert np.all(x < 0.6)                       # the bridge split half way, none of her body
    assert np.isin(_keys(a), _keys(sel.voxels.indices)).all()   # all of the subject's
    # continuity: the previous frame's subject was the right-hand one
    sel = select_subject(_vox(a, b, bridge), _vox(_person(1.12, 0.0)), centre_xy=(0.0, 0.0))
    assert np.all(sel.voxels.centres[:, 0] > 0.5)


def test_one_person_with_arms_out_is_not_split():
    body = _person(0.0, 0.0)
    arms = _box((-0.85, -0.04, 1.35), (0.85, 0.04, 1.43))      # a 1.7 m span
    legs = np.concatenate([_box((-0.35, -0.08, 0.02), (-0.2, 0.08, 0.8)),
                           _box((0.2, -0.08, 0.02), (0.35, 0.08, 0.8))])   # legs apart
    sel = select_subject(_vox(body, arms, legs), centre_xy=(0.0, 0.0))
    assert not sel.touching and "split" not in sel.reason
    assert sel.voxels.count == len(np.unique(np.concatenate([body, arms, legs]), axis=0))


def _keys(ijk):
    ijk = np.asarray(ijk, np.int64)
    return (ijk[:, 0] * SHAPE[1] + ijk[:, 1]) * SHAPE[2] + ijk[:, 2]
