"""A take: a calibrated rig plus one synchronised frame source per camera.

Folder layout (the same for synthetic and real footage, see DESIGN.md)::

    take/calibration.toml            or a Pose2Sim project: take/calibration/*.toml or
                                     take/calibration/*.qca.txt (a Pose2Sim batch trial
                                     may keep it one level up: ../calibration/)
    take/videos/<camera>.mp4         (.mp4 .avi .mov .mkv), or
    take/images/<camera>/000000.png  (.png .jpg .jpeg; numbered consecutively)
    take/background/<camera>.png     optional background plates
    take/take.toml                   optional: fps = 60.0 and any free metadata
    take/ground_truth/               synthetic takes only

:func:`open_take` reads headers only (the calibration, the video containers' frame
counts, sizes and rates, the first bytes of one image per camera) and checks that they
agree; frames are decoded lazily by :meth:`Take.frame` (random access) and
:meth:`Take.frames` (sequential, in sync, one open ``cv2.VideoCapture`` per camera).

Encoder padding: H.264 encoders store frames in 16-pixel macroblocks, and some tools
calibrate on the padded size.  The Pose2Sim demo's calibration says 1088x1920 while two
of its videos decode as 1080x1920.  When a source is smaller than its calibrated size by
less than 16 pixels in width and/or height, the take accepts it with a warning and uses
``camera.with_size(decoded)``: the padding lies at the right / bottom edge, so the pixel
grid's origin, K and the principal point are unchanged; only the image bounds shrink.

Every problem found is a :class:`~.errors.TakeError` naming the file and what to do
(calibration problems propagate as :class:`~.errors.CalibrationError`).

A video that is truncated or corrupt part-way opens normally (its header is intact); the
frame that cannot be decoded raises a :class:`~.errors.TakeError` naming the file, the
camera and the frame, and later frames are still readable by :meth:`Take.frame` (it seeks
past the damage).  Runs do not stop there: :func:`mocap.core.run.batch.process_frames` marks
such frames ``failed`` with that message, processes the others, and the take is reported
``partial`` (non-zero exit from the CLI) with its outputs written.  Frames that decode to
garbage without an error (MJPEG error concealment) cannot be told from real ones here.
"""
from __future__ import annotations

import math
import struct
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from .calibration import read_calibration
from .camera import Rig
from ..errors import TakeError

__all__ = ["Take", "open_take", "to_gray", "VIDEO_EXTENSIONS", "IMAGE_EXTENSIONS",
           "DEFAULT_FPS", "PADDING_TOLERANCE_PX"]

VIDEO_EXTENSIONS = (".mp4", ".avi", ".mov", ".mkv")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
DEFAULT_FPS = 30.0
PADDING_TOLERANCE_PX = 16  # decoded size may be smaller than calibrated by less than this
_SEQUENTIAL_SKIP = 8       # a forward jump of up to this many frames is grabbed, not seeked


def to_gray(image: np.ndarray) -> np.ndarray:
    """BGR uint8 (H, W, 3) -> grey uint8 (H, W) (OpenCV's BT.601 weights)."""
    import cv2

    if image.ndim == 2:
        return image
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


