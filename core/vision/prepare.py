"""What every per-frame stage of a take needs, built once: the background models (from
the plates or estimated) and the visual hull's tables (:func:`prepare_take`).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import Config
from ..errors import MocapError
from ..io.frames import _fit, processing_rig

__all__ = ['PreparedTake', 'prepare_take', 'background_models']


def background_models(take, cfg: Config, *, extra_takes=(), scale: float = 1.0, max_frames: int = 40):
    """One background model per camera: from the plates when the take has them, else
    estimated from the take's own frames (and those of ``extra_takes`` of the same rig,
    registered to it and gain-compensated) by a per-pixel mode (core.vision.background).
    Returns (models, one-line description)."""
    from dataclasses import replace

    from .background_model import BackgroundModel
    from .silhouettes import floor_shadow_region
    from .visual_hull import CaptureVolume

    sil_cfg = cfg.silhouettes
    rig = processing_rig(take, scale)
    hull_cfg = cfg.visual_hull
    vol = CaptureVolume.from_config(rig, hull_cfg)
    # shadows of the subject fall on the floor around the capture area, nowhere else
    centre = 0.5 * (vol.lo[:2] + vol.hi[:2])
    radius = 0.5 * float(np.hypot(*(vol.hi[:2] - vol.lo[:2]))) + 0.5

    def with_region(models):
        return [replace(m, shadow_region=floor_shadow_region(cam, centre, radius, floor_z=hull_cfg.floor_z_m))
                for m, cam in zip(models, rig)]

    if take.plates:
        missing = [c for c in take.camera_names if c not in take.plates]
        if missing:
            raise MocapError(f"{take.path}: background plates exist but not for camera(s) "
                             f"{', '.join(missing)}; add background/<camera>.png for each camera or remove them all")
        models = [BackgroundModel.from_plates(_fit(take.plate(c.name), c, scale), camera=c.name, config=sil_cfg)
                  for c in take.rig]
        how = "from the background plates"
        if sil_cfg.plate_residual_frames > 0:
            from .background import read_take_frames
            from .plate_residuals import calibrate_to_frames

            # frames that do not decode are marked failed later, with their reason
            frames = read_take_frames(take, scale, sil_cfg.plate_residual_frames, fit=_fit, skip_unreadable=True)
            models, measured = calibrate_to_frames(models, frames)
            raised = [m for m in models if m.config.misregistration_px > sil_cfg.misregistration_px]
            if raised:
                how += (f" (misregistration {min(m.config.misregistration_px for m in raised):.2f}-"
                        f"{max(m.config.misregistration_px for m in raised):.2f} px measured on "
                        f"{len(raised)} camera(s): a lossy video)")
        return with_region(models), how
    from .background import estimate_background, read_take_frames

    takes = [take, *extra_takes]
    for other in extra_takes:
        if other.camera_names != take.camera_names:
            raise MocapError(f"{other.path}: its cameras ({', '.join(other.camera_names)}) differ from "
                             f"{take.path}'s ({', '.join(take.camera_names)}); a shared background needs the same rig")
    per_take = max(3, max_frames // len(takes))
    frames = [read_take_frames(t, scale, per_take, fit=_fit) for t in takes]
    est = estimate_background(frames, rig, volume=vol, config=sil_cfg)
    src = " and ".join(str(Path(t.path).name) for t in takes)
    return with_region(list(est.models)), f"{est.describe()} ({src})"


@dataclass
class PreparedTake:
    """What every per-frame stage of one take needs, built once (the expensive parts are
    the hull's look-up tables and the background models)."""

    take: object            # core.io.take.Take
    config: Config
    rig: object             # the rig at the processing scale (``[take] image_scale``)
    models: list            # one silhouettes.BackgroundModel per camera
    background: str         # how the background models were made (one line)
    carver: object          # visual_hull.HullCarver
    frames: list            # the frame numbers ``[take] start/stop`` select

    @property
    def scale(self) -> float:
        return self.config.take.image_scale


def _check_hull_budget(take, rig, cfg: Config) -> None:
    """Too few cameras, or a grid too big for ``[visual_hull] max_table_mb``: refused before
    any footage is read, the message naming the take."""
    from .visual_hull import check_hull_budget

    try:
        check_hull_budget(rig, cfg.visual_hull)
    except MocapError as exc:
        raise type(exc)(f"{take.path}: {exc}") from None


def prepare_take(take_path, config: Config, *, background_from=(), take=None) -> PreparedTake:
    """Open a take (or use ``take``), build its background models and hull tables.

    ``config`` is the whole configuration (:func:`mocap.core.run.config.load_config`): the
    prepared take carries it to every later stage."""
    from ..io.take import open_take
    from .visual_hull import HullCarver

    cfg = config
    take = take if take is not None else open_take(take_path, truncate=cfg.take.truncate)
    stop = take.frame_count if cfg.take.stop < 0 else min(cfg.take.stop, take.frame_count)
    if cfg.take.start >= stop:
        raise MocapError(f"{take.path}: [take] start={cfg.take.start} leaves no frames (the take has {take.frame_count})")
    _check_hull_budget(take, processing_rig(take, cfg.take.image_scale), cfg)
    extra = [open_take(p, truncate=cfg.take.truncate) for p in background_from]
    try:
        models, how = background_models(take, cfg, extra_takes=extra, scale=cfg.take.image_scale)
    finally:
        for t in extra:
            t.close()
    rig = processing_rig(take, cfg.take.image_scale)
    carver = HullCarver.from_config(rig, cfg.visual_hull)
    return PreparedTake(take, cfg, rig, models, how, carver, list(range(cfg.take.start, stop)))
