"""A LinkerHand (classic CAN protocol) on the far side of a python-can bus.

The simulator owns its own ``can.Bus`` and answers on the hand's ID exactly like the hand:

* DLC-1 read request ``[cmd]`` -> reply ``[cmd, values...]`` for every known group
  (positions, speed, torque limit, temperatures 0x33, faults 0x35, version 0x64).
* ``0x01`` (and the other position-set groups) with data sets targets in raw 0-255; raw is
  converted to rad with the model's mapping and fed to the plant; groups with
  ``reply_on_set`` (O6 / L10) reply with the current positions.
* Speed set (0x05 ...) limits how fast the commanded setpoint moves. Our model (a choice; the
  real hand's "0.732 RPM per unit" depends on an unpublished gear ratio) is linear:
  ``joint speed (raw units/s) = speed_raw_per_s * speed / 255``, i.e. at speed 255 a joint
  covers its full 0-255 range in ``255 / speed_raw_per_s`` s; speed 0 stops the joint.
  The setpoint ramp is ours; the plant then follows the setpoint with its own dynamics.
* Torque-limit set (0x02 ...) is stored and read back; it does not change the motion.
* No enable is needed (the classic SDKs send none). Frames for other IDs are counted and ignored.

``silence()`` / ``resume()`` stop / restart answering (and acting on) frames; ``set_fault``
injects a fault code; ``set_temperature`` sets a reported temperature.
"""

from __future__ import annotations

import threading
import time
from collections import Counter

import can
import numpy as np

from teledex.hardware.hands.linkerhand_protocol import (
    RAW_MAX,
    Cmd,
    FrameGroup,
    MalformedFrame,
    VersionInfo,
    decode_group_reply,
    encode_group_reply,
    encode_version_reply,
    get_spec,
    rad_to_raw,
    raw_to_rad,
    scatter,
)
from teledex.hardware.sim.can_node import CanSimNode
from teledex.hardware.sim.plant import JointPlant, KinematicPlant

_TICK_S = 0.005


