"""Crash-safe episode storage (DESIGN.md section 6, format_version 1) and session helpers.

Layout of one episode::

    <session>/episode_000015/
      telemetry.npz      t_ns (T,) int64; qpos (T, D) float32; qvel (T, D) float32;
                         action (T, A) float32; ts_<source> (T,) int64 capture stamps used
                         (-1: source had no sample); tshi_<source> (T,) int64 the later
                         bracketing stamp of an interpolated source; sync_is_valid (T,) bool;
                         sync_max_diff_ms (T,) float32; sync_reasons (T,) str (";"-joined);
                         tactile_<name> (T, ...)
      cam_<camera>.mp4   libx264 yuv420p, constant frame rate, frame k <-> row k
      camera_info.json   {camera: {width, height, fps, K, D, distortion_model, serial, frame_id}}
      metadata.json      task, ids, duration, timesteps, preset, hardware, rates, codec, ...
      manifest.json      files (size, sha256), frame count, per-camera frames/drops,
                         format_version, complete

``EpisodeWriter`` writes into ``episode_NNNNNN.partial/`` and renames on ``close()``. Rows are
buffered in memory and handed, every ``chunk_rows`` rows, to a background thread that writes
``telemetry.chunks/NNNNNN.npz`` atomically (tmp + fsync + rename), so a SIGKILL leaves a
readable prefix. Images go to one encoder process per camera (``teledex.storage.video``);
``add_frame`` does no encoding and no disk I/O on the caller's thread.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import fcntl
import hashlib
import json
import os
import platform
import queue
import re
import shutil
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from teledex.hardware.errors import EpisodeError, PresetError
from teledex.storage.video import EncoderStats, VideoEncoder, VideoSettings, read_frame
from teledex.sync.clock import wall_anchor
from teledex.sync.timesync import SyncBundle

__all__ = [
    "CHUNKS_DIR",
    "FORMAT_VERSION",
    "CameraSpec",
    "EpisodeReader",
    "EpisodeWriter",
    "check_resume",
    "create_session",
    "episode_dir_name",
    "find_episodes",
    "next_episode_index",
    "read_chunks",
    "session_dir_name",
    "sha256_file",
    "write_manifest",
    "write_session_info",
    "writer_alive",
]

FORMAT_VERSION = 1
CHUNKS_DIR = "telemetry.chunks"
LOCK_FILE = ".writer.lock"
SESSION_FILE = "session.json"
EPISODE_RE = re.compile(r"^episode_(\d{6,})(\.partial)?$")
SESSION_FMT = "session_%Y-%m-%d_%H-%M-%S"
NO_STAMP = -1  # ts_<source> value when a source had no sample for the frame


# -- small file helpers ------------------------------------------------------------------


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _savez(f: Any, arrays: Mapping[str, np.ndarray]) -> None:
    kw: dict[str, Any] = dict(arrays)
    np.savez(f, **kw)


def _savez_atomic(path: Path, arrays: Mapping[str, np.ndarray], fsync: bool = True) -> None:
    """Write ``arrays`` to ``path`` (npz) via a tmp file and rename; raises EpisodeError naming it."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            _savez(f, arrays)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
        if fsync:
            _fsync_dir(path.parent)
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        why = "disk full" if e.errno == errno.ENOSPC else (e.strerror or str(e))
        raise EpisodeError(f"{path}: write failed: {why}") from e


def _write_json_atomic(path: Path, obj: Any, fsync: bool = True) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(obj, f, indent=2, sort_keys=False, default=_json_default)
            f.write("\n")
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        why = "disk full" if e.errno == errno.ENOSPC else (e.strerror or str(e))
        raise EpisodeError(f"{path}: write failed: {why}") from e


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "__dataclass_fields__"):
        return asdict(o)
    if isinstance(o, set | frozenset | tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _read_json(path: Path) -> Any:
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as e:
        raise EpisodeError(f"{path}: unreadable JSON: {e}") from e


def sha256_file(path: str | os.PathLike[str]) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def episode_dir_name(index: int, partial: bool = False) -> str:
    """``episode_000015`` (or ``episode_000015.partial``)."""
    return f"episode_{index:06d}" + (".partial" if partial else "")


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "numpy": np.__version__}
    try:
        from importlib.metadata import version

        out["teledex"] = version("open-teledex")
    except Exception:
        out["teledex"] = "unknown"
    try:
        import av

        out["av"] = str(av.__version__)
    except Exception:
        pass
    return out


