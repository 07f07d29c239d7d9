"""Where a run's outputs are made and how they replace the old ones: a hidden staging
folder inside ``OUT`` whose contents move into ``OUT`` only when the run succeeds
(:func:`publish`), and the progress callbacks every long stage reports to.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from ..errors import MocapError

__all__ = ["Staged", "publish", "tqdm_progress", "stage_progress"]


def tqdm_progress(desc: str = "mocap run"):
    """A ``progress(fraction, message)`` callback drawing one tqdm bar (0..100 %)."""
    from tqdm import tqdm

    bar = tqdm(total=1000, desc=desc, unit="‰", bar_format="{l_bar}{bar}| {elapsed} {postfix}")

    def progress(fraction: float, message: str = "") -> None:
        n = int(1000 * min(max(fraction, 0.0), 1.0))
        bar.update(max(0, n - bar.n))
        bar.set_postfix_str(message[:60], refresh=True)
        if n >= 1000:
            bar.close()
    return progress


def stage_progress(progress, lo: float, hi: float):
    """Map a stage's own 0..1 progress into [lo, hi] of the whole run."""
    if progress is None:
        return None
    return lambda f, msg="": progress(lo + (hi - lo) * float(f), msg)


def publish(staging: Path, out: Path) -> dict:
    """Move every staged file/folder into ``out`` (replacing older ones) and return them."""
    out.mkdir(parents=True, exist_ok=True)
    moved = {}
    for p in sorted(staging.iterdir()):
        dst = out / p.name
        if dst.is_dir() and not dst.is_symlink():
            old = out / f".{p.name}.old{os.getpid()}"
            os.replace(dst, old)
            os.replace(p, dst)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(p, dst)
        moved[p.name] = dst
    return moved


class Staged:
    """A hidden staging folder inside ``out`` whose contents replace the outputs of the
    same names in ``out`` only on success (:func:`publish`); removed in every case."""

    def __init__(self, out):
        self.out = Path(out)
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MocapError(f"cannot create the output folder {self.out}: {exc.strerror or exc}") from None
        self.dir = self.out / f".staging-{os.getpid()}"

    def __enter__(self) -> Path:
        shutil.rmtree(self.dir, ignore_errors=True)
        self.dir.mkdir()
        return self.dir

    def __exit__(self, *exc):
        shutil.rmtree(self.dir, ignore_errors=True)
        return False
