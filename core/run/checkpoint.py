"""Per-take checkpoints: a killed run resumes where it stopped (``mocap run --resume``).

A run that processes a take frame by frame keeps its finished per-frame results in
``OUT/.checkpoint/``::

    OUT/.checkpoint/manifest.json              config hash, take identity, chunk size
    OUT/.checkpoint/chunk_000000_000025.npz    results of frames [0, 25), one file per chunk

Each chunk is written to a temporary file in the same folder and renamed over its final
name (``os.replace``, atomic on POSIX and Windows), so a run killed at any instant (even
``kill -9``) leaves only complete chunks: a resume loses at most the frames of the chunk
that was being filled.  A chunk file holds, for every frame ``f`` of the chunk and every
array ``name`` given to :meth:`Checkpoint.save`, the array under the key ``"<f>/<name>"``
(no pickles: numbers, booleans and strings only, so ``np.load(allow_pickle=False)`` reads
it and the values come back bitwise equal).

The manifest records a hash of the configuration and the take's identity (the names and
sizes of its calibration, footage and plates, and a hash of the calibration's bytes).  A
resume with a different configuration or a different take refuses with a
:class:`CheckpointError` that says which differs and what to do, instead of mixing the
results of two runs.  :meth:`Checkpoint.finalise` removes the folder once the final
outputs are written.

Chunk boundaries are fixed frame numbers (multiples of ``chunk_frames`` counted from the
first frame processed), not "wherever the run was killed": a stage that carries state from
frame to frame (a warm start) restarts it at each chunk boundary in every run, so a
resumed run, an uninterrupted run and a run whose chunks were spread over several Dask
workers compute exactly the same thing (see :mod:`.batch`).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..errors import MocapError

__all__ = ["Checkpoint", "MemoryCheckpoint", "CheckpointError", "config_hash", "take_identity", "frame_chunks",
           "run_chunked",
           "atomic_write_bytes", "CHECKPOINT_DIR"]

CHECKPOINT_DIR = ".checkpoint"
_MANIFEST = "manifest.json"
_FORMAT = "mocap.checkpoint"
_VERSION = 1
_CHUNK_RE = re.compile(r"^chunk_(\d+)_(\d+)\.npz$")


class CheckpointError(MocapError):
    """A checkpoint cannot be used (another config or take, or a damaged folder)."""


# ---------------------------------------------------------------------- helpers
def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and
    ``os.replace``: readers see the old file or the new one, never a partial one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def config_hash(config) -> str:
    """SHA-256 (hex) of a configuration: a :class:`~.config.Config` (its ``to_dict()``), a
    plain dict, or None (the hash of ``{}``).  Key order does not matter."""
    if config is None:
        data = {}
    elif hasattr(config, "to_dict"):
        data = config.to_dict()
    else:
        data = dict(config)
    text = json.dumps(data, sort_keys=True, default=repr, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _file_digest(path: Path, block: int = 1 << 16) -> str:
    """Hash of a file's size, first and last ``block`` bytes (cheap, catches re-encodes)."""
    h = hashlib.sha256()
    size = path.stat().st_size
    h.update(str(size).encode())
    with open(path, "rb") as f:
        h.update(f.read(block))
        if size > 2 * block:
            f.seek(size - block)
            h.update(f.read(block))
    return h.hexdigest()


def take_identity(take_path) -> dict:
    """What identifies a take folder's input: ``{"name", "files": {relpath: size},
    "digest"}`` over the calibration, ``take.toml``, ``videos/``, ``images/`` and
    ``background/`` (sizes of every file, the first/last 64 KiB of calibration, videos
    and plates).  Ground truth and outputs are not part of it."""
    root = Path(take_path)
    files: dict[str, int] = {}
    h = hashlib.sha256()
    for p in sorted(root.glob("*")):
        if p.is_file() and p.suffix.lower() in (".toml", ".txt", ".yml", ".yaml", ".xml"):
            files[p.name] = p.stat().st_size
            h.update(p.name.encode() + _file_digest(p).encode())
    for sub in ("calibration", "videos", "images", "background"):
        d = root / sub
        if not d.is_dir():
            continue
        for p in sorted(d.rglob("*")):
            if not p.is_file():
                continue
            rel = p.relative_to(root).as_posix()
            files[rel] = p.stat().st_size
            if sub != "images":  # one digest per video / plate; image folders: sizes only
                h.update(rel.encode() + _file_digest(p).encode())
    h.update(json.dumps(files, sort_keys=True).encode())
    return {"name": root.resolve().name, "files": len(files), "digest": h.hexdigest()}


def frame_chunks(frames, chunk_frames: int) -> list[list[int]]:
    """Split an increasing frame list into consecutive chunks of ``chunk_frames``
    (counted from its first frame; the last chunk may be shorter)."""
    frames = [int(f) for f in frames]
    if chunk_frames < 1:
        raise CheckpointError(f"chunk_frames must be >= 1, got {chunk_frames}")
    return [frames[i:i + chunk_frames] for i in range(0, len(frames), chunk_frames)]


