"""What every UDP-streamed operator device shares: the socket, the receive thread, the newest intent.

A subclass parses one datagram in ``on_datagram(data, t_rx_ns)`` (raising a
``MalformedPacket`` with a ``reason`` for anything it rejects) and publishes what it accepts
with ``_publish(intent)`` while holding ``self._cond``. This base binds the socket (``port=0``:
an ephemeral port, the bound one in ``port`` after connect), runs the receive thread, counts
``rx`` / ``malformed`` / ``malformed_<reason>`` (and reasons in ``COUNTED_AS_IS`` under their
own name), and serves ``read()`` (newest intent, None before the first, ``DeviceTimeout`` once
the stream stopped for longer than ``timeout_s``) and ``wait_first()``. A subclass with another
transport (the VR device's WebSocket) overrides ``_start_receiver`` / ``_stop_receiver`` and hands
each message to ``_receive(data, t_rx_ns)``, the same path as a datagram. Stamps:
``time.monotonic_ns()`` at receive.
"""

from __future__ import annotations

import socket
import threading
import time
from typing import ClassVar

from teledex.hardware.base import DeviceBase
from teledex.hardware.errors import DeviceTimeout, DeviceUnavailable
from teledex.hardware.roles import Intent

#: the largest UDP payload over IPv4
MAX_UDP_PAYLOAD = 65507


class MalformedPacket(ValueError):
    """A datagram the device rejects; ``reason`` is a short machine-readable key (oversize, not_json ...)."""

    label: ClassVar[str] = "packet"

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{self.label} {reason}: {detail}")


class UdpIntentDevice(DeviceBase):
    """Base of UDP operator devices (see the module docstring). ``stream_label`` names the
    packets in error messages ("glove packet", "VR tracking packet")."""

    stream_label: ClassVar[str] = "packet"
    #: rejection reasons counted under their own name instead of ``malformed_<reason>``
    COUNTED_AS_IS: ClassVar[frozenset[str]] = frozenset()

    def __init__(self, name: str, host: str, port: int, side: str, timeout_s: float, max_bytes: int) -> None:
        super().__init__(name)
        self.host = host
        self.port = int(port)
        self.side = side
        self.timeout_s = float(timeout_s)
        self.max_bytes = int(max_bytes)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._latest: Intent | None = None
        self._n_valid = 0
        self.transport_label = "UDP"  # names the transport in error messages

    # -- hooks ---------------------------------------------------------------------------------
    def on_datagram(self, data: bytes, t_rx_ns: int) -> Intent | None:
        """Parse and accept one datagram received at ``t_rx_ns``; the new intent or None."""
        raise NotImplementedError

    def _reset_stream(self) -> None:
        """Forget per-stream state (sequence numbers, clock offsets) before a (re)connect."""

    def _publish(self, intent: Intent) -> None:
        """Make ``intent`` the newest; call while holding ``self._cond``."""
        self._latest = intent
        self._cond.notify_all()

    # -- lifecycle -----------------------------------------------------------------------------
    def _open(self) -> None:
        self._latest = None
        self._n_valid = 0
        self._reset_stream()
        self._stop.clear()
        self._start_receiver()

    def _shutdown(self) -> None:
        self._stop.set()
        self._stop_receiver()

    def _start_receiver(self) -> None:
        """Bind the UDP socket (the bound port into ``port``) and start the receive thread; a
        subclass with another transport overrides this and ``_stop_receiver`` and feeds
        ``_receive``."""
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.bind((self.host, self.port))
        except OSError as e:
            raise DeviceUnavailable(f"{self.name}: cannot bind UDP {self.host}:{self.port}: {e}") from e
        sock.settimeout(0.05)
        self._sock = sock
        self.port = sock.getsockname()[1]
        self._thread = threading.Thread(target=self._rx_loop, name=f"{self.name}-udp", daemon=True)
        self._thread.start()

    def _stop_receiver(self) -> None:
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _rx_loop(self) -> None:
        sock = self._sock
        assert sock is not None
        while not self._stop.is_set():
            try:
                data, _addr = sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                self.count("rx_error")
                time.sleep(0.01)
                continue
            self._receive(data, time.monotonic_ns())

    def _receive(self, data: bytes, t_rx_ns: int) -> None:
        """One datagram (or message) received at ``t_rx_ns``: count it, parse it, count a rejection."""
        self.count("rx")
        try:
            self.on_datagram(data, t_rx_ns)
        except MalformedPacket as e:
            if e.reason in self.COUNTED_AS_IS:
                self.count(e.reason)
            else:
                self.count("malformed")
                self.count(f"malformed_{e.reason}")
        except Exception:  # noqa: BLE001 - never let the receive thread die
            self.count("malformed")
            self.count("malformed_internal")

    # -- reading ---------------------------------------------------------------------------------
    def read(self) -> Intent | None:
        """Newest intent, None before the first packet; DeviceTimeout if the stream stopped."""
        self._require_connected()
        with self._cond:
            latest = self._latest
        if latest is None:
            return None
        age_s = (time.monotonic_ns() - latest.t_capture_ns) * 1e-9
        if age_s > self.timeout_s:
            raise DeviceTimeout(
                f"{self.name}: no valid {self.stream_label} on {self.transport_label} {self.host}:{self.port} "
                f"for {age_s:.3f} s (timeout {self.timeout_s:.3f} s)"
            )
        return latest

    def wait_first(self, timeout_s: float = 2.0) -> Intent:
        """Block until the first valid packet carrying our hand arrives; DeviceTimeout otherwise."""
        self._require_connected()
        with self._cond:
            ok = self._cond.wait_for(lambda: self._latest is not None, timeout=timeout_s)
            latest = self._latest
        if not ok or latest is None:
            raise DeviceTimeout(
                f"{self.name}: no valid {self.side}-hand {self.stream_label} on {self.transport_label} "
                f"{self.host}:{self.port} within {timeout_s:.2f} s (stats {self.stats()})"
            )
        return latest
