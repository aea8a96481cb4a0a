"""A simulated UdexReal HandDriver: replays a glove clip as HandDriver-style UDP JSON packets.

The clip's channels are ``r0``..``r23`` (or ``l0``..``l23``) in ``deg``; each packet carries
the 24 values of ``side`` sampled at the send time (the clip loops), plus ``Seq`` (0, 1, 2 ...)
and ``TimestampMs`` (this process's monotonic clock, ms). Packets go out at ~``rate_hz`` with a
uniform random send-time jitter of +-``jitter_s``.
"""

from __future__ import annotations

import json
import random
import socket
import threading
import time
from types import TracebackType
from typing import Self

import numpy as np

from teledex.hardware.devices.glove_udexreal import channel_names
from teledex.hardware.sim.clips import Clip


def encode_packet(
    device_name: str,
    names: tuple[str, ...],
    values_deg: np.ndarray,
    seq: int | None = None,
    timestamp_ms: float | None = None,
) -> bytes:
    """One HandDriver JSON datagram (UTF-8) with the given channels."""
    dev: dict[str, object] = {
        "Bones": [],
        "Parameter": [{"Name": n, "Value": round(float(v), 4)} for n, v in zip(names, values_deg, strict=True)],
    }
    if seq is not None:
        dev["Seq"] = int(seq)
    if timestamp_ms is not None:
        dev["TimestampMs"] = float(timestamp_ms)
    return json.dumps({device_name: dev}, separators=(",", ":")).encode("utf-8")


class GloveSimulator:
    """Sends the clip to ``host:port`` over UDP from a daemon thread; ``sent`` counts packets."""

    def __init__(
        self,
        host: str,
        port: int,
        clip: Clip,
        side: str = "right",
        device_name: str = "teledex_sim",
        rate_hz: float = 120.0,
        jitter_s: float = 0.0005,
        seed: int | None = 0,
    ) -> None:
        if clip.unit != "deg":
            raise ValueError(f"glove clip {clip.name!r} has unit {clip.unit!r}, 'deg' expected")
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        self.names = channel_names(side)
        index = {n: i for i, n in enumerate(clip.names)}
        missing = [n for n in self.names if n not in index]
        if missing:
            raise ValueError(f"glove clip {clip.name!r} lacks channels {', '.join(missing)} for the {side} hand")
        self._cols = np.array([index[n] for n in self.names])
        self.host = host
        self.port = int(port)
        self.clip = clip
        self.side = side
        self.device_name = device_name
        self.rate_hz = float(rate_hz)
        self.jitter_s = float(jitter_s)
        self._rng = random.Random(seed)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._paused = threading.Event()
        self.sent = 0
        self.seq = 0

    def start(self) -> Self:
        if self._thread is not None:
            return self
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="glove-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def pause(self) -> None:
        """Stop sending (the glove goes silent) until ``resume()``."""
        self._paused.set()

    def resume(self) -> None:
        self._paused.clear()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    def values_at(self, t_s: float) -> np.ndarray:
        """The 24 channel values (deg) the clip gives at ``t_s`` s from its start (looping)."""
        return self.clip.sample(t_s)[self._cols]

    def _run(self) -> None:
        sock = self._sock
        assert sock is not None
        period = 1.0 / self.rate_hz
        t0 = time.monotonic()
        next_t = t0
        while not self._stop.is_set():
            now = time.monotonic()
            if not self._paused.is_set():
                pkt = encode_packet(
                    self.device_name,
                    self.names,
                    self.values_at(now - t0),
                    seq=self.seq,
                    timestamp_ms=time.monotonic_ns() / 1e6,
                )
                try:
                    sock.sendto(pkt, (self.host, self.port))
                    self.sent += 1
                except OSError:
                    pass  # nobody listening yet (ICMP port unreachable): keep going
                self.seq += 1
            next_t += period
            if next_t < now - period:
                next_t = now  # fell behind: do not burst
            jitter = self._rng.uniform(-self.jitter_s, self.jitter_s) if self.jitter_s > 0 else 0.0
            self._stop.wait(max(0.0, next_t + jitter - time.monotonic()))
