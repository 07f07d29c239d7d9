"""A take folder in, a result folder out, for one stage alone: acquisition
(``acquire_take``) or tracking (``track_take``) with the default configuration.
"""
from __future__ import annotations

from ..acquisition.stage import acquire_prepared
from ..acquisition.result import Acquisition, commit_dir, write_acquisition
from ..model.body_model import Pose
from ..tracking.tracker import TrackResult

__all__ = ['acquire_take', 'track_take']


def acquire_take(take_path, out_dir, config=None, *, progress: bool = True) -> Acquisition:
    """Acquire the body model of a take and write it: the paper's acquisition alone (the
    benchmark's entry; ``mocap acquire`` goes through :func:`mocap.core.run.run.acquire_to`,
    which also refines the girths of a fallback average body).

    :func:`acquire_prepared` on the take, then, all at once at the end (written into a
    temporary folder beside ``out_dir``, then moved in, replacing same-named entries):

    * ``out_dir/model.json`` (:meth:`BodyModel.save_json`),
    * ``out_dir/poses.json``: the key-frame poses (:mod:`mocap.core.model.poses`),
    * ``out_dir/summary.txt``: :meth:`Acquisition.summary`,
    * ``out_dir/report/``: ``acquisition_model_over_voxels.png`` (Figure 10-like: voxels,
      initial and final model, skeleton vs model joints for some key frames) and
      ``acquisition_model_NNNNNN.png`` (the model drawn over every camera's image).

    Parameters
    ----------
    take_path : path
    out_dir : path
    config : Config, optional
        The whole configuration (:func:`mocap.core.run.config.load_config`); default: the
        packaged ``mocap.toml``.
    progress : bool
        Show progress bars (tqdm) on stderr.

    Raises
    ------
    AcquisitionError
        Too few registered frames (the message counts the bottom-up rejection reasons);
        nothing is written then.
    """
    import shutil
    import tempfile
    from pathlib import Path

    from .config import load_config
    from ..vision.prepare import prepare_take

    cfg = config if config is not None else load_config()
    prep = prepare_take(take_path, cfg)
    try:
        acq = acquire_prepared(prep, cfg.acquisition, bars=progress)
        out = Path(out_dir)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
        try:
            write_acquisition(acq, tmp)
            commit_dir(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    finally:
        if hasattr(prep.take, "close"):
            prep.take.close()
    return acq



def track_take(take_path, model_path_or_model, out_dir, config=None, *, progress: bool = True,
               initial_pose: Pose | None = None) -> TrackResult:
    """Track a take folder and write ``DIR/joints.csv``, ``DIR/poses.json`` (with
    confidence and status), ``DIR/joints.trc`` and ``DIR/report/`` (atomically: the
    same writer as ``mocap run``, :func:`mocap.core.run.run.track_to`).

    ``config`` is a whole :class:`~mocap.core.config.Config` (default: mocap.toml); its
    ``[tracking]`` section configures the tracker.
    """
    from .run import track_to

    res, _ = track_to(take_path, model_path_or_model, out_dir, config, progress=progress,
                      initial_pose=initial_pose)
    return res
