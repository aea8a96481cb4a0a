"""The sending side of a simulated UDP operator device: a paced daemon thread.

A subclass builds one datagram in ``packet(now_s)`` (``now_s`` = ``time.monotonic()`` at the
send); this base sends it to ``host:port`` at ~``rate_hz`` with a uniform send-time jitter of
+-``jitter_s``, counts ``sent`` and ``seq``, never bursts after falling behind, and offers
``pause()`` / ``resume()``; ``start()`` / ``stop()`` / context-manager use come from
:class:`~teledex.hardware.sim.sim_thread.SimThread`.
"""

from __future__ import annotations

import random
import socket
import threading
import time
from typing import ClassVar

from teledex.hardware.sim.sim_thread import SimThread


class PacedUdpSender(SimThread):
    thread_name: ClassVar[str] = "udp-sim"

    def __init__(self, host: str, port: int, rate_hz: float, jitter_s: float, seed: int | None) -> None:
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        super().__init__(self.thread_name)
        self.host = host
        self.port = int(port)
        self.rate_hz = float(rate_hz)
        self.jitter_s = float(jitter_s)
        self._rng = random.Random(seed)
        self._sock: socket.socket | None = None
        self._paused = threading.Event()
        self.sent = 0
        self.seq = 0

    def packet(self, now_s: float) -> bytes:
        """The datagram to send at monotonic time ``now_s`` (s); ``self.seq`` is its sequence number."""
        raise NotImplementedError

    def _send(self, data: bytes) -> None:
        """Send one datagram to ``host:port`` (raises ``OSError`` when it cannot); a subclass with
        another transport overrides this."""
        sock = self._sock
        if sock is None:
            raise OSError("sender stopped")
        sock.sendto(data, (self.host, self.port))

    def _open_io(self) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def _close_io(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def pause(self) -> None:
        """Stop sending (the device goes silent) until ``resume()``."""
        self._paused.set()

    def resume(self) -> None:
        self._paused.clear()

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if not self._paused.is_set():
                try:
                    self._send(self.packet(now))
                    self.sent += 1
                except OSError:
                    pass  # nobody listening yet (ICMP port unreachable): keep going
                self.seq += 1
            next_t += period
            if next_t < now - period:
                next_t = now  # fell behind: do not burst
            jitter = self._rng.uniform(-self.jitter_s, self.jitter_s) if self.jitter_s > 0 else 0.0
            self._stop.wait(max(0.0, next_t + jitter - time.monotonic()))