# -- cameras -----------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraSpec:
    """One recorded camera. ``width``/``height`` px, ``fps`` Hz, ``K`` 3x3 intrinsics (px),
    ``D`` distortion coefficients for ``distortion_model``, ``frame_id`` the optical frame.
    ``source``: the sync source whose ``ts_<source>`` column holds this camera's per-frame
    capture stamps (default: ``cam_<name>`` or ``<name>`` when that is one of the sources);
    stored in ``metadata.json`` as ``camera_sources``."""

    name: str
    width: int
    height: int
    fps: float
    K: tuple[tuple[float, ...], ...] | None = None
    D: tuple[float, ...] = ()
    distortion_model: str = "plumb_bob"
    serial: str = ""
    frame_id: str = ""
    source: str = ""

    @property
    def file(self) -> str:
        return f"cam_{self.name}.mp4"

    def info(self) -> dict[str, Any]:
        """The ``camera_info.json`` entry."""
        K = None if self.K is None else [list(map(float, r)) for r in np.asarray(self.K).reshape(3, 3)]
        return {
            "width": int(self.width),
            "height": int(self.height),
            "fps": float(self.fps),
            "K": K,
            "D": [float(x) for x in self.D],
            "distortion_model": self.distortion_model,
            "serial": self.serial,
            "frame_id": self.frame_id or f"{self.name}_optical_frame",
            "file": self.file,
        }

    @classmethod
    def coerce(cls, obj: CameraSpec | Mapping[str, Any], name: str | None = None) -> CameraSpec:
        if isinstance(obj, CameraSpec):
            return obj
        d = dict(obj)
        if name is not None:
            d.setdefault("name", name)
        d.pop("file", None)
        if d.get("K") is not None:
            d["K"] = tuple(tuple(float(x) for x in r) for r in np.asarray(d["K"], dtype=float).reshape(3, 3))
        d["D"] = tuple(float(x) for x in d.get("D", ()) or ())
        return cls(**d)


def _camera_source(cam: CameraSpec, sources: Sequence[str]) -> str | None:
    """The source whose ``ts_<source>`` holds ``cam``'s per-frame capture stamps, or None."""
    if cam.source:
        if cam.source not in sources:
            raise ValueError(f"camera {cam.name!r}: source {cam.source!r} is not one of the sources {list(sources)}")
        return cam.source
    for cand in (f"cam_{cam.name}", cam.name, f"camera_{cam.name}"):
        if cand in sources:
            return cand
    return None


# -- the chunked row buffer --------------------------------------------------------------


class _Chunk:
    """Preallocated rows for one telemetry chunk."""

    def __init__(self, rows: int, row0: int, d: int, a: int, sources: Sequence[str]) -> None:
        self.rows = rows
        self.row0 = row0
        self.n = 0
        self.t_ns = np.zeros(rows, np.int64)
        self.qpos = np.zeros((rows, d), np.float32)
        self.qvel = np.zeros((rows, d), np.float32)
        self.action = np.zeros((rows, a), np.float32)
        self.ts = {s: np.full(rows, NO_STAMP, np.int64) for s in sources}
        self.tshi = {s: np.full(rows, NO_STAMP, np.int64) for s in sources}
        self.valid = np.zeros(rows, bool)
        self.max_diff = np.zeros(rows, np.float32)
        self.reasons: list[str] = []
        self.tactile: dict[str, np.ndarray] = {}

    def arrays(self, bracketed: Iterable[str]) -> dict[str, np.ndarray]:
        n = self.n
        out: dict[str, np.ndarray] = {
            "t_ns": self.t_ns[:n],
            "qpos": self.qpos[:n],
            "qvel": self.qvel[:n],
            "action": self.action[:n],
        }
        for s, v in self.ts.items():
            out[f"ts_{s}"] = v[:n]
        for s in bracketed:
            out[f"tshi_{s}"] = self.tshi[s][:n]
        out["sync_is_valid"] = self.valid[:n]
        out["sync_max_diff_ms"] = self.max_diff[:n]
        out["sync_reasons"] = np.array(self.reasons[:n], dtype=str) if n else np.zeros(0, dtype="<U1")
        for name, v in self.tactile.items():
            out[f"tactile_{name}"] = v[:n]
        out["row0"] = np.array(self.row0, np.int64)
        return out


