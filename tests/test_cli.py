import subprocess
import sys

import pytest

from mocap.cli import main


def test_bad_take_is_one_line_and_nonzero(tmp_path, capsys):
    rc = main(["info", str(tmp_path / "missing")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("mocap: error:")
    assert "missing" in err[0]


def test_bad_config_key_reported(tmp_path, capsys):
    rc = main(["info", str(tmp_path), "--set", "take.nope=1"])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown key(s) nope" in err


def test_convert_qca_to_toml(pose2sim_dir, tmp_path, capsys):
    from mocap.core.io.calibration import read_calibration

    qca = pose2sim_dir / "Pose2Sim" / "Demo_SinglePerson" / "calibration" / "Calib.qca.txt"
    out = tmp_path / "calibration.toml"
    assert main(["convert-calibration", str(qca), str(out)]) == 0
    a, b = read_calibration(qca), read_calibration(out)
    assert a.names == b.names == ["cam01", "cam02", "cam03", "cam04"]
    for ca, cb in zip(a, b):
        assert (ca.K == cb.K).all() and (ca.t == cb.t).all()


def test_console_script_runs_as_module():
    r = subprocess.run([sys.executable, "-m", "mocap", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "synth" in r.stdout and "demo" in r.stdout


def test_demo_on_a_small_synthetic_take(tmp_path, capsys):
    from mocap.core.model import synthetic as S

    take = S.make_take(tmp_path / "take", S.TakeSpec(n_cameras=2, size=(160, 120), frames=3))
    assert main(["demo", str(take), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "all outputs are in" in out
    assert (tmp_path / "out" / "cameras_frame000000.png").exists()
    assert (tmp_path / "out" / "summary.json").exists()