# ---------------------------------------------------------------------- image headers
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) of a PNG / JPEG from its header, None when it cannot be told."""
    try:
        with open(path, "rb") as f:
            head = f.read(32)
            if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
                w, h = struct.unpack(">II", head[16:24])
                return int(w), int(h)
            if head[:2] != b"\xff\xd8":
                return None
            f.seek(2)
            while True:
                b = f.read(1)
                while b and b != b"\xff":
                    b = f.read(1)
                while b == b"\xff":
                    b = f.read(1)
                if not b:
                    return None
                marker = b[0]
                if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                    continue
                seg = f.read(2)
                if len(seg) < 2:
                    return None
                length = struct.unpack(">H", seg)[0]
                if marker in _JPEG_SOF:
                    data = f.read(5)
                    if len(data) < 5:
                        return None
                    h, w = struct.unpack(">HH", data[1:5])
                    return int(w), int(h)
                if marker == 0xD9 or length < 2:
                    return None
                f.seek(length - 2, 1)
    except OSError:
        return None


def _read_image(path: Path, what: str) -> np.ndarray:
    import cv2

    if _png_header_damaged(path):
        raise TakeError(f"{path}: cannot read {what}: the PNG header is damaged (truncated or "
                        f"corrupt file); replace the file")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise TakeError(f"{path}: cannot read {what} (missing, corrupt or not an image); "
                        f"replace the file")
    return img


def _png_header_damaged(path: Path) -> bool:
    """True for a file that starts like a PNG but whose IHDR chunk (length, type, CRC) is
    damaged: OpenCV can spend seconds and gigabytes on such a file before giving up."""
    import zlib

    try:
        with open(path, "rb") as f:
            head = f.read(33)
    except OSError:
        return False
    if head[:8] != b"\x89PNG\r\n\x1a\n":
        return False
    return (len(head) < 33 or head[8:16] != b"\x00\x00\x00\rIHDR"
            or zlib.crc32(head[12:29]) != struct.unpack(">I", head[29:33])[0])


def _header_size(path: Path, what: str) -> tuple[int, int]:
    if _png_header_damaged(path):
        raise TakeError(f"{path}: cannot read {what}: the PNG header is damaged (truncated or "
                        f"corrupt file); replace the file")
    size = _image_size(path)
    if size is None:  # unusual header: decode once
        img = _read_image(path, what)
        size = (img.shape[1], img.shape[0])
    return size


# ---------------------------------------------------------------------- frame sources
@dataclass(frozen=True)
class VideoSource:
    """One camera's video file (header values as OpenCV reports them)."""

    path: Path
    size: tuple[int, int]
    frame_count: int
    fps: float

    def reader(self) -> "_VideoReader":
        return _VideoReader(self)


@dataclass(frozen=True)
class ImageSequence:
    """One camera's numbered image files, frame i = files[i]."""

    path: Path
    files: tuple[Path, ...]
    size: tuple[int, int]
    first_number: int

    @property
    def frame_count(self) -> int:
        return len(self.files)

    @property
    def fps(self) -> float | None:
        return None

    def reader(self) -> "_ImageReader":
        return _ImageReader(self)


def _check_shape(img: np.ndarray, size, path: Path, i: int) -> np.ndarray:
    if (img.shape[1], img.shape[0]) != tuple(size):
        raise TakeError(f"{path}: frame {i} is {img.shape[1]}x{img.shape[0]} but the take's "
                        f"frames for this camera are {size[0]}x{size[1]}; all frames of a camera "
                        f"must have one size")
    return img


class _VideoReader:
    """Sequential decoder with cheap forward skips; seeks only on jumps."""

    def __init__(self, src: VideoSource):
        import cv2

        self.src = src
        self.cap = cv2.VideoCapture(str(src.path))
        if not self.cap.isOpened():
            raise TakeError(f"{src.path}: OpenCV can no longer open this video")
        self.pos = 0

    def read(self, i: int) -> np.ndarray:
        import cv2

        if i < self.pos or i - self.pos > _SEQUENTIAL_SKIP:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, i)
            self.pos = i
        while self.pos < i:
            if not self.cap.grab():
                break
            self.pos += 1
        ok, img = self.cap.read() if self.pos == i else (False, None)
        if not ok or img is None:
            self.pos = -1 << 30  # force a seek next time
            raise TakeError(f"{self.src.path}: camera '{self.src.path.stem}': could not decode frame {i} "
                            f"(the header says {self.src.frame_count} frames); the video is truncated "
                            f"or corrupt there: re-encode it from the camera's original (e.g. ffmpeg "
                            f"-i IN -c:v libx264 OUT.mp4), or process only the frames before it "
                            f"(--set take.stop={i})")
        self.pos = i + 1
        return _check_shape(img, self.src.size, self.src.path, i)

    def close(self) -> None:
        self.cap.release()


