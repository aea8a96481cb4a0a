"""Export our episodes as HDF5 for ALOHA / ACT readers (``aloha``) or robomimic (``robomimic``).

Rows are exported as recorded (row ``k`` with video frame ``k``, our format's guarantee): no
resampling, the record rate is stored as ``fps``. Images are decoded from the mp4s (RGB uint8)
and stored chunked one frame per chunk, optionally gzip-compressed (transparent to h5py).

``aloha``: ``<out>/episode_<i>.hdf5`` per episode (i from 0, ACT's naming), root attrs ``sim``
(bool), ``compress`` (False: images are raw arrays, not JPEG buffers), ``joint_names`` and
``action_names`` (JSON), ``fps``, ``task``; datasets ``/observations/qpos`` (T, D),
``/observations/qvel`` (T, D), ``/observations/effort`` (when recorded),
``/observations/images/<cam>`` (T, H, W, 3) uint8, ``/observations/tactile_<name>``, ``/action``
(T, A).

``robomimic``: one file (``<out>`` ending in .hdf5 / .h5, else ``<out>/robomimic.hdf5``):
``data`` attrs ``total`` (samples) and ``env_args`` (JSON: env_name, type, env_kwargs); per
episode ``data/demo_<i>`` with attr ``num_samples`` and datasets ``actions`` (N, A),
``states`` (N, 2D: qpos then qvel), ``rewards`` (N,) zeros, ``dones`` (N,) 1 on the last
step, ``obs/<key>`` and ``next_obs/<key>`` (the following step; the last repeats) for keys
``qpos``, ``qvel``, ``<cam>_image``, ``tactile_<name>``.

Both layouts also keep what we measured under ``teledex/`` (per episode: ``t_ns``, every
``ts_<source>`` / ``tshi_<source>``, ``sync_is_valid``, ``sync_max_diff_ms``,
``sync_reasons``, and the source ``metadata.json`` / ``camera_info.json`` as JSON attrs).
``append`` adds episodes after checking joint names, action size and cameras match.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from teledex.storage.export import AppendMismatch, ExportError, SourceEpisode, collect_episodes, open_episode
from teledex.storage.video import iter_frames

__all__ = ["Hdf5Export", "LAYOUTS", "export_hdf5"]

LAYOUTS = ("aloha", "robomimic")


@dataclass
class Hdf5Export:
    """Result of ``export_hdf5``: files written, episodes / frames added."""

    out: Path
    layout: str
    files: list[Path] = field(default_factory=list)
    episodes: list[tuple[str, int, int]] = field(default_factory=list)  # (source, index, frames)
    seconds: float = 0.0

    @property
    def frames(self) -> int:
        return sum(n for _, _, n in self.episodes)


def _is_sim(md: dict[str, Any]) -> bool:
    for v in (md.get("sim"), (md.get("preset") or {}).get("sim") if isinstance(md.get("preset"), dict) else None):
        if isinstance(v, bool):
            return v
    hw = md.get("hardware") or {}
    return any(isinstance(d, dict) and "sim" in str(d.get("type", "")).lower() for d in hw.values())


def _signature(ep: SourceEpisode) -> dict[str, Any]:
    return {
        "joint_names": ep.joint_names,
        "action_dim": int(ep.tele["action"].shape[1]),
        "cameras": {c: list(ep.camera_shape(c)) for c in ep.cameras},
    }


def _check_same(eps: list[SourceEpisode]) -> dict[str, Any]:
    sig = _signature(eps[0])
    for ep in eps[1:]:
        s = _signature(ep)
        for k in sig:
            if s[k] != sig[k]:
                raise ExportError(f"{ep.label}: {k} is {s[k]!r}, {eps[0].label} has {sig[k]!r}")
    return sig


def _fps(ep: SourceEpisode) -> float:
    r = ep.metadata.get("record_hz")
    if r:
        return float(r)
    t = ep.tele["t_ns"]
    return 1e9 / float(np.median(np.diff(t))) if len(t) > 1 else 0.0


def _images(ep: SourceEpisode, cam: str) -> Iterable[np.ndarray]:
    """The episode's T frames of ``cam`` in order; ExportError if the video decodes fewer."""
    path = ep.reader.video_path(cam)
    n = 0
    for img in iter_frames(path, limit=ep.n_frames):
        yield img
        n += 1
    if n != ep.n_frames:
        raise ExportError(
            f"{ep.label}: frame {n}: {path.name} decodes {n} frames, telemetry has {ep.n_frames} rows"
        )


