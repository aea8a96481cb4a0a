"""Control strategies and the scheduler that picks one from the preset's ``control.mode``.

A strategy turns the newest operator intents into joint targets per robot group
(``"arm"``, ``"hand"``), in the drivers' units (rad, gripper m). It holds the last target of a
group whose operator has nothing new, so a stalled device never snaps the robot anywhere.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from teledex.hardware.errors import PresetError, RetargetInfeasible
from teledex.hardware.roles import Intent, JointFeatures
from teledex.presets.schema import Preset
from teledex.retarget.joint_map import ChannelMap, LinearJointMap


class Strategy(Protocol):
    name: str

    def step(self, intents: Mapping[str, Intent | None], measured: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Targets per group from the newest intents (None: nothing new) and the measured poses."""


class JointMapStrategy:
    """Leader arm -> arm by a per-joint linear map; glove channels -> hand by a channel map."""

    name = "joint_map"

    def __init__(self, arm_map: LinearJointMap | None, hand_map: ChannelMap | None) -> None:
        self.arm_map = arm_map
        self.hand_map = hand_map
        self._last: dict[str, np.ndarray] = {}
        self.calibration: Any = None  # the OperatorCalibration the glove map was built with, if any

    def calibration_info(self) -> dict[str, Any] | None:
        """The operator calibration in use (for episode metadata); None when uncalibrated."""
        return None if self.calibration is None else {"operator": self.calibration.info()}

    def step(self, intents: Mapping[str, Intent | None], measured: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        arm_intent = intents.get("arm")
        if self.arm_map is not None and arm_intent is not None and "arm" in arm_intent.joint_targets:
            self._last["arm"] = self.arm_map(arm_intent.joint_targets["arm"])
        hand_intent = intents.get("hand")
        if self.hand_map is not None and hand_intent is not None and hand_intent.raw is not None:
            self._last["hand"] = self.hand_map(hand_intent.raw)
        out = {}
        for group, q in measured.items():
            out[group] = self._last.get(group, np.asarray(q, dtype=np.float64))
        return out


#: preset arm ``type`` -> our Pinocchio model used by the Cartesian arm controller
ARM_MODELS: dict[str, str] = {"piper": "piper"}


class HybridStrategy:
    """Hand from the keypoint retargeter, arm from clutched Cartesian relative motion of the wrist.

    Reads the intent of the ``"hand"`` operator (a VR / camera hand: ``keypoints``, ``wrist_pose``,
    ``buttons["clutch"]``, ``buttons["tracked"]``). The hand joints come from
    :class:`~teledex.retarget.hand.HandRetargeter` (mirrored when the operator's hand side differs
    from the robot's); the arm's IK joints from :class:`~teledex.retarget.arm.CartesianArmController`
    (joints it does not drive - the Piper gripper - hold their first measured value). With
    ``hybrid.ready_pose`` the arm first moves there in joint space (``homing``; the clutch is
    ignored until it arrives). The clutch
    is held between intents (a 72 Hz headset feeds a 100 Hz loop); losing hand tracking releases
    it (it re-anchors when tracking returns). An infeasible frame holds the last targets; more
    than ``hybrid.max_failed_frames`` in a row raise :class:`RetargetInfeasible`.
    """

    name = "hybrid"

    def __init__(
        self, preset: Preset, arm: JointFeatures, hand: JointFeatures, calibration: Any = None, file: str = "<preset>"
    ) -> None:
        from teledex.operator_calibration import hand_model_name
        from teledex.retarget.arm import ArmControlConfig, CartesianArmController
        from teledex.retarget.calibration import template_calibration
        from teledex.retarget.hand import HandRetargeter, load_hand_config

        hy = preset.hybrid
        op = preset.operator.hand
        if op is None:
            raise PresetError(file, "operator.hand", "hybrid mode needs a hand-tracking operator")
        arm_model = hy.arm_model or ARM_MODELS.get(preset.arm.type)
        if arm_model is None:
            raise PresetError(file, "hybrid.arm_model", f"no arm model known for arm type {preset.arm.type!r}",
                              sorted(ARM_MODELS))
        cfg = ArmControlConfig(
            ee_frame=hy.ee_frame, position_scale=hy.position_scale,
            operator_to_base_rpy_deg=hy.operator_to_base_rpy_deg, follow_orientation=hy.follow_orientation,
            max_linear_m_s=hy.max_linear_m_s, max_angular_rad_s=hy.max_angular_rad_s,
            velocity_limit_scale=hy.velocity_limit_scale, workspace_min_m=hy.workspace_min_m,
            workspace_max_m=hy.workspace_max_m, null_space_weight=hy.null_space_weight,
            null_space_threshold=hy.null_space_threshold,
        )
        try:
            self.arm_ctrl = CartesianArmController(arm_model, cfg, rate_hz=preset.control.rate_hz)
        except Exception as e:  # unknown model / frame: a preset problem
            raise PresetError(file, "hybrid", str(e)) from None
        names = list(arm.names)
        missing = [j for j in self.arm_ctrl.joints if j not in names]
        if missing:
            raise PresetError(file, "hybrid.arm_model", f"IK joints {missing} are not joints of the arm", names)
        self._arm_idx = np.array([names.index(j) for j in self.arm_ctrl.joints])
        self.hand_model = hand_model_name(preset)
        hand_cfg = load_hand_config(hy.hand_config or self.hand_model)
        self.calibration = calibration
        hand_cal = None
        if calibration is not None and getattr(calibration, "kind", None) == "keypoints":
            hand_cal = calibration.hand_calibration(self.hand_model, None if hy.hand_config is None else hand_cfg)
        if hand_cal is None:
            hand_cal = template_calibration(self.hand_model, hand_cfg, human_side=op.side)
        self.hand_calibration = hand_cal
        self.hand_rt = HandRetargeter(self.hand_model, config=hand_cfg, calibration=hand_cal)
        act = list(self.hand_rt.actuated)
        missing = [j for j in hand.names if j not in act]
        if missing:
            raise PresetError(file, "hand", f"hand joints {missing} are not driven by the {self.hand_model} retargeter",
                              act)
        self._hand_idx = np.array([act.index(j) for j in hand.names])
        self.max_failed = int(hy.max_failed_frames)
        self.ready_pose: np.ndarray | None = None
        if hy.ready_pose:
            if len(hy.ready_pose) != arm.dof:
                raise PresetError(file, "hybrid.ready_pose", f"has {len(hy.ready_pose)} values, the arm has {arm.dof} joints")
            self.ready_pose = np.clip(np.asarray(hy.ready_pose, dtype=np.float64), arm.lower, arm.upper)
        self._ready_step = hy.ready_speed_rad_s / preset.control.rate_hz
        self.homing = self.ready_pose is not None
        self._last: dict[str, np.ndarray] = {}
        self._clutch = False
        self.failed_hand = 0
        self.failed_arm = 0
        self.counters: dict[str, int] = {"hand_solved": 0, "hand_infeasible": 0, "arm_infeasible": 0,
                                         "untracked": 0, "engages": 0}

    def calibration_info(self) -> dict[str, Any]:
        """The calibration in use (for episode metadata): the operator file (or None) and the hand's."""
        hc = self.hand_calibration
        return {
            "operator": None if self.calibration is None else self.calibration.info(),
            "hand_model": self.hand_model,
            "hand_calibration": {"source": hc.source, "version": hc.version, "device_id": hc.device_id,
                                 "created_utc": hc.created_utc, "human_side": hc.human_side},
        }

    def _fail(self, which: str, exc: RetargetInfeasible) -> None:
        self.counters[f"{which}_infeasible"] += 1
        if which == "hand":
            self.failed_hand += 1
            n = self.failed_hand
        else:
            self.failed_arm += 1
            n = self.failed_arm
        if n > self.max_failed:
            raise RetargetInfeasible(f"{which} retargeting failed {n} frames in a row: {exc}", status=exc.status)

    def _home(self, q_arm: np.ndarray) -> None:
        """Move the arm command towards the ready pose in joint space; done when it is there."""
        assert self.ready_pose is not None
        cur = self._last["arm"]
        err = self.ready_pose - cur
        step = np.clip(err, -self._ready_step, self._ready_step)
        self._last["arm"] = cur + step
        if np.all(np.abs(err) < 1e-9) and np.all(np.abs(q_arm - self.ready_pose) < 0.03):
            self.homing = False
            self.arm_ctrl.reset(self.ready_pose[self._arm_idx])

    def step(self, intents: Mapping[str, Intent | None], measured: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        q_arm = np.asarray(measured["arm"], dtype=np.float64)
        if "arm" not in self._last:
            self._last["arm"] = q_arm.copy()
            self.arm_ctrl.reset(q_arm[self._arm_idx])
        if self.homing:
            self._home(q_arm)
        if "hand" not in self._last:
            self._last["hand"] = np.asarray(measured["hand"], dtype=np.float64).copy()
        it = intents.get("hand")
        wrist = None
        if it is not None:
            tracked = bool(it.buttons.get("tracked", it.keypoints is not None))
            if not tracked:
                self.counters["untracked"] += 1
            self._clutch = bool(it.buttons.get("clutch", False)) and tracked and it.wrist_pose is not None
            wrist = it.wrist_pose if tracked else None
            if it.keypoints is not None:
                try:
                    q = self.hand_rt.step(it.keypoints, it.confidence)
                    self._last["hand"] = q[self._hand_idx]
                    self.failed_hand = 0
                    self.counters["hand_solved"] += 1
                except RetargetInfeasible as e:
                    self._fail("hand", e)
        was = self.arm_ctrl.engaged
        if self.homing:
            return {g: self._last.get(g, np.asarray(q, dtype=np.float64)) for g, q in measured.items()}
        try:
            q_ik = self.arm_ctrl.step(wrist, self._clutch, q_arm[self._arm_idx])
            out_arm = self._last["arm"].copy()
            out_arm[self._arm_idx] = q_ik
            self._last["arm"] = out_arm
            self.failed_arm = 0
        except RetargetInfeasible as e:
            self._fail("arm", e)
        if self.arm_ctrl.engaged and not was:
            self.counters["engages"] += 1
        return {g: self._last.get(g, np.asarray(q, dtype=np.float64)) for g, q in measured.items()}


def make_strategy(
    preset: Preset,
    arm: JointFeatures,
    hand: JointFeatures,
    glove_channels: Sequence[str] | None,
    file: str = "<preset>",
    calibration: Any = None,
) -> Strategy:
    """The scheduler: preset ``control.mode`` -> a ready strategy for this hardware.

    ``calibration``: the operator calibration to use (``Rig.calibration``: an
    :class:`~teledex.operator_calibration.OperatorCalibration` or None = uncalibrated: the glove
    map's preset ends, the retargeter's template hand). The strategy's ``calibration_info()``
    says what was used (for metadata).
    """
    mode = preset.control.mode
    if mode == "hybrid":
        return HybridStrategy(preset, arm, hand, calibration, file)
    if mode == "joint_map":
        arm_map = None
        if preset.operator.arm is not None:
            arm_map = LinearJointMap.from_lists(arm.dof, preset.mapping.arm.scale, preset.mapping.arm.offset)
        hand_map = None
        if preset.operator.hand is not None:
            if glove_channels is None:
                raise PresetError(file, "operator.hand", "the hand operator exposes no channels to map")
            spec = {j: (m.channel, m.in_deg, m.out_rad) for j, m in preset.mapping.hand.items()}
            from teledex.operator_calibration import calibrated_glove_spec

            spec = calibrated_glove_spec(spec, calibration)
            open_pose = np.clip(np.zeros(hand.dof), hand.lower, hand.upper)
            hand_map = ChannelMap.build(hand.names, glove_channels, spec, open_pose)
        strat = JointMapStrategy(arm_map, hand_map)
        strat.calibration = calibration if hand_map is not None and getattr(calibration, "kind", None) == "glove" else None
        return strat
    raise PresetError(
        file, "control.mode", f"unknown control mode {mode!r}", ["joint_map", "hybrid"],
    )