class _ImageReader:
    def __init__(self, src: ImageSequence):
        self.src = src

    def read(self, i: int) -> np.ndarray:
        f = self.src.files[i]
        return _check_shape(_read_image(f, f"frame {i}"), self.src.size, f, i)

    def close(self) -> None:
        pass


# ---------------------------------------------------------------------- the take
@dataclass(frozen=True, eq=False)
class Take:
    """A calibrated multi-camera take, frames read lazily and in sync.

    Attributes
    ----------
    path : Path
        The take folder.
    rig : Rig
        The cameras, in calibration order; sizes are the decoded frame sizes (see the
        module docstring on encoder padding).
    fps : float
        Frames per second: ``take.toml``'s ``fps``, else the videos' rate, else 30.
    frame_count : int
        Number of frames every camera delivers.
    camera_names : list of str
        ``rig.names``.
    sources : tuple
        One :class:`VideoSource` or :class:`ImageSequence` per camera, in rig order.
    plates : dict of str -> Path, or None
        Background plate files by camera name (None when the take has none).
    warnings : list of str
        Things accepted but worth telling the user (padding, truncation, ...).
    ground_truth_dir : Path or None
        ``take/ground_truth`` when present (synthetic takes).
    calibration_path : Path or None
        The calibration file read (None when a Rig was passed in).
    metadata : dict
        The contents of ``take.toml`` (empty when absent).
    """

    path: Path
    rig: Rig
    fps: float
    frame_count: int
    sources: tuple
    plates: dict | None
    warnings: list
    ground_truth_dir: Path | None
    calibration_path: Path | None = None
    metadata: dict = field(default_factory=dict)
    _readers: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def camera_names(self) -> list[str]:
        return self.rig.names

    def __len__(self) -> int:
        return self.frame_count

    def _index(self, i: int) -> int:
        i = int(i)
        j = i + self.frame_count if i < 0 else i
        if not 0 <= j < self.frame_count:
            raise IndexError(f"frame {i} is outside the take ({self.frame_count} frames)")
        return j

    def frame(self, i: int, *, gray: bool = False) -> list[np.ndarray]:
        """Frame ``i`` of every camera, in rig order: BGR uint8 (H, W, 3), or (H, W) if ``gray``.

        Keeps one decoder per camera open between calls, so consecutive indices decode
        sequentially without seeking; :meth:`close` releases them.
        """
        i = self._index(i)
        out = []
        for cam, src in zip(self.rig, self.sources):
            r = self._readers.get(cam.name)
            if r is None:
                r = self._readers[cam.name] = src.reader()
            img = r.read(i)
            out.append(to_gray(img) if gray else img)
        return out

    def frames(self, start: int = 0, stop: int | None = None, step: int = 1, *,
               gray: bool = False) -> Iterator[tuple[int, list[np.ndarray]]]:
        """Yield ``(i, images)`` for ``i in range(start, stop, step)``, all cameras in sync.

        Opens its own decoder per camera (independent of :meth:`frame`), seeks once to
        ``start`` and then decodes forward; skipped frames (``step > 1``) are grabbed
        without colour conversion.  Decoders are released when the iterator ends or is
        closed.
        """
        if step < 1:
            raise ValueError(f"step must be >= 1, got {step}")
        stop = self.frame_count if stop is None else min(int(stop), self.frame_count)
        start = max(0, int(start))
        readers = []
        try:
            for src in self.sources:
                readers.append(src.reader())
            for i in range(start, stop, step):
                imgs = [r.read(i) for r in readers]
                yield i, ([to_gray(m) for m in imgs] if gray else imgs)
        finally:
            for r in readers:
                r.close()

    def plate(self, camera, *, gray: bool = False) -> np.ndarray | None:
        """The background plate of ``camera`` (name or index), BGR uint8, or None if none."""
        name = self.rig[camera].name
        if not self.plates or name not in self.plates:
            return None
        img = _read_image(self.plates[name], f"the background plate of camera '{name}'")
        cam = self.rig[name]
        if (img.shape[1], img.shape[0]) != cam.size:
            raise TakeError(f"{self.plates[name]}: the plate is {img.shape[1]}x{img.shape[0]} "
                            f"but camera '{name}' frames are {cam.width}x{cam.height}")
        return to_gray(img) if gray else img

    def close(self) -> None:
        """Release the decoders kept open by :meth:`frame`."""
        for r in self._readers.values():
            r.close()
        self._readers.clear()

    def __enter__(self) -> "Take":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"Take({str(self.path)!r}, {len(self.rig)} cameras, {self.frame_count} frames "
                f"at {self.fps:g} fps, plates={'yes' if self.plates else 'no'})")