def _consolidate(parts: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate chunk dicts; a ``tshi_<s>`` missing from early chunks is filled from ``ts_<s>``."""
    keys: list[str] = []
    for p in parts:
        for k in p:
            if k != "row0" and k not in keys:
                keys.append(k)
    out: dict[str, np.ndarray] = {}
    for k in keys:
        cols = []
        for p in parts:
            if k in p:
                cols.append(np.asarray(p[k]))
            elif k.startswith("tshi_") and f"ts_{k[5:]}" in p:
                cols.append(np.asarray(p[f"ts_{k[5:]}"]))
            else:
                raise EpisodeError(f"telemetry chunks disagree: key {k!r} missing from a chunk")
        if k == "sync_reasons":
            out[k] = np.concatenate([c.astype(str) for c in cols]) if cols else np.zeros(0, "<U1")
        else:
            out[k] = np.concatenate(cols, axis=0)
    return out


def read_chunks(chunks_dir: str | os.PathLike[str]) -> tuple[dict[str, np.ndarray], int, str | None]:
    """Read the contiguous readable prefix of ``telemetry.chunks/``.

    Returns (telemetry dict, number of chunks used, why reading stopped early or None). A
    chunk that is unreadable, out of sequence or not starting at the expected row ends the
    prefix.
    """
    d = Path(chunks_dir)
    files = sorted(p for p in d.glob("*.npz") if p.stem.isdigit()) if d.is_dir() else []
    parts: list[dict[str, np.ndarray]] = []
    row = 0
    stop: str | None = None
    for i, f in enumerate(files, start=1):
        if int(f.stem) != i:
            stop = f"chunk {i:06d}.npz missing (next is {f.name})"
            break
        try:
            with np.load(f, allow_pickle=False) as z:
                part = {k: z[k] for k in z.files}
        except Exception as e:
            stop = f"{f.name} unreadable: {e}"
            break
        if int(part.get("row0", -1)) != row:
            stop = f"{f.name} starts at row {int(part.get('row0', -1))}, expected {row}"
            break
        parts.append(part)
        row += len(part["t_ns"])
    if not parts:
        return {}, 0, stop
    return _consolidate(parts), len(parts), stop


# -- writer ------------------------------------------------------------------------------


class EpisodeWriter:
    """Write one episode, crash-safe. See the module docstring for the layout.

    ``out_dir``: the session directory. ``sources``: source names whose capture stamps are
    stored (``ts_<source>``). ``joint_names``: qpos order (D = len). ``cameras``:
    ``CameraSpec`` or mappings (``{"name", "width", "height", "fps", "K", ...}``).
    ``metadata``: caller's part of ``metadata.json`` - expected keys ``task``, ``preset``
    (resolved), ``hardware`` ({"arm": {"type", "dof"}, "hand": {...}}), ``control_hz``,
    ``record_hz``, ``sync`` (``TimeSyncManager.settings()``), ``calibration``; any others are
    kept. ``chunk_rows``: rows per telemetry chunk (what a crash can lose at most).
    ``queue_frames``: encoder ring size per camera (default 2 s of frames).
    Call ``add_frame`` from one thread (the recording loop); ``status()`` may be read from another.
    """

    def __init__(
        self,
        out_dir: str | os.PathLike[str],
        session_id: str,
        episode_index: int,
        sources: Sequence[str],
        joint_names: Sequence[str],
        cameras: Sequence[CameraSpec | Mapping[str, Any]] = (),
        metadata: Mapping[str, Any] | None = None,
        *,
        chunk_rows: int = 30,
        action_dim: int | None = None,
        queue_frames: int | None = None,
        video_settings: VideoSettings | None = None,
        fsync: bool = True,
        mp_context: str = "spawn",
    ) -> None:
        if chunk_rows < 1:
            raise ValueError("chunk_rows must be >= 1")
        self.session_dir = Path(out_dir)
        self.session_id = session_id
        self.episode_index = int(episode_index)
        self.name = episode_dir_name(self.episode_index)
        self.sources = tuple(sources)
        self.joint_names = tuple(joint_names)
        self.dof = len(self.joint_names)
        self.action_dim = self.dof if action_dim is None else int(action_dim)
        self.cameras = [CameraSpec.coerce(c) for c in cameras]
        self.camera_sources = {c.name: _camera_source(c, self.sources) for c in self.cameras}
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"{self.name}: duplicate camera names {names}")
        self.user_metadata = dict(metadata or {})
        self.chunk_rows = int(chunk_rows)
        self.video_settings = video_settings or VideoSettings()
        self.fsync = fsync
        self.final_dir = self.session_dir / self.name
        self.partial_dir = self.session_dir / episode_dir_name(self.episode_index, partial=True)
        if self.final_dir.exists() or self.partial_dir.exists():
            raise EpisodeError(f"{self.final_dir}: episode already exists (pick the next index)")
        self.chunks_dir = self.partial_dir / CHUNKS_DIR
        try:
            self.chunks_dir.mkdir(parents=True)
        except OSError as e:
            raise EpisodeError(f"{self.partial_dir}: cannot create: {e.strerror or e}") from e
        self._lock_path = self.partial_dir / LOCK_FILE
        self._lock_fd = os.open(self._lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        fcntl.flock(self._lock_fd, fcntl.LOCK_SH)

        self.n_frames = 0
        self.dropped_frames = 0
        self.valid_frames = 0
        self.chunks_written = 0
        self._bracketed: set[str] = set()
        self._tactile_shapes: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
        self._last_t: int | None = None
        self._t_first: int | None = None
        self._chunk = self._new_chunk()
        self._error: EpisodeError | None = None
        self._closed = False
        self._final_path: Path | None = None
        self.encoder_stats: dict[str, EncoderStats] = {}
        self.anchor = wall_anchor()
        self.started_unix_ns = self.anchor["unix_ns"]

        self._write_json(self.partial_dir / "camera_info.json", self._camera_info())
        self._write_json(self.partial_dir / "metadata.json", self._metadata(final=False))

        self._q: queue.Queue[dict[str, np.ndarray] | None] = queue.Queue()
        self._flusher = threading.Thread(target=self._flush_loop, name=f"{self.name}-flush", daemon=True)
        self._flusher.start()

        self.encoders: dict[str, VideoEncoder] = {}
        try:
            for cam in self.cameras:
                qf = queue_frames or max(4, int(round(2 * cam.fps)))
                self.encoders[cam.name] = VideoEncoder(
                    self.partial_dir / cam.file,
                    cam.width,
                    cam.height,
                    cam.fps,
                    name=cam.name,
                    queue_frames=qf,
                    settings=self.video_settings,
                    lock_path=self._lock_path,
                    mp_context=mp_context,
                    wait=False,
                )
            for enc in self.encoders.values():
                enc.wait_ready()
        except Exception:
            for enc in self.encoders.values():
                enc.abort()
            self._q.put(None)
            self._flusher.join(5)
            raise

    # -- context manager -----------------------------------------------------------------

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abandon()

    # -- writing -------------------------------------------------------------------------

    def _new_chunk(self) -> _Chunk:
        c = _Chunk(self.chunk_rows, self.n_frames, self.dof, self.action_dim, self.sources)
        for name, (shape, dtype) in self._tactile_shapes.items():
            c.tactile[name] = np.zeros((self.chunk_rows, *shape), dtype)
        return c

    def _write_json(self, path: Path, obj: Any) -> None:
        _write_json_atomic(path, obj, self.fsync)

    def _flush_loop(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            if self._error is not None:
                continue  # keep what is on disk; later chunks are lost with the error reported
            idx = self.chunks_written + 1
            path = self.chunks_dir / f"{idx:06d}.npz"
            try:
                _savez_atomic(path, item, self.fsync)
                self.chunks_written = idx
            except EpisodeError as e:
                self._error = e
            except Exception as e:  # never let the thread die silently
                self._error = EpisodeError(f"{path}: write failed: {e}")

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise EpisodeError(
                f"{self.name}: {self._error} ({self.chunks_written} chunk(s) written before are kept)"
            )

    def _hand_off_chunk(self) -> None:
        if self._chunk.n:
            self._q.put(self._chunk.arrays(sorted(self._bracketed)))
        self._chunk = self._new_chunk()

    def add_frame(
        self,
        t_ns: int,
        qpos: np.ndarray,
        qvel: np.ndarray,
        action: np.ndarray,
        stamps: Mapping[str, int] | None = None,
        bundle: SyncBundle | None = None,
        images: Mapping[str, np.ndarray] | None = None,
        tactile: Mapping[str, np.ndarray] | None = None,
    ) -> bool:
        """Append one frame (row). Cheap: copies into buffers, no encoding or disk I/O here.

        ``t_ns`` frame time (ns, our monotonic clock; normally the camera capture time),
        strictly increasing. ``qpos``/``qvel`` (D,), ``action`` (A,). ``stamps``: {source:
        capture ns} (default ``bundle.stamps``). ``bundle``: the frame's ``SyncBundle`` (None:
        valid, max_diff computed from ``stamps``). ``images``: {camera: (H, W, 3) uint8 RGB}
        for every camera. ``tactile``: {name: array}, same shapes every frame.

        Returns False - and stores nothing - when a camera's encoder ring is full (the drop is
        counted), so row k and video frame k always belong together. Raises EpisodeError if a
        chunk write failed earlier or an encoder process died; ValueError on bad input.
        """
        if self._closed:
            raise EpisodeError(f"{self.name}: add_frame() after close()")
        self._raise_if_failed()
        i = self.n_frames
        t = int(t_ns)
        if self._last_t is not None and t <= self._last_t:
            raise ValueError(f"{self.name}: frame {i}: t_ns {t} is not after the previous {self._last_t}")
        imgs = images or {}
        if set(imgs) != set(self.encoders):
            raise ValueError(
                f"{self.name}: frame {i}: images for {sorted(imgs)}, expected cameras {sorted(self.encoders)}"
            )
        for cam, enc in self.encoders.items():
            if not enc.alive():
                raise EpisodeError(
                    f"{self.name}: camera {cam!r}: video encoder process died (exit code {enc.exitcode()})"
                )
        full = [cam for cam, enc in self.encoders.items() if not enc.has_space()]
        if full:
            for cam in full:
                self.encoders[cam].count_drop()
            self.dropped_frames += 1
            return False
        q = np.asarray(qpos, dtype=np.float32)
        dq = np.asarray(qvel, dtype=np.float32)
        a = np.asarray(action, dtype=np.float32)
        if q.shape != (self.dof,) or dq.shape != (self.dof,) or a.shape != (self.action_dim,):
            raise ValueError(
                f"{self.name}: frame {i}: qpos/qvel must be ({self.dof},) and action ({self.action_dim},), "
                f"got {q.shape}, {dq.shape}, {a.shape}"
            )
        st = dict(bundle.stamps) if stamps is None and bundle is not None else dict(stamps or {})
        unknown = set(st) - set(self.sources)
        if unknown:
            raise ValueError(f"{self.name}: frame {i}: stamps for unknown sources {sorted(unknown)}")
        tac = tactile or {}
        for name, v in tac.items():
            arr = np.asarray(v)
            if name not in self._tactile_shapes:
                if i > 0:
                    raise ValueError(f"{self.name}: frame {i}: tactile stream {name!r} appeared mid-episode")
                self._tactile_shapes[name] = (arr.shape, arr.dtype)
                self._chunk.tactile[name] = np.zeros((self.chunk_rows, *arr.shape), arr.dtype)
            elif arr.shape != self._tactile_shapes[name][0]:
                raise ValueError(
                    f"{self.name}: frame {i}: tactile {name!r} shape {arr.shape}, "
                    f"expected {self._tactile_shapes[name][0]}"
                )
        if set(tac) != set(self._tactile_shapes):
            raise ValueError(
                f"{self.name}: frame {i}: tactile streams {sorted(tac)}, expected {sorted(self._tactile_shapes)}"
            )
        for cam, enc in self.encoders.items():
            img = imgs[cam]
            if not enc.put(img):  # cannot happen after has_space(), but never misalign rows
                raise EpisodeError(f"{self.name}: frame {i}: camera {cam!r} ring refused a frame")

        c = self._chunk
        r = c.n
        c.t_ns[r] = t
        c.qpos[r] = q
        c.qvel[r] = dq
        c.action[r] = a
        for s in self.sources:
            c.ts[s][r] = int(st.get(s, NO_STAMP))
            c.tshi[s][r] = c.ts[s][r]
        if bundle is not None:
            for s, (_lo, hi) in bundle.brackets.items():
                if s in c.tshi:
                    c.tshi[s][r] = int(hi)
                    self._bracketed.add(s)
            valid = bool(bundle.is_valid)
            max_diff = float(bundle.max_diff_ms)
            reasons = bundle.reasons_str
        else:
            vals = [v for v in st.values() if v != NO_STAMP]
            valid, reasons = True, ""
            max_diff = (max(vals) - min(vals)) / 1e6 if vals else 0.0
        c.valid[r] = valid
        c.max_diff[r] = max_diff
        c.reasons.append(reasons)
        for name, v in tac.items():
            c.tactile[name][r] = v
        c.n += 1
        self.n_frames += 1
        self.valid_frames += int(valid)
        self._last_t = t
        if self._t_first is None:
            self._t_first = t
        if c.n >= c.rows:
            self._hand_off_chunk()
        return True

    # -- status --------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """Live figures: rows, drops, chunks, per-camera backlog, bytes on disk so far."""
        written = 0
        for p in self.partial_dir.rglob("*"):
            with contextlib.suppress(OSError):
                if p.is_file():
                    written += p.stat().st_size
        return {
            "frames": self.n_frames,
            "valid_frames": self.valid_frames,
            "dropped_frames": self.dropped_frames,
            "chunks_written": self.chunks_written,
            "bytes_written": written,
            "cameras": {
                c: {"put": e.frames_put, "dropped": e.dropped, "backlog": e.backlog()}
                for c, e in self.encoders.items()
            },
            "error": None if self._error is None else str(self._error),
        }

    # -- finishing -----------------------------------------------------------------------

    def _stop_io(self) -> None:
        """Flush the last chunk, stop the flusher and the encoders (stats kept)."""
        self._closed = True
        self._hand_off_chunk()
        self._q.put(None)
        for enc in self.encoders.values():
            enc.request_close()
        for cam, enc in self.encoders.items():
            self.encoder_stats[cam] = enc.close()
        self._flusher.join()

    def _camera_info(self) -> dict[str, Any]:
        return {c.name: c.info() for c in self.cameras}

    def _metadata(self, final: bool) -> dict[str, Any]:
        md: dict[str, Any] = dict(self.user_metadata)
        t0 = self._t_first
        t1 = self._last_t
        duration = (t1 - t0) / 1e9 if (final and t0 is not None and t1 is not None) else 0.0
        hardware = md.get("hardware", {})
        md.update(
            {
                "format_version": FORMAT_VERSION,
                "task": md.get("task", ""),
                "session_id": self.session_id,
                "episode_index": self.episode_index,
                "episode_id": self.name,
                "timesteps": self.n_frames if final else None,
                "duration_s": duration,
                "t_start_ns": t0,
                "t_end_ns": t1,
                "wall_anchor": self.anchor,
                "preset": md.get("preset", {}),
                "hardware": hardware,
                "total_dof": md.get("total_dof", self.dof),
                "control_hz": md.get("control_hz"),
                "record_hz": md.get("record_hz", self.cameras[0].fps if self.cameras else None),
                "joint_names": list(self.joint_names),
                "qpos_dim": self.dof,
                "action_dim": self.action_dim,
                "sources": list(self.sources),
                "sync": md.get("sync", {"freshness_s": 1.0, "tolerance_ms": 100.0}),
                "cameras": {
                    c.name: {"width": c.width, "height": c.height, "fps": c.fps, "file": c.file}
                    for c in self.cameras
                },
                "camera_streams": [c.name for c in self.cameras],
                "camera_sources": dict(self.camera_sources),
                "tactile_streams": {n: list(s) for n, (s, _) in self._tactile_shapes.items()},
                "codec": self.video_settings.to_dict(),
                "calibration": md.get("calibration"),
                "versions": _versions(),
                "complete": final,
            }
        )
        return md

    def close(self) -> Path:
        """Finish the episode: consolidate, write json files and manifest, rename. Returns the
        final directory. On a write error raises EpisodeError and leaves the ``.partial``."""
        if self._final_path is not None:
            return self._final_path
        if not self._closed:
            self._stop_io()
        self._raise_if_failed()
        tele, n_chunks, why = read_chunks(self.chunks_dir)
        if self.n_frames and (not tele or len(tele["t_ns"]) != self.n_frames):
            got = len(tele.get("t_ns", ())) if tele else 0
            raise EpisodeError(
                f"{self.chunks_dir}: read back {got} of {self.n_frames} rows from {n_chunks} chunk(s): {why}"
            )
        if not tele:
            tele = _Chunk(1, 0, self.dof, self.action_dim, self.sources).arrays(())
            tele.pop("row0", None)
        _savez_atomic(self.partial_dir / "telemetry.npz", tele, self.fsync)
        self._write_json(self.partial_dir / "metadata.json", self._metadata(final=True))
        self._write_json(self.partial_dir / "camera_info.json", self._camera_info())
        cams = {
            c: {
                "file": self.partial_dir.joinpath(f"cam_{c}.mp4").name,
                "frames": s.frames_written,
                "frames_put": s.frames_put,
                "dropped": s.dropped,
                "encode_lag_ms_mean": s.encode_lag_ms_mean,
                "encode_lag_ms_p99": s.encode_lag_ms_p99,
                "encode_lag_ms_max": s.encode_lag_ms_max,
                "error": s.error,
            }
            for c, s in self.encoder_stats.items()
        }
        shutil.rmtree(self.chunks_dir, ignore_errors=True)
        write_manifest(
            self.partial_dir,
            frame_count=self.n_frames,
            cameras=cams,
            extra={"dropped_frames": self.dropped_frames, "valid_frames": self.valid_frames},
            fsync=self.fsync,
        )
        self._release_lock()
        try:
            os.replace(self.partial_dir, self.final_dir)
        except OSError as e:
            raise EpisodeError(f"{self.final_dir}: rename from .partial failed: {e.strerror or e}") from e
        _fsync_dir(self.session_dir)
        self._final_path = self.final_dir
        return self.final_dir

    def _release_lock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None  # type: ignore[assignment]
            with contextlib.suppress(OSError):
                self._lock_path.unlink()

    def abandon(self) -> Path:
        """Stop writing but keep ``.partial`` as a crash would (``validate --repair`` can fix it)."""
        if not self._closed:
            self._stop_io()
        self._release_lock()
        return self.partial_dir

    def discard(self) -> None:
        """Throw the episode away (e.g. the operator asked to re-record it)."""
        self._closed = True
        for enc in self.encoders.values():
            enc.abort()
        self._q.put(None)
        self._flusher.join(5)
        self._release_lock()
        shutil.rmtree(self.partial_dir, ignore_errors=True)


def write_manifest(
    ep_dir: Path,
    frame_count: int,
    cameras: Mapping[str, Mapping[str, Any]],
    extra: Mapping[str, Any] | None = None,
    complete: bool = True,
    fsync: bool = True,
) -> dict[str, Any]:
    """Hash every file of the episode (but the manifest and hidden files) into manifest.json."""
    files: dict[str, dict[str, Any]] = {}
    for p in sorted(ep_dir.iterdir()):
        if p.is_file() and not p.name.startswith(".") and p.name != "manifest.json":
            files[p.name] = {"size": p.stat().st_size, "sha256": sha256_file(p)}
    manifest = {
        "format_version": FORMAT_VERSION,
        "episode_id": EPISODE_RE.sub(r"episode_\1", ep_dir.name),
        "complete": complete,
        "frame_count": int(frame_count),
        "cameras": {c: dict(v) for c, v in cameras.items()},
        "files": files,
        "written_unix_ns": time.time_ns(),
    }
    manifest.update(dict(extra or {}))
    _write_json_atomic(ep_dir / "manifest.json", manifest, fsync)
    return manifest


# -- reader ------------------------------------------------------------------------------


def writer_alive(ep_dir: str | os.PathLike[str]) -> bool:
    """True while a writer (or one of its encoder processes) still holds the episode's lock."""
    p = Path(ep_dir) / LOCK_FILE
    if not p.exists():
        return False
    try:
        fd = os.open(p, os.O_RDWR)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


