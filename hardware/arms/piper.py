"""Agilex Piper arm driver over CAN (python-can), protocol V2 frames of ``piper_protocol``.

Joint order and units: joint1..joint6 in rad, then the gripper stroke in m (7 values).

Bring-up (``connect``): open the bus, start a receive thread, send 0x471 motor-enable every
~10 ms until all six 0x261-0x266 driver-enabled bits and the 0x2A8 gripper-enabled bit read 1,
then 0x151 (CAN command mode, MOVE J) until 0x2A1 reports CAN command mode, then wait for a
complete joint feedback set. Each ``send`` clamps (limits, per-tick step) and transmits 0x151,
0x155-0x157 and 0x159. ``hold`` re-sends the last measured pose: the safe stop. This driver
never sends 0x150 [0x02] (reset = the arm loses power and falls) and never disables motors.

Time stamps are ``time.monotonic_ns()`` taken when a frame leaves ``bus.recv``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can
import numpy as np

from teledex.hardware.arms import piper_protocol as pp
from teledex.hardware.base import DeviceBase, clamp_command
from teledex.hardware.errors import (
    DeviceInitError,
    DeviceIOError,
    DeviceTimeout,
    DeviceUnavailable,
    TeledexError,
)
from teledex.hardware.roles import Applied, JointFeatures, JointState

#: IDs a real Piper sends that this driver does not use (counted as ``ignored_id``, not unknown)
KNOWN_UNUSED_IDS: frozenset[int] = frozenset(
    (pp.ID_END_POSE_1, pp.ID_END_POSE_2, pp.ID_END_POSE_3, *pp.HIGHSPD_IDS)
    + tuple(range(0x473, 0x48F))  # config replies (0x473, 0x476, 0x478, 0x47B, 0x47C, 0x47E, 0x481-0x486)
    + (0x4AF,)  # firmware version
    + tuple(range(pp.ID_QUICK_STOP, pp.ID_MIT_CTRL_LAST + 1))  # control frames of another host / a leader
)

#: 0x471 motor numbers sent during enable: 0xFF (docstring: all incl. gripper) and 7 (SDK default,
#: documented both as "all" and as "gripper"). Sending both enables everything under either reading.
ENABLE_MOTOR_IDS: tuple[int, ...] = (pp.MOTOR_ALL, pp.MOTOR_ALL_ALT)

_ENABLE_PERIOD_S = 0.01


def open_can_bus(device: str, interface: str, channel: str, bitrate: int) -> can.BusABC:
    """``can.Bus(interface, channel, bitrate)`` with errors mapped to ``DeviceUnavailable``."""
    try:
        return can.Bus(interface=interface, channel=channel, bitrate=bitrate)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
        raise DeviceUnavailable(f"{device}: cannot open CAN bus {interface}:{channel}: {e}") from e


class CanReceiver:
    """Daemon thread that screens every frame read from ``bus`` and hands standard data frames
    to ``on_frame(arbitration_id, data, t_rx_ns)``.

    Counted through ``on_error(kind)`` (the device's ``count``): ``frames_rx`` for every frame,
    ``error_frame``, ``unknown_id`` for remote / extended frames, ``malformed`` when
    ``on_frame`` raises a ``ValueError`` (the codecs' ``MalformedFrame``), ``handler_error`` for
    any other exception - none of which ends the thread. A bus that keeps failing
    (``max_errors`` consecutive errors) ends the thread with ``error`` set.
    """

    def __init__(
        self,
        bus: can.BusABC,
        on_frame: Callable[[int, bytes, int], None],
        on_error: Callable[[str], None],
        name: str,
        max_errors: int = 50,
    ) -> None:
        self._bus = bus
        self._on_frame = on_frame
        self._on_error = on_error
        self._max_errors = max_errors
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.error: BaseException | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 1.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        errors = 0
        while not self._stop.is_set():
            try:
                msg = self._bus.recv(timeout=0.05)
            except (can.CanError, OSError) as e:
                if self._stop.is_set():
                    break
                self._on_error("rx_error")
                errors += 1
                if errors >= self._max_errors:
                    self.error = e
                    break
                time.sleep(0.01)
                continue
            errors = 0
            if msg is None:
                continue
            t_ns = time.monotonic_ns()
            self._on_error("frames_rx")
            if msg.is_error_frame:
                self._on_error("error_frame")
                continue
            if msg.is_remote_frame or msg.is_extended_id:
                self._on_error("unknown_id")
                continue
            try:
                self._on_frame(msg.arbitration_id, bytes(msg.data), t_ns)
            except ValueError:  # a malformed frame is counted and ignored
                self._on_error("malformed")
            except Exception:  # a bad frame must never end the receive thread
                self._on_error("handler_error")


@dataclass(frozen=True)
class _JointSet:
    q6: np.ndarray  # rad
    dq6: np.ndarray  # rad/s
    t_ns: int  # receive time of the newest frame of the set


@dataclass(frozen=True)
class _Gripper:
    fb: pp.GripperFeedback
    dq_m_s: float
    t_ns: int


class PiperArm(DeviceBase):
    """Agilex Piper (6 joints + gripper) on one CAN channel.

    ``speed_percent`` goes into every 0x151 (0-100). ``max_step_rad`` / ``max_step_gripper_m``
    bound the change per ``send`` around the last applied command. ``lower``/``upper`` (7
    values, rad x6 + m) may narrow the SDK limits. ``enable_timeout_s`` bounds each bring-up
    phase; ``feedback_timeout_s`` is the largest feedback age ``read`` accepts.
    ``gripper_effort_nm`` goes into 0x159. ``force_follower`` sends 0x470 [0xFC] first (for an
    arm that was configured as a leader).

    Counters (``stats()``): frames_rx, unknown_id, ignored_id, malformed, error_frame,
    clamped_limit, clamped_step, sent (commands), frames_tx, hold, rx_error, handler_error.
    """

    def __init__(
        self,
        name: str = "arm",
        channel: str = "can0",
        interface: str = "socketcan",
        bitrate: int = 1_000_000,
        speed_percent: int = 50,
        max_step_rad: float = 0.05,
        max_step_gripper_m: float = 0.005,
        lower: Sequence[float] | np.ndarray | None = None,
        upper: Sequence[float] | np.ndarray | None = None,
        enable_timeout_s: float = 3.0,
        feedback_timeout_s: float = 0.25,
        gripper_effort_nm: float = 1.0,
        force_follower: bool = False,
    ) -> None:
        super().__init__(name)
        if not 0 <= int(speed_percent) <= 100:
            raise ValueError(f"{name}: speed_percent {speed_percent} outside 0..100")
        if not 0.0 <= gripper_effort_nm <= 65.535:
            raise ValueError(f"{name}: gripper_effort_nm {gripper_effort_nm} outside 0..65.535 N*m")
        self.channel = channel
        self.interface = interface
        self.bitrate = int(bitrate)
        self.speed_percent = int(speed_percent)
        self.enable_timeout_s = float(enable_timeout_s)
        self.feedback_timeout_s = float(feedback_timeout_s)
        self.gripper_effort_nm = float(gripper_effort_nm)
        self.force_follower = bool(force_follower)
        self.features: JointFeatures = pp.piper_joint_features(max_step_rad, max_step_gripper_m, lower, upper)
        # hold() clamps only to the SDK table, so a narrowed preset never moves a holding arm
        self._sdk_features = pp.piper_joint_features(max_step_rad, max_step_gripper_m)

        self._bus: can.BusABC | None = None
        self._rx: CanReceiver | None = None
        self._state_lock = threading.Lock()
        self._reset_state()

    def _reset_state(self) -> None:
        self._pending: list[tuple[tuple[int, int], int] | None] = [None, None, None]
        self._set: _JointSet | None = None
        self._grip: _Gripper | None = None
        self._status: pp.ArmStatus | None = None
        self._lowspd: list[pp.LowSpeedFeedback | None] = [None] * 6
        self._fb_frames = 0
        self._last_applied: np.ndarray | None = None

    # -- lifecycle -------------------------------------------------------------------------
    def _open(self) -> None:
        self._reset_state()
        self._bus = open_can_bus(self.name, self.interface, self.channel, self.bitrate)
        self._rx = CanReceiver(self._bus, self._on_frame, self.count, name=f"{self.name}-piper-rx")
        self._rx.start()
        try:
            self._bring_up()
        except BaseException:
            self._stop_io()
            raise

    def _shutdown(self) -> None:
        try:
            self.hold()
        except TeledexError:
            self.count("hold_failed")
        finally:
            self._stop_io()

    def _stop_io(self) -> None:
        if self._rx is not None:
            self._rx.stop()
            self._rx = None
        if self._bus is not None:
            try:
                self._bus.shutdown()
            except (can.CanError, OSError):
                pass
            self._bus = None

    def _where(self) -> str:
        return f"{self.interface}:{self.channel}"

    def _bring_up(self) -> None:
        # 1. optional: force follower ("motion output") mode
        if self.force_follower:
            self._tx(pp.ID_LINKAGE_CONFIG, pp.encode_linkage_config(pp.LINKAGE_FOLLOWER))
        # 2. enable all motors until every driver reports enabled
        deadline = time.monotonic() + self.enable_timeout_s
        while True:
            for m in ENABLE_MOTOR_IDS:
                self._tx(pp.ID_MOTOR_ENABLE, pp.encode_motor_enable(m, True))
            missing = self.not_enabled()
            if not missing:
                break
            if time.monotonic() > deadline:
                with self._state_lock:
                    got_feedback = self._fb_frames > 0
                if not got_feedback:
                    raise DeviceTimeout(
                        f"{self.name}: no Piper feedback on {self._where()} within {self.enable_timeout_s} s "
                        "(arm powered? bus up at 1 Mbit/s? arm configured as leader?)"
                    )
                raise DeviceInitError(
                    f"{self.name}: Piper enable (0x471) timed out after {self.enable_timeout_s} s on "
                    f"{self._where()}: not enabled: {', '.join(missing)}"
                )
            time.sleep(_ENABLE_PERIOD_S)
        # 3. CAN command mode + MOVE J until 0x2A1 confirms
        deadline = time.monotonic() + self.enable_timeout_s
        mode = pp.encode_motion_ctrl_2(pp.CTRL_MODE_CAN, pp.MOVE_J, self.speed_percent)
        while True:
            self._tx(pp.ID_MOTION_CTRL_2, mode)
            st = self.status()
            if st is not None and st.ctrl_mode == pp.CTRL_MODE_CAN:
                break
            if time.monotonic() > deadline:
                got = "no 0x2A1 status" if st is None else f"ctrl_mode=0x{st.ctrl_mode:02X}"
                raise DeviceInitError(
                    f"{self.name}: Piper did not enter CAN command mode (0x151) within "
                    f"{self.enable_timeout_s} s on {self._where()} ({got})"
                )
            time.sleep(_ENABLE_PERIOD_S)
        # 4. a complete, fresh joint + gripper feedback set
        deadline = time.monotonic() + max(self.enable_timeout_s, self.feedback_timeout_s)
        while True:
            try:
                self._measured(check_age=True)
                return
            except DeviceTimeout:
                if time.monotonic() > deadline:
                    raise
            time.sleep(_ENABLE_PERIOD_S)

    # -- receive side ----------------------------------------------------------------------
    def _on_frame(self, cid: int, data: bytes, t_ns: int) -> None:
        """One standard data frame (screened by CanReceiver); codec errors propagate as malformed."""
        if cid in pp.JOINT_FB_IDS:
            self._on_joint_pair(pp.joint_pair_index(cid), pp.decode_joint_pair(cid, data), t_ns)
        elif cid == pp.ID_GRIPPER_FB:
            self._on_gripper(pp.decode_gripper_feedback(data), t_ns)
        elif cid == pp.ID_STATUS:
            st = pp.decode_status(data)
            with self._state_lock:
                self._status = st
                self._fb_frames += 1
        elif pp.ID_LOWSPD_FIRST <= cid <= pp.ID_LOWSPD_LAST:
            ls = pp.decode_lowspeed(cid, data)
            with self._state_lock:
                self._lowspd[ls.motor - 1] = ls
                self._fb_frames += 1
        elif cid in KNOWN_UNUSED_IDS:
            self.count("ignored_id")
        else:
            self.count("unknown_id")

    def _on_joint_pair(self, k: int, raw: tuple[int, int], t_ns: int) -> None:
        with self._state_lock:
            self._fb_frames += 1
            self._pending[k] = (raw, t_ns)
            if any(p is None for p in self._pending):
                return
            parts = [p for p in self._pending if p is not None]
            self._pending = [None, None, None]
            ts = [t for _, t in parts]
            if (max(ts) - min(ts)) * 1e-9 > self.feedback_timeout_s:
                return  # pieces of sets too far apart (lost frames): wait for a coherent set
            q6 = np.array([pp.mdeg_to_rad(v) for r, _ in parts for v in r])
            t_set = max(ts)
            prev = self._set
            dq6 = np.zeros(6)
            if prev is not None:
                dt = (t_set - prev.t_ns) * 1e-9
                dq6 = (q6 - prev.q6) / dt if dt > 0 else prev.dq6
            self._set = _JointSet(q6=q6, dq6=dq6, t_ns=t_set)

    def _on_gripper(self, fb: pp.GripperFeedback, t_ns: int) -> None:
        with self._state_lock:
            self._fb_frames += 1
            prev = self._grip
            dq = 0.0
            if prev is not None:
                dt = (t_ns - prev.t_ns) * 1e-9
                dq = (fb.stroke_m - prev.fb.stroke_m) / dt if dt > 0 else prev.dq_m_s
            self._grip = _Gripper(fb=fb, dq_m_s=dq, t_ns=t_ns)

    def _check_rx(self) -> None:
        rx = self._rx
        if rx is not None and not rx.alive and rx.error is not None:
            raise DeviceIOError(f"{self.name}: CAN receive on {self._where()} failed: {rx.error}")

    def _measured(self, check_age: bool) -> tuple[_JointSet, _Gripper]:
        with self._state_lock:
            s, g = self._set, self._grip
        if s is None or g is None:
            what = "joint feedback 0x2A5-0x2A7" if s is None else "gripper feedback 0x2A8"
            raise DeviceTimeout(f"{self.name}: no {what} received yet on {self._where()}")
        if check_age:
            now = time.monotonic_ns()
            for what, t in (("joint feedback 0x2A5-0x2A7", s.t_ns), ("gripper feedback 0x2A8", g.t_ns)):
                age_s = (now - t) * 1e-9
                if age_s > self.feedback_timeout_s:
                    raise DeviceTimeout(
                        f"{self.name}: {what} is {age_s:.3f} s old (> {self.feedback_timeout_s} s) "
                        f"on {self._where()}"
                    )
        return s, g

    # -- public API ------------------------------------------------------------------------
    def read(self) -> JointState:
        """Newest measured state: q (rad x6, m), dq (rad/s x6, m/s), effort (NaN x6, gripper N*m).

        ``t_capture_ns`` is the receive time of the newest frame of the 0x2A5-0x2A7 set.
        Raises ``DeviceTimeout`` if the feedback is older than ``feedback_timeout_s``.
        """
        self._require_connected()
        self._check_rx()
        s, g = self._measured(check_age=True)
        q = np.concatenate([s.q6, [g.fb.stroke_m]])
        dq = np.concatenate([s.dq6, [g.dq_m_s]])
        effort = np.concatenate([np.full(6, np.nan), [g.fb.effort_nm]])
        return JointState(q=q, dq=dq, t_capture_ns=s.t_ns, effort=effort)

    def send(self, target: np.ndarray | Sequence[float]) -> Applied:
        """Clamp ``target`` (7 values, rad x6 + m) and transmit it; returns what was sent.

        The step limit is taken around the last applied command (before the first command:
        around the measured pose).
        """
        self._require_connected()
        self._check_rx()
        ref = self._last_applied
        if ref is None:
            s, g = self._measured(check_age=True)
            ref = np.concatenate([s.q6, [g.fb.stroke_m]])
        applied = clamp_command(self.features, np.asarray(target, dtype=np.float64), ref)
        self._transmit(applied.q)
        self._last_applied = applied.q.copy()
        self.count("sent")
        if applied.clamped_limit.any():
            self.count("clamped_limit")
        if applied.clamped_step.any():
            self.count("clamped_step")
        return applied

    def hold(self) -> Applied:
        """Command the last MEASURED pose (the safe stop). Never e-stops, resets or disables."""
        self._require_connected()
        s, g = self._measured(check_age=False)
        q = np.concatenate([s.q6, [g.fb.stroke_m]])
        applied = clamp_command(self._sdk_features, q, None)
        self._transmit(applied.q)
        self._last_applied = applied.q.copy()
        self.count("hold")
        return applied

    def status(self) -> pp.ArmStatus | None:
        """The last decoded 0x2A1 (None before the first)."""
        with self._state_lock:
            return self._status

    def lowspeed(self) -> tuple[pp.LowSpeedFeedback | None, ...]:
        """The last 0x261-0x266 per motor 1..6 (None where nothing arrived yet)."""
        with self._state_lock:
            return tuple(self._lowspd)

    def gripper_feedback(self) -> pp.GripperFeedback | None:
        with self._state_lock:
            return None if self._grip is None else self._grip.fb

    def not_enabled(self) -> list[str]:
        """Names of the drivers whose feedback does not (yet) report driver-enabled."""
        with self._state_lock:
            ls, g = list(self._lowspd), self._grip
        out: list[str] = []
        for m, fb in enumerate(ls, start=1):
            if fb is None:
                out.append(f"joint{m} (no 0x{pp.lowspeed_id(m):03X} feedback)")
            elif not fb.driver_enabled:
                out.append(f"joint{m}")
        if g is None:
            out.append("gripper (no 0x2A8 feedback)")
        elif not g.fb.driver_enabled:
            out.append("gripper")
        return out

    # -- transmit side ---------------------------------------------------------------------
    def _tx(self, cid: int, data: bytes) -> None:
        bus = self._bus
        if bus is None:
            raise DeviceIOError(f"{self.name}: CAN bus {self._where()} is not open")
        try:
            bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False), timeout=0.1)
        except (can.CanError, OSError) as e:
            raise DeviceIOError(f"{self.name}: sending 0x{cid:03X} on {self._where()} failed: {e}") from e
        self.count("frames_tx")

    def _transmit(self, q7: np.ndarray) -> None:
        self._tx(pp.ID_MOTION_CTRL_2, pp.encode_motion_ctrl_2(pp.CTRL_MODE_CAN, pp.MOVE_J, self.speed_percent))
        for cid, data in pp.joint_target_frames(q7[:6]):
            self._tx(cid, data)
        self._tx(
            pp.ID_GRIPPER_CTRL,
            pp.encode_gripper_ctrl(float(q7[6]), self.gripper_effort_nm, pp.GRIPPER_ENABLE, 0),
        )