# ---------------------------------------------------------------------- opening
def _find_calibration(take_dir: Path) -> Path:
    looked = []
    direct = take_dir / "calibration.toml"
    if direct.is_file():
        return direct
    looked.append("calibration.toml")
    for folder, label in ((take_dir / "calibration", "calibration/"),
                          (take_dir.parent / "calibration", "../calibration/")):
        looked.append(f"{label}*.toml, {label}*.qca.txt")
        if not folder.is_dir():
            continue
        for pattern in ("*.toml", "*.qca.txt"):
            found = sorted(p for p in folder.glob(pattern) if p.is_file())
            if len(found) == 1:
                return found[0]
            if len(found) > 1:
                raise TakeError(f"{folder}: several calibration files ({', '.join(p.name for p in found)}); "
                                f"keep one, or pass calibration=<file> to open_take")
    raise TakeError(f"{take_dir}: no calibration found (looked for {'; '.join(looked)}); "
                    f"add a calibration.toml or pass calibration=<file>")


def _read_take_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise TakeError(f"{path}: is not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TakeError(f"{path}: cannot be read ({exc})") from None


def _probe_video(path: Path, warnings: list) -> VideoSource:
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise TakeError(f"{path}: OpenCV cannot open this video (corrupt, truncated or an "
                            f"unsupported codec); re-encode it, e.g. as H.264 .mp4 or MJPG .avi")
        w = int(round(cap.get(cv2.CAP_PROP_FRAME_WIDTH)))
        h = int(round(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        if n <= 0 or w <= 0 or h <= 0:
            # Some containers do not record a frame count: count by decoding once.
            n = 0
            while cap.grab():
                n += 1
            if n == 0:
                raise TakeError(f"{path}: the video has no decodable frame; re-encode it")
            warnings.append(f"{path.name}: the container records no frame count; counted "
                            f"{n} frames by decoding")
            if w <= 0 or h <= 0:
                cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                ok, img = cap.read()
                if not ok:
                    raise TakeError(f"{path}: cannot decode the first frame; re-encode the video")
                h, w = img.shape[:2]
    finally:
        cap.release()
    return VideoSource(path=path, size=(w, h), frame_count=n,
                       fps=fps if math.isfinite(fps) and fps > 0 else 0.0)


def _probe_images(folder: Path) -> ImageSequence:
    numbered = []
    for p in folder.iterdir():
        if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS and p.stem.isdigit():
            numbered.append((int(p.stem), p))
    if not numbered:
        raise TakeError(f"{folder}: no numbered images (NNNNNN.png / .jpg) in this folder")
    numbered.sort()
    nums = [n for n, _ in numbered]
    if len(set(nums)) != len(nums):
        dup = sorted({n for n in nums if nums.count(n) > 1})[:5]
        raise TakeError(f"{folder}: several images carry the same frame number ({dup}); "
                        f"keep one file per frame")
    gaps = [a + 1 for a, b in zip(nums, nums[1:]) if b != a + 1]
    if gaps:
        raise TakeError(f"{folder}: frame numbers are not consecutive (first missing: {gaps[0]}); "
                        f"frames {nums[0]}..{nums[-1]} must all be present")
    files = tuple(p for _, p in numbered)
    size = _header_size(files[0], "the first image")
    return ImageSequence(path=folder, files=files, size=size, first_number=nums[0])


def _list_dir(folder: Path) -> list[Path]:
    return sorted(folder.iterdir()) if folder.is_dir() else []


def open_take(path, *, calibration=None, truncate: bool = False) -> Take:
    """Open a take folder (layout in the module docstring), reading headers only.

    Parameters
    ----------
    path : path-like
        The take folder.
    calibration : path-like or Rig, optional
        Overrides the calibration found in the folder (a relative path that does not
        exist from the working directory is tried relative to the take).
    truncate : bool
        When cameras have different frame counts, use the shortest (with a warning)
        instead of raising.

    Returns
    -------
    Take

    Raises
    ------
    TakeError
        Missing folder, no calibration, a calibrated camera without frames, sizes that
        disagree with the calibration (beyond encoder padding), frame counts that differ,
        unreadable videos or images, plates of the wrong size, a bad ``take.toml``.
    CalibrationError
        From the calibration reader.
    """
    take_dir = Path(path)
    if not take_dir.exists():
        raise TakeError(f"{take_dir}: take folder not found")
    if not take_dir.is_dir():
        raise TakeError(f"{take_dir}: is a file; pass the take folder (the one holding "
                        f"calibration.toml and videos/ or images/)")
    warnings: list[str] = []

    meta = {}
    meta_path = take_dir / "take.toml"
    if meta_path.is_file():
        meta = _read_take_toml(meta_path)
    fps = meta.get("fps")
    if fps is not None:
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
            raise TakeError(f"{meta_path}: fps must be a positive number, got {fps!r}")
        fps = float(fps)

    # -- calibration
    if isinstance(calibration, Rig):
        rig, calib_path = calibration, None
    else:
        if calibration is None:
            calib_path = _find_calibration(take_dir)
        else:
            calib_path = Path(calibration)
            if not calib_path.exists() and not calib_path.is_absolute() and (take_dir / calib_path).exists():
                calib_path = take_dir / calib_path
        rig = read_calibration(calib_path)

    # -- frame sources
    videos: dict[str, list[Path]] = {}
    for p in _list_dir(take_dir / "videos"):
        if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS:
            videos.setdefault(p.stem, []).append(p)
    image_dirs = {p.name: p for p in _list_dir(take_dir / "images") if p.is_dir()}
    chosen, missing = [], []
    for name in rig.names:
        vids = videos.get(name, [])
        if len(vids) > 1:
            raise TakeError(f"{take_dir / 'videos'}: camera '{name}' has several videos "
                            f"({', '.join(v.name for v in vids)}); keep one")
        if vids:
            if name in image_dirs:
                warnings.append(f"camera '{name}' has both videos/{vids[0].name} and images/{name}/; "
                                f"using the video")
            chosen.append(("video", vids[0]))
        elif name in image_dirs:
            chosen.append(("images", image_dirs[name]))
        else:
            missing.append(name)
    if missing:
        found_v = ", ".join(sorted(p.name for vs in videos.values() for p in vs)) or "none"
        found_i = ", ".join(sorted(image_dirs)) or "none"
        raise TakeError(
            f"{take_dir}: calibrated camera(s) {', '.join(missing)} have neither "
            f"videos/<camera>.<{'|'.join(e[1:] for e in VIDEO_EXTENSIONS)}> nor images/<camera>/; "
            f"found videos: {found_v}; image folders: {found_i}. Name each video or image "
            f"folder after its camera in {calib_path.name if calib_path else 'the calibration'} "
            f"({', '.join(rig.names)})")
    extra = sorted(set(videos) - set(rig.names)) + sorted(set(image_dirs) - set(rig.names) - set(videos))
    if extra:
        warnings.append(f"ignored footage of uncalibrated camera(s): {', '.join(extra)}")

    sources = [(_probe_video(p, warnings) if kind == "video" else _probe_images(p))
               for kind, p in chosen]

    # -- sizes against the calibration (encoder padding tolerated)
    cams = []
    for cam, src in zip(rig, sources):
        (W, H), (w, h) = cam.size, src.size
        if (w, h) == (W, H):
            cams.append(cam)
            continue
        if 0 <= W - w < PADDING_TOLERANCE_PX and 0 <= H - h < PADDING_TOLERANCE_PX:
            warnings.append(f"{src.path.name}: frames are {w}x{h}, the calibration says {W}x{H} "
                            f"for camera '{cam.name}'; taking it as encoder padding cropped at the "
                            f"right/bottom (K and the principal point unchanged)")
            cams.append(cam.with_size((w, h)))
            continue
        raise TakeError(f"{src.path}: frames are {w}x{h} but the calibration "
                        f"({calib_path or 'given rig'}) says camera '{cam.name}' is {W}x{H}; use "
                        f"footage at the calibrated size, or a calibration for this size "
                        f"(Camera.scaled for a resized video)")
    rig = Rig(tuple(cams))

    # -- frame counts
    counts = {cam.name: src.frame_count for cam, src in zip(rig, sources)}
    n = min(counts.values())
    if len(set(counts.values())) > 1:
        listing = ", ".join(f"{k}: {v}" for k, v in counts.items())
        if not truncate:
            raise TakeError(f"{take_dir}: cameras have different frame counts ({listing}); the "
                            f"footage is not trimmed to one synchronised range. Trim it, or open "
                            f"the take with truncate=True to use the first {n} frames")
        warnings.append(f"frame counts differ ({listing}); using the first {n} frames")
    starts = {s.first_number for s in sources if isinstance(s, ImageSequence)}
    if len(starts) > 1:
        warnings.append(f"image numbering starts at different numbers across cameras "
                        f"({sorted(starts)}); frames are paired by position, not by number")

    # -- fps
    if fps is None:
        rates = [s.fps for s in sources if isinstance(s, VideoSource) and s.fps > 0]
        if rates:
            fps = rates[0]
            if max(rates) - min(rates) > 1e-3 * fps:
                warnings.append(f"videos disagree on the frame rate ({sorted(set(rates))}); "
                                f"using {fps:g} fps (set fps in take.toml to choose)")
        else:
            fps = DEFAULT_FPS
            warnings.append(f"no frame rate known (no take.toml fps, no video); assuming "
                            f"{DEFAULT_FPS:g} fps")

    # -- background plates
    plates = None
    bg = take_dir / "background"
    if bg.is_dir():
        plates = {}
        for cam in rig:
            cands = [bg / f"{cam.name}{ext}" for ext in IMAGE_EXTENSIONS]
            cands = [p for p in cands if p.is_file()]
            if not cands:
                warnings.append(f"no background plate for camera '{cam.name}' in {bg}")
                continue
            p = cands[0]
            size = _header_size(p, f"the background plate of camera '{cam.name}'")
            if size != cam.size:
                raise TakeError(f"{p}: the background plate is {size[0]}x{size[1]} but camera "
                                f"'{cam.name}' frames are {cam.width}x{cam.height}; the plate must "
                                f"be a frame of the empty scene at the footage's size")
            plates[cam.name] = p
        plates = plates or None

    gt = take_dir / "ground_truth"
    return Take(path=take_dir, rig=rig, fps=float(fps), frame_count=int(n),
                sources=tuple(sources), plates=plates, warnings=warnings,
                ground_truth_dir=gt if gt.is_dir() else None,
                calibration_path=calib_path, metadata=dict(meta))
