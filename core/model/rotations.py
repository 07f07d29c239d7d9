"""Rotation vectors <-> rotation matrices (radians), vectorised, and the model's error.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ['matrix_to_rotvec', 'rotvec_to_matrix']


# --------------------------------------------------------------------------------------
# Rotations
# --------------------------------------------------------------------------------------

def rotvec_to_matrix(rotvec) -> np.ndarray:
    """Rotation vectors (radians, axis * angle) -> rotation matrices.

    Parameters
    ----------
    rotvec : (..., 3) array

    Returns
    -------
    (..., 3, 3) array
    """
    r = np.array(rotvec, dtype=np.float64)          # a writable copy (scipy needs one)
    if r.shape[-1:] != (3,):
        raise ValueError(f"rotation vectors must have shape (..., 3), got {r.shape}")
    out = Rotation.from_rotvec(r.reshape(-1, 3)).as_matrix()
    return out.reshape(r.shape[:-1] + (3, 3))


def matrix_to_rotvec(matrix) -> np.ndarray:
    """Rotation matrices -> rotation vectors (radians, angle in [0, pi]).

    Parameters
    ----------
    matrix : (..., 3, 3) array

    Returns
    -------
    (..., 3) array
    """
    m = np.array(matrix, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {m.shape}")
    out = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_rotvec()
    return out.reshape(m.shape[:-2] + (3,))
