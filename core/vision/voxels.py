"""Occupied voxels of a regular grid: the visual hull's output, the eigenmap's input.

A :class:`Voxels` holds the integer indices of the occupied cells of an axis-aligned grid
of cubes (the "volume data (voxel) representation" of the paper's Section 3).  Cell
``(i, j, k)`` has its centre at ``origin + (i, j, k) * voxel_size`` (world metres), so
``origin`` is the centre of cell ``(0, 0, 0)``, not a corner.

Besides the geometry this module writes point clouds as PLY files (ASCII or binary,
optionally coloured) that Blender's PLY importer and MeshLab read, and keeps the largest
26-connected component of a frame (later stages work on one body).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Voxels"]

# 26-connectivity: every cell of the 3x3x3 block around a voxel is a neighbour.
_STRUCT_26 = np.ones((3, 3, 3), dtype=bool)


@dataclass(frozen=True, eq=False)
class Voxels:
    """Occupied cells of a regular voxel grid.

    Attributes
    ----------
    origin : (3,) float array
        World position (metres) of the *centre* of grid cell ``(0, 0, 0)``.
    voxel_size : float
        Edge length of a cubic cell, metres.
    indices : (N, 3) int32 array
        Grid indices ``(i, j, k)`` of the occupied cells, each in ``[0, grid_shape)``,
        unique, in no particular order (the hull carver returns them in its coarse-to-fine
        cell order; sort with ``np.lexsort`` where an order matters).
    grid_shape : (int, int, int)
        Number of cells along x, y, z.
    """

    origin: np.ndarray
    voxel_size: float
    indices: np.ndarray
    grid_shape: tuple[int, int, int]

    def __post_init__(self):
        origin = np.array(self.origin, dtype=np.float64).reshape(-1)
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise ValueError(f"Voxels: origin must be 3 finite numbers (metres), got {self.origin!r}")
        size = float(self.voxel_size)
        if not (size > 0 and np.isfinite(size)):
            raise ValueError(f"Voxels: voxel_size must be a positive number of metres, got {self.voxel_size!r}")
        shape = tuple(int(s) for s in self.grid_shape)
        if len(shape) != 3 or min(shape) <= 0:
            raise ValueError(f"Voxels: grid_shape must be 3 positive integers, got {self.grid_shape!r}")
        idx = np.asarray(self.indices)
        if idx.size == 0:
            idx = np.zeros((0, 3), dtype=np.int32)
        if idx.ndim != 2 or idx.shape[1] != 3:
            raise ValueError(f"Voxels: indices must have shape (N, 3), got {idx.shape}")
        if not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"Voxels: indices must be integers, got dtype {idx.dtype}")
        if idx.shape[0] and (idx.min() < 0 or np.any(idx.max(axis=0) >= np.asarray(shape))):
            raise ValueError(f"Voxels: indices outside the grid of shape {shape}")
        idx = np.ascontiguousarray(idx, dtype=np.int32)
        origin.setflags(write=False)
        idx.setflags(write=False)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "voxel_size", size)
        object.__setattr__(self, "indices", idx)
        object.__setattr__(self, "grid_shape", shape)

    @classmethod
    def _unchecked(cls, origin: np.ndarray, voxel_size: float, indices: np.ndarray,
                   grid_shape: tuple[int, int, int]) -> "Voxels":
        """Build without validation (the carver's hot path; the caller guarantees the types)."""
        obj = object.__new__(cls)
        indices.setflags(write=False)
        object.__setattr__(obj, "origin", origin)
        object.__setattr__(obj, "voxel_size", voxel_size)
        object.__setattr__(obj, "indices", indices)
        object.__setattr__(obj, "grid_shape", grid_shape)
        return obj

    # ------------------------------------------------------------------ basics
    @property
    def count(self) -> int:
        """Number of occupied voxels N."""
        return int(self.indices.shape[0])

    def __len__(self) -> int:
        return self.count

    @property
    def centres(self) -> np.ndarray:
        """(N, 3) float64 world positions of the occupied cells' centres, metres."""
        return self.origin + self.indices * self.voxel_size

    @property
    def volume_m3(self) -> float:
        """Occupied volume, cubic metres (N * voxel_size^3)."""
        return self.count * self.voxel_size ** 3

    def occupancy(self) -> np.ndarray:
        """Dense occupancy grid, bool array of shape ``grid_shape`` (True = occupied)."""
        grid = np.zeros(self.grid_shape, dtype=bool)
        i, j, k = self.indices.T
        grid[i, j, k] = True
        return grid

    @classmethod
    def from_occupancy(cls, grid, origin, voxel_size: float) -> "Voxels":
        """Voxels from a dense (X, Y, Z) occupancy grid (nonzero = occupied).

        ``origin`` (3,) is the centre of cell ``(0, 0, 0)`` in metres.
        """
        g = np.asarray(grid)
        if g.ndim != 3:
            raise ValueError(f"Voxels.from_occupancy: grid must be 3-D, got shape {g.shape}")
        return cls(origin, voxel_size, np.argwhere(g != 0).astype(np.int32), g.shape)

    def subset(self, keep) -> "Voxels":
        """The voxels selected by a bool mask (N,) or an index array."""
        return Voxels._unchecked(self.origin, self.voxel_size,
                                 np.ascontiguousarray(self.indices[np.asarray(keep)]), self.grid_shape)

    def grid_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo (3,), hi (3,)): the outer faces of the whole grid, metres."""
        half = 0.5 * self.voxel_size
        lo = self.origin - half
        return lo, lo + np.asarray(self.grid_shape) * self.voxel_size

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo (3,), hi (3,)): axis-aligned box around the occupied cubes (outer faces), metres.

        Raises ``ValueError`` when there are no voxels.
        """
        if self.count == 0:
            raise ValueError("Voxels.bounds: there are no occupied voxels")
        half = 0.5 * self.voxel_size
        lo = self.origin + self.indices.min(axis=0) * self.voxel_size - half
        hi = self.origin + self.indices.max(axis=0) * self.voxel_size + half
        return lo, hi

    def sorted(self) -> "Voxels":
        """The same voxels with indices in row-major (i, then j, then k) order."""
        order = np.lexsort(self.indices.T[::-1])
        return self.subset(order)

    # ------------------------------------------------------------ components
    def largest_component(self) -> "Voxels":
        """The largest 26-connected component (``scipy.ndimage.label``); ties: the first label.

        Works on the bounding box of the occupied cells only, so it costs in proportion to
        the body, not the capture volume.  Empty voxels are returned unchanged.
        """
        from scipy import ndimage

        if self.count == 0:
            return self
        lo = self.indices.min(axis=0)
        local = self.indices - lo
        shape = tuple(local.max(axis=0) + 1)
        grid = np.zeros(shape, dtype=bool)
        grid[local[:, 0], local[:, 1], local[:, 2]] = True
        labels, n = ndimage.label(grid, structure=_STRUCT_26)
        if n <= 1:
            return self
        lab = labels[local[:, 0], local[:, 1], local[:, 2]]
        counts = np.bincount(lab, minlength=n + 1)
        counts[0] = 0
        return self.subset(lab == int(np.argmax(counts)))

    # ------------------------------------------------------------------- PLY
    def to_ply(self, path, colors=None, *, binary: bool = True) -> Path:
        """Write the voxel centres as a PLY point cloud; returns the path.

        Parameters
        ----------
        path : str or Path
            Output file (``.ply``); its folder must exist.
        colors : None, (3,) or (N, 3) array, optional
            Per-voxel RGB: uint8 0-255, or floats in [0, 1]; one colour for all, or one
            per voxel.  Written as ``uchar red, green, blue`` vertex properties, the names
            Blender's, MeshLab's and Open3D's importers read.
        binary : bool
            ``binary_little_endian 1.0`` (default, compact) or ``ascii 1.0``.

        The file holds one ``vertex`` element (float32 ``x y z`` in metres, world frame)
        and no faces: Blender imports it as a mesh of loose vertices.
        """
        path = Path(path)
        xyz = self.centres.astype(np.float32)
        n = xyz.shape[0]
        rgb = None
        if colors is not None:
            c = np.asarray(colors)
            if c.ndim == 1:
                c = np.broadcast_to(c, (n, c.shape[0]))
            if c.shape != (n, 3):
                raise ValueError(f"Voxels.to_ply: colors must have shape (3,) or ({n}, 3), got {np.shape(colors)}")
            if np.issubdtype(c.dtype, np.floating):
                c = np.clip(np.rint(c * 255.0), 0, 255)
            rgb = np.ascontiguousarray(c, dtype=np.uint8)
        header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
                  "comment mocap voxels: voxel centres, metres, world frame (Z up)",
                  f"comment voxel_size {self.voxel_size:.9g}",
                  f"element vertex {n}",
                  "property float x", "property float y", "property float z"]
        if rgb is not None:
            header += ["property uchar red", "property uchar green", "property uchar blue"]
        header.append("end_header")
        head = ("\n".join(header) + "\n").encode("ascii")
        if binary:
            fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
            if rgb is not None:
                fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
            rec = np.empty(n, dtype=np.dtype(fields))
            rec["x"], rec["y"], rec["z"] = xyz.T
            if rgb is not None:
                rec["red"], rec["green"], rec["blue"] = rgb.T
            with open(path, "wb") as fh:
                fh.write(head)
                fh.write(rec.tobytes())
        else:
            with open(path, "wb") as fh:
                fh.write(head)
                if rgb is None:
                    np.savetxt(fh, xyz, fmt="%.7g")
                else:
                    table = np.concatenate([xyz.astype(np.float64), rgb.astype(np.float64)], axis=1)
                    np.savetxt(fh, table, fmt=["%.7g"] * 3 + ["%d"] * 3)
        return path

    def __repr__(self) -> str:
        return (f"Voxels({self.count} of {'x'.join(map(str, self.grid_shape))} cells, "
                f"{self.voxel_size * 100:.3g} cm, {self.volume_m3 * 1000:.3g} L)")
