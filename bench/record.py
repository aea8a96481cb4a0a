"""Benchmark: ``teledex record --preset piper_o6 --sim`` - one episode with one camera.

Records a sim episode (default 60 s; ``--duration`` to shorten) through the real drivers, then
reads the saved episode back and prints: achieved control rate and period jitter, per-source
sample rates and sample-interval jitter, sync success and max_diff mean / p50 / p99 / max, each source's stamp offset
from the camera exposure (median / p99 of |ts - t_ref|), dropped frames, camera drops, encode
lag, exposure-to-delivery latency, and the time from "episode end" to "episode saved".
Targets (issue 3): mean max_diff <= 5 ms, p99 <= 10 ms, 100 % valid at 100 ms in simulation.

Usage: python bench/record.py [--duration 60] [--runs 1] [--assembly min_spread|nearest]
       [--interpolate arm,hand] [--physics pybullet]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

MS = 1e6


def one_run(args: argparse.Namespace, out: Path) -> dict[str, float | str]:
    from teledex.hardware.rig import Rig
    from teledex.presets.loader import load_preset
    from teledex.record import Recorder, RecordOptions, record_rate_hz, run_session, session_cameras
    from teledex.retarget.strategy import make_strategy
    from teledex.storage.episode import EpisodeReader, create_session
    from teledex.storage.validate import validate_path

    loaded = load_preset(args.preset, args.set)
    p = loaded.preset
    opts = RecordOptions(
        task="bench", episodes=1, episode_time_s=args.duration, reset_time_s=0.0,
        interpolate=tuple(s for s in args.interpolate.split(",") if s), assembly=args.assembly,
    )
    with Rig(loaded, sim=True, physics=args.physics, cameras=True) as rig:
        glove = rig.operators.get("hand")
        strat = make_strategy(p, rig.arm.features, rig.hand.features, getattr(glove, "channel_names", None))
        rec = Recorder(rig, strat, loaded, opts, sim=True, physics=args.physics)
        session = create_session(
            out, info={"preset": loaded.resolved(), "cameras": session_cameras(p, True), "record_hz": record_rate_hz(p, True)}
        )
        rec.start()
        time.sleep(args.warmup)
        try:
            res = run_session(rec, session, 0)
        finally:
            rec.stop()
    if res.error is not None:
        raise res.error
    ep = res.episodes[0]
    assert ep.path is not None
    tele = EpisodeReader(ep.path).telemetry
    t = tele["t_ns"].astype(np.int64)
    valid = tele["sync_is_valid"].astype(bool)
    md = tele["sync_max_diff_ms"].astype(np.float64)
    rep = validate_path(ep.path)
    row: dict[str, float | str] = {
        "frames": float(len(t)),
        "control achieved (Hz)": ep.control.get("achieved_hz", 0.0),
        "control jitter median (us)": ep.control.get("jitter_us_median", 0.0),
        "control jitter p99 (us)": ep.control.get("jitter_us_p99", 0.0),
        "sync success (%)": 100.0 * float(valid.mean()) if len(valid) else 0.0,
        "max_diff mean (ms)": float(md[valid].mean()) if valid.any() else float("nan"),
        "max_diff p50 (ms)": float(np.percentile(md[valid], 50)) if valid.any() else float("nan"),
        "max_diff p99 (ms)": float(np.percentile(md[valid], 99)) if valid.any() else float("nan"),
        "max_diff max (ms)": float(md[valid].max()) if valid.any() else float("nan"),
        "dropped frames (writer)": float(ep.dropped_frames),
        "camera gaps seen": float(ep.camera_gaps),
        "episode end -> saved (s)": ep.save_s,
        "validate": "ok" if rep.ok else f"{len(rep.all_problems())} problem(s)",
    }
    for src, hz in ep.source_rates_hz.items():
        row[f"rate {src} (Hz)"] = hz
    for src, per in ep.source_periods_ms.items():
        row[f"sample interval {src} median (ms)"] = per["median_ms"]
        row[f"sample interval {src} p99 (ms)"] = per["p99_ms"]
    for k in sorted(tele):
        if k.startswith("ts_") and not k.startswith("ts_cam"):
            d = np.abs(tele[k].astype(np.int64) - t) / MS
            row[f"|ts_{k[3:]} - t_ref| median (ms)"] = float(np.median(d))
            row[f"|ts_{k[3:]} - t_ref| p99 (ms)"] = float(np.percentile(d, 99))
    for cam, c in ep.cameras.items():
        row[f"camera {cam} fps measured"] = float(c.get("fps_measured", 0.0))
        row[f"camera {cam} exposures skipped (renderer busy)"] = float(c.get("dropped_busy", 0))
        row[f"camera {cam} exposure->delivery median (ms)"] = float(c.get("latency_ms_p50", 0.0))
        row[f"camera {cam} exposure->delivery p99 (ms)"] = float(c.get("latency_ms_p99", 0.0))
        row[f"camera {cam} render median (ms)"] = float(c.get("render_ms_p50", 0.0))
    for cam, lag in ep.encode_lag_ms.items():
        row[f"encode lag {cam} mean (ms)"] = lag["mean"]
        row[f"encode lag {cam} p99 (ms)"] = lag["p99"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="episode length (s)")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--preset", default="piper_o6")
    ap.add_argument("--set", action="append", default=[], help="preset override dotted.path=value")
    ap.add_argument("--physics", default="pybullet", choices=["pybullet", "kinematic"])
    ap.add_argument("--interpolate", default="", help="comma-separated sources to interpolate (default: nearest)")
    ap.add_argument("--assembly", default="min_spread", choices=["min_spread", "nearest"])
    ap.add_argument("--warmup", type=float, default=1.0, help="teleop before the episode starts (s)")
    ap.add_argument("--out", type=Path, default=None, help="keep the recorded session here")
    args = ap.parse_args()
    console = Console()
    rows = []
    with tempfile.TemporaryDirectory(prefix="teledex-bench-") as tmp:
        out = args.out or Path(tmp)
        from teledex.hardware.errors import TeledexError

        for i in range(args.runs):
            try:
                r = one_run(args, out)
            except TeledexError as e:  # e.g. a starved machine: a driver timed out
                console.print(f"run {i + 1}/{args.runs} failed: {e}", highlight=False)
                continue
            rows.append(r)
            console.print(
                f"run {i + 1}/{args.runs}: {r['frames']:.0f} frames, sync {r['sync success (%)']:.1f}% valid, "
                f"max_diff mean {r['max_diff mean (ms)']:.2f} / p99 {r['max_diff p99 (ms)']:.2f} ms, "
                f"control {r['control achieved (Hz)']:.2f} Hz jitter p99 {r['control jitter p99 (us)']:.0f} us, "
                f"validate {r['validate']}",
                highlight=False,
            )
    if not rows:
        console.print("no run completed")
        raise SystemExit(1)
    title = (
        f"record --sim {args.preset}: {args.runs} run(s) x {args.duration:g} s, one camera, "
        f"{args.physics}, assembly: {args.assembly}{' + interpolate ' + args.interpolate if args.interpolate else ''}"
    )
    t = Table(title=title)
    t.add_column("figure")
    t.add_column("median over runs" if args.runs > 1 else "value", justify="right")
    if args.runs > 1:
        t.add_column("worst run", justify="right")
    for key in rows[0]:
        vals = [r.get(key) for r in rows]
        if all(isinstance(v, float) for v in vals):
            nums = [float(v) for v in vals if isinstance(v, float)]
            cells = [f"{statistics.median(nums):.2f}"]
            if args.runs > 1:
                low_is_bad = key.startswith(("rate", "sync", "control achieved", "frames")) or "fps" in key
                cells.append(f"{(min(nums) if low_is_bad else max(nums)):.2f}")
        else:
            cells = [", ".join(str(v) for v in vals)] + ([""] if args.runs > 1 else [])
        t.add_row(key, *cells)
    console.print(t)
    console.print("targets: max_diff mean <= 5 ms, p99 <= 10 ms, 100 % valid at the 100 ms tolerance", highlight=False)


if __name__ == "__main__":
    main()
