"""The stages chained on a real synthetic take: silhouettes -> visual hull."""
import cv2
import numpy as np
import pytest

from mocap.core.model import synthetic as S
from mocap.core.model.body_model import BodyModel, Pose
from mocap.core.run.config import load_config
from mocap.core.vision.prepare import background_models
from mocap.core.run.demo import ground_truth_voxels, label_iou
from mocap.core.io.frames import read_frame
from mocap.core.vision.silhouettes import segment_frames
from mocap.core.io.take import open_take
from mocap.core.vision.visual_hull import HullCarver


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    path = tmp_path_factory.mktemp("pipe") / "take"
    S.make_take(path, S.TakeSpec(frames=2, seed=5))
    return open_take(path)


def test_silhouettes_and_hull_against_ground_truth(take):
    import json

    cfg = load_config()
    models, how = background_models(take, cfg)
    assert "plates" in how
    carver = HullCarver.from_config(take.rig, cfg.visual_hull)
    gt = take.ground_truth_dir
    model = BodyModel.load_json(gt / "model.json")
    poses = [Pose.from_dict(d) for d in json.loads((gt / "poses.json").read_text())["poses"]]
    for f in range(take.frame_count):
        res = segment_frames(models, read_frame(take, f))
        ious = []
        for cam, m in zip(take.rig, res.masks):
            lab = cv2.imread(str(gt / "labels" / cam.name / f"{f:06d}.png"), cv2.IMREAD_UNCHANGED)
            ious.append(label_iou(m, lab))
        # the bar, in every camera (the dark shirt before a lighter poster of its
        # hue was read as a shadow until shadows were limited to the floor region)
        assert min(ious) >= 0.98, ious
        vox = carver.carve(res.masks)
        true = ground_truth_voxels(model, poses[f], carver.origin, carver.voxel_size, carver.grid_shape)
        hull = {tuple(v) for v in vox.indices.tolist()}
        missed = sum(tuple(v) not in hull for v in true.tolist())
        # the hull keeps nearly all of the true body with no forgiven view (k_missing 0 of 8
        # cameras; 1 forgiven view keeps all of it but makes the hull 1.45x the body)
        assert missed <= 0.01 * len(true), (missed, len(true))
        assert 1.0 < vox.count / len(true) < 1.4
