"""Real footage (the Pose2Sim demo) through background, silhouettes, hull and subject.

Fast on purpose: a dozen frames per take at 0.5 scale.  Skipped when the demo data cannot
be fetched (no network and no cache).
"""
from pathlib import Path

import numpy as np
import pytest

from mocap.core.vision.background import estimate_background, read_take_frames
from mocap.core.io.frames import _fit, processing_rig, read_frame
from mocap.core.vision.silhouette_config import SilhouetteConfig
from mocap.core.vision.silhouettes import segment_frames
from mocap.core.vision.subject import hull_mask, hull_silhouette_iou, select_subject
from mocap.core.io.take import open_take
from mocap.core.vision.visual_hull import CaptureVolume, HullCarver, HullConfig

SCALE = 0.5
N_BACKGROUND = 12   # frames the background is estimated from
ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def demo():
    try:
        from sample_scenes.pose2sim_demo import FetchError, fetch
    except ImportError:
        pytest.skip("sample_scenes.pose2sim_demo unavailable")
    try:
        base = Path(fetch(ROOT / "build" / "cache" / "pose2sim")) / "Pose2Sim"
    except (FetchError, OSError) as exc:
        pytest.skip(f"Pose2Sim demo data unavailable: {exc}")
    return base


def _run(path, frames):
    sil_cfg, hull_cfg = SilhouetteConfig(), HullConfig()   # the defaults (= mocap.toml's)
    take = open_take(path)
    try:
        rig = processing_rig(take, SCALE)
        vol = CaptureVolume.from_config(rig, hull_cfg)
        bg = read_take_frames(take, SCALE, N_BACKGROUND, fit=_fit)
        est = estimate_background([bg], rig, volume=vol, config=sil_cfg)
        carver = HullCarver.from_config(rig, hull_cfg)
        centre = 0.5 * (vol.lo[:2] + vol.hi[:2])
        out = []
        prev = None
        for f in frames:
            imgs = read_frame(take, f, SCALE)
            masks = segment_frames(est.models, imgs).masks
            hull = carver.carve_frame(masks, allow_empty=True).voxels
            sel = select_subject(hull, prev, centre_xy=centre)
            prev = sel if sel.voxels.count else prev
            out.append((f, masks, hull, sel))
        return rig, vol, est, out
    finally:
        take.close()


@pytest.fixture(scope="module")
def single(demo):
    return _run(demo / "Demo_SinglePerson", [30, 33, 36])


@pytest.fixture(scope="module")
def trial2(demo):
    return _run(demo / "Demo_Batch" / "Trial_2", [TRIAL2_APART - 3, TRIAL2_APART])


#: a Trial_2 frame where the second person stands apart from the subject (about 0.8 m
#: between them); the frame 3 before it starts the subject's continuity
TRIAL2_APART = 45


def _height(vox):
    z = vox.centres[:, 2]
    return float(z.max() - z.min() + vox.voxel_size)


def _check_frame(rig, vol, masks, hull, sel, one_person=True):
    # the hull lies inside the capture volume
    assert hull.count > 0
    P = hull.centres
    # (the grid may overshoot the volume's far side by less than a voxel)
    assert np.all(P >= vol.lo - 1e-9) and np.all(P <= vol.hi + hull.voxel_size)
    # one person-sized blob is the subject, of a person's height
    s = sel.voxels
    assert s.count * s.voxel_size ** 3 > 0.015, s.count   # > 15 litres of hull
    assert 1.4 <= _height(s) <= 2.1, _height(s)
    lo, hi = s.bounds()
    assert np.all(hi[:2] - lo[:2] < 1.9)                   # an arm span, not the room
    for cam, m in zip(rig, masks):
        # the subject's hull projects inside every mask (a calibration that does not fit
        # the footage would put it beside the silhouettes) ...
        hm = hull_mask(cam, s)
        assert np.count_nonzero(hm & m) / max(np.count_nonzero(hm), 1) > 0.6
        # ... and, with one person, explains a fair part of each mask
        if one_person:
            assert hull_silhouette_iou(cam, s, m) > 0.3


def test_single_person_hull_is_one_person(single):
    rig, vol, est, frames = single
    assert all(0 <= v < 0.2 for v in est.inpainted.values())
    for f, masks, hull, sel in frames:
        _check_frame(rig, vol, masks, hull, sel)


def test_trial2_runs_and_keeps_a_subject(trial2):
    rig, vol, est, frames = trial2
    f, masks, hull, sel = frames[-1]
    _check_frame(rig, vol, masks, hull, sel, one_person=False)
    # much of the hull (the second person, clutter) is not given to the subject
    assert sel.dropped_voxels * hull.voxel_size ** 3 > 0.02, sel.dropped_voxels


#: the second person's head in cam02 at frame TRIAL2_APART, marked by hand on the
#: half-scale image: x0, x1, y0, y1 pixels
SECOND_HEAD_CAM02 = (40, 120, 320, 420)


def test_trial2_subject_excludes_the_second_person(trial2):
    """The subject's hull does not reach the second person's head in cam02.  (With the
    masks' halo, before the windowed tests' boundary refinement, 4-camera phantom volume
    0.5-0.9 m from her own voxels, 0.9-1.3 m high and behind her head as cam02 sees it,
    was consistent with all four masks and projected onto her head: cover 0.62.)"""
    rig, vol, est, frames = trial2
    f, masks, hull, sel = frames[-1]
    x0, x1, y0, y1 = SECOND_HEAD_CAM02
    cover = hull_mask(rig["cam02"], sel.voxels)[y0:y1, x0:x1].mean()
    assert cover < 0.1, cover
