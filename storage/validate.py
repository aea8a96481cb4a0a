"""Validate episodes on disk, report their sync quality, and repair crashed ones.

``validate_path(path)`` accepts an episode directory, a session directory or any folder with
sessions below it and returns a ``Report``. Each ``Problem`` names the episode
(``session_.../episode_000003``) and, where a frame is concerned, the FIRST bad frame.
Checks: manifest (format_version, complete, file sizes and sha256), telemetry schema and
dtypes, metadata fields, frame counts (telemetry rows == decoded video frames per camera ==
manifest), monotonic stamps, finite joint values, the per-frame sync record (invalid frames,
and a re-check of freshness / consistency / spread from the stored stamps). A ``.partial``
episode is reported as incomplete with what is missing.

``repair(path)`` turns each ``.partial`` episode below ``path`` into a complete, shorter
episode: the telemetry prefix is consolidated, everything is cut to the frames present in the
telemetry AND every video, videos are re-encoded to that prefix when needed, and a manifest
with ``complete: true`` (and a ``repaired`` record) is written.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teledex.hardware.errors import EpisodeError
from teledex.storage.episode import (
    CHUNKS_DIR,
    EPISODE_RE,
    FORMAT_VERSION,
    LOCK_FILE,
    NO_STAMP,
    EpisodeReader,
    _read_json,
    _savez_atomic,
    _write_json_atomic,
    find_episodes,
    read_chunks,
    sha256_file,
    write_manifest,
    writer_alive,
)
from teledex.storage.video import VideoSettings, probe, remux_prefix, transcode_prefix

__all__ = [
    "EpisodeReport",
    "Problem",
    "RepairResult",
    "Report",
    "SyncReport",
    "repair",
    "validate_episode",
    "validate_path",
]

REQUIRED_METADATA = (
    "format_version",
    "task",
    "session_id",
    "episode_index",
    "timesteps",
    "duration_s",
    "joint_names",
    "qpos_dim",
    "cameras",
    "codec",
)


@dataclass
class Problem:
    """One finding. ``frame``: the first bad frame (row index) where a frame is concerned."""

    episode: str
    kind: str
    message: str
    frame: int | None = None
    file: str | None = None

    def __str__(self) -> str:
        where = f"{self.episode}: frame {self.frame}: " if self.frame is not None else f"{self.episode}: "
        return where + self.message


@dataclass
class SyncReport:
    """Per-episode sync figures. max_diff statistics (ms) are over valid frames only."""

    frames: int = 0
    valid: int = 0
    success_rate: float = 1.0
    max_diff_ms_mean: float | None = None
    max_diff_ms_p50: float | None = None
    max_diff_ms_p99: float | None = None
    max_diff_ms_max: float | None = None
    freshness_failures: int = 0
    stale_by_source: dict[str, int] = field(default_factory=dict)
    consistency_failures: int = 0
    missing_failures: int = 0
    dropped_frames: int = 0
    dropped_by_camera: dict[str, int] = field(default_factory=dict)
    first_invalid_frame: int | None = None


@dataclass
class EpisodeReport:
    path: str
    name: str
    complete: bool
    frames: int = 0
    cameras: dict[str, dict[str, Any]] = field(default_factory=dict)
    sync: SyncReport | None = None
    problems: list[Problem] = field(default_factory=list)
    repaired: bool = False

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, kind: str, message: str, frame: int | None = None, file: str | None = None) -> None:
        self.problems.append(Problem(self.name, kind, message, frame, file))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ok"] = self.ok
        d["problems"] = [dict(asdict(p), text=str(p)) for p in self.problems]
        return d


@dataclass
class Report:
    root: str
    episodes: list[EpisodeReport] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems and all(e.ok for e in self.episodes)

    def all_problems(self) -> list[Problem]:
        out = list(self.problems)
        for e in self.episodes:
            out.extend(e.problems)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "root": self.root,
            "ok": self.ok,
            "format_version": FORMAT_VERSION,
            "episodes": [e.to_dict() for e in self.episodes],
            "problems": [dict(asdict(p), text=str(p)) for p in self.problems],
        }

    def to_json(self, path: str | os.PathLike[str] | None = None) -> str:
        """The report as JSON text; also written to ``path`` when given."""
        text = json.dumps(self.to_dict(), indent=2, default=_jsonable)
        if path is not None:
            Path(path).write_text(text + "\n", encoding="utf-8")
        return text


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _label(ep: Path) -> str:
    parent = ep.parent.name
    return f"{parent}/{ep.name}" if parent else ep.name


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


# -- telemetry checks --------------------------------------------------------------------


def _load_npz_checked(rep: EpisodeReport, npz: Path) -> dict[str, np.ndarray] | None:
    """Load every key, naming the first unreadable one. None when nothing usable is left."""
    try:
        z = np.load(npz, allow_pickle=False)
    except Exception as e:
        rep.add("corrupt", f"{npz.name} unreadable ({type(e).__name__}: {e}): no frame usable", 0, npz.name)
        return None
    out: dict[str, np.ndarray] = {}
    with z:
        for k in z.files:
            try:
                out[k] = z[k]
            except Exception as e:
                rep.add(
                    "corrupt",
                    f"{npz.name}: array {k!r} unreadable ({type(e).__name__}: {e}): no frame usable",
                    0,
                    npz.name,
                )
                return None
    return out


def _check_schema(
    rep: EpisodeReport, tele: Mapping[str, np.ndarray], md: Mapping[str, Any], fname: str
) -> int | None:
    """Keys, dtypes and shapes. Returns T, or None when the telemetry is unusable."""
    t = tele.get("t_ns")
    if t is None or t.ndim != 1:
        rep.add("schema", f"{fname}: 't_ns' missing or not 1-D", 0, fname)
        return None
    T = len(t)
    expect: dict[str, tuple[str, int]] = {
        "t_ns": ("int64", 1),
        "qpos": ("float32", 2),
        "qvel": ("float32", 2),
        "action": ("float32", 2),
        "sync_is_valid": ("bool", 1),
        "sync_max_diff_ms": ("float32", 1),
    }
    for s in md.get("sources") or [k[3:] for k in tele if k.startswith("ts_")]:
        expect[f"ts_{s}"] = ("int64", 1)
    ok = True
    for k, (dt, nd) in expect.items():
        a = tele.get(k)
        if a is None:
            rep.add("schema", f"{fname}: key {k!r} missing", 0, fname)
            ok = False
            continue
        if str(a.dtype) != dt or a.ndim != nd:
            rep.add("dtype", f"{fname}: {k!r} is {a.dtype} {a.ndim}-D, expected {dt} {nd}-D", 0, fname)
            ok = False
            continue
        if len(a) != T:
            rep.add("schema", f"{fname}: {k!r} has {len(a)} rows, t_ns has {T}", min(len(a), T), fname)
            ok = False
    r = tele.get("sync_reasons")
    if r is None:
        rep.add("schema", f"{fname}: key 'sync_reasons' missing", 0, fname)
        ok = False
    elif r.dtype.kind != "U" or r.shape != (T,):
        rep.add("dtype", f"{fname}: 'sync_reasons' is {r.dtype} {r.shape}, expected str ({T},)", 0, fname)
        ok = False
    for k, a in tele.items():
        if (k.startswith("tactile_") or k.startswith("tshi_")) and (a.ndim == 0 or len(a) != T):
            rep.add("schema", f"{fname}: {k!r} has {len(a) if a.ndim else 0} rows, t_ns has {T}", 0, fname)
            ok = False
    if not ok:
        return None
    d = md.get("qpos_dim")
    names = md.get("joint_names")
    if names is not None and d is not None and len(names) != d:
        rep.add("schema", f"metadata.json: {len(names)} joint_names but qpos_dim {d}", None, "metadata.json")
    if d is not None:
        for k in ("qpos", "qvel"):
            if tele[k].shape[1] != d:
                rep.add("schema", f"{fname}: {k} has {tele[k].shape[1]} columns, qpos_dim is {d}", 0, fname)
    a_dim = md.get("action_dim")
    if a_dim is not None and tele["action"].shape[1] != a_dim:
        rep.add("schema", f"{fname}: action has {tele['action'].shape[1]} columns, action_dim is {a_dim}", 0, fname)
    return T


def _check_values(rep: EpisodeReport, tele: Mapping[str, np.ndarray], fname: str) -> None:
    t = tele["t_ns"]
    if len(t) > 1:
        bad = _first(np.diff(t) <= 0)
        if bad is not None:
            rep.add("monotonic", f"t_ns not increasing ({t[bad]} -> {t[bad + 1]})", bad + 1, fname)
    for k, a in tele.items():
        if (k.startswith("ts_") or k.startswith("tshi_")) and len(a) > 1:
            seen = a[a != NO_STAMP]
            if len(seen) > 1 and (np.diff(seen) < 0).any():
                pos = np.flatnonzero(a != NO_STAMP)
                j = _first(np.diff(seen) < 0)
                assert j is not None
                rep.add("monotonic", f"{k} goes backwards ({seen[j]} -> {seen[j + 1]})", int(pos[j + 1]), fname)
    for k in ("qpos", "qvel", "action"):
        bad = _first(~np.isfinite(tele[k]).all(axis=1))
        if bad is not None:
            rep.add("values", f"{k} is not finite", bad, fname)


def _sync_report(
    rep: EpisodeReport,
    tele: Mapping[str, np.ndarray],
    md: Mapping[str, Any],
    manifest: Mapping[str, Any] | None,
    fname: str,
    flag: bool = True,
) -> SyncReport:
    T = len(tele["t_ns"])
    valid = tele["sync_is_valid"].astype(bool)
    md_ = tele["sync_max_diff_ms"].astype(np.float64)
    reasons = tele["sync_reasons"]
    sync_cfg = md.get("sync") or {}
    fresh_ns = int(round(float(sync_cfg.get("freshness_s", 1.0)) * 1e9))
    tol_ms = float(sync_cfg.get("tolerance_ms", 100.0))
    sr = SyncReport(frames=T, valid=int(valid.sum()))
    sr.success_rate = sr.valid / T if T else 1.0
    if sr.valid:
        v = md_[valid]
        sr.max_diff_ms_mean = float(v.mean())
        sr.max_diff_ms_p50 = float(np.percentile(v, 50))
        sr.max_diff_ms_p99 = float(np.percentile(v, 99))
        sr.max_diff_ms_max = float(v.max())
    stale_any = np.zeros(T, bool)
    for s in [k[3:] for k in tele if k.startswith("ts_")]:
        flagged = np.char.find(reasons.astype(str), f"stale:{s}") >= 0 if T else np.zeros(0, bool)
        n = int(flagged.sum())
        if n:
            sr.stale_by_source[s] = n
        stale_any |= flagged
    sr.freshness_failures = int(stale_any.sum())
    if T:
        sr.consistency_failures = int((np.char.find(reasons.astype(str), "spread>") >= 0).sum())
        sr.missing_failures = int((np.char.find(reasons.astype(str), "missing:") >= 0).sum())
    sr.first_invalid_frame = _first(~valid)
    if manifest is not None:
        sr.dropped_frames = int(manifest.get("dropped_frames", 0) or 0)
        sr.dropped_by_camera = {
            c: int(v.get("dropped", 0) or 0) for c, v in (manifest.get("cameras") or {}).items()
        }
    if not flag or T == 0:
        return sr
    if sr.first_invalid_frame is not None:
        # one problem per distinct reason (stale:glove, spread>100ms, ...), at its first frame
        first_by_reason: dict[str, int] = {}
        count_by_reason: dict[str, int] = {}
        for row in np.flatnonzero(~valid):
            for tok in str(reasons[row]).split(";") if reasons[row] else ["no reason stored"]:
                first_by_reason.setdefault(tok, int(row))
                count_by_reason[tok] = count_by_reason.get(tok, 0) + 1
        for tok, first in sorted(first_by_reason.items(), key=lambda kv: kv[1]):
            rep.add(
                "sync",
                f"sync invalid: {tok} (max_diff {md_[first]:.1f} ms); {count_by_reason[tok]} of {T} frames",
                first,
                fname,
            )
    # re-check what the stored stamps say, whatever the flags claim
    t = tele["t_ns"].astype(np.int64)
    stamps = [tele[k].astype(np.int64) for k in tele if k.startswith("ts_") or k.startswith("tshi_")]
    if stamps:
        S = np.stack(stamps, axis=1)
        have = S != NO_STAMP
        hi = np.where(have, S, np.iinfo(np.int64).min).max(axis=1)
        lo = np.where(have, S, np.iinfo(np.int64).max).min(axis=1)
        any_have = have.any(axis=1)
        spread_ms = np.where(any_have, (hi - lo) / 1e6, 0.0)
        under = _first(valid & (spread_ms > md_ + 1e-3))
        if under is not None:
            rep.add(
                "sync",
                f"stored max_diff {md_[under]:.3f} ms is below the spread of the stored stamps "
                f"({spread_ms[under]:.3f} ms)",
                under,
                fname,
            )
        for k in tele:
            if not k.startswith("ts_"):
                continue
            a = tele[k].astype(np.int64)
            age_bad = valid & (a != NO_STAMP) & (t - a > fresh_ns)
            j = _first(age_bad)
            if j is not None:
                rep.add(
                    "sync",
                    f"marked valid but stale:{k[3:]} ({(t[j] - a[j]) / 1e6:.1f} ms old, limit {fresh_ns / 1e6:g} ms)",
                    j,
                    fname,
                )
        j = _first(valid & (np.maximum(md_, spread_ms) > tol_ms))
        if j is not None:
            rep.add(
                "sync",
                f"marked valid but spread {max(md_[j], spread_ms[j]):.1f} ms > tolerance {tol_ms:g} ms",
                j,
                fname,
            )
    return sr


# -- one episode -------------------------------------------------------------------------


def _check_videos(
    rep: EpisodeReport,
    ep: Path,
    cam_info: Mapping[str, Any],
    manifest: Mapping[str, Any] | None,
    T: int | None,
    decode: bool = True,
) -> None:
    mcams = (manifest or {}).get("cameras") or {}
    for cam in sorted(set(cam_info) | set(mcams)):
        info = cam_info.get(cam) or {}
        fname = info.get("file") or (mcams.get(cam) or {}).get("file") or f"cam_{cam}.mp4"
        p = ep / fname
        entry: dict[str, Any] = {"file": fname, "rows": T, "decoded": None, "dropped": None}
        if cam in mcams:
            entry["manifest_frames"] = mcams[cam].get("frames")
            entry["dropped"] = mcams[cam].get("dropped")
            if mcams[cam].get("error"):
                rep.add("video", f"{fname}: encoder reported: {mcams[cam]['error']}", None, fname)
        rep.cameras[cam] = entry
        if cam not in cam_info:
            rep.add("schema", f"camera_info.json has no entry for camera {cam!r}", None, "camera_info.json")
        if not p.exists():
            rep.add("missing", f"{fname} missing (camera {cam!r}): no video frame present", 0, fname)
            entry["decoded"] = 0
            continue
        if not decode:
            continue
        pr = probe(p)
        entry["decoded"] = pr.frames
        if pr.frames and info:
            if (pr.width, pr.height) != (info.get("width"), info.get("height")):
                rep.add(
                    "video",
                    f"{fname} is {pr.width}x{pr.height}, camera_info says {info.get('width')}x{info.get('height')}",
                    0,
                    fname,
                )
            if pr.codec != "h264" or pr.pix_fmt != "yuv420p":
                rep.add("video", f"{fname} is {pr.codec}/{pr.pix_fmt}, expected h264/yuv420p", 0, fname)
        if T is not None and pr.frames != T:
            why = f" ({pr.error})" if pr.error else ""
            rep.add(
                "frames",
                f"{fname} decodes {pr.frames} frames, telemetry has {T} rows{why}",
                min(pr.frames, T),
                fname,
            )
        elif pr.error:
            rep.add("video", f"{fname}: decoding stopped: {pr.error}", pr.frames, fname)


def _check_manifest_files(rep: EpisodeReport, ep: Path, manifest: Mapping[str, Any]) -> set[str]:
    """Sizes and sha256. Returns the names of files that are missing or do not match."""
    bad: set[str] = set()
    files = manifest.get("files")
    if not isinstance(files, Mapping) or not files:
        rep.add("schema", "manifest.json lists no files", None, "manifest.json")
        return bad
    for name, entry in files.items():
        p = ep / name
        if not p.exists():
            bad.add(name)
            if not name.endswith(".mp4"):  # videos are reported with their frame count
                rep.add("missing", f"{name} missing (listed in manifest.json)", 0, name)
            continue
        size = p.stat().st_size
        if size != entry.get("size"):
            bad.add(name)
            rep.add("sha256", f"{name} is {size} bytes, manifest says {entry.get('size')}", None, name)
            continue
        if sha256_file(p) != entry.get("sha256"):
            bad.add(name)
            rep.add("sha256", f"{name} sha256 differs from manifest.json", None, name)
    for name in ("telemetry.npz", "metadata.json", "camera_info.json"):
        if name not in files:
            rep.add("schema", f"manifest.json does not list {name}", None, "manifest.json")
    return bad


def _first_missing_frame(rep: EpisodeReport) -> None:
    """Give problems without a frame (e.g. sha256) the first bad frame found elsewhere."""
    frames = [p.frame for p in rep.problems if p.frame is not None]
    first = min(frames) if frames else None
    if first is None:
        return
    for p in rep.problems:
        if p.frame is None and p.kind == "sha256":
            p.message += f" (first bad frame {first})"


def validate_episode(path: str | os.PathLike[str], decode: bool = True) -> EpisodeReport:
    """Check one episode directory (complete or ``.partial``)."""
    ep = Path(path)
    rep = EpisodeReport(path=str(ep), name=_label(ep), complete=False)
    try:
        reader = EpisodeReader(ep)
    except EpisodeError as e:
        rep.add("schema", str(e))
        return rep
    md = reader.metadata
    cam_info = reader.camera_info
    manifest = reader.manifest
    if reader.is_partial or manifest is None or manifest.get("complete") is not True:
        return _validate_partial(rep, ep, reader, decode)
    rep.complete = True
    if manifest.get("format_version") != FORMAT_VERSION:
        rep.add("schema", f"manifest.json format_version {manifest.get('format_version')!r}, expected 1")
    _check_manifest_files(rep, ep, manifest)
    for k in REQUIRED_METADATA:
        if k not in md:
            rep.add("schema", f"metadata.json: field {k!r} missing", None, "metadata.json")
    npz = ep / "telemetry.npz"
    T: int | None = None
    tele: dict[str, np.ndarray] | None = None
    if npz.exists():
        tele = _load_npz_checked(rep, npz)
        if tele is not None:
            T = _check_schema(rep, tele, md, npz.name)
    if T is not None and tele is not None:
        rep.frames = T
        if T == 0:
            rep.add("frames", "episode has no frames")
        mf = manifest.get("frame_count")
        if mf != T:
            rep.add("frames", f"manifest.json frame_count {mf}, telemetry has {T} rows", min(int(mf or 0), T))
        if md.get("timesteps") not in (None, T):
            rep.add(
                "frames", f"metadata.json timesteps {md.get('timesteps')}, telemetry has {T} rows",
                min(int(md["timesteps"]), T),
            )
        _check_values(rep, tele, npz.name)
        rep.sync = _sync_report(rep, tele, md, manifest, npz.name)
    _check_videos(rep, ep, cam_info, manifest, T, decode)
    for cam, entry in rep.cameras.items():
        mfr = entry.get("manifest_frames")
        if T is not None and mfr is not None and mfr != T:
            rep.add("frames", f"manifest.json: camera {cam!r} has {mfr} frames, telemetry {T} rows", min(mfr, T))
    _first_missing_frame(rep)
    return rep


def _validate_partial(rep: EpisodeReport, ep: Path, reader: EpisodeReader, decode: bool) -> EpisodeReport:
    missing = [n for n in ("telemetry.npz", "manifest.json", "metadata.json", "camera_info.json") if not (ep / n).exists()]
    alive = writer_alive(ep)
    tele: dict[str, np.ndarray] = {}
    try:
        tele = reader.telemetry
    except EpisodeError as e:
        rep.add("corrupt", str(e), 0)
    rows = len(tele.get("t_ns", ()))
    rep.frames = rows
    present = [rows]
    parts = [f"{rows} telemetry rows" + (f" in {reader.chunks_used} chunk(s)" if reader.chunks_used else "")]
    if reader.chunk_stop:
        parts.append(f"chunks end early: {reader.chunk_stop}")
    for cam, info in reader.camera_info.items():
        fname = info.get("file", f"cam_{cam}.mp4")
        n = probe(ep / fname).frames if decode and (ep / fname).exists() else 0
        if not (ep / fname).exists():
            missing.append(fname)
        rep.cameras[cam] = {"file": fname, "rows": rows, "decoded": n, "dropped": None}
        present.append(n)
        parts.append(f"{fname} decodes {n} frames")
    keep = min(present)
    state = "still being written by a live process" if alive else "incomplete (the writer did not finish)"
    msg = f"{state}: " + "; ".join(parts)
    if missing:
        msg += f"; missing: {', '.join(missing)}"
    if not alive:
        msg += f"; `teledex validate --repair` can recover {keep} frame(s)" if keep else "; nothing to recover"
    rep.add("incomplete", msg, keep)
    if tele and "sync_is_valid" in tele and "sync_reasons" in tele and "sync_max_diff_ms" in tele:
        rep.sync = _sync_report(rep, tele, reader.metadata, None, CHUNKS_DIR, flag=False)
    return rep


def validate_path(path: str | os.PathLike[str], decode: bool = True) -> Report:
    """Validate an episode, a session, or every episode below a folder.

    Raises FileNotFoundError when ``path`` does not exist. A folder with no episode yields a
    report with one problem.
    """
    root = Path(path)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such file or directory")
    report = Report(root=str(root))
    eps = find_episodes(root)
    if not eps:
        report.problems.append(Problem(str(root), "empty", "no episode directories found"))
    for ep in eps:
        report.episodes.append(validate_episode(ep, decode=decode))
    return report


# -- repair ------------------------------------------------------------------------------


@dataclass
class RepairResult:
    source: str
    target: str | None
    rows_found: int = 0
    video_frames: dict[str, int] = field(default_factory=dict)
    frames_kept: int = 0
    remuxed: list[str] = field(default_factory=list)
    reencoded: list[str] = field(default_factory=list)
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def _repair_one(ep: Path) -> RepairResult:
    res = RepairResult(source=str(ep), target=None)
    if writer_alive(ep):
        res.error = f"{_label(ep)}: still being written by a live process; not touched"
        return res
    m = EPISODE_RE.match(ep.name)
    assert m is not None
    final = ep.parent / f"episode_{m.group(1)}"
    if final.exists():
        res.error = f"{_label(ep)}: {final.name} already exists; not touched"
        return res
    try:
        md = _read_json(ep / "metadata.json") if (ep / "metadata.json").exists() else {}
        cam_info = _read_json(ep / "camera_info.json") if (ep / "camera_info.json").exists() else {}
    except EpisodeError as e:
        res.error = str(e)
        return res
    tele, _, _ = read_chunks(ep / CHUNKS_DIR)
    if not tele and (ep / "telemetry.npz").exists():  # crashed after consolidating
        try:
            with np.load(ep / "telemetry.npz", allow_pickle=False) as z:
                tele = {k: z[k] for k in z.files}
        except Exception:
            tele = {}
    rows = len(tele.get("t_ns", ()))
    res.rows_found = rows
    probes = {}
    for cam, info in cam_info.items():
        p = ep / info.get("file", f"cam_{cam}.mp4")
        probes[cam] = probe(p)
        res.video_frames[cam] = probes[cam].frames
    n = min([rows, *res.video_frames.values()])
    if n == 0:
        res.error = (
            f"{_label(ep)}: nothing to recover ({rows} telemetry rows, video frames {res.video_frames}); not touched"
        )
        return res
    tele = {k: (v[:n] if v.ndim and len(v) == rows else v) for k, v in tele.items()}
    codec = md.get("codec") or {}
    settings = VideoSettings(**{k: v for k, v in codec.items() if k in VideoSettings.__dataclass_fields__})
    try:
        for cam, info in cam_info.items():
            p = ep / info.get("file", f"cam_{cam}.mp4")
            fps = float(info.get("fps") or md.get("record_hz") or 30.0)
            tmp = p.with_name(f".{p.name}.repair.mp4")
            # the file was not closed by its writer: copy the first n packets into a clean file,
            # and re-encode only if that does not give exactly n decodable frames
            try:
                remux_prefix(p, tmp, n, fps, settings)
                remuxed = probe(tmp)
                ok = remuxed.frames == n and remuxed.error is None
            except Exception:
                ok = False
            if not ok:
                got = transcode_prefix(p, tmp, n, fps, settings)
                if got != n or probe(tmp).frames != n:
                    raise EpisodeError(f"{p}: re-encoding kept {got} of {n} frames")
                res.reencoded.append(p.name)
            else:
                res.remuxed.append(p.name)
            os.replace(tmp, p)
        _savez_atomic(ep / "telemetry.npz", tele)
        t = tele["t_ns"]
        md.update(
            {
                "timesteps": n,
                "duration_s": float((int(t[-1]) - int(t[0])) / 1e9) if n > 1 else 0.0,
                "t_start_ns": int(t[0]),
                "t_end_ns": int(t[-1]),
                "complete": True,
                "repaired": {"rows_found": rows, "video_frames": res.video_frames, "frames_kept": n},
            }
        )
        md.setdefault("format_version", FORMAT_VERSION)
        for k in REQUIRED_METADATA:
            md.setdefault(k, None)
        _write_json_atomic(ep / "metadata.json", md)
        shutil.rmtree(ep / CHUNKS_DIR, ignore_errors=True)
        for junk in ep.glob(".*"):
            if junk.is_file():
                with contextlib.suppress(OSError):
                    junk.unlink()
        with contextlib.suppress(OSError):
            (ep / LOCK_FILE).unlink()
        cams = {
            cam: {"file": info.get("file", f"cam_{cam}.mp4"), "frames": n, "dropped": 0, "error": None}
            for cam, info in cam_info.items()
        }
        valid = int(np.asarray(tele.get("sync_is_valid", np.zeros(0, bool))).sum())
        write_manifest(
            ep,
            frame_count=n,
            cameras=cams,
            extra={"dropped_frames": 0, "valid_frames": valid, "repaired": True},
        )
        os.replace(ep, final)
    except (EpisodeError, OSError) as e:
        res.error = f"{_label(ep)}: repair failed: {e}"
        return res
    res.target = str(final)
    res.frames_kept = n
    return res


def repair(path: str | os.PathLike[str]) -> list[RepairResult]:
    """Repair every ``.partial`` episode at or below ``path`` (see module docstring)."""
    root = Path(path)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such file or directory")
    return [_repair_one(ep) for ep in find_episodes(root) if ep.name.endswith(".partial")]
