"""A fixed-rate loop that sleeps, then spins the last fraction of a millisecond.

Plain ``time.sleep`` wakes ~0.25 ms late at p99 on these machines; sleeping until
``spin_s`` before the deadline and busy-waiting the rest brings lateness to a few us.
The loop measures itself: lateness per tick (ns), achieved period, overruns.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LoopStats:
    ticks: int
    rate_hz: float
    achieved_hz: float
    period_jitter_median_us: float
    period_jitter_p99_us: float
    lateness_median_us: float
    lateness_p99_us: float
    overruns: int


class RateLoop:
    """Call ``wait()`` once per tick; it returns the tick's deadline (monotonic ns).

    A tick whose work overran a whole period does not try to catch up: the schedule is
    re-anchored and the overrun counted. Stats are kept for the last ``history`` ticks.

    ``gil_switch_s``: the loop lowers the interpreter's thread switch interval to this (the
    default is 5 ms) so that, with driver, simulator and recorder threads in the same process,
    the loop thread gets the GIL back soon after its sleep ends (measured with ``make bench``:
    teleop --sim period-jitter p99 ~1.3 ms -> ~0.7 ms). None leaves the interpreter alone.
    """

    def __init__(
        self, rate_hz: float, spin_s: float = 0.0008, history: int = 200_000, gil_switch_s: float | None = 0.0005
    ) -> None:
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        if gil_switch_s is not None and sys.getswitchinterval() > gil_switch_s:
            sys.setswitchinterval(gil_switch_s)
        self.rate_hz = float(rate_hz)
        self.period_ns = int(round(1e9 / rate_hz))
        self.spin_ns = int(spin_s * 1e9)
        self._next_ns: int | None = None
        self._wake_ns = np.zeros(history, dtype=np.int64)
        self._late_ns = np.zeros(history, dtype=np.int64)
        self._n = 0
        self._history = history
        self.overruns = 0

    def wait(self) -> int:
        now = time.monotonic_ns()
        if self._next_ns is None:
            self._next_ns = now
        elif now > self._next_ns + self.period_ns:
            self.overruns += 1
            self._next_ns = now
        deadline = self._next_ns
        remaining = deadline - now
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) * 1e-9)
        while True:
            now = time.monotonic_ns()
            if now >= deadline:
                break
        i = self._n % self._history
        self._wake_ns[i] = now
        self._late_ns[i] = now - deadline
        self._n += 1
        self._next_ns = deadline + self.period_ns
        return deadline

    def stats(self, last: int | None = None) -> LoopStats:
        """Figures over the kept history, or over the ``last`` ticks only (cheap: for live views)."""
        n = min(self._n, self._history)
        if last is not None:
            n = min(n, max(int(last), 0))
        if n < 2:
            return LoopStats(self._n, self.rate_hz, 0.0, 0.0, 0.0, 0.0, 0.0, self.overruns)
        idx = (np.arange(self._n - n, self._n) % self._history)
        wake = self._wake_ns[idx]
        late = self._late_ns[idx]
        periods = np.diff(wake).astype(np.float64)
        jitter = np.abs(periods - self.period_ns)
        achieved = 1e9 * (n - 1) / float(wake[-1] - wake[0]) if wake[-1] > wake[0] else 0.0
        return LoopStats(
            ticks=self._n,
            rate_hz=self.rate_hz,
            achieved_hz=achieved,
            period_jitter_median_us=float(np.median(jitter)) / 1e3,
            period_jitter_p99_us=float(np.percentile(jitter, 99)) / 1e3,
            lateness_median_us=float(np.median(late)) / 1e3,
            lateness_p99_us=float(np.percentile(late, 99)) / 1e3,
            overruns=self.overruns,
        )
