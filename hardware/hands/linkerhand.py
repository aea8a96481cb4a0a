"""LinkerHand driver (classic CAN protocol; O6 fully, L10 per the same tables) over python-can.

Sequence on ``connect()``:

1. open ``can.Bus(interface, channel, bitrate)``; start the receive thread;
2. request the version (0x64, DLC 1) until a reply arrives or ``connect_timeout_s`` passes
   (-> :class:`DeviceTimeout` naming the hand ID); a reply reporting the other hand side or a
   different DoF -> :class:`DeviceInitError`;
3. set the speed (0x05) and the torque limit (0x02) to ``speed_raw`` / ``torque_raw``;
4. start the poll thread: position read requests (0x01) at ``poll_hz``, temperature (0x33) and
   fault (0x35) requests at ``status_hz``; wait for the first complete position state.

No enable command exists in the classic protocol. Joint angles are in rad (see
:mod:`teledex.hardware.hands.linkerhand_protocol` for the mapping); raw 0-255 never leaves this
module except in ``last_raw_sent``.
"""

from __future__ import annotations

import threading
import time

import can
import numpy as np

from teledex.hardware.base import DeviceBase, clamp_command
from teledex.hardware.errors import DeviceInitError, DeviceIOError, DeviceTimeout, DeviceUnavailable
from teledex.hardware.hands.linkerhand_protocol import (
    Cmd,
    FrameGroup,
    HandModelSpec,
    MalformedFrame,
    VersionInfo,
    decode_group_reply,
    decode_version_reply,
    encode_position_set,
    encode_read_request,
    encode_speed_set,
    encode_torque_set,
    get_spec,
    rad_to_raw,
    raw_to_rad,
    scatter,
)
from teledex.hardware.roles import Applied, JointFeatures, JointState

_RX_TIMEOUT_S = 0.05
_DQ_MIN_DT_S = 0.004


