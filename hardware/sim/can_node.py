"""The lifecycle every wire-level CAN simulator shares: its own python-can bus and a daemon thread.

A subclass implements ``_run()`` (the thread body: read ``self._bus``, answer, stop when
``self._stop`` is set) and may override ``_on_start()`` (called before the thread starts, e.g. to
anchor a clip's time). ``start()`` / ``stop()`` / context-manager use are here.
"""

from __future__ import annotations

import threading
from types import TracebackType
from typing import Self

import can


class CanSimNode:
    def __init__(self, channel: str, interface: str, thread_name: str) -> None:
        self.channel = channel
        self.interface = interface
        self._thread_name = thread_name
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus: can.BusABC | None = None

    def _run(self) -> None:
        raise NotImplementedError

    def _on_start(self) -> None:
        """Called by ``start()`` after the bus is open, before the thread runs."""

    def start(self) -> Self:
        if self._thread is not None:
            return self
        self._bus = can.Bus(interface=self.interface, channel=self.channel, receive_own_messages=False)
        self._stop.clear()
        self._on_start()
        self._thread = threading.Thread(target=self._run, name=self._thread_name, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()
