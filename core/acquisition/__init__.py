"""Model acquisition (paper Section 3, second part; Figures 7, 9, 10): from the bottom-up
results of key frames, a subject-specific body model with no prior measurement.

In the order of the paper's steps: :mod:`.key_frames` (which frames), :mod:`.skeleton_fit`
(stature, bone lengths, joint places; Figure 9), :mod:`.pose_fit` (the pose that fits a
skeleton), :mod:`.frame_voxels`, :mod:`.shape_fit` and :mod:`.voxel_fit` (super-quadric
shapes and the voxel-model loop; Figure 10), :mod:`.bone_profile`; :mod:`.stage` runs
them on a prepared take; :mod:`.result` is what comes out; :mod:`.lm` the solver.
"""
from .config import AcquisitionConfig, AcquisitionError
from .result import Acquisition
from .pose_fit import fit_pose_to_joints
from .key_frames import select_key_frames
from .stage import (acquire, acquire_prepared, progress_total, fallback_acquisition,
                      stature_from_hull_heights)
from .frame_voxels import radial_residuals, silhouette_edges
from .skeleton_fit import stature_from_limbs, fit_skeleton_model
from .voxel_fit import fit_voxel_model

__all__ = ['AcquisitionConfig', 'AcquisitionError', 'Acquisition', 'fit_pose_to_joints', 'select_key_frames', 'acquire', 'acquire_prepared', 'radial_residuals', 'stature_from_limbs', 'fit_skeleton_model', 'fit_voxel_model', 'progress_total', 'fallback_acquisition', 'stature_from_hull_heights', 'silhouette_edges']
