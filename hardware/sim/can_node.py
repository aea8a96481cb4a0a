"""The lifecycle every wire-level CAN simulator shares: its own python-can bus and a daemon thread.

A subclass implements ``_run()`` (the thread body: read ``self._bus``, answer, stop when
``self._stop`` is set) and may override ``_on_start()`` (called before the thread starts, e.g. to
anchor a clip's time). ``start()`` / ``stop()`` / context-manager use come from
:class:`~teledex.hardware.sim.sim_thread.SimThread`.
"""

from __future__ import annotations

import can

from teledex.hardware.sim.sim_thread import SimThread


class CanSimNode(SimThread):
    def __init__(self, channel: str, interface: str, thread_name: str) -> None:
        super().__init__(thread_name)
        self.channel = channel
        self.interface = interface
        self._bus: can.BusABC | None = None

    def _open_io(self) -> None:
        self._bus = can.Bus(interface=self.interface, channel=self.channel, receive_own_messages=False)

    def _close_io(self) -> None:
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None
