"""Benchmark: the hand-pose retargeter (QP) on O6, L10 and L20.

Per hand model it runs the retargeter frame by frame over a keypoint clip and reports:

* latency of ``HandRetargeter.step`` per frame (median, p90, p99, max; ms, wall clock) and the
  thread CPU time per frame (``cpu_median_ms``, ``cpu_p99_ms``: unaffected by other processes);
* ``tip_err_mm``: mean distance between the robot fingertips and the calibrated operator
  fingertips (the alignment targets), over frames and the 5 tips;
* ``tip_err_best_mm``: the same for the per-frame optimum of the alignment cost alone, solved to
  convergence without a time cap (multi-start: previous optimum, our output, the calibration pose);
* ``pinch_gap_mm``: mean robot thumb-index tip distance over the frames where the operator's
  thumb-index tip distance is under 30 mm (and the max, ``pinch_gap_max_mm``);
* ``jerk``: mean over frames and joints of |third difference| of the joint angles times fps^3
  (rad/s^3 at the clip rate), :func:`jerk`;
* ``lag_frames``: the shift k (frames, sub-frame by a parabola through the three best shifts)
  minimising the mean squared difference between our joint trajectory at t and the unfiltered
  per-frame optimum at t - k (:func:`lag_frames`; for zero-mean signals the same as maximising
  their position cross-correlation). It is dominated by the low-frequency motion, where the
  signal is (on the real sequence 90 % of the joint-angle power lies below 0.05 cycles/frame
  while 75 % of the jerk power lies above 0.3). ``lag_vel_xcorr_frames`` (context only): the
  shift maximising the cross-correlation of joint *velocities* instead. We do not use it as the
  lag: against a noisy reference it finds the peak of the filter's impulse response, not its
  delay (the alpha = 0.2 exponential filter, 4 frames of delay at DC, reads 0.4 frames on it);
* the anchor: the per-frame optimum through the public baseline's exponential low-pass
  (alpha = 0.2), measured with the same two functions against the same reference:
  ``anchor_jerk`` / ``anchor_lag_frames`` (and its ``anchor_tip_err_mm``, ``anchor_pinch_gap_mm``).
  ``vector_anchor_jerk`` / ``vector_anchor_lag_frames``: the same filter on an approximation of
  the baseline's own unfiltered output (:func:`vector_anchor`), lag against that unfiltered output.

Smoothing trade-off on the real 621-frame MediaPipe sequence (16-DoF L20, right; the output
tracker's pole ``--tracker-w``, see ``teledex.retarget.hand.JointTracker``; ``smoothing.tracker_w``
in the hand configs). Linear causal filters cannot reach the anchor's jerk at <= 1 frame lag: for
white jitter the minimum-jerk FIR with a 1-frame DC delay passes 0.23 of the jerk, the anchor's
exponential 0.12 (at 4 frames). Measured (jerk rad/s^3 / lag frames / tip err - best mm / pinch mm):

    tracker_w  a_accel   jerk  lag   tip-best  pinch   (anchor: jerk 254, lag 2.61, tip-best 5.95)
    0 (off)    0         1141  0.38  0.93      1.57    (before: QP velocity term a_smooth 0.001 only)
    0.5        0          763  0.65  1.27      1.48
    0.6        0          633  0.83  1.59      1.45    <- shipped for L20 (L10 / O6: 0.7, lag ~0.8)
    0.7        0          498  1.12  2.19      1.41
    0.8        0          362  1.69  3.52      1.39
    0          0.002      842  0.69  1.21      1.57    acceleration term in the QP instead
    0          0.005      661  0.94  1.58      1.60
    0          0.01       522  1.18  2.21      1.64
    0.5        0.003      556  1.04  1.75      1.50    both

    Also tried (offline, on the recorded QP output): a speed-adaptive tracker pole (more smoothing
    when the finger is slow: at equal lag 4 % less jerk, not kept), a one-euro filter (jerk 319 at
    1.5 frames), a causal median of 3 (lag 1.4), a_smooth 1e-4 plus a stronger tracker (worse at
    equal lag), a minimum-jerk FIR with a 1-frame DC delay (jerk 375 at 1.37 frames). Without the
    pinch bypass the tracker opens the pinches (w 0.6: 3.4 mm). The anchor's own tip error is
    6 mm above the best: jerk <= anchor and tip error <= best + 1 mm exclude each other here.

Clips: (a) synthetic (our human hand model going through open / fist / pinches / spread, with
1.5 mm jitter; template calibration), or (b) ``--keypoints file.npy`` (T x 21 x 3, metres,
MediaPipe order, any frame: it is put in the canonical wrist frame; the calibration is taken
from the sequence itself: static pose = the 15 most open frames, pinch ranges = the whole
sequence).

Usage: python bench/retarget.py [--keypoints F.npy] [--hands o6,l10,l20] [--side right]
                                [--frames 600] [--fps 30] [--json out.json]
                                [--tracker-w W] [--a-accel A] [--skip-vector-anchor]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from teledex.retarget.calibration import calibrate_from_captures, template_calibration
from teledex.retarget.hand import HandRetargeter
from teledex.retarget.keypoints import TIP_INDICES, mirror_canonical, synthetic_clip, to_wrist_frame

ANCHOR_ALPHA = 0.2
PINCH_HUMAN_MM = 30.0


def ema(x: np.ndarray, alpha: float) -> np.ndarray:
    y = np.empty_like(x)
    y[0] = x[0]
    for t in range(1, len(x)):
        y[t] = y[t - 1] + alpha * (x[t] - y[t - 1])
    return y


def jerk(q: np.ndarray, fps: float) -> float:
    """Mean |third difference| of joint angles, rad/s^3."""
    return float(np.mean(np.abs(np.diff(q, n=3, axis=0))) * fps**3)


def lag_frames(q: np.ndarray, ref: np.ndarray, max_lag: int = 10) -> float:
    """Shift k (frames) minimising mean |q[t] - ref[t - k]|^2, refined by a parabola."""
    lags = np.arange(-3, max_lag + 1)
    err = []
    for k in lags:
        if k >= 0:
            a, b = q[k:], ref[: len(ref) - k]
        else:
            a, b = q[: len(q) + k], ref[-k:]
        err.append(float(np.mean((a - b) ** 2)))
    e = np.array(err)
    i = int(np.argmin(e))
    if 0 < i < len(e) - 1:
        den = e[i - 1] - 2 * e[i] + e[i + 1]
        off = 0.5 * (e[i - 1] - e[i + 1]) / den if den > 0 else 0.0
        return float(lags[i] + off)
    return float(lags[i])


def lag_vel_xcorr(q: np.ndarray, ref: np.ndarray, max_lag: int = 10) -> float:
    """Shift k (frames) maximising the cross-correlation of joint velocities q'[t] . ref'[t - k]
    (mean-removed, summed over joints), refined by a parabola. Context only (see the docstring)."""
    a = np.diff(q, axis=0)
    b = np.diff(ref, axis=0)
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    lags = np.arange(-3, max_lag + 1)
    c = []
    for k in lags:
        x, y = (a[k:], b[: len(b) - k]) if k >= 0 else (a[: len(a) + k], b[-k:])
        c.append(float(np.sum(x * y)) / len(x))
    e = np.array(c)
    i = int(np.argmax(e))
    if 0 < i < len(e) - 1:
        den = e[i - 1] - 2 * e[i] + e[i + 1]
        off = 0.5 * (e[i - 1] - e[i + 1]) / den if den < 0 else 0.0
        return float(lags[i] + off)
    return float(lags[i])


def vector_anchor(rt: HandRetargeter, kp: np.ndarray, norm_delta: float = 4e-3, scale: float = 1.0) -> np.ndarray:
    """An approximation of the public baseline's *unfiltered* output: its vector cost (robot
    wrist -> fingertip vectors against the operator's, times ``scale``, no calibration) with its
    ``norm_delta |q - q_prev|^2`` regulariser, warm-started and solved to convergence per frame
    (our Gauss-Newton/QP solver standing in for NLopt SLSQP; squared instead of Huber loss)."""
    from teledex.retarget.solver import GaussNewtonQP

    solver = GaussNewtonQP(rt.kin, rt.coupling, max_iter=50, tol_rad=1e-6, damping=1e-12, trust_rad=0.5)
    w = np.zeros(rt.kin.k)
    w[rt.tip_rows] = 1.0
    to_robot = rt.config.to_robot(rt.human_side)
    zeros_r, zeros_b = np.zeros((4, 3)), np.zeros(4)
    q_prev = rt.theta0.copy()
    out = np.empty((len(kp), rt.kin.n))
    rows = rt.config.keypoint_indices()
    for t, f in enumerate(kp):
        p = (f @ to_robot.T) * scale
        targets = p[rows]
        q_prev = solver.solve(q_prev, q_prev, targets, w, zeros_r, zeros_b, 1.0, 0.0, norm_delta).copy()
        out[t] = q_prev
    return out


def sequence_calibration(model: str, kp: np.ndarray, human_side: str):
    """Static pose = the 15 most open frames (wrist-tip distance over wrist-middle MCP distance);
    ranges = the whole sequence."""
    openness = np.linalg.norm(kp[:, list(TIP_INDICES)], axis=2).mean(axis=1) / np.linalg.norm(kp[:, 9], axis=1)
    static = kp[np.argsort(openness)[-15:]]
    return calibrate_from_captures(model, static, [kp], human_side=human_side, source="sequence")


def run_hand(
    model: str, kp: np.ndarray, fps: float, calib, console: Console, tracker_w: float | None = None,
    with_vector_anchor: bool = True, a_accel: float | None = None,
) -> dict[str, float]:
    rt = HandRetargeter(model, calibration=calib, tracker_w=tracker_w, a_accel=a_accel)
    n = len(kp)
    # warm up (imports, first QP init) on a few frames, then start over
    for f in kp[:5]:
        rt.step(f)
    rt.reset()
    q = np.empty((n, rt.kin.n))
    lat = np.empty(n)
    cpu = np.empty(n)
    targets = np.empty((n, rt.kin.k, 3))
    iters = np.empty(n)
    for t in range(n):
        c0 = time.thread_time_ns()
        t0 = time.perf_counter()
        q[t] = rt.step(kp[t])
        lat[t] = time.perf_counter() - t0
        cpu[t] = (time.thread_time_ns() - c0) * 1e-9
        targets[t] = rt.targets
        iters[t] = rt.last_info.iterations
    # the per-frame optimum of the alignment cost alone (multi-start, to convergence)
    best = np.empty_like(q)
    prev = rt.theta0.copy()
    tip_rows = rt.tip_rows
    w = rt._sqrt_w**2

    def align_cost(qq: np.ndarray, tg: np.ndarray) -> float:
        p = rt.kin.positions(qq)
        return float(np.sum(w * np.sum((p - tg) ** 2, axis=1)))

    for t in range(n):
        cands = [rt.solve_alignment(targets[t], s) for s in (prev, q[t], rt.theta0)]
        costs = [align_cost(c, targets[t]) for c in cands]
        best[t] = cands[int(np.argmin(costs))]
        prev = best[t]

    def tip_err(qs: np.ndarray) -> float:
        e = [np.linalg.norm(rt.kin.positions(qs[t])[tip_rows] - targets[t][tip_rows], axis=1).mean() for t in range(n)]
        return float(np.mean(e)) * 1e3

    human_gap = np.linalg.norm(kp[:, 8] - kp[:, 4], axis=1) * 1e3
    pinch = np.nonzero(human_gap < PINCH_HUMAN_MM)[0]
    def pinch_gaps(qs: np.ndarray) -> np.ndarray:
        return np.array([np.linalg.norm(np.diff(rt.tip_positions(qs[t])[[0, 1]], axis=0)) for t in pinch]) * 1e3

    gaps, gaps_best = pinch_gaps(q), pinch_gaps(best)
    anchor = ema(best, ANCHOR_ALPHA)
    gaps_anchor = pinch_gaps(anchor)
    vec = vector_anchor(rt, kp) if with_vector_anchor else np.full_like(q, np.nan)
    vec_anchor = ema(vec, ANCHOR_ALPHA)
    ms = lat * 1e3
    return {
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(np.max(ms)),
        # thread CPU time per frame: the same work without the waits of a shared, loaded machine
        "cpu_median_ms": float(np.median(cpu) * 1e3),
        "cpu_p99_ms": float(np.percentile(cpu, 99) * 1e3),
        "tip_err_mm": tip_err(q),
        "tip_err_best_mm": tip_err(best),
        "pinch_gap_mm": float(gaps.mean()) if gaps.size else float("nan"),
        "jerk": jerk(q, fps),
        "lag_frames": lag_frames(q, best),
        "lag_vel_xcorr_frames": lag_vel_xcorr(q, best),
        # context
        "pinch_gap_max_mm": float(gaps.max()) if gaps.size else float("nan"),
        "pinch_gap_best_mm": float(gaps_best.mean()) if gaps_best.size else float("nan"),
        "pinch_frames": int(pinch.size),
        "anchor_jerk": jerk(anchor, fps),
        "anchor_lag_frames": lag_frames(anchor, best),
        "anchor_lag_vel_xcorr_frames": lag_vel_xcorr(anchor, best),
        "anchor_tip_err_mm": tip_err(anchor),
        "anchor_pinch_gap_mm": float(gaps_anchor.mean()) if gaps_anchor.size else float("nan"),
        "tracker_w": rt.tracker.w if rt.tracker is not None else 0.0,
        "a_accel": rt.a_accel,
        "best_jerk": jerk(best, fps),
        "vector_anchor_jerk": jerk(vec_anchor, fps) if with_vector_anchor else float("nan"),
        "vector_anchor_lag_frames": lag_frames(vec_anchor, vec) if with_vector_anchor else float("nan"),
        "vector_raw_jerk": jerk(vec, fps),
        "mean_iterations": float(iters.mean()),
        "dof": int(rt.kin.n),
        "frames": int(n),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keypoints", type=Path, default=None, help="T x 21 x 3 npy (m, MediaPipe order)")
    ap.add_argument("--hands", default="o6,l10,l20")
    ap.add_argument("--side", default="right", choices=["left", "right"], help="robot hand side")
    ap.add_argument("--human-side", default="right", choices=["left", "right"], help="operator hand side of the file")
    ap.add_argument("--frames", type=int, default=600, help="synthetic clip length")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--tracker-w", type=float, default=None, help="override the output tracker pole (0 = off)")
    ap.add_argument("--a-accel", type=float, default=None, help="override the acceleration smoothness weight (1/rad^2)")
    ap.add_argument("--skip-vector-anchor", action="store_true", help="skip the (slow) vector-cost anchor")
    args = ap.parse_args()
    console = Console(width=220)
    if args.keypoints is not None:
        raw = np.load(args.keypoints).astype(np.float64)
        if raw.ndim != 3 or raw.shape[1:] != (21, 3):
            raise SystemExit(f"{args.keypoints}: expected T x 21 x 3, got {raw.shape}")
        kp = to_wrist_frame(raw)
        clip = f"{args.keypoints.name} ({len(kp)} frames, sequence calibration)"
        human_side = args.human_side
    else:
        kp = synthetic_clip(args.frames, args.fps, noise_m=0.0015, seed=args.seed)
        clip = f"synthetic ({len(kp)} frames, 1.5 mm jitter, template calibration)"
        human_side = "right"
    results: dict[str, dict[str, float]] = {}
    for h in [s.strip() for s in args.hands.split(",") if s.strip()]:
        model = f"linkerhand_{h}_{args.side}"
        frames = kp if human_side == args.side or args.keypoints is None else kp
        if args.keypoints is None and args.side == "left":
            frames = mirror_canonical(kp)
            hs = "left"
        else:
            hs = human_side
        calib = sequence_calibration(model, frames, hs) if args.keypoints is not None else template_calibration(model, human_side=hs)
        console.print(f"{model}: running on {clip} ...", highlight=False)
        results[model] = run_hand(model, frames, args.fps, calib, console, args.tracker_w, not args.skip_vector_anchor, args.a_accel)
    t = Table(title=f"hand retargeting: {clip}")
    cols = [
        ("median ms", "median_ms", "{:.3f}"),
        ("p90 ms", "p90_ms", "{:.3f}"),
        ("p99 ms", "p99_ms", "{:.3f}"),
        ("max ms", "max_ms", "{:.3f}"),
        ("cpu med", "cpu_median_ms", "{:.3f}"),
        ("cpu p99", "cpu_p99_ms", "{:.3f}"),
        ("tip err mm", "tip_err_mm", "{:.2f}"),
        ("best mm", "tip_err_best_mm", "{:.2f}"),
        ("pinch gap mm", "pinch_gap_mm", "{:.2f}"),
        ("(max)", "pinch_gap_max_mm", "{:.2f}"),
        ("jerk", "jerk", "{:.1f}"),
        ("anchor jerk", "anchor_jerk", "{:.1f}"),
        ("vec anchor jerk", "vector_anchor_jerk", "{:.1f}"),
        ("lag", "lag_frames", "{:.2f}"),
        ("anchor lag", "anchor_lag_frames", "{:.2f}"),
        ("anchor tip", "anchor_tip_err_mm", "{:.2f}"),
        ("iters", "mean_iterations", "{:.2f}"),
    ]
    t.add_column("hand")
    for label, _, _ in cols:
        t.add_column(label, justify="right")
    for model, r in results.items():
        t.add_row(model, *[fmt.format(r[key]) for _, key, fmt in cols])
    console.print(t)
    console.print(
        "targets: median <= 0.3 ms, p99 <= 1 ms (16-DoF); tip err within 1 mm of best; pinch gap <= 3 mm; "
        "jerk <= anchor jerk with lag <= 1 frame. jerk in rad/s^3.",
        highlight=False,
    )
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
        console.print(f"wrote {args.json}", highlight=False)


if __name__ == "__main__":
    main()
