"""The teleoperation control loop: read intents, run the strategy, send, read state.

One tick: newest operator intents -> strategy -> clamped commands to the drivers -> measured
state. The session measures itself (loop timing, tracking error, frames per source, clamps,
drops) and never prints; ``summary()`` / ``snapshot()`` hand figures to the CLI.
Units: rad for revolute joints, m for the gripper; summaries convert to deg / mm.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from teledex.hardware.roles import Applied, Intent, JointState
from teledex.retarget.strategy import Strategy
from teledex.sync.loop import LoopStats, RateLoop


@dataclass(frozen=True)
class TrackingStats:
    """Per joint group: |command - measured| over the run, in ``unit`` (deg or mm)."""

    group: str
    unit: str
    median: float
    p99: float
    max: float
    final: float


@dataclass(frozen=True)
class TeleopSummary:
    duration_s: float
    loop: LoopStats
    tracking: list[TrackingStats]
    frames: dict[str, int]
    rates_hz: dict[str, float]
    clamped_ticks: dict[str, int]
    device_counters: dict[str, dict[str, int]]


@dataclass
class TickResult:
    t_ns: int
    intents: dict[str, Intent | None]
    states: dict[str, JointState]
    applied: dict[str, Applied]
    extra: dict[str, Any] = field(default_factory=dict)


class TeleopSession:
    """Drive ``rig`` with ``strategy`` at ``rate_hz``. ``rig`` needs ``robot``, ``operators``, ``hold()``."""

    def __init__(self, rig: Any, strategy: Strategy, rate_hz: float) -> None:
        self.rig = rig
        self.strategy = strategy
        self.loop = RateLoop(rate_hz)
        self._err: dict[str, list[np.ndarray]] = {g: [] for g in rig.robot}
        self._last_applied: dict[str, Applied] = {}
        self._frames: dict[str, int] = {}
        self._last_seen: dict[str, int] = {}
        self._clamped: dict[str, int] = {g: 0 for g in rig.robot}
        self._t0_ns: int | None = None
        self._t_last_ns = 0

    # -- one tick -------------------------------------------------------------------------------
    def tick(self) -> TickResult:
        now = time.monotonic_ns()
        if self._t0_ns is None:
            self._t0_ns = now
        intents: dict[str, Intent | None] = {}
        for g, dev in self.rig.operators.items():
            it = dev.read()
            key = f"operator.{g}"
            if it is not None and self._last_seen.get(key) != it.seq:
                self._last_seen[key] = it.seq
                self._frames[key] = self._frames.get(key, 0) + 1
                intents[g] = it
            else:
                intents[g] = None
        states = {g: dev.read() for g, dev in self.rig.robot.items()}
        for g, st in states.items():
            key = f"robot.{g}"
            if self._last_seen.get(key) != st.t_capture_ns:
                self._last_seen[key] = st.t_capture_ns
                self._frames[key] = self._frames.get(key, 0) + 1
            prev = self._last_applied.get(g)
            if prev is not None:
                self._err[g].append(np.abs(prev.q - st.q))
        targets = self.strategy.step(intents, {g: s.q for g, s in states.items()})
        applied = {}
        for g, dev in self.rig.robot.items():
            a = dev.send(targets[g])
            applied[g] = a
            if a.any_clamped:
                self._clamped[g] += 1
        self._last_applied = applied
        self._t_last_ns = time.monotonic_ns()
        return TickResult(now, intents, states, applied)

    # -- the run --------------------------------------------------------------------------------
    def run(
        self,
        duration_s: float | None,
        stop: threading.Event | None = None,
        on_tick: Callable[[TickResult], None] | None = None,
    ) -> TeleopSummary:
        """Tick until ``duration_s`` elapsed or ``stop`` is set; always hold on the way out."""
        end_ns = None if duration_s is None else time.monotonic_ns() + int(duration_s * 1e9)
        try:
            while stop is None or not stop.is_set():
                self.loop.wait()
                res = self.tick()
                if on_tick is not None:
                    on_tick(res)
                if end_ns is not None and res.t_ns >= end_ns:
                    break
        finally:
            self.rig.hold()
        return self.summary()

    # -- figures --------------------------------------------------------------------------------
    def _tracking(self, last: int | None) -> list[TrackingStats]:
        out = []
        for g, rows in self._err.items():
            if not rows:
                continue
            err = np.stack(rows if last is None else rows[-last:])
            units = self.rig.robot[g].features.units
            for unit, scale, label in (("rad", 180.0 / np.pi, "deg"), ("m", 1000.0, "mm")):
                cols = [i for i, u in enumerate(units) if u == unit]
                if not cols:
                    continue
                e = err[:, cols].max(axis=1) * scale
                name = g if unit == "rad" else f"{g}.gripper" if g == "arm" else f"{g}.{unit}"
                out.append(
                    TrackingStats(
                        name, label, float(np.median(e)), float(np.percentile(e, 99)), float(e.max()), float(e[-1])
                    )
                )
        return out

    def summary(self, last_ticks: int | None = None) -> TeleopSummary:
        """Figures of the run; with ``last_ticks`` the loop and tracking figures cover only the
        most recent ticks (O(last_ticks), for a live view called from the control thread)."""
        dur = (self._t_last_ns - self._t0_ns) * 1e-9 if self._t0_ns is not None else 0.0
        rates = {k: (v / dur if dur > 0 else 0.0) for k, v in self._frames.items()}
        counters = {}
        for g, dev in {**{f"robot.{k}": v for k, v in self.rig.robot.items()},
                       **{f"operator.{k}": v for k, v in self.rig.operators.items()}}.items():
            stats = getattr(dev, "stats", None)
            counters[g] = dict(stats()) if stats is not None else {}
        return TeleopSummary(
            duration_s=dur,
            loop=self.loop.stats(last_ticks),
            tracking=self._tracking(last_ticks),
            frames=dict(self._frames),
            rates_hz=rates,
            clamped_ticks=dict(self._clamped),
            device_counters=counters,
        )
