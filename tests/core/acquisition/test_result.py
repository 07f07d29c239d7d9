"""Writing an acquisition's folder (acquisition.result)."""
from __future__ import annotations

from mocap.core.acquisition.result import commit_dir


def test_commit_dir_replaces_only_what_it_writes(tmp_path):
    out = tmp_path / "out"
    (out / "report").mkdir(parents=True)
    (out / "report" / "old.png").write_text("old")
    (out / "keep.txt").write_text("mine")
    tmp = tmp_path / ".out.tmp"
    (tmp / "report").mkdir(parents=True)
    (tmp / "model.json").write_text("{}")
    (tmp / "report" / "new.png").write_text("new")
    commit_dir(tmp, out)
    assert not tmp.exists()
    assert (out / "keep.txt").read_text() == "mine" and (out / "model.json").exists()
    assert sorted(p.name for p in (out / "report").iterdir()) == ["new.png"]
