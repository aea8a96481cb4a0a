"""Control strategies and the scheduler that picks one from the preset's ``control.mode``.

A strategy turns the newest operator intents into joint targets per robot group
(``"arm"``, ``"hand"``), in the drivers' units (rad, gripper m). It holds the last target of a
group whose operator has nothing new, so a stalled device never snaps the robot anywhere.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Protocol

import numpy as np

from teledex.hardware.errors import PresetError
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


def make_strategy(
    preset: Preset,
    arm: JointFeatures,
    hand: JointFeatures,
    glove_channels: Sequence[str] | None,
    file: str = "<preset>",
) -> Strategy:
    """The scheduler: preset ``control.mode`` -> a ready strategy for this hardware."""
    mode = preset.control.mode
    if mode == "joint_map":
        arm_map = None
        if preset.operator.arm is not None:
            arm_map = LinearJointMap.from_lists(arm.dof, preset.mapping.arm.scale, preset.mapping.arm.offset)
        hand_map = None
        if preset.operator.hand is not None:
            if glove_channels is None:
                raise PresetError(file, "operator.hand", "the hand operator exposes no channels to map")
            spec = {j: (m.channel, m.in_deg, m.out_rad) for j, m in preset.mapping.hand.items()}
            open_pose = np.clip(np.zeros(hand.dof), hand.lower, hand.upper)
            hand_map = ChannelMap.build(hand.names, glove_channels, spec, open_pose)
        return JointMapStrategy(arm_map, hand_map)
    raise PresetError(
        file, "control.mode", f"mode {mode!r} needs the hand-pose retargeter, which this version does not ship yet",
        ["joint_map"],
    )
