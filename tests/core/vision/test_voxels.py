"""Voxels: geometry, dense round trips, components, PLY files checked against the PLY spec."""
from __future__ import annotations

import numpy as np
import pytest

from mocap.core.vision.voxels import Voxels

# PLY scalar types (Paul Bourke's specification: both name sets are valid)
_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4",
              "float": "f4", "double": "f8", "int8": "i1", "uint8": "u1", "int16": "i2",
              "uint16": "u2", "int32": "i4", "uint32": "u4", "float32": "f4", "float64": "f8"}


def read_ply(path):
    """Tiny PLY reader for vertex-only files: (header lines, {property: array})."""
    raw = open(path, "rb").read()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    assert header[0] == "ply", "a PLY file starts with the magic line 'ply'"
    fmt = header[1].split()
    assert fmt[0] == "format" and fmt[2] == "1.0"
    assert fmt[1] in ("ascii", "binary_little_endian", "binary_big_endian")
    elements = []
    for line in header[2:-1]:
        words = line.split()
        assert words[0] in ("comment", "obj_info", "element", "property"), line
        if words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            assert words[1] in _PLY_TYPES, f"unknown PLY type in {line!r}"
            assert elements, "a property must follow its element"
            elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
    assert header[-1] == "end_header"
    assert [e[0] for e in elements] == ["vertex"]
    name, n, props = elements[0]
    body = raw[end:]
    if fmt[1] == "ascii":
        rows = [r.split() for r in body.decode("ascii").splitlines() if r.strip()]
        assert len(rows) == n and all(len(r) == len(props) for r in rows)
        table = np.array(rows, dtype=np.float64).reshape(n, len(props))
        data = {p: table[:, i].astype(t) for i, (p, t) in enumerate(props)}
    else:
        dt = np.dtype([(p, ("<" if "little" in fmt[1] else ">") + t) for p, t in props])
        assert len(body) == n * dt.itemsize, "binary body must be exactly N records"
        rec = np.frombuffer(body, dtype=dt, count=n)
        data = {p: rec[p] for p, _ in props}
    return header, data


def _blob_voxels(seed=0, n=400, shape=(30, 20, 25)):
    rng = np.random.default_rng(seed)
    idx = np.unique(rng.integers(0, 20, (n, 3)), axis=0)
    return Voxels((0.5, -0.25, 0.01), 0.02, idx, shape)


def test_centres_follow_origin_and_size():
    v = Voxels((1.0, 2.0, 3.0), 0.05, [[0, 0, 0], [2, 1, 4]], (4, 4, 5))
    np.testing.assert_allclose(v.centres, [[1.0, 2.0, 3.0], [1.10, 2.05, 3.20]])
    assert v.count == 2 == len(v)
    assert v.indices.dtype == np.int32 and v.grid_shape == (4, 4, 5)
    assert v.volume_m3 == pytest.approx(2 * 0.05 ** 3)
    lo, hi = v.bounds()
    np.testing.assert_allclose(lo, [0.975, 1.975, 2.975])
    np.testing.assert_allclose(hi, [1.125, 2.075, 3.225])
    glo, ghi = v.grid_bounds()
    np.testing.assert_allclose(glo, [0.975, 1.975, 2.975])
    np.testing.assert_allclose(ghi, [1.175, 2.175, 3.225])


def test_validation():
    with pytest.raises(ValueError, match="outside the grid"):
        Voxels((0, 0, 0), 0.1, [[0, 0, 5]], (5, 5, 5))
    with pytest.raises(ValueError, match="outside the grid"):
        Voxels((0, 0, 0), 0.1, [[-1, 0, 0]], (5, 5, 5))
    with pytest.raises(ValueError, match="voxel_size"):
        Voxels((0, 0, 0), 0.0, [[0, 0, 0]], (5, 5, 5))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        Voxels((0, 0, 0), 0.1, [[0, 0]], (5, 5, 5))
    with pytest.raises(ValueError, match="integers"):
        Voxels((0, 0, 0), 0.1, [[0.5, 0, 0]], (5, 5, 5))
    e = Voxels((0, 0, 0), 0.1, [], (2, 2, 2))
    assert e.count == 0 and e.indices.shape == (0, 3)
    with pytest.raises(ValueError, match="no occupied"):
        e.bounds()
    v = _blob_voxels()
    with pytest.raises(ValueError):
        v.indices[0, 0] = 3   # read-only