def _write_teledex(g: Any, ep: SourceEpisode) -> None:
    import h5py

    t = g.create_group("teledex")
    for k, v in ep.tele.items():
        if k == "t_ns" or k.startswith(("ts_", "tshi_", "sync_")):
            if v.dtype.kind == "U":
                t.create_dataset(k, data=np.array([s.encode() for s in v.tolist()], dtype=h5py.string_dtype()))
            else:
                t.create_dataset(k, data=v)
    t.attrs["source"] = str(ep.path)
    t.attrs["metadata_json"] = json.dumps(ep.metadata, default=str)
    t.attrs["camera_info_json"] = json.dumps(ep.camera_info, default=str)
    t.attrs["camera_stamp_columns"] = json.dumps(ep.cam_stamp_source)


def _image_ds(g: Any, name: str, n: int, h: int, w: int, compression: str | None) -> Any:
    kw: dict[str, Any] = {"chunks": (1, h, w, 3)}
    if compression:
        kw["compression"] = compression
    return g.create_dataset(name, shape=(n, h, w, 3), dtype=np.uint8, **kw)


def _aloha_episode(path: Path, ep: SourceEpisode, compression: str | None) -> None:
    import h5py

    T = ep.n_frames
    with h5py.File(path, "w") as f:
        f.attrs["sim"] = _is_sim(ep.metadata)
        f.attrs["compress"] = False
        f.attrs["joint_names"] = json.dumps(ep.joint_names)
        f.attrs["action_names"] = json.dumps(ep.action_names)
        f.attrs["fps"] = _fps(ep)
        f.attrs["task"] = ep.task
        obs = f.create_group("observations")
        obs.create_dataset("qpos", data=ep.tele["qpos"].astype(np.float32))
        obs.create_dataset("qvel", data=ep.tele.get("qvel", np.zeros_like(ep.tele["qpos"])).astype(np.float32))
        if "effort" in ep.tele:
            obs.create_dataset("effort", data=ep.tele["effort"].astype(np.float32))
        for name, v in sorted(ep.tactile.items()):
            obs.create_dataset(f"tactile_{name}", data=v)
        imgs = obs.create_group("images")
        for cam in ep.cameras:
            h, w = ep.camera_shape(cam)
            ds = _image_ds(imgs, cam, T, h, w, compression)
            for k, img in enumerate(_images(ep, cam)):
                ds[k] = img
        f.create_dataset("action", data=ep.tele["action"].astype(np.float32))
        _write_teledex(f, ep)


def _robomimic_episode(data: Any, name: str, ep: SourceEpisode, compression: str | None) -> None:
    T = ep.n_frames
    g = data.create_group(name)
    g.attrs["num_samples"] = T
    g.attrs["task"] = ep.task
    g.attrs["source"] = str(ep.path)
    qpos = ep.tele["qpos"].astype(np.float32)
    qvel = ep.tele.get("qvel", np.zeros_like(qpos)).astype(np.float32)
    g.create_dataset("actions", data=ep.tele["action"].astype(np.float32))
    g.create_dataset("states", data=np.concatenate([qpos, qvel], axis=1))
    g.create_dataset("rewards", data=np.zeros(T, np.float64))
    dones = np.zeros(T, np.int64)
    dones[-1] = 1
    g.create_dataset("dones", data=dones)
    nxt = np.minimum(np.arange(T) + 1, T - 1)
    lowdim = {"qpos": qpos, "qvel": qvel}
    if "effort" in ep.tele:
        lowdim["effort"] = ep.tele["effort"].astype(np.float32)
    for tname, v in sorted(ep.tactile.items()):
        lowdim[f"tactile_{tname}"] = v
    obs = g.create_group("obs")
    next_obs = g.create_group("next_obs")
    for k, v in lowdim.items():
        obs.create_dataset(k, data=v)
        next_obs.create_dataset(k, data=v[nxt])
    for cam in ep.cameras:
        h, w = ep.camera_shape(cam)
        o = _image_ds(obs, f"{cam}_image", T, h, w, compression)
        no = _image_ds(next_obs, f"{cam}_image", T, h, w, compression)
        for fi, img in enumerate(_images(ep, cam)):
            o[fi] = img
            if fi > 0:
                no[fi - 1] = img
        if T:
            no[T - 1] = o[T - 1]
    _write_teledex(g, ep)


def _robomimic_path(out: Path) -> Path:
    return out if out.suffix in (".hdf5", ".h5") else out / "robomimic.hdf5"


