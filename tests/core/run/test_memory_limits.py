"""No input eats the machine: every stage knows its memory before it allocates.

A rig with too few cameras to carve, a capture volume too big for the voxel size, and a
frame whose hull is a phantom volume are refused up front (or that frame is rejected)
with a message naming the cause and the setting; a take with nobody in it ends with
"no subject found in any frame".  Small synthetic takes, made on the fly.
"""
from __future__ import annotations

import shutil
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from mocap.cli import main
from mocap.core.acquisition.config import AcquisitionError
from mocap.core.acquisition.stage import acquire_prepared
from mocap.core.bottomup.registration import bottom_up
from mocap.core.io.calibration import read_calibration, write_toml
from mocap.core.run.config import load_config
from mocap.core.bottomup.eigenspace import EigenmapError, voxel_graph
from mocap.core.errors import ConfigError
from mocap.core.bottomup.frames import frame_stages
from mocap.core.vision.prepare import prepare_take
from mocap.core.model.synthetic import TakeSpec, make_take, ring_rig
from mocap.core.vision.visual_hull import (CaptureVolume, HullCarver, HullConfig, HullError,
                                           check_hull_budget, min_cameras, table_nbytes)
from mocap.core.vision.voxels import Voxels

OVERRIDES = ["visual_hull.voxel_size_m=0.04"]
N = 5


@pytest.fixture(scope="module")
def small_take(tmp_path_factory):
    return make_take(tmp_path_factory.mktemp("mem") / "take", TakeSpec(n_cameras=4, size=(160, 120), frames=N, seed=3))


@pytest.fixture()
def take_copy(tmp_path, small_take):
    return Path(shutil.copytree(small_take, tmp_path / "take"))


def _cli(args, capsys) -> tuple[int, str]:
    rc = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err


# --------------------------------------------------------------------- cameras
def test_one_camera_is_refused_up_front(take_copy, tmp_path, capsys):
    """calibration.toml lists one camera (its footage present): `mocap run` stops at once
    with one line naming the cause, exit status 2, nothing written."""
    rig = read_calibration(take_copy / "calibration.toml")
    write_toml(rig.replace_cameras(list(rig)[:1]), take_copy / "calibration.toml")
    out = tmp_path / "out"
    t0 = time.perf_counter()
    rc, err = _cli(["run", str(take_copy), "--out", str(out), "--quiet", "--no-blender"] +
                   [a for o in OVERRIDES for a in ("--set", o)], capsys)
    assert time.perf_counter() - t0 < 10
    assert rc == 2 and len(err) == 1, err
    assert err[0] == (f"mocap: error: {take_copy}: the rig has 1 camera (cam01); a visual hull needs at least 2: "
                      "two silhouettes to bound each voxel plus k_missing = 0 that may disagree (one camera "
                      "keeps its whole viewing cone); give a calibration (calibration.toml) with more cameras "
                      "and their footage")
    assert not (out / "joints.csv").exists() and not (out / "model.json").exists()


def test_camera_minimum_follows_k_missing():
    assert min_cameras(0) == 2 and min_cameras(1) == 3
    four = ring_rig(4, size=(160, 120))
    two = four.replace_cameras(list(four)[:2])
    vol = CaptureVolume.around((0.0, 0.0), (2.0, 2.0, 2.0))
    HullCarver(two, vol, 0.05)                                   # two cameras carve
    with pytest.raises(HullError, match=r"the rig has 2 cameras \(cam01, cam02\); a visual hull needs at least 3"
                                        r".*or lower \[visual_hull\] k_missing \(now 1\)"):
        HullCarver(two, vol, 0.05, k_missing=1)
    with pytest.raises(HullError, match="needs at least 3"):
        check_hull_budget(two, HullConfig(voxel_size_m=0.05, k_missing=1))
    with pytest.raises(HullError, match="the rig has 1 camera"):
        HullCarver.from_config(four.replace_cameras(list(four)[:1]), HullConfig(voxel_size_m=0.05))


# -------------------------------------------------------------- look-up tables
def test_capture_volume_too_big_for_the_voxel_size_is_refused(take_copy, tmp_path, capsys):
    """2 mm voxels over the rig's automatic volume: the tables would need tens of GiB; the
    run is refused before any footage is read, naming max_table_mb and voxel_size_m."""
    rc, err = _cli(["run", str(take_copy), "--out", str(tmp_path / "out"), "--quiet", "--no-blender",
                    "--set", "visual_hull.voxel_size_m=0.002"], capsys)
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"mocap: error: {take_copy}: the capture volume (")
    assert "m) at 0.2 cm voxels is a " in err[0]
    assert "over [visual_hull] max_table_mb = 1536 MiB; use a larger voxel size ([visual_hull] voxel_size_m)" in err[0]
    assert "GiB" in err[0]


