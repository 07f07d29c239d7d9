"""Reading and writing camera calibrations (files -> :class:`~.camera.Rig`).

Three families of files are read, all into the project's camera model (world -> camera
``R, t`` in metres, OpenCV axes, pixel-centre convention, OpenCV distortion):

``calibration.toml`` (Pose2Sim / anipose) -- :func:`read_toml`, :func:`write_toml`
    One table per camera::

        [cam01]
        name = "cam01"
        size = [ 1088, 1920]                      # width, height (pixels)
        matrix = [ [ fx, 0.0, cx], [ 0.0, fy, cy], [ 0.0, 0.0, 1.0]]
        distortions = [ k1, k2, p1, p2]           # OpenCV order (5 or 8 also read)
        rotation = [ rx, ry, rz]                  # Rodrigues vector, world -> camera
        translation = [ tx, ty, tz]               # metres
        fisheye = false

    plus Pose2Sim's ``[metadata]`` table (``adjusted = false``, ``error = 0.0``), which
    is ignored on read and written as Pose2Sim writes it.  The camera name is the
    ``name`` key (the table key when ``name`` is absent), as anipose and Pose2Sim do.

    Round trip: every number is written with ``repr`` (the shortest text that reads back
    as the same double), so ``size``, ``K``, the distortion coefficients, ``t`` and the
    written Rodrigues vector read back bitwise equal.  The rotation *matrix* is rebuilt
    from the Rodrigues vector, so ``R`` itself comes back to within about 1e-16 (one or
    two units in the last place), not bitwise: the 3-number Rodrigues form cannot hold the
    rounding of 9 matrix entries.  A camera without distortion is written with four zeros.

``*.qca.txt`` (Qualisys, as shipped in the Pose2Sim demo) -- :func:`read_qca`
    Conventions of the file, checked numerically on the demo (every camera then sees the
    capture volume in front of it) and identical to Pose2Sim's own converter
    (``Pose2Sim.calibration.calib_qca_fun``), so a rig read here equals the
    ``Calib_qualisys.toml`` Pose2Sim users get from the same file:

    * ``transform x, y, z``: camera centre in world millimetres (we return metres);
    * ``transform r11 .. r33``: the camera-to-world rotation listed column by column,
      i.e. ``(r11, r12, r13)`` is the camera's x axis in world coordinates.  Read row by
      row, ``M = [[r11, r12, r13], [r21, r22, r23], [r31, r32, r33]]`` is therefore the
      world -> Qualisys-camera rotation;
    * Qualisys camera axes differ from OpenCV's by a rotation of pi about x (y up, looking
      along -z), so ``R = diag(1, -1, -1) @ M`` and ``t = -R @ centre``;
    * intrinsics are in sub-pixel sensor units, 64 per pixel: ``fx = focalLengthU / 64``,
      ``cx = centerPointU / 64 - fov_video.left`` (likewise v / top);
    * image size ``(fov_video.right - left + 1, bottom - top + 1)``;
    * distortion ``(k1, k2, p1, p2) = (radialDistortion1, radialDistortion2,
      tangentalDistortion1, tangentalDistortion2) / 64``.  Dividing the distortion by 64 is
      Pose2Sim's convention (it makes the demo's lens nearly distortion-free); we follow it
      on purpose so that our cameras equal what Pose2Sim computes.  A non-zero
      ``radialDistortion3`` is kept as ``k3 / 64`` (Pose2Sim drops it; it is 0 in the demo);
      ``skew`` and ``viewrotation`` are ignored, as Pose2Sim does;
    * only cameras whose ``model`` says ``video`` or ``none`` are kept (marker-only
      Qualisys cameras record no images), and cameras are sorted by name in natural order
      (``cam2`` before ``cam10``), as Pose2Sim does.

OpenCV ``FileStorage`` YAML / XML -- :func:`read_opencv_yaml`
    Two layouts are accepted (translations in metres, rotations world -> camera):

    * multi-camera (EasyMocap style): ``names`` (a sequence of camera names) and, per name
      ``N``: ``K_N`` (3x3), ``dist_N`` (1xn, optional), ``R_N`` (3x1 Rodrigues) or
      ``Rot_N`` (3x3), ``T_N`` (3x1), and the image size as ``W_N`` / ``H_N`` or
      ``size_N = [w, h]``.  A file named ``intri.yml`` is merged with an ``extri.yml``
      beside it (and the other way round);
    * single camera (OpenCV's calibration sample): ``camera_matrix``,
      ``distortion_coefficients``, ``image_width``, ``image_height``, optional
      ``rotation`` (3x1 or 3x3) and ``translation`` (3x1), optional ``camera_name``
      (default: the file name up to its first dot).

Every problem raises :class:`~.errors.CalibrationError` naming the file (and the camera).
"""
from __future__ import annotations

