import numpy as np
import pytest

from mocap.core.errors import MocapError
from mocap.core.io.joints import JOINTS, read_joints_csv, read_trc, write_joints_csv, write_trc


def test_joints_csv_round_trip_with_missing(tmp_path):
    rng = np.random.default_rng(0)
    J = rng.uniform(-2, 2, (7, 15, 3))
    J[3, 5] = np.nan
    frames = np.arange(10, 17)
    p = write_joints_csv(tmp_path / "j.csv", frames, J)
    lines = p.read_text().splitlines()
    assert lines[0] == "frame,joint,x,y,z" and len(lines) == 1 + 7 * 15
    assert lines[1].startswith("10,pelvis,")
    assert f"13,{JOINTS[5]},,," in lines
    f2, J2 = read_joints_csv(p)
    assert np.array_equal(f2, frames)
    assert np.allclose(J2, J, atol=5e-7, equal_nan=True)


def test_scorer_reads_our_csv(tmp_path):
    """The project's one scorer gives 0 mm for our own file written as ground truth."""
    import importlib.util
    from pathlib import Path

    scorer = Path(__file__).resolve().parents[4] / "shared" / "tools" / "score_joints.py"
    if not scorer.exists():
        pytest.skip("shared/tools/score_joints.py not beside the repository")
    spec = importlib.util.spec_from_file_location("score_joints", scorer)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(1)
    J = rng.uniform(-1, 1, (5, 15, 3))
    (tmp_path / "ground_truth").mkdir()
    write_joints_csv(tmp_path / "ground_truth" / "joints.csv", range(5), J)
    write_joints_csv(tmp_path / "pred.csv", range(5), J + [0.01, 0, 0])
    res = mod.score(str(tmp_path / "pred.csv"), str(tmp_path))
    assert res["mpjpe_mm"] == pytest.approx(10.0, abs=1e-3)


def test_trc_round_trip_and_axes(tmp_path):
    rng = np.random.default_rng(2)
    J = rng.uniform(-1, 1, (4, 15, 3))
    p = write_trc(tmp_path / "j.trc", np.arange(4), J, fps=60)
    names, frames, J2, fps = read_trc(p)
    assert names == list(JOINTS) and fps == 60 and np.array_equal(frames, np.arange(4))
    assert np.allclose(J2, J, atol=5e-7)
    row = p.read_text().splitlines()[6].split("\t")
    # OpenSim Y-up: trc (X, Y, Z) = world (Y, Z, X) for the first marker
    assert np.allclose([float(v) for v in row[2:5]], J[0, 0, [1, 2, 0]], atol=5e-7)
    with pytest.raises(MocapError, match="frame rate"):
        write_trc(tmp_path / "k.trc", np.arange(4), J, fps=0)
    with pytest.raises(MocapError, match="joint array"):
        write_joints_csv(tmp_path / "k.csv", np.arange(3), J)