class LinkerHandSimulator(CanSimNode):
    """Simulated LinkerHand answering on its CAN ID (0x27 right / 0x28 left).

    ``plant`` is driven in rad; default a :class:`KinematicPlant` starting at the open pose
    (raw 255 where direction is -1) that follows the ramped setpoint quickly. ``version`` is the
    (version, batch) pair reported in the 0x64 reply.
    """

    def __init__(
        self,
        channel: str,
        interface: str = "virtual",
        model: str = "O6",
        side: str = "right",
        plant: JointPlant | None = None,
        speed_raw_per_s: float = 1000.0,
        version: tuple[int, int] = (1, 1),
        serial: bytes = b"SIM",
        temperature_degC: float = 35.0,
    ) -> None:
        self.spec = get_spec(model, side)
        super().__init__(channel, interface, f"linkerhand-sim-{self.spec.id_hex}")
        self.speed_raw_per_s = float(speed_raw_per_s)
        n = self.spec.dof
        open_raw = np.full(n, RAW_MAX, dtype=np.uint8)
        q_open = raw_to_rad(self.spec, open_raw)
        if plant is None:
            plant = KinematicPlant(q_open, max_vel=50.0)
        if plant.dof != n:
            raise ValueError(f"plant has {plant.dof} joints, LinkerHand {model} has {n}")
        self.plant = plant
        q_now, _, _ = plant.state()
        self._setpoint_rad = np.clip(np.asarray(q_now, dtype=np.float64), self.spec.lower, self.spec.upper)
        self._target_rad = self._setpoint_rad.copy()
        self._speed_raw = np.full(n, RAW_MAX, dtype=np.int64)
        self._torque_raw = np.full(n, RAW_MAX, dtype=np.int64)
        self._accel_raw = np.zeros(n, dtype=np.int64)
        self._faults = np.zeros(n, dtype=np.int64)
        self._temps = np.full(n, int(round(temperature_degC)), dtype=np.int64)
        self._version = VersionInfo(
            dof=self.spec.version_dof if self.spec.version_dof is not None else n,
            version=version[0],
            batch=version[1],
            side_byte=76 if self.spec.side == "left" else 82,
            serial=bytes(serial)[:3],
        )
        self._lock = threading.Lock()
        self._silenced = threading.Event()
        self._t_last_ns = time.monotonic_ns()
        self.counts: Counter[str] = Counter()
        # Which set-groups / read-groups exist per command byte.
        self._set_groups: dict[int, FrameGroup] = {}
        for g in self.spec.position_set:
            self._set_groups.setdefault(g.cmd, g)
        self._read_groups: dict[int, FrameGroup] = {g.cmd: g for g in self.spec.position_read}

    # -- lifecycle ---------------------------------------------------------------------------
    def _on_start(self) -> None:
        self._t_last_ns = time.monotonic_ns()

    # -- test hooks --------------------------------------------------------------------------
    def silence(self) -> None:
        """Stop answering (frames are still counted as ``ignored_silenced``)."""
        self._silenced.set()

    def resume(self) -> None:
        self._silenced.clear()

    def set_fault(self, slot: int, code: int) -> None:
        """Report fault ``code`` (0 = ok) for joint ``slot`` in 0x35 replies."""
        with self._lock:
            self._faults[slot] = int(code)

    def clear_faults(self) -> None:
        with self._lock:
            self._faults[:] = 0

    def set_temperature(self, slot: int, degC: float) -> None:
        with self._lock:
            self._temps[slot] = int(round(degC))

    @property
    def speed_raw(self) -> np.ndarray:
        with self._lock:
            return self._speed_raw.copy()

    @property
    def torque_raw(self) -> np.ndarray:
        with self._lock:
            return self._torque_raw.copy()

    @property
    def target_rad(self) -> np.ndarray:
        with self._lock:
            return self._target_rad.copy()

    def positions_raw(self) -> np.ndarray:
        """Current plant positions as raw 0-255 (what a 0x01 reply carries)."""
        q, _, _ = self.plant.state()
        return rad_to_raw(self.spec, np.clip(q, self.spec.lower, self.spec.upper))

    def stats(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    # -- internals ---------------------------------------------------------------------------
    def _count(self, key: str) -> None:
        with self._lock:
            self.counts[key] += 1

    def _advance(self) -> None:
        now = time.monotonic_ns()
        dt = (now - self._t_last_ns) * 1e-9
        self._t_last_ns = now
        if dt <= 0:
            return
        with self._lock:
            span = self.spec.upper - self.spec.lower
            vmax_rad = self.speed_raw_per_s * (self._speed_raw / RAW_MAX) * span / RAW_MAX
            err = self._target_rad - self._setpoint_rad
            self._setpoint_rad = self._setpoint_rad + np.clip(err, -vmax_rad * dt, vmax_rad * dt)
            sp = self._setpoint_rad.copy()
        self.plant.set_targets(sp)

    def _run(self) -> None:
        bus = self._bus
        assert bus is not None
        while not self._stop.is_set():
            try:
                msg = bus.recv(timeout=_TICK_S)
            except Exception:  # noqa: BLE001 - a broken bus must not kill the thread silently
                self._count("bus_error")
                time.sleep(_TICK_S)
                continue
            self._advance()
            if msg is None:
                continue
            try:
                self._handle(bus, msg)
            except MalformedFrame:
                self._count("malformed")
            except Exception:  # noqa: BLE001
                self._count("handler_error")

    def _send(self, bus: can.BusABC, msg: can.Message) -> None:
        try:
            bus.send(msg)
            self._count("replies")
        except can.CanError:
            self._count("send_error")

    def _handle(self, bus: can.BusABC, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.arbitration_id != self.spec.can_id:
            self._count("other_id")
            return
        if self._silenced.is_set():
            self._count("ignored_silenced")
            return
        data = bytes(msg.data)
        if not data:
            raise MalformedFrame("empty frame")
        cmd = data[0]
        if len(data) == 1:
            self._count(f"read_0x{cmd:02X}")
            self._handle_read(bus, cmd)
            return
        self._count(f"set_0x{cmd:02X}")
        spec = self.spec
        if cmd in self._set_groups:
            g = self._set_groups[cmd]
            payload = decode_group_reply(data, g, "position set")
            raw = rad_to_raw(spec, self._setpoint_target_clip())
            scatter(g, payload, raw)
            with self._lock:
                q_new = raw_to_rad(spec, raw)
                for j in g.joints:
                    if j is not None:
                        self._target_rad[j] = q_new[j]
            self._advance()
            if g.reply_on_set:
                self._reply_positions(bus, self._read_groups.get(cmd, g))
            return
        for groups, store in ((spec.speed, "_speed_raw"), (spec.torque, "_torque_raw")):
            for g in groups:
                if g.cmd == cmd:
                    payload = decode_group_reply(data, g, "set")
                    with self._lock:
                        scatter(g, payload, getattr(self, store))
                    return
        if spec.model == "O6" and cmd == Cmd.ACCELERATION:
            payload = decode_group_reply(data, FrameGroup(cmd, tuple(range(spec.dof))), "acceleration set")
            with self._lock:
                self._accel_raw[:] = payload
            return
        self._count("unknown_cmd")

    def _setpoint_target_clip(self) -> np.ndarray:
        with self._lock:
            return np.clip(self._target_rad, self.spec.lower, self.spec.upper)

    def _reply_positions(self, bus: can.BusABC, group: FrameGroup) -> None:
        self._send(bus, encode_group_reply(self.spec, group, self.positions_raw()))

    def _handle_read(self, bus: can.BusABC, cmd: int) -> None:
        spec = self.spec
        if cmd == Cmd.VERSION:
            self._send(bus, encode_version_reply(self._version, spec))
            return
        if cmd in self._read_groups:
            self._reply_positions(bus, self._read_groups[cmd])
            return
        for groups, store in (
            (spec.speed, "_speed_raw"),
            (spec.torque, "_torque_raw"),
            (spec.temperature, "_temps"),
            (spec.fault, "_faults"),
        ):
            for g in groups:
                if g.cmd == cmd:
                    with self._lock:
                        values = getattr(self, store).copy()
                    self._send(bus, encode_group_reply(spec, g, values))
                    return
        self._count("unknown_cmd")
