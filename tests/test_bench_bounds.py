"""The reference filters bench/retarget.py reports its bounds with (zero-phase oracle, causal min-jerk FIR)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "retarget.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_retarget", BENCH)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_zero_phase_lowpass_keeps_slow_motion_in_phase_and_removes_fast(bench) -> None:
    t = np.arange(600, dtype=np.float64)
    slow = np.sin(2 * np.pi * 0.02 * t)
    fast = 0.3 * np.sin(2 * np.pi * 0.4 * t)
    y = bench.zero_phase_lowpass(np.column_stack([slow + fast, slow]), cutoff=0.15)
    inner = slice(50, 550)
    assert np.max(np.abs(y[inner, 0] - slow[inner])) < 0.01  # fast part gone, slow part undelayed
    assert np.max(np.abs(y[inner, 1] - slow[inner])) < 0.005
    assert bench.lag_frames(y, np.column_stack([slow, slow])) == pytest.approx(0.0, abs=0.05)


def test_causal_min_jerk_fir_has_unit_gain_and_the_asked_delay_and_cuts_jitter_jerk(bench) -> None:
    rng = np.random.default_rng(0)
    t = np.arange(800, dtype=np.float64)
    ramp = 0.01 * t
    x = np.column_stack([ramp + 0.02 * rng.standard_normal(len(t)), np.full(len(t), 0.5)])
    for delay in (0.0, 1.0, 2.0):
        y = bench.causal_min_jerk_fir(x, delay_frames=delay)
        inner = slice(20, None)
        assert np.allclose(y[inner, 1], 0.5)  # unit DC gain
        resid = y[inner, 0] - (ramp[inner] - 0.01 * delay)  # a ramp comes out delayed by `delay`
        assert abs(float(np.mean(resid))) < 2e-3
    assert bench.jerk(bench.causal_min_jerk_fir(x, 1.0), 30.0) < 0.5 * bench.jerk(x, 30.0)
    # more delay, less jerk: the trade-off the bound is read on
    assert bench.jerk(bench.causal_min_jerk_fir(x, 2.0), 30.0) < bench.jerk(bench.causal_min_jerk_fir(x, 0.5), 30.0)