import math
import os
import re
import tempfile
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .camera import Camera, Rig, matrix_to_rodrigues
from ..errors import CalibrationError

__all__ = ["read_calibration", "read_toml", "write_toml", "read_qca", "read_opencv_yaml",
           "natural_key"]

_PX_PER_QUALISYS_UNIT = 64.0
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def natural_key(name: str) -> list:
    """Sort key putting ``cam2`` before ``cam10`` (digit runs compared as numbers)."""
    return [(0, int(p), p) if p.isdigit() else (1, 0, p.lower()) for p in re.split(r"(\d+)", name) if p]


def _fail(path, msg: str, camera: str | None = None) -> CalibrationError:
    where = f"{path}: camera '{camera}': " if camera is not None else f"{path}: "
    return CalibrationError(where + msg)


def _make_camera(path, **kwargs) -> Camera:
    """Build a Camera, re-raising its validation errors with the file name in front."""
    try:
        return Camera(**kwargs)
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc}") from None


def _make_rig(path, cameras) -> Rig:
    if not cameras:
        raise _fail(path, "the calibration lists no camera")
    try:
        return Rig(tuple(cameras))
    except CalibrationError as exc:
        raise CalibrationError(f"{path}: {exc}") from None


def _check_size(path, cam: str, value) -> tuple[int, int]:
    """``[width, height]`` of positive whole numbers (ints or floats like 1088.0)."""
    if isinstance(value, np.ndarray):
        value = value.ravel().tolist()
    try:
        vals = [float(v) for v in value]
    except (TypeError, ValueError):
        raise _fail(path, f"size must be [width, height] in pixels, got {value!r}", cam) from None
    if len(vals) != 2 or not all(math.isfinite(v) and v > 0 and v == int(v) for v in vals):
        raise _fail(path, f"size must be two positive whole numbers [width, height], got {value!r}", cam)
    return int(vals[0]), int(vals[1])


# ---------------------------------------------------------------------- dispatch
def read_calibration(path) -> Rig:
    """Read any supported calibration file into a :class:`Rig`, choosing the reader by type.

    ``*.toml`` -> :func:`read_toml`; ``*.qca.txt`` / ``*.qca`` -> :func:`read_qca`;
    ``*.yml`` / ``*.yaml`` -> :func:`read_opencv_yaml`; ``*.xml`` and other ``*.txt`` are
    sniffed (an ``<opencv_storage>`` root is OpenCV, a ``<calibration>`` root Qualisys).
    """
    path = Path(path)
    if not path.exists():
        raise _fail(path, "calibration file not found")
    if path.is_dir():
        raise _fail(path, "is a folder; pass the calibration file itself "
                          "(calibration.toml, *.qca.txt, or an OpenCV .yml/.xml)")
    name = path.name.lower()
    if name.endswith(".toml"):
        return read_toml(path)
    if name.endswith((".qca.txt", ".qca")):
        return read_qca(path)
    if name.endswith((".yml", ".yaml")):
        return read_opencv_yaml(path)
    if name.endswith((".xml", ".txt")):
        try:
            with open(path, "rb") as f:
                head = f.read(4096).decode("utf-8", "replace")
        except OSError as exc:
            raise _fail(path, f"cannot be read ({exc.strerror or exc})") from None
        if "<opencv_storage" in head:
            return read_opencv_yaml(path)
        if "<calibration" in head:
            return read_qca(path)
    raise _fail(path, f"unknown calibration file type '{path.suffix or path.name}'; expected "
                      f"calibration.toml (Pose2Sim / anipose), *.qca.txt (Qualisys) or an "
                      f"OpenCV FileStorage .yml / .yaml / .xml")


# ---------------------------------------------------------------------- TOML
_TOML_REQUIRED = ("size", "matrix", "distortions", "rotation", "translation")


