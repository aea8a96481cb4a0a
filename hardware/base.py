"""Lifecycle, counters and the safety clamp shared by every adapter.

Adapters override only the raw I/O (``_open`` / ``_shutdown`` and their own read/send);
this base does the connect/close state machine, context-manager use, ``NotConnected``
checks and per-device counters.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from types import TracebackType
from typing import Self

import numpy as np

from teledex.hardware.errors import NotConnected
from teledex.hardware.roles import Applied, JointFeatures


class DeviceBase:
    """Connect/close once, context manager, thread-safe counters.

    ``counters`` counts named events (``frames_rx``, ``malformed``, ``unknown_id``,
    ``dropped``, ``clamped_limit``, ``clamped_step`` ...); read with ``stats()``.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._connected = False
        self._lock = threading.Lock()
        self._counters: Counter[str] = Counter()

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        if self._connected:
            return
        self._open()
        self._connected = True

    def close(self) -> None:
        if not self._connected:
            return
        try:
            self._shutdown()
        finally:
            self._connected = False

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _require_connected(self) -> None:
        if not self._connected:
            raise NotConnected(f"{self.name}: call connect() first")

    # -- hooks for adapters ----------------------------------------------------------------
    def _open(self) -> None:
        """Open the transport and bring the device up. Raise DeviceInitError/DeviceUnavailable."""

    def _shutdown(self) -> None:
        """Release the transport. Never cut power to a loaded arm here."""

    # -- counters --------------------------------------------------------------------------
    def count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self._counters[key] += n

    def stats(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counters)


def clamp_command(features: JointFeatures, target: np.ndarray, reference: np.ndarray | None) -> Applied:
    """Clamp ``target`` to the joint limits, then to ``max_step`` around ``reference``.

    ``reference`` is the last command sent (or the measured pose before the first command);
    None skips the step limit. Units are those of ``features`` (rad | m). NaN entries in
    ``target`` are replaced by the reference (or the current limit-clamped value) so a bad
    input never moves a joint.
    """
    req = np.asarray(target, dtype=np.float64).reshape(-1)
    if req.shape[0] != features.dof:
        raise ValueError(f"command has {req.shape[0]} values, {features.dof} joints expected")
    q = req.copy()
    bad = ~np.isfinite(q)
    if bad.any():
        fallback = reference if reference is not None else (features.lower + features.upper) / 2
        q[bad] = fallback[bad]
    limited = np.clip(q, features.lower, features.upper)
    clamped_limit = (limited != q) | bad
    clamped_step = np.zeros(features.dof, dtype=bool)
    if reference is not None:
        lo = reference - features.max_step
        hi = reference + features.max_step
        stepped = np.clip(limited, lo, hi)
        clamped_step = stepped != limited
        limited = np.clip(stepped, features.lower, features.upper)
    return Applied(
        q=limited,
        requested=req,
        clamped_limit=clamped_limit,
        clamped_step=clamped_step,
        t_sent_ns=time.monotonic_ns(),
    )
