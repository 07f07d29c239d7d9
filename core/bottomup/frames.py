"""One frame at a time through silhouettes, the visual hull, the subject's selection and
bottom-up (:func:`frame_stages`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..io.frames import prefetch_frames
from ..vision.prepare import PreparedTake

__all__ = ['FrameResult', 'frame_stages']


@dataclass
class FrameResult:
    """One frame through silhouettes, the visual hull and (optionally) bottom-up."""

    frame: int
    images: list            # BGR images at the processing scale, one per camera
    masks: list             # bool masks, one per camera
    voxels: object          # voxels.Voxels (world metres)
    missing: tuple          # cameras whose mask was degenerate this frame
    bottom_up: object = None  # bottomup.BottomUpResult, or None (not run / empty hull)
    subject: object = None  # subject.SubjectSelection: the subject's part of the hull
    reasons: tuple = ()     # why masks were degenerate (hull.reasons)
    seconds: dict = field(default_factory=dict)  # "silhouettes", "hull", "bottom_up"


def frame_stages(prep: PreparedTake, frames=None, *, bottom_up: bool = True, previous=None):
    """Yield a :class:`FrameResult` per frame (``frames``: default the take's selection),
    in order.  The hull is cut to the subject (:func:`core.vision.subject.select_subject`: the
    person that continues the previous frame's, a bystander or a second person dropped,
    contact flagged) and bottom-up runs on the subject's voxels; its results are chained
    frame to frame (warm start, consistent labels)."""
    from .registration import bottom_up as run_bottom_up
    from .registration import rejected_frame
    from ..vision.silhouettes import segment_frames
    from ..vision.subject import select_subject

    max_voxels = prep.config.visual_hull.max_voxels
    vol = prep.carver.volume
    centre = 0.5 * (np.asarray(vol.lo[:2]) + np.asarray(vol.hi[:2]))
    prev, prev_sel = previous, None
    for f, imgs in prefetch_frames(prep.take, prep.frames if frames is None else frames, prep.scale):
        t0 = time.perf_counter()
        res = segment_frames(prep.models, imgs)
        t1 = time.perf_counter()
        hull = prep.carver.carve_frame(res.masks, allow_empty=True)
        sel = None
        vox = hull.voxels
        if vox.count:
            sel = select_subject(vox, prev_sel, centre_xy=centre)
            prev_sel, vox = sel, sel.voxels
        t2 = time.perf_counter()
        bu = None
        if bottom_up and hull.rejected:      # over [visual_hull] max_voxels: a bad frame
            bu = rejected_frame(vox, hull.rejected, previous=prev)
            prev = bu
        elif bottom_up and vox.count:
            bu = run_bottom_up(vox, config=prep.config.bottom_up, previous=prev, max_voxels=max_voxels)
            prev = bu
        t3 = time.perf_counter()
        yield FrameResult(f, imgs, list(res.masks), vox, tuple(hull.missing), bu, sel, tuple(hull.reasons),
                          {"silhouettes": t1 - t0, "hull": t2 - t1, "bottom_up": t3 - t2})
