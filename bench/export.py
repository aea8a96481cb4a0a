"""Benchmark: ``teledex export lerobot`` throughput for remux and re-encode.

Writes one synthetic 60 s episode (default 320x240 @ 30 fps, one camera, 9 joints, EpisodeWriter,
in a temp dir), then exports it several times each way and prints frames/s (dataset frames per
wall second, all cameras) and x real time (episode seconds per wall second), median over runs:

- remux: frames already on the 30 fps grid, packets copied with a pts offset (plus the decode
  of the sampled frames for image stats);
- re-encode h264: the same export with ``reencode=True`` (libx264 yuv420p, g=2, no B-frames);
- re-encode av1 (``--av1``, when PyAV has libsvtav1 / libaom-av1).

Usage: python bench/export.py [--runs 3] [--seconds 60] [--width 320 --height 240] [--av1]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from teledex.storage.episode import CameraSpec, EpisodeWriter
from teledex.storage.export.lerobot import av1_encoder, export_lerobot


def make_episode(root: Path, seconds: float, width: int, height: int, fps: float) -> tuple[Path, float]:
    """A synthetic episode with jittered stamps on the fps grid; returns (path, seconds to write)."""
    session = root / "session_2025-01-01_00-00-00"
    session.mkdir(parents=True)
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 24, size=(height, 2 * width, 3), dtype=np.uint8)
    ramp = np.linspace(0, 160, width, dtype=np.float32)[None, :, None]
    joints = [f"j{i}" for i in range(9)]
    t0 = time.monotonic()
    w = EpisodeWriter(session, session.name, 0, ["cam_top", "arm"], joints, [CameraSpec("top", width, height, fps)],
                      {"task": "bench", "record_hz": fps}, fsync=False)
    n = int(round(seconds * fps))
    base_ns = 10**12
    for k in range(n):
        t = base_ns + int(round(k * 1e9 / fps)) + int(rng.uniform(-3, 3) * 1e6)
        shift = (3 * k) % width
        img = (noise[:, shift:shift + width] + ramp + (k % 60)).astype(np.uint8)
        q = np.sin(np.arange(9) + k / fps).astype(np.float32)
        while not w.add_frame(t, q, np.zeros(9), q, stamps={"cam_top": t, "arm": t - 2_000_000}, images={"top": img}):
            time.sleep(0.001)  # the encoder ring is full: wait, never drop in a benchmark source
    path = w.close()
    return path, time.monotonic() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--av1", action="store_true", help="also time AV1 re-encoding")
    args = ap.parse_args()
    console = Console(highlight=False)
    tmp = Path(tempfile.mkdtemp(prefix="teledex-bench-export-"))
    try:
        ep, t_make = make_episode(tmp / "rec", args.seconds, args.width, args.height, args.fps)
        console.print(f"source: {args.seconds:g} s episode, {args.width}x{args.height} @ {args.fps} fps, written in "
                      f"{t_make:.1f} s")
        modes: list[tuple[str, dict[str, object]]] = [
            ("remux (h264)", {}),
            ("re-encode h264", {"reencode": True}),
        ]
        if args.av1:
            if av1_encoder() is None:
                console.print("av1: this PyAV build has no AV1 encoder, skipped")
            else:
                modes.append((f"re-encode av1 ({av1_encoder()})", {"codec": "av1"}))
        table = Table(title=f"export lerobot: {args.runs} run(s) each, median")
        for col in ("mode", "video", "frames", "wall s", "frames/s", "x real time"):
            table.add_column(col, justify="left" if col in ("mode", "video") else "right")
        for name, kw in modes:
            walls: list[float] = []
            frames = 0
            video = ""
            for i in range(args.runs):
                out = tmp / f"ds_{len(walls)}_{i}"
                t0 = time.monotonic()
                res = export_lerobot([ep], out, fps=args.fps, **kw)  # type: ignore[arg-type]
                walls.append(time.monotonic() - t0)
                frames = res.frames_added
                video = ",".join(sorted({m for e in res.episodes for m in e.video.values()}))
                shutil.rmtree(out)
            wall = statistics.median(walls)
            table.add_row(name, video, str(frames), f"{wall:.2f}", f"{frames / wall:.0f}",
                          f"{frames / args.fps / wall:.1f}")
            console.print(f"{name}: runs {', '.join(f'{w:.2f}' for w in walls)} s")
        console.print(table)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