def read_toml(path) -> Rig:
    """Read a Pose2Sim / anipose ``calibration.toml`` (layout in the module docstring).

    Tables are cameras in file order; ``[metadata]`` and top-level non-table keys are
    ignored; ``fisheye`` defaults to false; ``rotation`` may also be a 3x3 matrix.  Raises :class:`CalibrationError` for a malformed file (with its line), a
    missing key, a wrong shape, NaN / inf, a singular K, zero cameras or repeated names.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise _fail(path, "calibration file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise _fail(path, f"is not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise _fail(path, f"cannot be read ({exc})") from None
    cameras = []
    for key, table in data.items():
        if key == "metadata" or not isinstance(table, dict):
            continue
        name = table.get("name", key)
        if not isinstance(name, str) or not name:
            raise _fail(path, f"'name' must be a non-empty string, got {name!r}", key)
        missing = [k for k in _TOML_REQUIRED if k not in table]
        if missing:
            raise _fail(path, f"missing key(s) {', '.join(missing)}; a camera table needs "
                              f"{', '.join(('name',) + _TOML_REQUIRED)}", name)
        fisheye = table.get("fisheye", False)
        if not isinstance(fisheye, bool):
            raise _fail(path, f"'fisheye' must be true or false, got {fisheye!r}", name)
        rot = table["rotation"]
        try:
            rot_arr = np.array(rot, dtype=np.float64)
        except (TypeError, ValueError):
            raise _fail(path, f"rotation is not numeric: {rot!r}", name) from None
        if rot_arr.shape not in ((3,), (3, 3)):
            raise _fail(path, f"rotation must be a Rodrigues vector [rx, ry, rz] (or a 3x3 "
                              f"matrix), got shape {rot_arr.shape}", name)
        if not np.all(np.isfinite(rot_arr)):
            raise _fail(path, "rotation contains NaN or infinite values", name)
        cameras.append(_make_camera(
            path, name=name, size=_check_size(path, name, table["size"]),
            K=table["matrix"], dist=_flat_numbers(path, name, "distortions", table["distortions"]),
            R=rot_arr, t=table["translation"], fisheye=fisheye))
    return _make_rig(path, cameras)


def _flat_numbers(path, cam, what, value) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(path, f"{what} is not a list of numbers: {value!r}", cam) from None
    if arr.ndim > 1 and arr.size not in (arr.shape[0], arr.shape[-1]):
        raise _fail(path, f"{what} must be a flat list, got shape {arr.shape}", cam)
    return arr.reshape(-1)


def _toml_float(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write a non-finite number ({x}) to TOML")
    return repr(x)  # shortest text that reads back as the same double


def _toml_list(values) -> str:
    return "[ " + ", ".join(_toml_float(v) for v in values) + "]"


def _toml_string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def write_toml(rig: Rig, path) -> Path:
    """Write ``rig`` as a Pose2Sim / anipose ``calibration.toml`` (atomically); return the path.

    Numbers are written with ``repr`` so that :func:`read_toml` gives back the same doubles
    (the rotation matrix is rebuilt from the Rodrigues vector, see the module docstring).
    Pose2Sim's ``[metadata]`` table (``adjusted = false``, ``error = 0.0``) ends the file.
    """
    path = Path(path)
    parts = []
    for cam in rig:
        if cam.name == "metadata":
            raise _fail(path, "a camera cannot be named 'metadata' in a Pose2Sim calibration.toml "
                              "(that table is reserved); rename the camera", cam.name)
        key = cam.name if _BARE_KEY.match(cam.name) else _toml_string(cam.name)
        K = cam.K
        dist = cam.dist if cam.dist.size else np.zeros(4)
        w, h = cam.size
        parts.append(
            f"[{key}]\n"
            f"name = {_toml_string(cam.name)}\n"
            f"size = [ {int(w)}, {int(h)}]\n"
            f"matrix = [ {_toml_list(K[0])}, {_toml_list(K[1])}, {_toml_list(K[2])}]\n"
            f"distortions = {_toml_list(dist)}\n"
            f"rotation = {_toml_list(matrix_to_rodrigues(cam.R))}\n"
            f"translation = {_toml_list(cam.t)}\n"
            f"fisheye = {'true' if cam.fisheye else 'false'}\n\n")
    parts.append("[metadata]\nadjusted = false\nerror = 0.0\n")
    text = "".join(parts)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


# ---------------------------------------------------------------------- Qualisys
def _qca_floats(path, cam: str, element, tag: str, names) -> list[float]:
    if element is None:
        raise _fail(path, f"missing <{tag}> element", cam)
    out = []
    for n in names:
        raw = element.get(n)
        if raw is None:
            raise _fail(path, f"<{tag}> lacks the attribute '{n}'", cam)
        try:
            v = float(raw)
        except ValueError:
            raise _fail(path, f"<{tag} {n}=\"{raw}\"> is not a number", cam) from None
        if not math.isfinite(v):
            raise _fail(path, f"<{tag} {n}=\"{raw}\"> is not finite", cam)
        out.append(v)
    return out


def read_qca(path) -> Rig:
    """Read a Qualisys ``.qca.txt`` calibration (conventions in the module docstring).

    Returns the video cameras sorted by name in natural order, world frame and units as
    in the file except millimetres -> metres; the result equals Pose2Sim's conversion.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise _fail(path, "calibration file not found") from None
    except ET.ParseError as exc:
        line, col = getattr(exc, "position", (None, None))
        raise _fail(path, f"is not valid XML (line {line}, column {col}): {exc}") from None
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc})") from None
    if root.tag != "calibration":
        raise _fail(path, f"is not a Qualisys calibration: the XML root is <{root.tag}>, "
                          f"expected <calibration>")
    found = root.findall("cameras/camera")
    cameras, skipped = [], []
    for i, el in enumerate(found):
        name = el.get("serial")
        if not name:
            raise _fail(path, f"camera #{i + 1} has no 'serial' attribute (its name)")
        model = el.get("model", "")
        if not any(m in model.lower() for m in ("video", "none")):
            skipped.append(f"{name} ({model or 'no model'})")
            continue
        left, right, top, bottom = _qca_floats(path, name, el.find("fov_video"), "fov_video",
                                               ("left", "right", "top", "bottom"))
        size = (right - left + 1, bottom - top + 1)
        if not all(s > 0 and s == int(s) for s in size):
            raise _fail(path, f"<fov_video> gives an impossible image size {size}", name)
        intr = el.find("intrinsic")
        fu, fv, cu, cv, k1, k2, p1, p2 = _qca_floats(
            path, name, intr, "intrinsic",
            ("focalLengthU", "focalLengthV", "centerPointU", "centerPointV",
             "radialDistortion1", "radialDistortion2", "tangentalDistortion1",
             "tangentalDistortion2"))
        k3 = (_qca_floats(path, name, intr, "intrinsic", ("radialDistortion3",))[0]
              if intr.get("radialDistortion3") else 0.0)
        s = _PX_PER_QUALISYS_UNIT
        K = np.array([[fu / s, 0.0, cu / s - left], [0.0, fv / s, cv / s - top], [0.0, 0.0, 1.0]])
        dist = [k1 / s, k2 / s, p1 / s, p2 / s] + ([k3 / s] if k3 != 0 else [])
        tr = el.find("transform")
        vals = _qca_floats(path, name, tr, "transform",
                           ("x", "y", "z") + tuple(f"r{a}{b}" for a in "123" for b in "123"))
        centre = np.array(vals[:3]) / 1000.0
        M = np.array(vals[3:]).reshape(3, 3)  # world -> Qualisys camera (rows r1j, r2j, r3j)
        R = np.diag([1.0, -1.0, -1.0]) @ M    # pi about x: Qualisys -> OpenCV camera axes
        cameras.append(_make_camera(path, name=name, size=(int(size[0]), int(size[1])), K=K,
                                    dist=np.array(dist), R=R, t=-R @ centre))
    if not cameras:
        detail = f"; skipped marker-only cameras {', '.join(skipped)}" if skipped else ""
        raise _fail(path, f"holds no video camera (found {len(found)} <camera> elements{detail})")
    cameras.sort(key=lambda c: natural_key(c.name))
    return _make_rig(path, cameras)


