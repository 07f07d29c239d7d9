"""The background pixels that the girth refinement corrected behind the subject
(:func:`mocap.core.tracking.refinement.reseen_background`), kept with the model so that a
later tracking run, or a resumed one, segments the take as the first run did.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

__all__ = ["BACKGROUND_FILE", "save_background_changes", "load_background_changes", "with_corrections"]


#: the background pixels the refinement corrected behind the subject: kept with the model
#: (``mocap acquire``'s folder, the checkpoint of ``mocap run``) so that tracking later, or a
#: resumed run, segments the take as ``mocap run`` does
BACKGROUND_FILE = "background_corrections.npz"


def _fingerprint(m) -> str:
    import hashlib

    h = hashlib.sha1(np.ascontiguousarray(m.mean).tobytes())
    h.update(np.ascontiguousarray(m.sigma).tobytes())
    return h.hexdigest()


def save_background_changes(path: Path, before, after) -> None:
    """The pixels where ``after``'s background models differ from ``before``'s (exact
    float32 values), with a fingerprint of each of ``before``'s models."""
    arrays = {}
    for c, (a, b) in enumerate(zip(before, after)):
        if a is b:
            continue
        diff = np.any(np.atleast_3d(a.mean != b.mean) | np.atleast_3d(a.sigma != b.sigma), axis=2)
        ys, xs = np.nonzero(diff)
        arrays.update({f"ys{c}": ys, f"xs{c}": xs, f"mean{c}": b.mean[ys, xs], f"sigma{c}": b.sigma[ys, xs],
                       f"base{c}": np.array(_fingerprint(a))})
    np.savez_compressed(path, **arrays)


def load_background_changes(path: Path, models):
    """``models`` with the corrections of ``path`` applied, or None when they were made on
    other background models (another take, other settings, plates added since)."""
    out = list(models)
    with np.load(path) as z:
        for c, m in enumerate(models):
            if f"ys{c}" not in z:
                continue
            if str(z[f"base{c}"]) != _fingerprint(m):
                return None
            ys, xs = z[f"ys{c}"], z[f"xs{c}"]
            mean, sigma = m.mean.copy(), m.sigma.copy()
            mean[ys, xs], sigma[ys, xs] = z[f"mean{c}"], z[f"sigma{c}"]
            out[c] = replace(m, mean=mean, sigma=sigma)
        if any(k[2:].isdigit() and int(k[2:]) >= len(models) for k in z.files if k.startswith("ys")):
            return None
    return out


def with_corrections(prep, *folders):
    """``prep`` with the first matching background corrections found in ``folders``."""
    for d in folders:
        f = Path(d) / BACKGROUND_FILE
        if f.is_file():
            try:
                models = load_background_changes(f, prep.models)
            except (OSError, ValueError, KeyError):
                models = None
            if models is not None:
                return replace(prep, models=models)
    return prep