def run_chunked(ckpt: "Checkpoint", frames, process_chunk, *, on_chunk=None) -> int:
    """Run ``process_chunk`` over the chunks of ``frames`` not yet in ``ckpt``; return the
    number of frames taken from the checkpoint.

    ``process_chunk(chunk, previous) -> list of {name: array}`` (one per frame of
    ``chunk``) gets ``previous``: the arrays saved for the last frame of the chunk before
    (None for the first chunk), *as read back from the checkpoint*, in a fresh run as in a
    resumed one.  A stage that carries state across frames (the tracker's pose and motion)
    restarts each chunk from what the checkpoint holds of the frames before it and nothing
    else; then an interrupted-and-resumed run computes exactly what an uninterrupted one
    does.  ``on_chunk(chunk)`` is called after
    each chunk (done or skipped), e.g. for a progress bar.
    """
    resumed = 0
    previous = None
    for chunk in frame_chunks(frames, ckpt.chunk_frames):
        if all(f in ckpt for f in chunk):
            resumed += len(chunk)
        else:
            records = list(process_chunk(chunk, previous))
            if len(records) != len(chunk):
                raise CheckpointError(f"process_chunk returned {len(records)} records for {len(chunk)} frames")
            for f, rec in zip(chunk, records):
                ckpt.save(f, rec)
            ckpt.flush()
        previous = ckpt.load(chunk[-1])
        if on_chunk is not None:
            on_chunk(chunk)
    return resumed


def _check_array(name: str, value) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "biufcU":
        raise CheckpointError(f"checkpoint array '{name}' has dtype {arr.dtype}; only numbers, "
                              f"booleans and strings can be checkpointed")
    if "/" in name:
        raise CheckpointError(f"checkpoint array name '{name}' must not contain '/'")
    return arr