# ---------------------------------------------------------------------- OpenCV FileStorage
def _open_storage(path: Path) -> tuple[dict[str, Any], Any]:
    """All top-level nodes of an OpenCV FileStorage file as ({key: FileNode}, storage)."""
    import cv2

    if not path.is_file():
        raise _fail(path, "calibration file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except Exception as exc:  # cv2 wraps parse errors in SystemError
        cause = exc.__cause__ or exc
        msg = str(cause).strip().splitlines()[-1] if str(cause).strip() else type(cause).__name__
        raise _fail(path, f"is not a valid OpenCV FileStorage file: {msg}") from None
    if not fs.isOpened():
        raise _fail(path, "OpenCV could not open it as a FileStorage file")
    try:
        root = fs.root()
        if not root.isMap():
            raise _fail(path, "holds no named entries (its top level is not a map); expected an "
                              "OpenCV FileStorage calibration with camera_matrix / K_<name> ... keys")
        return {k: root.getNode(k) for k in root.keys()}, fs
    except (cv2.error, UnicodeDecodeError) as exc:
        fs.release()
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise _fail(path, f"is not a valid OpenCV FileStorage file: {msg.strip()}") from None
    except CalibrationError:
        fs.release()
        raise


def _node_value(path, cam, key, node):
    """A FileNode -> float ndarray (matrices, sequences, numbers) or str."""
    import cv2

    try:
        return _node_value_raw(path, cam, key, node)
    except (cv2.error, UnicodeDecodeError) as exc:  # e.g. an opencv-matrix lacking rows / cols
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise _fail(path, f"'{key}' is malformed (OpenCV: {msg.strip()}); an opencv-matrix needs "
                          f"rows, cols, dt and data", cam) from None


def _node_value_raw(path, cam, key, node):
    if node is None or node.isNone():
        return None
    if node.isString():
        return node.string()
    if node.isInt() or node.isReal():
        return np.array([node.real()])
    if node.isSeq():
        vals = []
        for i in range(node.size()):
            sub = node.at(i)
            if sub.isString():
                vals.append(sub.string())
            elif sub.isInt() or sub.isReal():
                vals.append(sub.real())
            else:
                raise _fail(path, f"'{key}' must be a flat sequence", cam)
        return vals
    mat = node.mat()
    if mat is None:
        raise _fail(path, f"'{key}' is not a matrix, a number or a sequence", cam)
    return np.asarray(mat, dtype=np.float64)


def read_opencv_yaml(path) -> Rig:
    """Read an OpenCV FileStorage YAML / XML calibration (layouts in the module docstring)."""
    path = Path(path)
    nodes, fs = _open_storage(path)
    storages = [fs]
    sibling = {"intri": "extri", "extri": "intri"}.get(path.name.split(".")[0])
    if sibling is not None:
        other = path.with_name(sibling + path.name[len(sibling):])
        if other.is_file():
            more, fs2 = _open_storage(other)
            storages.append(fs2)
            nodes = {**more, **nodes}
    try:
        def get(cam, *keys, required=True, what=""):
            for k in keys:
                if k in nodes:
                    return _node_value(path, cam, k, nodes[k])
            if required:
                raise _fail(path, f"missing {what or ' / '.join(keys)}", cam)
            return None

        if "names" in nodes:
            names = _node_value(path, None, "names", nodes["names"])
            if isinstance(names, str):
                names = [names]
            if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                raise _fail(path, "'names' must be a sequence of camera names")
            specs = []
            for n in names:
                size = get(n, f"size_{n}", required=False)
                if size is None:
                    w = get(n, f"W_{n}", what=f"the image size (W_{n} and H_{n}, or size_{n})")
                    h = get(n, f"H_{n}", what=f"the image size (W_{n} and H_{n}, or size_{n})")
                    size = [np.ravel(w)[0], np.ravel(h)[0]]
                rot = get(n, f"R_{n}", required=False)
                if rot is None:
                    rot = get(n, f"Rot_{n}", required=False)
                specs.append((n, size, get(n, f"K_{n}"), get(n, f"dist_{n}", required=False),
                              rot, get(n, f"T_{n}", required=False)))
        else:
            n = get(None, "camera_name", required=False)
            n = n if isinstance(n, str) and n else path.name.split(".")[0]
            if "camera_matrix" not in nodes:
                raise _fail(path, "neither the multi-camera layout ('names' with K_<name>, ...) "
                                  "nor the single-camera layout ('camera_matrix', "
                                  "'distortion_coefficients', 'image_width', 'image_height') found; "
                                  f"top-level keys are: {', '.join(nodes) or 'none'}")
            size = [np.ravel(get(n, "image_width"))[0], np.ravel(get(n, "image_height"))[0]]
            specs = [(n, size, get(n, "camera_matrix"),
                      get(n, "distortion_coefficients", required=False),
                      get(n, "rotation", required=False), get(n, "translation", required=False))]
    finally:
        for s in storages:
            s.release()

    cameras = []
    for n, size, K, dist, rot, t in specs:
        for what, v in (("K", K), ("distortion", dist), ("rotation", rot), ("translation", t)):
            if isinstance(v, str) or (isinstance(v, list) and any(isinstance(x, str) for x in v)):
                raise _fail(path, f"{what} must be numeric, got {v!r}", n)
        dist = np.zeros(0) if dist is None else np.asarray(dist, dtype=np.float64).reshape(-1)
        rot = np.eye(3) if rot is None else np.asarray(rot, dtype=np.float64)
        if rot.size == 3:
            rot = rot.reshape(3)
        elif rot.size != 9:
            raise _fail(path, f"rotation must be 3x1 (Rodrigues) or 3x3, got shape {rot.shape}", n)
        t = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64)
        if t.size != 3:
            raise _fail(path, f"translation must have 3 values, got shape {t.shape}", n)
        cameras.append(_make_camera(path, name=n, size=_check_size(path, n, size), K=K,
                                    dist=dist, R=rot, t=t.reshape(3)))
    return _make_rig(path, cameras)
