"""What a wire-level simulator moves: a position-controlled joint group ("plant").

Simulators (Piper CAN, LinkerHand CAN, ...) speak the protocol on one side and drive a
``JointPlant`` on the other. ``KinematicPlant`` is a self-contained first-order model used in
unit tests; ``teledex.hardware.sim.world`` provides plants backed by the shared PyBullet world.
Units: rad (revolute) or m (prismatic), rad/s or m/s.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class JointPlant(Protocol):
    dof: int

    def set_targets(self, q: np.ndarray) -> None:
        """Command position targets (units of the group)."""

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (q, dq, effort) now."""


class KinematicPlant:
    """Each joint moves toward its target at most ``max_vel`` (units/s), integrated lazily on read.

    Thread-safe; time base ``time.monotonic_ns()``.
    """

    def __init__(self, q0: np.ndarray, max_vel: np.ndarray | float) -> None:
        self._q = np.asarray(q0, dtype=np.float64).copy()
        self.dof = int(self._q.shape[0])
        self._target = self._q.copy()
        self._dq = np.zeros(self.dof)
        self._max_vel = np.broadcast_to(np.asarray(max_vel, dtype=np.float64), (self.dof,)).copy()
        self._t_ns = time.monotonic_ns()
        self._lock = threading.Lock()

    def _advance(self) -> None:
        now = time.monotonic_ns()
        dt = (now - self._t_ns) * 1e-9
        self._t_ns = now
        if dt <= 0:
            return
        err = self._target - self._q
        step = np.clip(err, -self._max_vel * dt, self._max_vel * dt)
        self._q += step
        self._dq = step / dt

    def set_targets(self, q: np.ndarray) -> None:
        with self._lock:
            self._advance()
            self._target = np.asarray(q, dtype=np.float64).copy()

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self._lock:
            self._advance()
            return self._q.copy(), self._dq.copy(), np.zeros(self.dof)