class EpisodeReader:
    """Read a complete episode, or the readable prefix of a ``.partial`` one.

    ``complete``: manifest says so and ``telemetry.npz`` exists. ``telemetry`` (loaded on
    first use): dict of arrays - from ``telemetry.npz``, else from the chunks. Raises
    EpisodeError naming the file when something needed is unreadable.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise EpisodeError(f"{self.path}: not an episode directory")
        self.name = self.path.name
        self.is_partial = self.name.endswith(".partial")
        self.manifest = self._json_or_none("manifest.json")
        self.metadata = self._json_or_none("metadata.json") or {}
        self.camera_info = self._json_or_none("camera_info.json") or {}
        self.complete = bool(
            not self.is_partial
            and self.manifest is not None
            and self.manifest.get("complete") is True
            and (self.path / "telemetry.npz").exists()
        )
        self._tele: dict[str, np.ndarray] | None = None
        self.chunks_used = 0
        self.chunk_stop: str | None = None

    def _json_or_none(self, name: str) -> dict[str, Any] | None:
        p = self.path / name
        if not p.exists():
            return None
        obj = _read_json(p)
        if not isinstance(obj, dict):
            raise EpisodeError(f"{p}: expected a JSON object")
        return obj

    @property
    def telemetry(self) -> dict[str, np.ndarray]:
        if self._tele is None:
            npz = self.path / "telemetry.npz"
            if npz.exists():
                try:
                    with np.load(npz, allow_pickle=False) as z:
                        self._tele = {k: z[k] for k in z.files}
                except Exception as e:
                    raise EpisodeError(f"{npz}: unreadable: {e}") from e
            else:
                self._tele, self.chunks_used, self.chunk_stop = read_chunks(self.path / CHUNKS_DIR)
        return self._tele

    @property
    def n_frames(self) -> int:
        t = self.telemetry.get("t_ns")
        return 0 if t is None else len(t)

    @property
    def cameras(self) -> list[str]:
        return list(self.camera_info)

    def video_path(self, camera: str) -> Path:
        info = self.camera_info.get(camera)
        if info is None:
            raise EpisodeError(f"{self.path}: no camera {camera!r} (have {self.cameras})")
        return self.path / info.get("file", f"cam_{camera}.mp4")

    def read_frame(self, camera: str, k: int) -> np.ndarray:
        return read_frame(self.video_path(camera), k)

    @property
    def writer_alive(self) -> bool:
        return writer_alive(self.path)


# -- sessions ----------------------------------------------------------------------------


def session_dir_name(when: _dt.datetime | None = None) -> str:
    """``session_YYYY-MM-DD_HH-MM-SS`` (local time)."""
    return (when or _dt.datetime.now()).strftime(SESSION_FMT)


def create_session(
    out_dir: str | os.PathLike[str],
    when: _dt.datetime | None = None,
    info: Mapping[str, Any] | None = None,
) -> Path:
    """Create ``<out>/session_YYYY-MM-DD_HH-MM-SS`` (``_2``, ``_3``, ... if taken). With
    ``info`` ({"preset", "cameras", "record_hz"}) also writes ``session.json`` for resume."""
    base = Path(out_dir)
    base.mkdir(parents=True, exist_ok=True)
    name = session_dir_name(when)
    path = base / name
    n = 2
    while True:
        try:
            path.mkdir()
            break
        except FileExistsError:
            path = base / f"{name}_{n}"
            n += 1
    if info is not None:
        write_session_info(path, info.get("preset", {}), info.get("cameras", ()), info.get("record_hz"))
    return path


def _cameras_cfg(cameras: Iterable[CameraSpec | Mapping[str, Any]] | Mapping[str, Any]) -> dict[str, Any]:
    if isinstance(cameras, Mapping):
        items = [CameraSpec.coerce(v, name=k) for k, v in cameras.items()]
    else:
        items = [CameraSpec.coerce(c) for c in cameras]
    return {c.name: {"width": int(c.width), "height": int(c.height), "fps": float(c.fps)} for c in items}


def write_session_info(
    session_dir: str | os.PathLike[str],
    preset: Mapping[str, Any],
    cameras: Iterable[CameraSpec | Mapping[str, Any]] | Mapping[str, Any],
    record_hz: float | None,
) -> Path:
    """Write ``session.json``: the settings a resumed session must match."""
    p = Path(session_dir) / SESSION_FILE
    _write_json_atomic(
        p,
        {
            "format_version": FORMAT_VERSION,
            "preset": dict(preset),
            "cameras": _cameras_cfg(cameras),
            "record_hz": None if record_hz is None else float(record_hz),
        },
    )
    return p


def find_episodes(path: str | os.PathLike[str]) -> list[Path]:
    """Episode directories (complete and ``.partial``) at or below ``path``, sorted."""
    root = Path(path)
    if EPISODE_RE.match(root.name) and root.is_dir():
        return [root]
    out = [p for p in root.rglob("episode_*") if p.is_dir() and EPISODE_RE.match(p.name)]
    return sorted(out)


def next_episode_index(session_dir: str | os.PathLike[str]) -> int:
    """One past the highest episode index in the session (complete or partial); 0 if none."""
    d = Path(session_dir)
    idx = [int(m.group(1)) for p in d.iterdir() if (m := EPISODE_RE.match(p.name))] if d.is_dir() else []
    return max(idx) + 1 if idx else 0


def _first_diff(a: Any, b: Any, prefix: str) -> tuple[str, Any, Any] | None:
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        for k in list(a) + [k for k in b if k not in a]:
            sub = f"{prefix}.{k}" if prefix else str(k)
            if k not in a or k not in b:
                return sub, a.get(k, "<absent>"), b.get(k, "<absent>")
            d = _first_diff(a[k], b[k], sub)
            if d is not None:
                return d
        return None
    if isinstance(a, list | tuple) and isinstance(b, list | tuple) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            d = _first_diff(x, y, f"{prefix}[{i}]")
            if d is not None:
                return d
        return None
    if isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool):
        return None if float(a) == float(b) else (prefix, a, b)
    return None if a == b else (prefix, a, b)


def check_resume(
    session_dir: str | os.PathLike[str],
    preset: Mapping[str, Any],
    cameras: Iterable[CameraSpec | Mapping[str, Any]] | Mapping[str, Any],
    record_hz: float | None,
) -> int:
    """Refuse to resume a session recorded with other settings; return the next episode index.

    Compares against ``session.json`` (or, without it, the newest complete episode's
    ``metadata.json``). Raises PresetError naming the file and the first differing field
    (``preset.arm.channel``, ``cameras.top.fps``, ``record_hz``).
    """
    d = Path(session_dir)
    if not d.is_dir():
        raise PresetError(str(d), "", "session to resume does not exist")
    ref_file = d / SESSION_FILE
    if ref_file.exists():
        ref = _read_json(ref_file)
    else:
        done = [p for p in find_episodes(d) if not p.name.endswith(".partial")]
        if not done:
            return next_episode_index(d)
        ref_file = done[-1] / "metadata.json"
        md = _read_json(ref_file)
        ref = {
            "preset": md.get("preset", {}),
            "cameras": {
                k: {"width": v["width"], "height": v["height"], "fps": v["fps"]}
                for k, v in (md.get("cameras") or {}).items()
            },
            "record_hz": md.get("record_hz"),
        }
    now = {"preset": dict(preset), "cameras": _cameras_cfg(cameras), "record_hz": record_hz}
    for key in ("preset", "cameras", "record_hz"):
        diff = _first_diff(ref.get(key), now[key], key)
        if diff is not None:
            field_, was, is_ = diff
            raise PresetError(
                str(ref_file),
                field_,
                f"the session was recorded with {was!r}, now {is_!r}: "
                "resume with the same settings or start a new session",
            )
    return next_episode_index(d)