def export_hdf5(
    sources: Iterable[str | Path],
    out: str | Path,
    *,
    layout: str = "aloha",
    append: bool = False,
    compression: str | None = None,
    task: str | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> Hdf5Export:
    """Export the episodes at or below ``sources`` to HDF5 in ``layout`` ("aloha" / "robomimic").

    ``compression``: None or "gzip" for the image datasets. ``append``: add to existing files
    (aloha: numbering continues; robomimic: new ``demo_<i>`` groups) after checking the joint
    names, action size and cameras (AppendMismatch otherwise). ``progress(source, index,
    frames)`` after each episode. Raises ExportError for a bad source episode (checked before
    anything is written).
    """
    import h5py

    t0 = time.monotonic()
    if layout not in LAYOUTS:
        raise AppendMismatch("<cli>", "layout", f"unknown layout {layout!r}", allowed=list(LAYOUTS))
    if compression not in (None, "gzip", "lzf"):
        raise AppendMismatch("<cli>", "compression", f"unknown compression {compression!r}", allowed=["gzip", "lzf"])
    eps = [open_episode(p, task) for p in collect_episodes(sources)]
    sig = _check_same(eps)
    root = Path(out)
    res = Hdf5Export(root, layout)
    if layout == "aloha":
        existing = sorted(root.glob("episode_*.hdf5"), key=lambda p: int(p.stem.split("_")[1])) if root.is_dir() else []
        if existing and not append:
            raise AppendMismatch(str(root), "", "already holds episode_*.hdf5: pass --append or choose another --out")
        start = 0
        if existing:
            with h5py.File(existing[-1], "r") as f:
                have = {
                    "joint_names": json.loads(f.attrs.get("joint_names", "[]")),
                    "action_dim": int(f["action"].shape[1]),
                    "cameras": {c: list(f["observations/images"][c].shape[1:3]) for c in f["observations/images"]},
                }
            for k in sig:
                if have[k] != sig[k]:
                    raise AppendMismatch(str(existing[-1]), k, f"the file has {have[k]!r}, the new episodes {sig[k]!r}")
            start = int(existing[-1].stem.split("_")[1]) + 1
        root.mkdir(parents=True, exist_ok=True)
        for i, ep in enumerate(eps):
            path = root / f"episode_{start + i}.hdf5"
            tmp = path.with_name(f".{path.name}.tmp")
            try:
                _aloha_episode(tmp, ep, compression)
                tmp.replace(path)
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            res.files.append(path)
            res.episodes.append((ep.label, start + i, ep.n_frames))
            if progress is not None:
                progress(ep.label, start + i, ep.n_frames)
    else:
        path = _robomimic_path(root)
        if path.exists() and not append:
            raise AppendMismatch(str(path), "", "exists: pass --append or choose another --out")
        path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(path, "a") as f:
            data = f.require_group("data")
            names = sorted((k for k in data if k.startswith("demo_")), key=lambda k: int(k.split("_")[1]))
            if names:
                meta = json.loads(data.attrs.get("teledex_signature", "{}"))
                for k in sig:
                    if k in meta and meta[k] != sig[k]:
                        raise AppendMismatch(str(path), k, f"the file has {meta[k]!r}, the new episodes {sig[k]!r}")
            start = int(names[-1].split("_")[1]) + 1 if names else 0
            written: list[str] = []
            try:
                for i, ep in enumerate(eps):
                    name = f"demo_{start + i}"
                    _robomimic_episode(data, name, ep, compression)
                    written.append(name)
                    res.episodes.append((ep.label, start + i, ep.n_frames))
                    if progress is not None:
                        progress(ep.label, start + i, ep.n_frames)
            except BaseException:
                for name in written:
                    del data[name]
                raise
            data.attrs["total"] = int(sum(int(data[k].attrs["num_samples"]) for k in data if k.startswith("demo_")))
            md = eps[0].metadata
            raw_preset = md.get("preset")
            preset: dict[str, Any] = raw_preset if isinstance(raw_preset, dict) else {}
            data.attrs["env_args"] = json.dumps(
                {
                    "env_name": f"teledex_{preset.get('name', 'recording')}",
                    "type": 2,
                    "env_kwargs": {
                        "fps": _fps(eps[0]),
                        "task": eps[0].task,
                        "joint_names": sig["joint_names"],
                        "cameras": sig["cameras"],
                        "sim": _is_sim(md),
                    },
                }
            )
            data.attrs["teledex_signature"] = json.dumps(sig)
        res.files.append(path)
    res.seconds = time.monotonic() - t0
    return res
