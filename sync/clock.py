"""The one time base: ``time.monotonic_ns()`` of this process.

Every capture stamp in teledex is on this clock. Wall time is read once per episode as an
anchor (``wall_anchor``). Device clocks other than ours are mapped with ``OffsetEstimator``.
"""

from __future__ import annotations

import time


def now_ns() -> int:
    """Monotonic time of this process, ns."""
    return time.monotonic_ns()


def wall_anchor() -> dict[str, int]:
    """A pair (monotonic_ns, wall-clock unix ns) read back to back, to anchor an episode."""
    m0 = time.monotonic_ns()
    w = time.time_ns()
    m1 = time.monotonic_ns()
    return {"monotonic_ns": (m0 + m1) // 2, "unix_ns": w}


class OffsetEstimator:
    """Estimate ``offset_ns`` so that ``local = device + offset`` for a device clock.

    Each sample pairs a device stamp with our receive stamp. Transport delay is only ever
    positive, so the minimum of (receive - device) over a sliding window is the best
    estimate of offset + minimal latency. ``window`` samples are kept.
    """

    def __init__(self, window: int = 256) -> None:
        self._window = window
        self._diffs: list[int] = []
        self.offset_ns: int | None = None

    def add(self, device_ns: int, local_rx_ns: int) -> int:
        d = local_rx_ns - device_ns
        self._diffs.append(d)
        if len(self._diffs) > self._window:
            del self._diffs[0]
        self.offset_ns = min(self._diffs)
        return self.offset_ns

    def to_local(self, device_ns: int) -> int:
        if self.offset_ns is None:
            raise ValueError("no samples yet: call add() first")
        return device_ns + self.offset_ns
