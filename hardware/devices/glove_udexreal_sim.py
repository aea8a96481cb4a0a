"""A simulated UdexReal HandDriver: replays a glove clip as HandDriver-style UDP JSON packets.

The clip's channels are ``r0``..``r23`` (or ``l0``..``l23``) in ``deg``; each packet carries
the 24 values of ``side`` sampled at the send time (the clip loops), plus ``Seq`` (0, 1, 2 ...)
and ``TimestampMs`` (this process's monotonic clock, ms). Packets go out at ~``rate_hz`` with a
uniform random send-time jitter of +-``jitter_s``.
"""

from __future__ import annotations

import json
import time

import numpy as np

from teledex.hardware.devices.glove_udexreal import channel_names
from teledex.hardware.sim.clips import Clip
from teledex.hardware.sim.udp_sender import PacedUdpSender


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


class GloveSimulator(PacedUdpSender):
    """Sends the clip to ``host:port`` over UDP from a daemon thread; ``sent`` counts packets."""

    thread_name = "glove-sim"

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
        super().__init__(host, port, rate_hz, jitter_s, seed)
        self.names = channel_names(side)
        index = {n: i for i, n in enumerate(clip.names)}
        missing = [n for n in self.names if n not in index]
        if missing:
            raise ValueError(f"glove clip {clip.name!r} lacks channels {', '.join(missing)} for the {side} hand")
        self._cols = np.array([index[n] for n in self.names])
        self.clip = clip
        self.side = side
        self.device_name = device_name
        self._t0 = time.monotonic()

    def _on_start(self) -> None:
        self._t0 = time.monotonic()  # the clip starts when sending starts

    def values_at(self, t_s: float) -> np.ndarray:
        """The 24 channel values (deg) the clip gives at ``t_s`` s from its start (looping)."""
        return self.clip.sample(t_s)[self._cols]

    def packet(self, now_s: float) -> bytes:
        return encode_packet(
            self.device_name,
            self.names,
            self.values_at(now_s - self._t0),
            seq=self.seq,
            timestamp_ms=time.monotonic_ns() / 1e6,
        )
