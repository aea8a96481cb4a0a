"""Find and load our robot models (URDF shipped as package data).

    >>> from teledex.hardware.models.loader import load_pinocchio, model_info
    >>> model, data = load_pinocchio("linkerhand_o6_right")
    >>> model_info("linkerhand_o6_right").actuated
    ('thumb_cmc_pitch', 'thumb_cmc_yaw', 'index_mcp_pitch', ...)

Pinocchio models are plain: mimic joints are ordinary joints (the retargeter maps them with
``ModelInfo.mimic``). Units: rad (revolute), m (prismatic).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from teledex.hardware.errors import TeledexError
from teledex.hardware.models import linkerhand_l10_table as l10
from teledex.hardware.models import linkerhand_l20_table as l20
from teledex.hardware.models import linkerhand_o6_table as o6
from teledex.hardware.models import piper_table as piper
from teledex.hardware.models.gen import COMBINED_MODELS, MODEL_NAMES, build_spec

if TYPE_CHECKING:  # pragma: no cover
    import pinocchio as pin


@dataclass(frozen=True)
class ModelInfo:
    """What callers need to know about a model besides its URDF.

    ``actuated``: joint names in command order (the Piper: joint1..joint6, joint7 - the gripper
    command is the stroke ``gripper_stroke_m`` split equally between joint7 and joint8; the O6:
    thumb_cmc_pitch, thumb_cmc_yaw, index/middle/ring/pinky_mcp_pitch).
    ``mimic``: ``{joint: (parent, multiplier, offset)}`` with ``q = multiplier * q_parent + offset``.
    ``limits``: ``{joint: (lower, upper)}`` for every moving joint (rad or m).
    ``tip_frames``: fingertip frames (hands) or the tool centre point (arms).
    ``flange_frame``: where something is mounted (arm) or the frame the hand is mounted by (hand).
    ``base_frame``: the root link.
    """

    name: str
    kind: str  # "arm" | "hand" | "arm+hand"
    urdf: Path
    actuated: tuple[str, ...]
    mimic: dict[str, tuple[str, float, float]]
    limits: dict[str, tuple[float, float]]
    tip_frames: tuple[str, ...]
    flange_frame: str
    base_frame: str
    gripper_joints: tuple[str, ...] = ()
    gripper_stroke_m: float = 0.0

    @property
    def joints(self) -> tuple[str, ...]:
        """Every moving joint (actuated then mimic)."""
        return self.actuated + tuple(j for j in self.mimic if j not in self.actuated)


def _unknown(name: str) -> TeledexError:
    return TeledexError(f"unknown robot model {name!r} (known: {', '.join(MODEL_NAMES)})")


def urdf_path(name: str) -> Path:
    """Path of the shipped URDF of model ``name``."""
    if name not in MODEL_NAMES:
        raise _unknown(name)
    p = Path(str(resources.files("teledex.hardware.models").joinpath(f"{name}.urdf")))
    if not p.exists():
        raise TeledexError(f"robot model {name!r}: URDF file {p} is missing from the package")
    return p


def load_pinocchio(name: str) -> tuple[pin.Model, Any]:
    """(pin.Model, pin.Data) of model ``name``; fixed base, mimic joints as ordinary joints."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(urdf_path(name)))
    return model, model.createData()


def model_info(name: str) -> ModelInfo:
    """The :class:`ModelInfo` of model ``name``."""
    if name not in MODEL_NAMES:
        raise _unknown(name)
    spec = build_spec(name)
    mimic = {
        j.name: (j.mimic.joint, j.mimic.multiplier, j.mimic.offset)
        for j in spec.joints
        if j.mimic is not None
    }
    limits = {j.name: (j.lower, j.upper) for j in spec.joints if j.type != "fixed"}
    arm_actuated = piper.ARM_JOINTS + ("joint7",)
    if name == "piper":
        return ModelInfo(
            name,
            "arm",
            urdf_path(name),
            arm_actuated,
            mimic,
            limits,
            ("tcp",),
            "flange",
            "base_link",
            piper.GRIPPER_JOINTS,
            piper.GRIPPER_STROKE_M,
        )
    if name in COMBINED_MODELS:
        hand_table = l10 if "_linkerhand_l10_" in name else o6
        return ModelInfo(
            name,
            "arm+hand",
            urdf_path(name),
            arm_actuated + hand_table.ACTUATED,
            mimic,
            limits,
            ("tcp",) + hand_table.TIP_FRAMES,
            "flange",
            "base_link",
            piper.GRIPPER_JOINTS,
            piper.GRIPPER_STROKE_M,
        )
    table = l10 if name.startswith("linkerhand_l10_") else l20 if name.startswith("linkerhand_l20_") else o6
    return ModelInfo(name, "hand", urdf_path(name), table.ACTUATED, mimic, limits, table.TIP_FRAMES, "base", "base")