def test_occupancy_round_trip():
    v = _blob_voxels()
    grid = v.occupancy()
    assert grid.shape == v.grid_shape and grid.sum() == v.count
    back = Voxels.from_occupancy(grid, v.origin, v.voxel_size)
    assert back.grid_shape == v.grid_shape
    np.testing.assert_array_equal(back.indices, v.sorted().indices)
    np.testing.assert_array_equal(back.centres, v.sorted().centres)


def test_sorted_and_subset():
    v = _blob_voxels()
    rev = v.subset(np.arange(v.count)[::-1])
    np.testing.assert_array_equal(rev.sorted().indices, v.sorted().indices)
    keep = v.indices[:, 0] > 10
    assert v.subset(keep).count == int(keep.sum())


def test_largest_component_uses_26_connectivity():
    occ = np.zeros((12, 12, 12), bool)
    occ[1:4, 1:4, 1:4] = True          # 27 voxels
    occ[4, 4, 4] = True                # touches (3, 3, 3) by a corner only: same component
    occ[8:11, 8:11, 8:10] = True       # 18 voxels, separate
    occ[6, 0, 11] = True               # a single stray voxel
    v = Voxels.from_occupancy(occ, (0, 0, 0), 0.01)
    big = v.largest_component()
    assert big.count == 28
    got = {tuple(i) for i in big.indices}
    assert (4, 4, 4) in got and (8, 8, 8) not in got
    # a face-connected-only labelling would split the corner voxel off: make sure we did not
    occ2 = np.zeros((5, 5, 5), bool)
    occ2[0, 0, 0] = occ2[1, 1, 1] = occ2[2, 2, 2] = True
    assert Voxels.from_occupancy(occ2, (0, 0, 0), 0.01).largest_component().count == 3
    empty = Voxels((0, 0, 0), 0.1, [], (2, 2, 2))
    assert empty.largest_component().count == 0


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("colour", [None, "per_voxel", "single_float"])
def test_ply_round_trip(tmp_path, binary, colour):
    v = _blob_voxels(seed=3)
    rng = np.random.default_rng(1)
    colors = None
    if colour == "per_voxel":
        colors = rng.integers(0, 256, (v.count, 3)).astype(np.uint8)
    elif colour == "single_float":
        colors = np.array([1.0, 0.5, 0.0])
    path = v.to_ply(tmp_path / "hull.ply", colors, binary=binary)
    header, data = read_ply(path)
    assert header[1] == f"format {'binary_little_endian' if binary else 'ascii'} 1.0"
    assert f"element vertex {v.count}" in header
    props = [line.split()[1:] for line in header if line.startswith("property")]
    expect = [["float", "x"], ["float", "y"], ["float", "z"]]
    if colors is not None:
        expect += [["uchar", "red"], ["uchar", "green"], ["uchar", "blue"]]
    assert props == expect
    xyz = np.stack([data["x"], data["y"], data["z"]], axis=1)
    np.testing.assert_allclose(xyz, v.centres, atol=1e-6)   # float32 precision at ~1 m
    if colour == "per_voxel":
        np.testing.assert_array_equal(np.stack([data["red"], data["green"], data["blue"]], 1), colors)
    elif colour == "single_float":
        assert set(data["red"]) == {255} and set(data["green"]) == {128} and set(data["blue"]) == {0}


def test_ply_empty_and_bad_colours(tmp_path):
    e = Voxels((0, 0, 0), 0.1, [], (2, 2, 2))
    header, data = read_ply(e.to_ply(tmp_path / "e.ply"))
    assert "element vertex 0" in header and data["x"].size == 0
    header, data = read_ply(e.to_ply(tmp_path / "ea.ply", binary=False))
    assert data["x"].size == 0
    v = _blob_voxels()
    with pytest.raises(ValueError, match="colors"):
        v.to_ply(tmp_path / "bad.ply", np.zeros((v.count + 1, 3), np.uint8))
