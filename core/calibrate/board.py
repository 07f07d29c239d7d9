"""Calibration boards: the ``board.toml`` format, printable board images, synthetic footage.

A board is a flat target whose inner chessboard corners have known positions on it.  Two
kinds are read (``board.toml``, every length in metres)::

    type = "charuco"          # or "checkerboard"
    squares_x = 5             # squares along the board's x (its width in the printout)
    squares_y = 7             # squares along y (its height)
    square_m = 0.14           # side of one chessboard square, as printed (measure it!)
    marker_m = 0.105          # side of one ArUco marker inside a white square (charuco only)
    dictionary = "DICT_4X4_50"  # OpenCV predefined ArUco dictionary (charuco only)
    legacy = false            # true for boards made with OpenCV < 4.6 (even squares_y)

Board coordinates (OpenCV's): origin at the outer top-left corner of the printed
chessboard, x to the right along ``squares_x``, y down along ``squares_y``, z into the
board (away from a viewer who reads the print).  Inner corner ``k`` lies at
``((i + 1) * square_m, (j + 1) * square_m, 0)`` with ``k = j * (squares_x - 1) + i``;
that is the id ChArUco detection reports, and the row-major order of a checkerboard's
corners.  A ChArUco board names every corner (its ids survive partial views and views
from any side); a plain checkerboard must be seen whole and its corner order can flip by
180 degrees between cameras that see it from opposite sides, so use ChArUco for rigs.

Also here, so that the tests and the benchmark judge the same pictures: a printable board
image (:func:`save_board`, PNG and PDF at a given dpi) and synthetic footage of a board
waved through a known rig (:class:`BoardRenderer`, :func:`waved_board_poses`,
:func:`make_board_footage`): the board texture is mapped into each camera through the
board-plane homography, composed with the camera's lens distortion (one ``cv2.remap``
from the board texture, no double interpolation), then blurred and given sensor noise.
"""
from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.camera import Camera, Rig
from ..errors import CalibrateError

__all__ = ["Board", "read_board", "write_board", "board_image", "save_board",
           "BoardRenderer", "waved_board_poses", "protocol_board_poses", "floor_board_pose", "make_board_footage",
           "BOARD_TYPES"]

BOARD_TYPES = ("charuco", "checkerboard")
_KEYS = {"type", "squares_x", "squares_y", "square_m", "marker_m", "dictionary", "legacy"}
_M_PER_INCH = 0.0254


def aruco_dictionaries() -> list[str]:
    """Names of OpenCV's predefined ArUco dictionaries (``DICT_4X4_50`` ...)."""
    import cv2

    return sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and isinstance(getattr(cv2.aruco, n), int))


