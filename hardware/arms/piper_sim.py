"""Protocol-level Piper simulators on a python-can bus (normally ``interface="virtual"``).

``PiperSimulator`` answers like a Piper follower arm (facts 1.8 / 1.11): it ignores motion
frames until the motors are enabled (0x471) and the arm is in CAN command mode + MOVE J
(0x151), clamps joint targets to the SDK limits (0x2A1 arm_status 0x04 + err_code angle-limit
bits), reports reached / not reached, drives a ``JointPlant`` (default ``KinematicPlant``), and
emits 0x2A1, 0x2A5-0x2A7, 0x2A8 at ``feedback_hz`` and 0x261-0x266 at ``lowspeed_hz``.

``PiperLeaderSimulator`` plays a ``Clip`` as a Piper leader ("teaching-input") arm does: it
transmits the control frames 0x151, 0x155-0x157, 0x159 carrying its joint values.

Units: rad for joints 1..6, m for the gripper stroke (plant order: joint1..joint6, gripper).
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Iterable

import can
import numpy as np

from teledex.hardware.arms import piper_protocol as pp
from teledex.hardware.sim.can_node import CanSimNode
from teledex.hardware.sim.clips import Clip
from teledex.hardware.sim.plant import JointPlant, KinematicPlant

#: default KinematicPlant speeds: rad/s for J1..J6, m/s for the gripper
DEFAULT_MAX_VEL = np.array([3.0] * 6 + [0.2])

_MOTION_IDS = frozenset((*pp.JOINT_CTRL_IDS, pp.ID_GRIPPER_CTRL))
_GRIPPER = 6  # index of the gripper in the 7-vector


class PiperSimulator(CanSimNode):
    """A simulated Piper follower arm answering on ``channel``.

    ``plant`` has dof 7 (joint1..joint6 rad, gripper m) or dof 6 (then the gripper is an
    internal ``KinematicPlant``). ``stuck_motors`` (1..6, 7 = gripper) never report
    driver-enabled (for enable-failure tests). ``reach_tol_rad`` / ``reach_tol_m`` decide the
    0x2A1 motion_status. Thread-safe accessors; the bus is used only by the sim thread.
    """

    def __init__(
        self,
        channel: str,
        interface: str = "virtual",
        plant: JointPlant | None = None,
        feedback_hz: float = 200.0,
        lowspeed_hz: float = 40.0,
        stuck_motors: Iterable[int] = (),
        reach_tol_rad: float = 0.002,
        reach_tol_m: float = 0.0005,
    ) -> None:
        if feedback_hz <= 0 or lowspeed_hz <= 0:
            raise ValueError("PiperSimulator: feedback_hz and lowspeed_hz must be > 0")
        super().__init__(channel, interface, f"piper-sim-{channel}")
        self.feedback_hz = float(feedback_hz)
        self.lowspeed_hz = float(lowspeed_hz)
        if plant is None:
            plant = KinematicPlant(np.zeros(pp.PIPER_DOF), DEFAULT_MAX_VEL)
        if plant.dof == pp.PIPER_DOF:
            self._gripper_plant: JointPlant | None = None
        elif plant.dof == 6:
            self._gripper_plant = KinematicPlant(np.zeros(1), DEFAULT_MAX_VEL[_GRIPPER])
        else:
            raise ValueError(f"PiperSimulator: plant dof {plant.dof}, expected 7 (or 6 without gripper)")
        self.plant = plant
        self._stuck = frozenset(int(m) for m in stuck_motors)
        self._tol = np.array([reach_tol_rad] * 6 + [reach_tol_m])

        self._lock = threading.Lock()
        self._silent = False

        # arm state (guarded by _lock)
        self._motor_enabled = [False] * 7  # motors 1..6, gripper
        self._ctrl_mode = pp.CTRL_MODE_STANDBY
        self._move_mode = pp.MOVE_P
        self._speed_percent = 0
        self._mit_mode = pp.MIT_MODE_POS_VEL
        self._estop = False
        self._angle_limit = [False] * 6
        self._gripper_zero_set = False
        q, _, _ = self._plant_state()
        self._target = q.copy()
        self.linkage: pp.LinkageConfig | None = None

        # counters
        self.received_ids: Counter[int] = Counter()
        self.counters: Counter[str] = Counter()
        self.power_cut_count = 0
        #: joint target frames (0x155-0x157) whose raw value exceeded an SDK limit
        self.limit_violations = 0
        #: the last raw joint targets received (0.001 deg, before clamping), per joint 1..6
        self.last_raw_targets_mdeg: list[int | None] = [None] * 6

    def silence(self) -> None:
        """Stop all feedback (the arm looks dead); commands are still processed."""
        with self._lock:
            self._silent = True

    def resume(self) -> None:
        with self._lock:
            self._silent = False

    # -- inspection ------------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        """True when all six arm motors are enabled."""
        with self._lock:
            return all(self._motor_enabled[:6])

    @property
    def motor_enabled(self) -> tuple[bool, ...]:
        """Per motor 1..6 and the gripper (as the feedback reports it, stuck motors False)."""
        with self._lock:
            return tuple(self._reported_enabled(i) for i in range(7))

    @property
    def gripper_enabled(self) -> bool:
        with self._lock:
            return self._motor_enabled[_GRIPPER]

    @property
    def estopped(self) -> bool:
        with self._lock:
            return self._estop

    @property
    def ctrl_mode(self) -> int:
        with self._lock:
            return self._ctrl_mode

    @property
    def move_mode(self) -> int:
        with self._lock:
            return self._move_mode

    @property
    def speed_percent(self) -> int:
        with self._lock:
            return self._speed_percent

    @property
    def target(self) -> np.ndarray:
        """Current (clamped) plant target, 7 values (rad x6, m)."""
        with self._lock:
            return self._target.copy()

    def q(self) -> np.ndarray:
        """Plant position now, 7 values (rad x6, m)."""
        return self._plant_state()[0]

    def status(self) -> pp.ArmStatus:
        """The 0x2A1 content the sim would send now."""
        q, _, _ = self._plant_state()
        with self._lock:
            return self._status_locked(q)

    # -- internals -------------------------------------------------------------------------
    def _plant_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, dq, eff = self.plant.state()
        q = np.asarray(q, dtype=np.float64)
        dq = np.asarray(dq, dtype=np.float64)
        eff = np.asarray(eff, dtype=np.float64)
        if self._gripper_plant is not None:
            gq, gdq, geff = self._gripper_plant.state()
            q = np.concatenate([q, gq])
            dq = np.concatenate([dq, gdq])
            eff = np.concatenate([eff, geff])
        return q, dq, eff

    def _set_plant_targets(self, target: np.ndarray) -> None:
        if self._gripper_plant is None:
            self.plant.set_targets(target.copy())
        else:
            self.plant.set_targets(target[:6].copy())
            self._gripper_plant.set_targets(target[6:].copy())

    def _hold_locked(self) -> None:
        q, _, _ = self._plant_state()
        self._target = q.copy()
        self._set_plant_targets(self._target)

    def _reported_enabled(self, i: int) -> bool:
        return self._motor_enabled[i] and (i + 1) not in self._stuck

    def _status_locked(self, q: np.ndarray) -> pp.ArmStatus:
        if self._estop:
            arm_status = pp.ARM_STATUS_ESTOP
        elif any(self._angle_limit):
            arm_status = pp.ARM_STATUS_LIMIT
        else:
            arm_status = pp.ARM_STATUS_NORMAL
        reached = bool(np.all(np.abs(q - self._target) <= self._tol))
        return pp.ArmStatus(
            ctrl_mode=self._ctrl_mode,
            arm_status=arm_status,
            mode_feed=self._move_mode,
            teach_status=0,
            motion_status=pp.MOTION_REACHED if reached else pp.MOTION_NOT_REACHED,
            trajectory_num=0,
            err_code=pp.make_err_code(angle_limit=[j + 1 for j in range(6) if self._angle_limit[j]]),
        )

    def _motion_allowed_locked(self) -> bool:
        return (
            not self._estop
            and self._ctrl_mode == pp.CTRL_MODE_CAN
            and self._move_mode == pp.MOVE_J
            and (self.linkage is None or self.linkage.config != pp.LINKAGE_LEADER)
        )

    def _handle(self, msg: can.Message) -> None:
        cid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.counters["ignored_frame"] += 1
            return
        self.received_ids[cid] += 1
        data = bytes(msg.data)
        try:
            if cid == pp.ID_MOTOR_ENABLE:
                self._on_enable(pp.decode_motor_enable(data))
            elif cid == pp.ID_MOTION_CTRL_2:
                m = pp.decode_motion_ctrl_2(data)
                with self._lock:
                    self._ctrl_mode = m.ctrl_mode
                    self._move_mode = m.move_mode
                    self._speed_percent = m.speed_percent
                    self._mit_mode = m.mit_mode
            elif cid in pp.JOINT_CTRL_IDS:
                self._on_joint_target(cid, pp.decode_joint_pair(cid, data))
            elif cid == pp.ID_GRIPPER_CTRL:
                self._on_gripper(pp.decode_gripper_ctrl(data))
            elif cid == pp.ID_QUICK_STOP:
                self._on_quick_stop(pp.decode_quick_stop(data))
            elif cid == pp.ID_LINKAGE_CONFIG:
                cfg = pp.decode_linkage_config(data)
                with self._lock:
                    self.linkage = cfg
            else:
                self.counters["unhandled_id"] += 1
        except pp.MalformedFrame:
            self.counters["malformed"] += 1

    def _on_enable(self, m: pp.MotorEnable) -> None:
        if m.action not in (pp.MOTOR_ENABLE, pp.MOTOR_DISABLE):
            self.counters["malformed"] += 1
            return
        with self._lock:
            idx = range(7) if m.all_motors else ([m.motor - 1] if 1 <= m.motor <= 6 else [])
            for i in idx:
                self._motor_enabled[i] = m.enable
            if m.disable:
                self._hold_locked()  # a real arm drops; the kinematic plant just stops

    def _on_joint_target(self, cid: int, raw: tuple[int, int]) -> None:
        k = pp.joint_pair_index(cid)
        with self._lock:
            if not (self._motion_allowed_locked() and all(self._reported_enabled(i) for i in range(6))):
                self.counters["ignored_motion"] += 1
                return
            for off, v in enumerate(raw):
                j = 2 * k + off
                self.last_raw_targets_mdeg[j] = v
                lo, hi = pp.PIPER_LOWER_MDEG[j], pp.PIPER_UPPER_MDEG[j]
                over = v < lo or v > hi
                self._angle_limit[j] = over
                if over:
                    self.limit_violations += 1
                self._target[j] = pp.mdeg_to_rad(min(max(v, lo), hi))
            self._set_plant_targets(self._target)
            self.counters["joint_targets"] += 1

    def _on_gripper(self, g: pp.GripperCtrl) -> None:
        with self._lock:
            if not self._motion_allowed_locked():
                self.counters["ignored_motion"] += 1
                return
            if g.status in (pp.GRIPPER_ENABLE, pp.GRIPPER_ENABLE_CLEAR):
                self._motor_enabled[_GRIPPER] = True
            elif g.status in (pp.GRIPPER_DISABLE, pp.GRIPPER_DISABLE_CLEAR):
                self._motor_enabled[_GRIPPER] = False
            if g.set_zero == pp.GRIPPER_SET_ZERO:
                self._gripper_zero_set = True
            if not self._reported_enabled(_GRIPPER):
                self.counters["ignored_motion"] += 1
                return
            stroke = min(max(g.stroke_um, 0), pp.PIPER_GRIPPER_MAX_UM)
            if stroke != g.stroke_um:
                self.limit_violations += 1
            self._target[_GRIPPER] = pp.um_to_m(stroke)
            self._set_plant_targets(self._target)
            self.counters["gripper_targets"] += 1

    def _on_quick_stop(self, s: pp.QuickStop) -> None:
        with self._lock:
            if s.emergency_stop == pp.ESTOP_STOP:
                self._estop = True
                self._hold_locked()
            elif s.emergency_stop == pp.ESTOP_RESUME:
                # SDK ResetPiper: power cut, all motors off, errors and flags cleared
                self.power_cut_count += 1
                self._estop = False
                self._motor_enabled = [False] * 7
                self._angle_limit = [False] * 6
                self._ctrl_mode = pp.CTRL_MODE_STANDBY
                self._hold_locked()

    def _send(self, bus: can.BusABC, cid: int, data: bytes) -> None:
        try:
            bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        except can.CanError:
            self.counters["tx_error"] += 1

    def _send_feedback(self, bus: can.BusABC) -> None:
        q, _, eff = self._plant_state()
        with self._lock:
            if self._silent or (self.linkage is not None and self.linkage.config == pp.LINKAGE_LEADER):
                return
            st = self._status_locked(q)
            g_status = (1 << pp.BIT_DRIVER_ENABLED if self._reported_enabled(_GRIPPER) else 0) | (
                1 << pp.BIT_GRIPPER_ZERO_SET if self._gripper_zero_set else 0
            )
        self._send(bus, pp.ID_STATUS, pp.encode_status(st))
        for cid, data in pp.joint_feedback_frames(q[:6]):
            self._send(bus, cid, data)
        self._send(
            bus,
            pp.ID_GRIPPER_FB,
            pp.encode_gripper_feedback(float(q[_GRIPPER]), float(eff[_GRIPPER]), g_status),
        )

    def _send_lowspeed(self, bus: can.BusABC) -> None:
        with self._lock:
            if self._silent or (self.linkage is not None and self.linkage.config == pp.LINKAGE_LEADER):
                return
            en = [self._reported_enabled(i) for i in range(6)]
        for m in range(1, 7):
            fb = pp.LowSpeedFeedback(
                motor=m,
                voltage_dv=240,
                driver_temp_c=35,
                motor_temp_c=32,
                status=(1 << pp.BIT_DRIVER_ENABLED) if en[m - 1] else 0,
                bus_current_ma=200 if en[m - 1] else 0,
            )
            cid, data = pp.encode_lowspeed(fb)
            self._send(bus, cid, data)

    def _run(self) -> None:
        bus = self._bus
        assert bus is not None
        fb_period = 1.0 / self.feedback_hz
        ls_period = 1.0 / self.lowspeed_hz
        next_fb = next_ls = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            wait = max(0.0, min(next_fb, next_ls) - now)
            try:
                msg = bus.recv(timeout=min(wait, 0.02))
            except can.CanError:
                self.counters["rx_error"] += 1
                msg = None
            if msg is not None:
                try:
                    self._handle(msg)
                except Exception:  # never let a frame kill the arm thread
                    self.counters["handler_error"] += 1
            now = time.monotonic()
            try:
                if now >= next_fb:
                    self._send_feedback(bus)
                    next_fb += fb_period
                    if next_fb < now:
                        next_fb = now + fb_period
                if now >= next_ls:
                    self._send_lowspeed(bus)
                    next_ls += ls_period
                    if next_ls < now:
                        next_ls = now + ls_period
            except Exception:
                self.counters["feedback_error"] += 1


class PiperLeaderSimulator(CanSimNode):
    """A simulated Piper leader arm playing ``clip`` (looping) as control frames.

    ``clip`` channels must include joint1..joint6 (rad) and gripper (m). Each cycle at
    ``rate_hz`` sends 0x151 [CAN, MOVE J, 100 %], 0x155, 0x156, 0x157 and 0x159
    [stroke, 0 effort, enable, 0], all in the layouts of section 1.4.
    """

    def __init__(self, channel: str, clip: Clip, interface: str = "virtual", rate_hz: float = 200.0) -> None:
        if rate_hz <= 0:
            raise ValueError("PiperLeaderSimulator: rate_hz must be > 0")
        missing = [n for n in pp.PIPER_JOINT_NAMES if n not in clip.names]
        if missing:
            raise ValueError(f"PiperLeaderSimulator: clip {clip.name!r} lacks channels {missing}")
        super().__init__(channel, interface, f"piper-leader-sim-{channel}")
        self.clip = clip
        self.rate_hz = float(rate_hz)
        self._idx = [clip.names.index(n) for n in pp.PIPER_JOINT_NAMES]
        self._lock = threading.Lock()
        self._silent = False
        self._t0 = 0.0
        self.cycles = 0
        self.counters: Counter[str] = Counter()
        #: the 7 values (rad x6, m) of the last cycle sent, and of the last 2000 cycles
        self.last_sent: np.ndarray | None = None
        self.history: deque[np.ndarray] = deque(maxlen=2000)

    def _on_start(self) -> None:
        self._t0 = time.monotonic()

    def silence(self) -> None:
        with self._lock:
            self._silent = True

    def resume(self) -> None:
        with self._lock:
            self._silent = False

    def values_at(self, t_s: float) -> np.ndarray:
        """The 7 leader values (rad x6, m) the clip gives at ``t_s`` seconds from start."""
        return self.clip.sample(t_s)[self._idx]

    def _frames(self, q7: np.ndarray) -> list[tuple[int, bytes]]:
        frames = [(pp.ID_MOTION_CTRL_2, pp.encode_motion_ctrl_2(pp.CTRL_MODE_CAN, pp.MOVE_J, 100))]
        frames += pp.joint_target_frames(q7[:6])
        frames.append((pp.ID_GRIPPER_CTRL, pp.encode_gripper_ctrl(float(q7[6]), 0.0, pp.GRIPPER_ENABLE)))
        return frames

    def _run(self) -> None:
        bus = self._bus
        assert bus is not None
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                silent = self._silent
            if not silent:
                try:
                    q7 = self.values_at(time.monotonic() - self._t0)
                    for cid, data in self._frames(q7):
                        bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
                    self.last_sent = q7
                    self.history.append(q7)
                    self.cycles += 1
                except (can.CanError, ValueError):
                    self.counters["tx_error"] += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)