# ---------------------------------------------------------------------- the checkpoint
class Checkpoint:
    """The checkpoint folder of one take's run (see the module docstring).

    Use :meth:`open`; then :meth:`completed_frames`, :meth:`save` (buffers a frame),
    :meth:`flush` (writes the buffered frames as one chunk; called by :meth:`save` when a
    chunk is full), :meth:`load`, and :meth:`finalise` after the final outputs exist.
    Several processes may write different chunks of one checkpoint at once (each chunk is
    its own file); the manifest is written once, by :meth:`open`.
    """

    def __init__(self, folder: Path, manifest: dict, resumed: bool):
        self.folder = Path(folder)
        self.manifest = manifest
        self.resumed = resumed
        self.chunk_frames = int(manifest["chunk_frames"])
        self._buffer: dict[int, dict[str, np.ndarray]] = {}
        self._index: dict[int, Path] | None = None
        self._cache: dict[Path, dict] = {}

    # -- opening
    @classmethod
    def open(cls, out_dir, config, take_path, *, resume: bool = False, chunk_frames: int = 25,
             folder_name: str = CHECKPOINT_DIR) -> "Checkpoint":
        """Open (``resume=True``) or start afresh the checkpoint in ``out_dir/.checkpoint``.

        Parameters
        ----------
        out_dir : path-like
            The run's output folder.
        config : Config, dict or None
            The run's configuration; its :func:`config_hash` goes into the manifest.
        take_path : path-like
            The take folder; its :func:`take_identity` goes into the manifest.
        resume : bool
            False: remove any earlier checkpoint and start empty.  True: keep the earlier
            one when its config and take match (raise :class:`CheckpointError` when they
            do not); start empty when there is none.
        chunk_frames : int
            Frames per chunk file (a new checkpoint); a resumed one keeps its own.
        """
        folder = Path(out_dir) / folder_name
        want = {"format": _FORMAT, "version": _VERSION, "config_hash": config_hash(config),
                "take": take_identity(take_path), "take_path": str(Path(take_path).resolve()),
                "chunk_frames": int(chunk_frames)}
        if chunk_frames < 1:
            raise CheckpointError(f"chunk_frames must be >= 1, got {chunk_frames}")
        mpath = folder / _MANIFEST
        if resume and mpath.is_file():
            try:
                have = json.loads(mpath.read_text(encoding="utf-8"))
                if not isinstance(have, dict) or have.get("format") != _FORMAT:
                    raise ValueError("not a checkpoint manifest")
            except (OSError, ValueError) as exc:
                raise CheckpointError(f"{mpath}: the checkpoint manifest is damaged ({exc}); delete "
                                      f"{folder} and run again without --resume") from None
            if have.get("version") != _VERSION:
                raise CheckpointError(f"{mpath}: checkpoint version {have.get('version')!r} was written "
                                      f"by another version of the tool; delete {folder} and run again "
                                      f"without --resume")
            if have.get("take") != want["take"]:
                raise CheckpointError(
                    f"{folder}: this checkpoint belongs to take {have.get('take_path')!r} "
                    f"({have.get('take', {}).get('files')} files), not to {want['take_path']!r} as it is now "
                    f"(another take, or its files changed); run without --resume to start over, "
                    f"or pass the take it was made from")
            if have.get("config_hash") != want["config_hash"]:
                raise CheckpointError(
                    f"{folder}: this checkpoint was made with another configuration (hash "
                    f"{str(have.get('config_hash'))[:12]}, now {want['config_hash'][:12]}); resume with "
                    f"the same --config / --set options, or run without --resume to start over")
            return cls(folder, have, resumed=True)
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        atomic_write_bytes(mpath, (json.dumps(want, indent=1) + "\n").encode("utf-8"))
        return cls(folder, want, resumed=False)

    # -- reading
    def _scan(self) -> dict[int, Path]:
        if self._index is None:
            index: dict[int, Path] = {}
            for p in sorted(self.folder.glob("chunk_*.npz")):
                if not _CHUNK_RE.match(p.name):
                    continue
                try:
                    with np.load(p, allow_pickle=False) as z:
                        frames = [int(v) for v in z["__frames__"]]
                except Exception:  # a damaged chunk (disk full, foreign file): redo its frames
                    continue
                for f in frames:
                    index[f] = p
            self._index = index
        return self._index

    def completed_frames(self) -> list[int]:
        """Frame numbers whose results are on disk (or buffered), increasing."""
        return sorted(set(self._scan()) | set(self._buffer))

    def __contains__(self, frame: int) -> bool:
        return int(frame) in self._buffer or int(frame) in self._scan()

    def load(self, frame: int) -> dict[str, np.ndarray]:
        """The arrays saved for ``frame`` (as given to :meth:`save`, bitwise equal)."""
        frame = int(frame)
        if frame in self._buffer:
            return dict(self._buffer[frame])
        path = self._scan().get(frame)
        if path is None:
            raise CheckpointError(f"{self.folder}: frame {frame} is not in the checkpoint")
        data = self._cache.get(path)
        if data is None:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            self._cache = {path: data}  # keep one chunk: frames are read in order
        prefix = f"{frame}/"
        return {k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)}

    # -- writing
    def save(self, frame: int, arrays: dict) -> None:
        """Buffer the results of ``frame`` (``{name: array}``); written with its chunk."""
        self._buffer[int(frame)] = {k: _check_array(k, v) for k, v in arrays.items()}
        if len(self._buffer) >= self.chunk_frames:
            self.flush()

    def flush(self) -> Path | None:
        """Write the buffered frames as one chunk file (atomically); None if none buffered."""
        if not self._buffer:
            return None
        frames = sorted(self._buffer)
        payload = {"__frames__": np.asarray(frames, dtype=np.int64)}
        for f in frames:
            for k, v in self._buffer[f].items():
                payload[f"{f}/{k}"] = v
        path = self.folder / f"chunk_{frames[0]:06d}_{frames[-1] + 1:06d}.npz"
        import io

        bio = io.BytesIO()
        np.savez(bio, **payload)
        atomic_write_bytes(path, bio.getvalue())
        if self._index is not None:
            for f in frames:
                self._index[f] = path
        self._cache.pop(path, None)
        self._buffer.clear()
        return path

    def finalise(self) -> None:
        """Remove the checkpoint folder (call after the final outputs are written)."""
        self._buffer.clear()
        self._cache.clear()
        shutil.rmtree(self.folder, ignore_errors=True)

    def __repr__(self) -> str:
        return (f"Checkpoint({str(self.folder)!r}, {len(self.completed_frames())} frames done, "
                f"chunk {self.chunk_frames}{', resumed' if self.resumed else ''})")


class MemoryCheckpoint(Checkpoint):
    """The same interface kept in memory only (no resume): for runs that opt out of
    checkpointing, and as the baseline when measuring the checkpoint's cost."""

    def __init__(self, chunk_frames: int = 25):
        super().__init__(Path("<memory>"), {"chunk_frames": int(chunk_frames)}, resumed=False)
        self._index = {}
        self._store: dict[int, dict[str, np.ndarray]] = {}

    def _scan(self) -> dict[int, Path]:
        return {f: self.folder for f in self._store}

    def load(self, frame: int) -> dict[str, np.ndarray]:
        frame = int(frame)
        if frame in self._buffer:
            return dict(self._buffer[frame])
        if frame not in self._store:
            raise CheckpointError(f"frame {frame} is not in the in-memory checkpoint")
        return dict(self._store[frame])

    def flush(self) -> Path | None:
        self._store.update(self._buffer)
        self._buffer.clear()
        return None

    def finalise(self) -> None:
        self._buffer.clear()
        self._store.clear()