@dataclass(frozen=True)
class Board:
    """A flat calibration board (layout and axes in the module docstring).

    Attributes
    ----------
    type : str
        ``"charuco"`` or ``"checkerboard"``.
    squares_x, squares_y : int
        Chessboard squares along the board's x and y; inner corners are one fewer.
    square_m : float
        Side of one square in metres (the printed size).
    marker_m : float
        Side of one ArUco marker in metres (charuco only, below ``square_m``).
    dictionary : str
        OpenCV predefined ArUco dictionary name (charuco only).
    legacy : bool
        OpenCV's pre-4.6 ChArUco layout (differs for an even ``squares_y``).
    """

    type: str = "charuco"
    squares_x: int = 5
    squares_y: int = 7
    square_m: float = 0.14
    marker_m: float = 0.105
    dictionary: str = "DICT_4X4_50"
    legacy: bool = False

    def __post_init__(self):
        problems = self.problems()
        if problems:
            raise CalibrateError(f"board: {problems[0]}")

    def problems(self) -> list[str]:
        """What is wrong with these values (empty when the board is valid)."""
        out = []
        if self.type not in BOARD_TYPES:
            return [f"type must be one of {', '.join(BOARD_TYPES)}, got {self.type!r}"]
        for k in ("squares_x", "squares_y"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or not 3 <= v <= 100:
                out.append(f"{k} must be a whole number of squares from 3 to 100, got {v!r}")
        if isinstance(self.square_m, bool) or not isinstance(self.square_m, (int, float)) \
                or not 0.001 <= self.square_m <= 2.0:
            out.append(f"square_m must be the printed square side in metres (0.001-2), got {self.square_m!r}")
        if self.type == "charuco" and not out:
            if isinstance(self.marker_m, bool) or not isinstance(self.marker_m, (int, float)) \
                    or not 0 < self.marker_m < self.square_m:
                out.append(f"marker_m must be the ArUco marker side in metres, above 0 and below "
                           f"square_m = {self.square_m}, got {self.marker_m!r}")
            names = aruco_dictionaries()
            if self.dictionary not in names:
                out.append(f"dictionary {self.dictionary!r} is not an OpenCV ArUco dictionary; "
                           f"use one of {', '.join(n for n in names if 'APRILTAG' not in n)}")
            else:
                need = self.squares_x * self.squares_y // 2
                have = _dictionary(self.dictionary).bytesList.shape[0]
                if need > have:
                    out.append(f"a {self.squares_x}x{self.squares_y} ChArUco board needs {need} markers "
                               f"but {self.dictionary} has {have}; use a larger dictionary")
        if not isinstance(self.legacy, bool):
            out.append(f"legacy must be true or false, got {self.legacy!r}")
        return out

    # ------------------------------------------------------------------ geometry
    @property
    def inner(self) -> tuple[int, int]:
        """Inner corners along x and y (OpenCV's checkerboard ``patternSize``)."""
        return self.squares_x - 1, self.squares_y - 1

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        """Width and height of the chessboard area in metres."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    @property
    def object_points(self) -> np.ndarray:
        """(N, 3) inner corners in board metres, row k = corner id k (float64, z = 0)."""
        nx, ny = self.inner
        j, i = np.mgrid[0:ny, 0:nx]
        pts = np.stack([(i.ravel() + 1) * self.square_m, (j.ravel() + 1) * self.square_m,
                        np.zeros(nx * ny)], axis=1)
        return pts.astype(np.float64)

    @property
    def centre_m(self) -> np.ndarray:
        """The board centre (3,) in board metres."""
        w, h = self.size_m
        return np.array([w / 2, h / 2, 0.0])

    def cv_board(self):
        """The ``cv2.aruco.CharucoBoard`` (charuco only)."""
        if self.type != "charuco":
            raise ValueError("only a ChArUco board has an OpenCV board object")
        return _cv_board(self.squares_x, self.squares_y, float(self.square_m), float(self.marker_m),
                         self.dictionary, self.legacy)

    def describe(self) -> str:
        w, h = self.size_m
        kind = (f"ChArUco {self.dictionary}, markers {self.marker_m * 1000:g} mm"
                if self.type == "charuco" else "checkerboard")
        return (f"{self.squares_x}x{self.squares_y} squares of {self.square_m * 1000:g} mm "
                f"({w * 1000:g} x {h * 1000:g} mm, {self.n_corners} inner corners), {kind}")


@functools.lru_cache(maxsize=16)
def _dictionary(name: str):
    import cv2

    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


@functools.lru_cache(maxsize=16)
def _cv_board(sx, sy, sq, mk, dictionary, legacy):
    import cv2

    b = cv2.aruco.CharucoBoard((sx, sy), sq, mk, _dictionary(dictionary))
    b.setLegacyPattern(bool(legacy))
    return b


# ---------------------------------------------------------------------- board.toml
def read_board(path) -> Board:
    """Read a ``board.toml`` (format in the module docstring).

    Raises :class:`CalibrateError` naming the file for a missing file, bad TOML, an
    unknown or missing key, or impossible values.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise CalibrateError(f"{path}: board file not found (write one with "
                             f"'mocap calibrate --make-board {path.name} --out board.png')") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrateError(f"{path}: is not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrateError(f"{path}: cannot be read ({exc})") from None
    if isinstance(data.get("board"), dict) and len(data) == 1:
        data = data["board"]  # a [board] table is accepted too
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise CalibrateError(f"{path}: unknown key(s) {', '.join(unknown)}; a board file has "
                             f"{', '.join(sorted(_KEYS))}")
    kind = data.get("type", "charuco")
    need = ["squares_x", "squares_y", "square_m"] + (["marker_m"] if kind == "charuco" else [])
    missing = [k for k in need if k not in data]
    if missing:
        raise CalibrateError(f"{path}: missing key(s) {', '.join(missing)} for a {kind} board")
    kwargs = {k: data[k] for k in _KEYS if k in data}
    if kind != "charuco":
        kwargs.setdefault("marker_m", 0.0)
    try:
        return Board(**kwargs)
    except CalibrateError as exc:
        raise CalibrateError(f"{path}: {str(exc)[len('board: '):]}") from None


def write_board(board: Board, path) -> Path:
    """Write ``board`` as a commented ``board.toml``; return the path."""
    path = Path(path)
    lines = ["# Calibration board for 'mocap calibrate' (lengths in metres, as printed:",
             "# measure a printed square and correct square_m if the printer scaled it).",
             f'type = "{board.type}"',
             f"squares_x = {board.squares_x}",
             f"squares_y = {board.squares_y}",
             f"square_m = {float(board.square_m)!r}"]
    if board.type == "charuco":
        lines += [f"marker_m = {float(board.marker_m)!r}", f'dictionary = "{board.dictionary}"',
                  f"legacy = {'true' if board.legacy else 'false'}"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


# ---------------------------------------------------------------------- images
def board_image(board: Board, px_per_square: int, margin_squares: float = 0.5) -> tuple[np.ndarray, float]:
    """The board drawn in black on white, uint8 (H, W), with a white margin around it.

    Returns ``(image, margin_px)``: the chessboard's outer corner is at pixel edge
    ``margin_px`` (a whole number), so board point ``(x, y)`` metres lies at pixel
    ``margin_px + x * px_per_square / square_m - 0.5`` (pixel-centre convention).
    """
    px_per_square = int(px_per_square)
    if px_per_square < 4:
        raise ValueError("px_per_square must be at least 4")
    margin = int(round(margin_squares * px_per_square))
    W = board.squares_x * px_per_square + 2 * margin
    H = board.squares_y * px_per_square + 2 * margin
    if board.type == "charuco":
        img = board.cv_board().generateImage((W, H), marginSize=margin, borderBits=1)
    else:
        jj, ii = np.mgrid[0:board.squares_y, 0:board.squares_x]
        cells = np.where((ii + jj) % 2 == 0, 0, 255).astype(np.uint8)
        img = np.full((H, W), 255, np.uint8)
        img[margin:H - margin, margin:W - margin] = np.kron(cells, np.ones((px_per_square, px_per_square), np.uint8))
    return img, float(margin)


def save_board(board: Board, out_png, dpi: int = 300) -> dict:
    """Write a printable board: ``out_png`` (PNG with its dpi recorded) and a PDF beside it.

    The squares are drawn at ``board.square_m`` at ``dpi`` (rounded to whole pixels: the
    effective square size is returned), with a white margin of half a square (at least
    10 mm) that ArUco detection needs.  Print at 100 % ("actual size"), glue it flat,
    measure a square and put that length in the board file.

    Returns ``{"png": Path, "pdf": Path or None, "square_mm_printed": float, "pixels": (W, H)}``.
    """
    out_png = Path(out_png)
    px_per_m = dpi / _M_PER_INCH
    sq_px = max(8, int(round(board.square_m * px_per_m)))
    margin_sq = max(0.5, 0.010 * px_per_m / sq_px)
    img, _ = board_image(board, sq_px, margin_squares=margin_sq)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    pdf = out_png.with_suffix(".pdf")
    try:
        from PIL import Image

        pil = Image.fromarray(img, mode="L")
        pil.save(out_png, dpi=(dpi, dpi))
        pil.save(pdf, resolution=float(dpi))
    except ImportError:  # Pillow comes with matplotlib; without it the PNG carries no dpi
        import cv2

        if not cv2.imwrite(str(out_png), img):
            raise CalibrateError(f"{out_png}: cannot write the board image")
        pdf = None
    return {"png": out_png, "pdf": pdf, "square_mm_printed": sq_px / px_per_m * 1000,
            "pixels": (img.shape[1], img.shape[0])}


# ---------------------------------------------------------------------- board poses
def _frame_from_normal(toward_viewer, roll_rad: float) -> np.ndarray:
    """Board -> world rotation whose printed face looks along ``toward_viewer`` (board z
    points away from it), rolled by ``roll_rad`` about that direction."""
    n = np.asarray(toward_viewer, float)
    z = -n / np.linalg.norm(n)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = math.cos(roll_rad), math.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    return np.stack([x, y, z], axis=1)


def floor_board_pose(board: Board, origin_corner: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Board -> world ``(R, t)`` of the board lying on the floor printed side up, with inner
    corner ``origin_corner`` at the world origin, world X = board x, Y = -board y, Z up:
    the world frame :func:`~.calibrate.calibrate` defines from such a frame."""
    R = np.diag([1.0, -1.0, -1.0])
    return R, -R @ board.object_points[origin_corner]


# where the protocol lays the board on the floor after the first time (metres from the
# first place, the board turned by the angle in degrees): a metre or more apart, so that
# the floor plane fitted through all of them is pinned over a span of 2 m
FLOOR_PLACES = ((1.1, 0.2, 90.0), (-0.4, 1.0, 200.0), (-0.6, -1.0, 300.0))


def floor_board_poses(board: Board, n: int, origin_corner: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` board -> world poses ``(R (n, 3, 3), t (n, 3))`` of the board lying on the floor
    printed side up: the first :func:`floor_board_pose` (the world frame), the others slid
    over the floor to :data:`FLOOR_PLACES` (up to 4 in all)."""
    if not 1 <= n <= 1 + len(FLOOR_PLACES):
        raise ValueError(f"1 to {1 + len(FLOOR_PLACES)} floor frames, not {n}")
    R0, t0 = floor_board_pose(board, origin_corner)
    c0 = R0 @ board.centre_m + t0
    Rs, ts = [R0], [t0]
    for dx, dy, deg in FLOOR_PLACES[:n - 1]:
        a = math.radians(deg)
        Rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
        R = Rz @ R0
        Rs.append(R)
        ts.append(c0 + np.array([dx, dy, 0.0]) - R @ board.centre_m)
    return np.array(Rs), np.array(ts)


def waved_board_poses(board: Board, n_frames: int, *, seed: int = 0, centre=(0.0, 0.0, 1.1),
                      spread_m: float = 1.3, floor_first: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Board -> world poses ``(R (F, 3, 3), t (F, 3))`` of a board waved through a volume.

    The board centre wanders smoothly within about ``spread_m`` (horizontally, +-0.6 m
    vertically) of ``centre`` (metres, Z up), so that it reaches the image edges too; its face turns twice round the vertical over the take (so a ring of cameras
    takes turns seeing it), tilted 10-60 degrees up and rolled +-40 degrees.  With
    ``floor_first`` frame 0 is :func:`floor_board_pose` (the world-frame frame).
    """
    rng = np.random.default_rng(seed)
    F = int(n_frames)
    u = np.linspace(0.0, 1.0, F, endpoint=False)
    ph = rng.uniform(0, 2 * np.pi, 8)
    c = np.asarray(centre, float)
    pos = np.stack([c[0] + spread_m * np.sin(2 * np.pi * 3.1 * u + ph[0]) * np.cos(2 * np.pi * 0.7 * u + ph[1]),
                    c[1] + spread_m * np.sin(2 * np.pi * 2.3 * u + ph[2]),
                    c[2] + 0.6 * np.sin(2 * np.pi * 4.3 * u + ph[3])], axis=1)
    heading = 2 * np.pi * 2.0 * u + ph[4]
    elev = np.radians(35 + 25 * np.sin(2 * np.pi * 5.3 * u + ph[5]))
    roll = np.radians(40 * np.sin(2 * np.pi * 3.7 * u + ph[6]))
    Rs = np.empty((F, 3, 3))
    ts = np.empty((F, 3))
    for f in range(F):
        n = np.array([math.cos(heading[f]) * math.cos(elev[f]), math.sin(heading[f]) * math.cos(elev[f]),
                      math.sin(elev[f])])
        Rs[f] = _frame_from_normal(n, roll[f])
        ts[f] = pos[f] - Rs[f] @ board.centre_m
    if floor_first and F:
        Rs[0], ts[0] = floor_board_pose(board)
    return Rs, ts


def protocol_board_poses(board: Board, rig: Rig, n_frames: int, *, seed: int = 0, near_fraction: float = 0.5,
                         fill=(0.4, 0.6), tilt_deg=(20.0, 45.0), heights_m=(0.25, 2.3),
                         floor_first: bool = True, n_floor: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Board -> world poses ``(R (F, 3, 3), t (F, 3))`` of the capture protocol the README
    asks for (``mocap calibrate``), as a person would film it:

    1. frames 0 .. ``n_floor`` - 1 (``floor_first``): the board on the floor, first where
       the world origin is to be (:func:`floor_board_pose`), then slid a metre or more
       away, turned, ``n_floor`` places in all (:func:`floor_board_poses`);
    2. a **near pass for every camera in turn** (``near_fraction`` of the frames, shared
       equally, at least 9 a camera): the board held facing that camera, close enough that
       its long side spans ``fill`` (40-60 %) of the image height, its centre swept
       row by row over a grid of image positions from 15 % to 85 % of the width and height
       (the centre, the edges, the corners: its corners reach the image's edges), tilted by
       ``tilt_deg`` (20-45 degrees) towards or away from the camera about the board's
       horizontal and vertical axes, rolled +-30 degrees; the board centre kept at the
       heights a standing person can hold it (``heights_m``);
    3. a **volume pass**: the rest of the frames, the board waved through the middle of the
       volume turning round (:func:`waved_board_poses`), so that the cameras see it at the
       same time.
    """
    rng = np.random.default_rng(seed)
    F, C = int(n_frames), len(rig)
    n_near = max(9, int(near_fraction * F) // max(C, 1))
    start = n_floor if floor_first else 0
    if start + C * n_near >= F:
        raise ValueError(f"{F} frames are too few for a near pass of 9 views for each of {C} cameras")
    Rv, tv = waved_board_poses(board, F - C * n_near, seed=seed, floor_first=floor_first)
    Rs, ts = [Rv[:0]], [tv[:0]]
    if start:
        Rs[0], ts[0] = floor_board_poses(board, start)
    long_m = max(board.size_m)
    gx = max(3, int(round(math.sqrt(n_near * 4 / 3))))
    gy = max(3, int(math.ceil(n_near / gx)))
    for cam in rig:
        w, h = cam.size
        f, cx, cy = cam.K[0, 0], cam.K[0, 2], cam.K[1, 2]
        cells = [(i, j if i % 2 == 0 else gx - 1 - j) for i in range(gy) for j in range(gx)][:n_near]  # row by row
        R_near, t_near = np.empty((n_near, 3, 3)), np.empty((n_near, 3))
        for n, (i, j) in enumerate(cells):
            u = (0.15 + 0.7 * j / (gx - 1)) * (w - 1)
            v = (0.15 + 0.7 * i / (gy - 1)) * (h - 1)
            depth = f * long_m / (rng.uniform(*fill) * h)
            p_cam = depth * np.array([(u - cx) / f, (v - cy) / f, 1.0])
            centre = cam.R.T @ (p_cam - cam.t)
            centre[2] = np.clip(centre[2], *heights_m)
            toward = cam.center - centre
            toward /= np.linalg.norm(toward)
            # tilt the face about the board's horizontal and vertical axes
            side = np.cross([0.0, 0.0, 1.0], toward)
            side /= np.linalg.norm(side)
            upv = np.cross(toward, side)
            a, b = np.radians(rng.uniform(*tilt_deg, 2)) * rng.choice([-1.0, 1.0], 2)
            n_vec = toward * math.cos(a) * math.cos(b) + upv * math.sin(a) + side * math.cos(a) * math.sin(b)
            R_near[n] = _frame_from_normal(n_vec, np.radians(rng.uniform(-30, 30)))
            t_near[n] = centre - R_near[n] @ board.centre_m
        Rs.append(R_near)
        ts.append(t_near)
    Rs.append(Rv[start:])
    ts.append(tv[start:])
    return np.concatenate(Rs), np.concatenate(ts)


# ---------------------------------------------------------------------- rendering
_LEVELS = (6, 8, 11, 16, 22, 32, 45, 64, 90, 128, 180)  # texture px per square, mip levels


class BoardRenderer:
    """Renders a board into one camera (grey uint8 frames) for synthetic footage.

    Per output pixel the camera's distortion is undone once (``undistort_pixels`` on the
    whole pixel grid, cached); per frame the board-plane homography takes those normalised
    rays to board metres and one bilinear ``cv2.remap`` samples the board texture, picked
    from a set of resolutions close to the board's on-screen size so that the sampling
    neither aliases nor smears.  The board is composed over a smooth random background,
    blurred (``blur_px``, Gaussian sigma in pixels) and given Gaussian sensor noise
    (``noise``, grey levels).
    """

    def __init__(self, board: Board, camera: Camera, *, seed: int = 0, black: float = 35.0,
                 white: float = 215.0):
        import cv2

        self.board, self.camera = board, camera
        w, h = camera.size
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
        xy = camera.undistort_pixels(np.stack([uu.ravel(), vv.ravel()], axis=1))
        self._x = xy[:, 0].reshape(h, w).astype(np.float32)
        self._y = xy[:, 1].reshape(h, w).astype(np.float32)
        rng = np.random.default_rng(seed)
        bg = rng.uniform(0, 1, (h // 8 + 2, w // 8 + 2)).astype(np.float32)
        bg = cv2.resize(cv2.GaussianBlur(bg, (0, 0), 1.5), (w, h), interpolation=cv2.INTER_CUBIC)
        self.background = (70 + 110 * (bg - bg.min()) / max(float(np.ptp(bg)), 1e-6)).astype(np.float32)
        self._tex = {}
        self.black, self.white = black, white

    def _texture(self, px_per_square: int):
        import cv2

        if px_per_square not in self._tex:
            img, margin = board_image(self.board, px_per_square, margin_squares=0.35)
            tex = self.black + (self.white - self.black) * (img.astype(np.float32) / 255.0)
            tex = cv2.GaussianBlur(tex, (0, 0), 0.5)
            self._tex[px_per_square] = (tex, margin)
        return self._tex[px_per_square]

    def render(self, R_wb, t_wb, rng=None, *, noise: float = 2.0, blur_px: float = 0.7,
               gain: float = 1.0) -> np.ndarray:
        """The camera's frame of the board at pose ``(R_wb, t_wb)`` (board -> world).

        Returns a grey uint8 (H, W) image; where the board is behind the camera or seen
        from its back (unprinted) side, only the background shows.
        """
        import cv2

        rng = np.random.default_rng() if rng is None else rng
        cam, b = self.camera, self.board
        R_cb = cam.R @ np.asarray(R_wb, float)
        t_cb = cam.R @ np.asarray(t_wb, float) + cam.t
        img = self.background.copy()
        facing = float(R_cb[:, 2] @ (R_cb @ b.centre_m + t_cb)) > 0  # board z away from camera
        if facing:
            A = np.column_stack([R_cb[:, 0], R_cb[:, 1], t_cb])
            Ainv = np.linalg.inv(A).astype(np.float32)
            # on-screen square size at the board centre picks the texture level
            c = b.centre_m
            world = (np.asarray(R_wb) @ np.array([c, c + [b.square_m, 0, 0], c + [0, b.square_m, 0]]).T).T + t_wb
            uv = cam.project(world)
            on_screen = max(np.linalg.norm(uv[1] - uv[0]), np.linalg.norm(uv[2] - uv[0]))
            level = next((L for L in _LEVELS if L >= 1.2 * on_screen), _LEVELS[-1])
            tex, margin = self._texture(level)
            x, y = self._x, self._y
            wz = Ainv[2, 0] * x + Ainv[2, 1] * y + Ainv[2, 2]
            ok = wz > 1e-6
            inv = np.where(ok, 1.0 / np.where(ok, wz, 1.0), 0.0).astype(np.float32)
            s = level / b.square_m
            mx = ((Ainv[0, 0] * x + Ainv[0, 1] * y + Ainv[0, 2]) * inv) * s + (margin - 0.5)
            my = ((Ainv[1, 0] * x + Ainv[1, 1] * y + Ainv[1, 2]) * inv) * s + (margin - 0.5)
            mx[~ok] = -1e6
            my[~ok] = -1e6
            board_px = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            alpha = cv2.remap(np.ones_like(tex), mx, my, cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            img = board_px * gain + (1.0 - alpha) * img
        if blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), blur_px)
        if noise > 0:
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def make_board_footage(out_dir, board: Board, rig: Rig, n_frames: int, *, seed: int = 0,
                       noise: float = 2.0, blur_px: float = 0.7, floor_first: bool = True,
                       drop_camera: str | None = None, poses=None, workers: int = 2) -> dict:
    """Write a synthetic board take: ``out_dir/images/<camera>/000000.png ...``,
    ``out_dir/board.toml`` and the truth in ``out_dir/ground_truth/calibration.toml`` and
    ``ground_truth/board_poses.npz`` (board -> world ``R``, ``t`` per frame).

    ``drop_camera`` renders that camera without the board (for the error tests); ``poses``
    overrides :func:`waved_board_poses`.  Returns ``{"dir", "rig", "R", "t"}``.
    """
    import cv2
    from concurrent.futures import ThreadPoolExecutor

    from ..io.calibration import write_toml

    out = Path(out_dir)
    Rs, ts = poses if poses is not None else waved_board_poses(board, n_frames, seed=seed, floor_first=floor_first)
    gt = out / "ground_truth"
    gt.mkdir(parents=True, exist_ok=True)
    write_toml(rig, gt / "calibration.toml")
    np.savez(gt / "board_poses.npz", R=Rs, t=ts)
    write_board(board, out / "board.toml")

    def one_camera(k):
        cam = rig[k]
        folder = out / "images" / cam.name
        folder.mkdir(parents=True, exist_ok=True)
        ren = BoardRenderer(board, cam, seed=seed * 101 + k)
        rng = np.random.default_rng(seed * 7919 + k)
        far = (np.eye(3), np.array([0.0, 0.0, -1e3]))
        for f in range(len(Rs)):
            pose = far if cam.name == drop_camera else (Rs[f], ts[f])
            img = ren.render(*pose, rng, noise=noise, blur_px=blur_px, gain=float(rng.uniform(0.9, 1.1)))
            cv2.imwrite(str(folder / f"{f:06d}.png"), img, [cv2.IMWRITE_PNG_COMPRESSION, 1])

    with ThreadPoolExecutor(max(1, workers)) as ex:
        list(ex.map(one_camera, range(len(rig))))
    return {"dir": out, "rig": rig, "R": Rs, "t": ts}