class LinkerHand(DeviceBase):
    """A LinkerHand on a CAN bus; ``features`` (rad) are known before ``connect()``.

    Counters (``stats()``): ``frames_rx`` (frames with our ID), ``unknown_id``, ``malformed``,
    ``requests_seen`` (DLC-1 frames on our ID, e.g. another host polling), ``positions_rx``,
    ``sent`` (commands), ``clamped_limit`` / ``clamped_step`` (commands changed by the clamp),
    ``faults`` (joints that went from ok to a non-zero fault code), ``send_error``.
    """

    def __init__(
        self,
        name: str = "hand",
        channel: str = "can1",
        interface: str = "socketcan",
        bitrate: int = 1_000_000,
        model: str = "O6",
        side: str = "right",
        poll_hz: float = 60.0,
        speed_raw: int = 255,
        torque_raw: int = 255,
        max_step_rad: float = 0.08,
        timeout_s: float = 0.25,
        status_hz: float = 2.0,
        connect_timeout_s: float = 1.0,
    ) -> None:
        super().__init__(name)
        self.spec: HandModelSpec = get_spec(model, side)
        if not self.spec.driver_supported:
            raise ValueError(
                f"{name}: LinkerHand {self.spec.model} is not supported by this driver yet "
                "(firmware-dependent protocol; tables only)"
            )
        if not 0 <= int(speed_raw) <= 255 or not 0 <= int(torque_raw) <= 255:
            raise ValueError(f"{name}: speed_raw and torque_raw must be 0..255")
        if poll_hz <= 0 or timeout_s <= 0:
            raise ValueError(f"{name}: poll_hz and timeout_s must be > 0")
        self.channel = channel
        self.interface = interface
        self.bitrate = int(bitrate)
        self.poll_hz = float(poll_hz)
        self.status_hz = float(status_hz)
        self.speed_raw = int(speed_raw)
        self.torque_raw = int(torque_raw)
        self.timeout_s = float(timeout_s)
        self.connect_timeout_s = float(connect_timeout_s)
        n = self.spec.dof
        self.features = JointFeatures(
            names=self.spec.joint_names,
            units=("rad",) * n,
            lower=self.spec.lower,
            upper=self.spec.upper,
            max_step=np.full(n, float(max_step_rad)),
        )
        self.version: VersionInfo | None = None
        self.last_raw_sent: np.ndarray | None = None
        self._bus: can.BusABC | None = None
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._cond = threading.Condition(self._state_lock)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._reset_state()

    def _reset_state(self) -> None:
        n = self.spec.dof
        self._raw = np.zeros(n, dtype=np.uint8)
        self._group_rx_ns: dict[int, int] = {}
        self._q: np.ndarray | None = None
        self._q_t_ns = 0
        self._dq = np.zeros(n)
        self._dq_ref: tuple[np.ndarray, int] | None = None
        self._faults = np.zeros(n, dtype=np.int64)
        self._faults_t_ns = 0
        self._temps = np.zeros(n, dtype=np.int64)
        self._temps_t_ns = 0
        self._status_seen: dict[int, int] = {}
        self._last_cmd: np.ndarray | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    def _open(self) -> None:
        sid = self.spec.id_hex
        try:
            self._bus = can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as e:
            raise DeviceUnavailable(
                f"{self.name}: cannot open CAN {self.interface}:{self.channel} for LinkerHand {sid}: {e}"
            ) from e
        self._reset_state()
        self._stop.clear()
        rx = threading.Thread(target=self._rx_loop, name=f"{self.name}-rx", daemon=True)
        rx.start()
        self._threads = [rx]
        try:
            self._handshake()
        except BaseException:
            self._shutdown()
            raise
        poll = threading.Thread(target=self._poll_loop, name=f"{self.name}-poll", daemon=True)
        poll.start()
        self._threads.append(poll)
        try:
            self._wait_first_state()
        except BaseException:
            self._shutdown()
            raise

    def _handshake(self) -> None:
        spec = self.spec
        sid = spec.id_hex
        deadline = time.monotonic() + self.connect_timeout_s
        while self.version is None and time.monotonic() < deadline:
            self._send_msg(encode_read_request(spec, Cmd.VERSION))
            with self._cond:
                self._cond.wait_for(lambda: self.version is not None, timeout=min(0.1, self.connect_timeout_s))
        if self.version is None:
            raise DeviceTimeout(
                f"{self.name}: no version reply (0x64) from LinkerHand {spec.model} {spec.side} "
                f"at CAN ID {sid} on {self.interface}:{self.channel} within {self.connect_timeout_s:.2f} s"
            )
        v = self.version
        if v.side is not None and v.side != spec.side:
            raise DeviceInitError(
                f"{self.name}: CAN ID {sid} answered as a {v.side} hand, {spec.side} expected"
            )
        if spec.version_dof is not None and v.dof != spec.version_dof:
            raise DeviceInitError(
                f"{self.name}: CAN ID {sid} reports {v.dof} DoF, LinkerHand {spec.model} has {spec.version_dof}"
            )
        for m in encode_speed_set(spec, self.speed_raw) + encode_torque_set(spec, self.torque_raw):
            self._send_msg(m)

    def _wait_first_state(self) -> None:
        with self._cond:
            ok = self._cond.wait_for(lambda: self._q is not None, timeout=self.connect_timeout_s)
        if not ok:
            raise DeviceInitError(
                f"{self.name}: LinkerHand at CAN ID {self.spec.id_hex} answered the version request "
                f"but sent no position reply within {self.connect_timeout_s:.2f} s"
            )

    def _shutdown(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        self._threads = []
        if self._bus is not None:
            try:
                self._bus.shutdown()
            finally:
                self._bus = None

    # -- transport ---------------------------------------------------------------------------
    def _send_msg(self, msg: can.Message) -> None:
        bus = self._bus
        if bus is None:
            raise DeviceIOError(f"{self.name}: bus closed")
        try:
            with self._send_lock:
                bus.send(msg, timeout=0.05)
        except can.CanError as e:
            self.count("send_error")
            raise DeviceIOError(f"{self.name}: CAN send to {self.spec.id_hex} failed: {e}") from e

    def _rx_loop(self) -> None:
        bus = self._bus
        assert bus is not None
        while not self._stop.is_set():
            try:
                msg = bus.recv(timeout=_RX_TIMEOUT_S)
            except Exception:  # noqa: BLE001 - count, never crash the thread
                self.count("rx_error")
                time.sleep(_RX_TIMEOUT_S)
                continue
            if msg is None:
                continue
            t_ns = time.monotonic_ns()
            try:
                self._on_frame(msg, t_ns)
            except MalformedFrame:
                self.count("malformed")
            except Exception:  # noqa: BLE001
                self.count("malformed")

    def _on_frame(self, msg: can.Message, t_ns: int) -> None:
        spec = self.spec
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.arbitration_id != spec.can_id:
            self.count("unknown_id")
            return
        self.count("frames_rx")
        data = bytes(msg.data)
        if len(data) == 0:
            raise MalformedFrame("empty frame")
        if len(data) == 1:
            self.count("requests_seen")
            return
        cmd = data[0]
        if cmd == Cmd.VERSION:
            v = decode_version_reply(data)
            with self._cond:
                self.version = v
                self._cond.notify_all()
            return
        for g in spec.position_read:
            if g.cmd == cmd:
                self._on_position(g, decode_group_reply(data, g, "position reply"), t_ns)
                return
        for groups, kind in ((spec.fault, "fault"), (spec.temperature, "temp")):
            for g in groups:
                if g.cmd == cmd:
                    self._on_status(kind, g, decode_group_reply(data, g, f"{kind} reply"), t_ns)
                    return
        for g in spec.speed + spec.torque:
            if g.cmd == cmd:
                decode_group_reply(data, g, "readback")  # validated; values not needed
                self.count("readback_rx")
                return
        raise MalformedFrame(f"unknown command byte 0x{cmd:02X} from {spec.id_hex}")

    def _on_position(self, group: FrameGroup, payload: np.ndarray, t_ns: int) -> None:
        self.count("positions_rx")
        with self._cond:
            scatter(group, payload, self._raw)
            self._group_rx_ns[group.cmd] = t_ns
            if len(self._group_rx_ns) < len(self.spec.position_read):
                return
            q = raw_to_rad(self.spec, self._raw)
            t_cap = min(self._group_rx_ns.values())
            if self._dq_ref is None:
                self._dq_ref = (q, t_cap)
            else:
                q0, t0 = self._dq_ref
                dt = (t_cap - t0) * 1e-9
                if dt >= _DQ_MIN_DT_S:
                    self._dq = (q - q0) / dt
                    self._dq_ref = (q, t_cap)
            self._q = q
            self._q_t_ns = t_cap
            self._cond.notify_all()

    def _on_status(self, kind: str, group: FrameGroup, payload: np.ndarray, t_ns: int) -> None:
        with self._cond:
            if kind == "fault":
                before = self._faults.copy()
                scatter(group, payload, self._faults)
                new = int(np.count_nonzero((before == 0) & (self._faults != 0)))
                self._status_seen[group.cmd] = t_ns
                if all(g.cmd in self._status_seen for g in self.spec.fault):
                    self._faults_t_ns = min(self._status_seen[g.cmd] for g in self.spec.fault)
            else:
                scatter(group, payload, self._temps)
                self._status_seen[group.cmd] = t_ns
                new = 0
                if all(g.cmd in self._status_seen for g in self.spec.temperature):
                    self._temps_t_ns = min(self._status_seen[g.cmd] for g in self.spec.temperature)
            self._cond.notify_all()
        if new:
            self.count("faults", new)

    def _poll_loop(self) -> None:
        spec = self.spec
        period_ns = int(1e9 / self.poll_hz)
        status_period_ns = int(1e9 / self.status_hz) if self.status_hz > 0 else 0
        next_ns = time.monotonic_ns()
        next_status_ns = next_ns
        while not self._stop.is_set():
            now = time.monotonic_ns()
            try:
                for g in spec.position_read:
                    self._send_msg(encode_read_request(spec, g.cmd))
                if status_period_ns and now >= next_status_ns:
                    self._request_status()
                    next_status_ns = now + status_period_ns
            except DeviceIOError:
                pass  # counted as send_error; a dead bus shows up as DeviceTimeout in read()
            next_ns += period_ns
            if next_ns < now:
                next_ns = now + period_ns
            self._stop.wait(max(0.0, (next_ns - time.monotonic_ns()) * 1e-9))

    def _request_status(self) -> None:
        for g in self.spec.temperature + self.spec.fault:
            self._send_msg(encode_read_request(self.spec, g.cmd))

    # -- Hand API ----------------------------------------------------------------------------
    def read(self) -> JointState:
        """Newest measured state: ``q`` (rad), ``dq`` (rad/s, finite difference of replies),
        ``t_capture_ns`` = receive time of the (oldest group of the) newest position reply.

        Raises DeviceTimeout when that reply is older than ``timeout_s``."""
        self._require_connected()
        with self._state_lock:
            q, t_ns, dq = self._q, self._q_t_ns, self._dq.copy()
        age_s = (time.monotonic_ns() - t_ns) * 1e-9
        if q is None or age_s > self.timeout_s:
            raise DeviceTimeout(
                f"{self.name}: no position reply from LinkerHand CAN ID {self.spec.id_hex} for "
                f"{age_s:.3f} s (timeout {self.timeout_s:.3f} s)"
            )
        return JointState(q=q.copy(), dq=dq, t_capture_ns=t_ns, effort=None)

    def send(self, q_rad: np.ndarray) -> Applied:
        """Clamp (limits, then ``max_step_rad`` around the last command), quantize to raw and send.

        ``Applied.q`` is the angle the sent raw bytes represent (re-quantized), in rad."""
        self._require_connected()
        reference = self._last_cmd
        if reference is None:
            reference = self.read().q
        applied = clamp_command(self.features, q_rad, reference)
        raw = rad_to_raw(self.spec, applied.q)
        q_sent = raw_to_rad(self.spec, raw)
        for m in encode_position_set(self.spec, raw):
            self._send_msg(m)
        self._last_cmd = q_sent
        self.last_raw_sent = raw
        self.count("sent")
        if applied.clamped_limit.any():
            self.count("clamped_limit")
        if applied.clamped_step.any():
            self.count("clamped_step")
        return Applied(
            q=q_sent,
            requested=applied.requested,
            clamped_limit=applied.clamped_limit,
            clamped_step=applied.clamped_step,
            t_sent_ns=time.monotonic_ns(),
        )

    def hold(self) -> Applied:
        """Command the last measured pose (the safe stop)."""
        state = self.read()
        self._last_cmd = state.q.copy()  # step limit around the measured pose, not an old command
        return self.send(state.q)

    def _status(self, kind: str, max_age_s: float) -> np.ndarray:
        self._require_connected()
        groups = self.spec.fault if kind == "fault" else self.spec.temperature

        def fresh() -> bool:
            t = self._faults_t_ns if kind == "fault" else self._temps_t_ns
            return t > 0 and (time.monotonic_ns() - t) * 1e-9 <= max_age_s

        with self._cond:
            ok = fresh()
        if not ok:
            for g in groups:
                self._send_msg(encode_read_request(self.spec, g.cmd))
            with self._cond:
                ok = self._cond.wait_for(fresh, timeout=self.timeout_s)
        if not ok:
            cmds = "/".join(f"0x{g.cmd:02X}" for g in groups)
            raise DeviceTimeout(f"{self.name}: no {kind} reply ({cmds}) from LinkerHand {self.spec.id_hex}")
        with self._cond:
            return (self._faults if kind == "fault" else self._temps).copy()

    def faults(self, max_age_s: float = 1.0) -> np.ndarray:
        """Fault code per joint (0 = ok; see ``linkerhand_protocol.FAULT_NAMES``).

        Uses the background 0x35 poll if it is younger than ``max_age_s``, else asks now."""
        return self._status("fault", max_age_s)

    def temperatures(self, max_age_s: float = 1.0) -> np.ndarray:
        """Motor temperature per joint, degC (0x33)."""
        return self._status("temp", max_age_s)