def test_table_budget_is_checked_before_allocating():
    rig = ring_rig(8, size=(160, 120))
    vol = CaptureVolume.around((0.0, 0.0), (2.4, 2.4, 2.2))
    # the estimate: 4 C bytes per padded voxel + the coarse boxes + 32 bytes of scratch
    assert table_nbytes(8, (120, 120, 110), 0.02) == int(4 * 8 * 1_612_800 * (1 + 4 / 7) + 32 * 1_612_800)
    c = HullCarver(rig, vol, 0.04)
    assert c.nbytes <= table_nbytes(8, c.grid_shape, 0.04)
    tracemalloc.start()
    try:
        with pytest.raises(HullError, match=r"over \[visual_hull\] max_table_mb = 100 MiB"):
            HullCarver(rig, vol, 0.01, max_table_mb=100)       # ~1 GiB of tables
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 * 2 ** 20                                 # refused before allocating
    cfg = HullConfig(voxel_size_m=0.02, volume_m=(-1.2, -1.2, 0.0, 1.2, 1.2, 2.2), max_table_mb=100)
    with pytest.raises(HullError, match=r"\(2.4 x 2.4 x 2.2 m\) at 2 cm voxels is a 120x120x110 grid"):
        check_hull_budget(rig, cfg)
    assert check_hull_budget(rig, HullConfig(voxel_size_m=0.02, volume_m=cfg.volume_m)).size.tolist() == \
        pytest.approx([2.4, 2.4, 2.2])
    with pytest.raises(ConfigError, match="max_table_mb"):
        HullConfig(max_table_mb=0)
    with pytest.raises(ConfigError, match="max_voxels"):
        HullConfig(max_voxels=0)


# ------------------------------------------------------------- oversized hulls
def test_oversized_hull_frame_is_rejected_with_its_reason(small_take):
    """[visual_hull] max_voxels below the subject's hull: every frame is rejected by
    bottom-up with the reason (not a crash), and acquisition says why."""
    cfg = load_config(overrides=OVERRIDES)
    prep = prepare_take(small_take, cfg)
    try:
        normal = [fr.voxels.count for fr in frame_stages(prep, bottom_up=False)]
        assert min(normal) > 100
        limit = min(normal) // 2
        small = load_config(overrides=OVERRIDES + [f"visual_hull.max_voxels={limit}"])
        prep2 = prepare_take(small_take, small)
        frames = list(frame_stages(prep2))
        for fr, n in zip(frames, normal):
            bu = fr.bottom_up
            assert fr.voxels.count == 0 and bu is not None and not bu.ok
            assert bu.reason.startswith(f"visual hull over [visual_hull] max_voxels: {n} voxels of 4 cm "
                                        f"(limit {limit}, about ")
            assert bu.reason.endswith("or raise [visual_hull] max_voxels")
        # the carver itself: empty with the reason, or an error without allow_empty
        masks = frames[0].masks
        hf = prep2.carver.carve_frame(masks, allow_empty=True)
        assert hf.voxels.count == 0 and hf.rejected == frames[0].bottom_up.reason
        with pytest.raises(HullError, match=r"visual hull over \[visual_hull\] max_voxels"):
            prep2.carver.carve_frame(masks)
        assert prep.carver.carve_frame(masks).rejected == ""
        n_acq = len(small.acquisition.frames_to_examine(range(N)))
        with pytest.raises(AcquisitionError, match=rf"found 0 of {n_acq} frames.\nFrames were rejected because:\n"
                                                    rf" +{n_acq} x visual hull over \[visual_hull\] max_voxels\n"):
            acquire_prepared(prep2)
        prep2.take.close()
    finally:
        prep.take.close()


def test_voxel_graph_refuses_before_allocating():
    ijk = np.indices((40, 40, 40)).reshape(3, -1).T.astype(np.int32)       # 64,000 voxels
    vox = Voxels(np.zeros(3), 0.02, ijk, (40, 40, 40))
    with pytest.raises(EigenmapError, match=r"^visual hull over \[visual_hull\] max_voxels: 64000 voxels "
                                            r"\(limit 1000\) would make a voxel graph of up to 0.8 million pairs"):
        voxel_graph(vox, max_voxels=1000)
    res = bottom_up(vox, max_voxels=1000)
    assert not res.ok and res.reason.startswith("visual hull over [visual_hull] max_voxels: 64000 voxels")


# ------------------------------------------------------------------ empty take
def test_take_with_nobody_in_it(take_copy, tmp_path, capsys):
    """Every frame is the background plate: the run ends with one line saying no subject
    was found (not the advice to start with a range-of-motion pose)."""
    for cam_dir in (take_copy / "images").iterdir():
        plate = take_copy / "background" / f"{cam_dir.name}.png"
        for f in cam_dir.glob("*.png"):
            shutil.copy(plate, f)
    rc, err = _cli(["run", str(take_copy), "--out", str(tmp_path / "out"), "--quiet", "--no-blender"] +
                   [a for o in OVERRIDES for a in ("--set", o)], capsys)
    assert rc == 2 and len(err) == 1, err
    n_acq = len(load_config().acquisition.frames_to_examine(range(N)))
    assert err[0] == (f"mocap: error: {take_copy}: no subject found in any frame: the visual hull is empty in all "
                      f"{n_acq} frames examined (the silhouettes match the background); check that the subject is in "
                      "view of the cameras, that background/ holds plates of the empty scene and that the "
                      "calibration matches the videos")
