"""LinkerHand "classic" CAN protocol (O6, L10, L20): model tables, rad <-> raw mapping and frame codec.

Pure and data-driven: nothing here opens a bus. A :class:`HandModelSpec` describes one model and
side (CAN ID, joint names in payload slot order, per-joint radian ranges and mapping direction,
and which command bytes carry which joints); :func:`rad_to_raw` / :func:`raw_to_rad` convert with
that table; the ``encode_*`` / ``decode_*`` functions build and check frames.

Wire facts (classic protocol, public LinkerHand SDKs):

* Classic CAN 2.0A, 1 Mbit/s, 11-bit ID **0x27 = right hand, 0x28 = left hand**, the same ID in
  both directions.
* ``data[0]`` is the command byte, ``data[1:]`` one byte per joint (0-255).
* The command byte alone (DLC 1) requests a read; the hand replies ``[cmd, values...]``. The
  command byte plus data sets the value; for O6 (and L10) 0x01 the hand replies with its current
  positions. L20 set frames (0x11-0x14) get no reply.
* Value convention: 255 = open / extended, 0 = flexed / closed.

Mapping convention (SDK ``mapping.py``): per joint a range ``[lower_rad, upper_rad]`` and a
direction. Direction ``-1``: ``rad = lower + (upper - lower) * (255 - raw) / 255`` (raw 255 ->
lower, raw 0 -> upper). Direction ``0``: ``rad = lower + (upper - lower) * raw / 255``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import can
import numpy as np

CAN_ID_RIGHT = 0x27
CAN_ID_LEFT = 0x28
RAW_MAX = 255
MAX_CAN_DLC = 8


class MalformedFrame(ValueError):
    """A frame that does not match the protocol (wrong command byte, DLC or content)."""


class Cmd(IntEnum):
    """Command bytes used by the O6 / L10 / L20 classic protocol (data[0])."""

    POSITION = 0x01  # O6/L10: joints 0-5 (set + read); L20: read base pitch
    TORQUE = 0x02  # O6: torque (current) limit; L10: first half; L20: read abduction
    TORQUE_2 = 0x03  # L10: torque limit second half; L20: read thumb yaw group
    POSITION_2 = 0x04  # L10: joints 6-9 (set + read); L20: read tips
    SPEED = 0x05  # O6: speed; L10: first half
    SPEED_2 = 0x06  # L10: speed second half
    L20_SET_PITCH = 0x11
    L20_SET_ABD = 0x12
    L20_SET_YAW = 0x13
    L20_SET_TIP = 0x14
    TEMPERATURE = 0x33
    TEMPERATURE_2 = 0x34  # L10 second half
    FAULT = 0x35
    FAULT_2 = 0x36  # L10 second half (on O6 0x36 is motor current instead)
    ACCELERATION = 0x87  # O6
    VERSION = 0x64


#: Fault codes reported by 0x35 on O6 (newer-SDK docs; per joint). Other documents describe a
#: bit field (1 over/under-voltage, 2 encoder, 4 over-temperature, 8 over-current, 32 overload),
#: so treat the raw code as authoritative and these names as a hint.
FAULT_NAMES: dict[int, str] = {
    0: "ok",
    1: "over-current",
    2: "over-temperature",
    3: "encoder",
    4: "over/under-voltage",
}


def fault_name(code: int) -> str:
    return FAULT_NAMES.get(int(code), f"code {int(code)}")


@dataclass(frozen=True)
class FrameGroup:
    """One command byte and the joints its payload carries.

    ``joints[k]`` is the joint index (into ``HandModelSpec.joint_names``) carried by payload byte
    ``k`` (data[k + 1]), or None for a reserved byte. ``reply_on_set``: a set frame with data is
    answered with the current values of the same group.
    """

    cmd: int
    joints: tuple[int | None, ...]
    reply_on_set: bool = False

    @property
    def size(self) -> int:
        return len(self.joints)


@dataclass(frozen=True)
class HandModelSpec:
    """Everything about one LinkerHand model + side that is protocol or mapping data.

    ``joint_names`` are the actuated joints in payload slot order (reserved slots skipped);
    ``lower_rad`` / ``upper_rad`` the radian range per joint; ``direction`` -1 or 0 per joint
    (see module docstring). Frame groups:

    * ``position_set``: the frames that set targets, in the order the SDK sends them;
    * ``position_read``: the frames whose DLC-1 request returns current positions;
    * ``speed`` / ``torque`` / ``temperature`` / ``fault``: set-or-read groups, empty when the
      layout is not public for that model.

    ``version_dof`` is the DoF byte expected in the 0x64 version reply (None = do not check).
    ``driver_supported``: whether :class:`teledex.hardware.hands.linkerhand.LinkerHand` may run it.
    ``range_source`` says where the ranges come from.
    """

    model: str
    side: str
    can_id: int
    joint_names: tuple[str, ...]
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]
    direction: tuple[int, ...]
    position_set: tuple[FrameGroup, ...]
    position_read: tuple[FrameGroup, ...]
    speed: tuple[FrameGroup, ...] = ()
    torque: tuple[FrameGroup, ...] = ()
    temperature: tuple[FrameGroup, ...] = ()
    fault: tuple[FrameGroup, ...] = ()
    version_dof: int | None = None
    driver_supported: bool = False
    range_source: str = ""

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if not (len(self.lower_rad) == len(self.upper_rad) == len(self.direction) == n):
            raise ValueError(f"LinkerHand {self.model} {self.side}: table lengths differ from {n} joints")
        for j in range(n):
            if not self.upper_rad[j] > self.lower_rad[j]:
                raise ValueError(f"LinkerHand {self.model} {self.side}: {self.joint_names[j]} empty range")
            if self.direction[j] not in (-1, 0):
                raise ValueError(f"LinkerHand {self.model} {self.side}: {self.joint_names[j]} direction")
        for groups in (self.position_set, self.position_read):
            seen = sorted(j for g in groups for j in g.joints if j is not None)
            if seen != list(range(n)):
                raise ValueError(f"LinkerHand {self.model} {self.side}: position groups do not cover joints")
        for g in self.all_groups():
            if g.size + 1 > MAX_CAN_DLC:
                raise ValueError(f"LinkerHand {self.model}: group 0x{g.cmd:02X} exceeds 8 bytes")

    @property
    def dof(self) -> int:
        return len(self.joint_names)

    @property
    def lower(self) -> np.ndarray:
        return np.asarray(self.lower_rad, dtype=np.float64)

    @property
    def upper(self) -> np.ndarray:
        return np.asarray(self.upper_rad, dtype=np.float64)

    @property
    def id_hex(self) -> str:
        return f"0x{self.can_id:02X}"

    def all_groups(self) -> tuple[FrameGroup, ...]:
        return self.position_set + self.position_read + self.speed + self.torque + self.temperature + self.fault

    def group(self, cmd: int) -> FrameGroup | None:
        """The first group with command byte ``cmd`` (reads are looked up before sets)."""
        for g in self.position_read + self.position_set + self.speed + self.torque + self.temperature + self.fault:
            if g.cmd == cmd:
                return g
        return None


def _g(cmd: int, joints: range | tuple[int | None, ...], reply_on_set: bool = False) -> FrameGroup:
    return FrameGroup(cmd=cmd, joints=tuple(joints), reply_on_set=reply_on_set)


# ---------------------------------------------------------------------------------------------
# O6: 6 joints, one 0x01 frame.
# ---------------------------------------------------------------------------------------------
O6_JOINTS = (
    "thumb_cmc_pitch",
    "thumb_cmc_yaw",
    "index_mcp_pitch",
    "middle_mcp_pitch",
    "ring_mcp_pitch",
    "pinky_mcp_pitch",
)
_O6_ALL = range(6)
_O6_GROUPS = dict(
    position_set=(_g(Cmd.POSITION, _O6_ALL, reply_on_set=True),),
    position_read=(_g(Cmd.POSITION, _O6_ALL, reply_on_set=True),),
    speed=(_g(Cmd.SPEED, _O6_ALL),),
    torque=(_g(Cmd.TORQUE, _O6_ALL),),
    temperature=(_g(Cmd.TEMPERATURE, _O6_ALL),),
    fault=(_g(Cmd.FAULT, _O6_ALL),),
)

O6_RIGHT = HandModelSpec(
    model="O6",
    side="right",
    can_id=CAN_ID_RIGHT,
    joint_names=O6_JOINTS,
    # SDK mapping maxima (LinkerHand/utils/mapping.py, O6), min 0; the right-hand URDF
    # (linkerhand-urdf o6/right) has the same limits.
    lower_rad=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    upper_rad=(0.58, 1.36, 1.6, 1.6, 1.6, 1.6),
    direction=(-1, -1, -1, -1, -1, -1),
    version_dof=6,
    driver_supported=True,
    range_source="SDK mapping.py O6 maxima (= o6/right URDF limits)",
    **_O6_GROUPS,  # type: ignore[arg-type]
)

O6_LEFT = HandModelSpec(
    model="O6",
    side="left",
    can_id=CAN_ID_LEFT,
    joint_names=O6_JOINTS,
    # Left-hand URDF (linkerhand-urdf o6/left/linkerhand_o6_left.urdf): thumb_cmc_pitch 0..0.52,
    # thumb_cmc_yaw 0..1.54, fingers 0..1.57. The SDK mapping uses the right-hand maxima for both
    # sides; we follow the left URDF where it differs. Direction -1 for all (SDK).
    lower_rad=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    upper_rad=(0.52, 1.54, 1.57, 1.57, 1.57, 1.57),
    direction=(-1, -1, -1, -1, -1, -1),
    version_dof=6,
    driver_supported=True,
    range_source="o6/left URDF limits",
    **_O6_GROUPS,  # type: ignore[arg-type]
)

# ---------------------------------------------------------------------------------------------
# L10: 10 joints; set = 0x04 (joints 6-9) then 0x01 (joints 0-5).
# ---------------------------------------------------------------------------------------------
L10_JOINTS = (
    "thumb_cmc_pitch",
    "thumb_cmc_yaw",
    "index_mcp_pitch",
    "middle_mcp_pitch",
    "ring_mcp_pitch",
    "pinky_mcp_pitch",
    "index_mcp_roll",
    "ring_mcp_roll",
    "pinky_mcp_roll",
    "thumb_cmc_roll",
)
_L10_GROUPS = dict(
    position_set=(_g(Cmd.POSITION_2, range(6, 10), True), _g(Cmd.POSITION, range(0, 6), True)),
    position_read=(_g(Cmd.POSITION, range(0, 6), True), _g(Cmd.POSITION_2, range(6, 10), True)),
    # "5 B + 5 B" halves; which motors each half carries is not public - we assume joints
    # 0-4 then 5-9 (unverified).
    speed=(_g(Cmd.SPEED, range(0, 5)), _g(Cmd.SPEED_2, range(5, 10))),
    torque=(_g(Cmd.TORQUE, range(0, 5)), _g(Cmd.TORQUE_2, range(5, 10))),
    temperature=(_g(Cmd.TEMPERATURE, range(0, 5)), _g(Cmd.TEMPERATURE_2, range(5, 10))),
    fault=(_g(Cmd.FAULT, range(0, 5)), _g(Cmd.FAULT_2, range(5, 10))),
)

L10_LEFT = HandModelSpec(
    model="L10",
    side="left",
    can_id=CAN_ID_LEFT,
    joint_names=L10_JOINTS,
    # SDK mapping.py (l10_l_*), matches the older l10/left URDF.
    lower_rad=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.26, -0.26, -0.52),
    upper_rad=(1.45, 1.43, 1.62, 1.62, 1.62, 1.62, 0.26, 0.0, 0.0, 1.01),
    direction=(-1, -1, -1, -1, -1, -1, 0, -1, -1, -1),
    version_dof=10,
    driver_supported=True,
    range_source="SDK mapping.py l10_l (= older l10/left URDF)",
    **_L10_GROUPS,  # type: ignore[arg-type]
)

L10_RIGHT = HandModelSpec(
    model="L10",
    side="right",
    can_id=CAN_ID_RIGHT,
    joint_names=L10_JOINTS,
    # SDK mapping table l10_r_* as printed in the LinkerHand ROS 2 SDK docs. The roll ranges
    # conflict between SDK generations and the 2025 l10/right URDF - calibrate per unit.
    lower_rad=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.26, 0.0, 0.0, -0.52),
    upper_rad=(0.75, 1.43, 1.62, 1.62, 1.62, 1.62, 0.0, 0.13, 0.26, 1.01),
    direction=(-1, -1, -1, -1, -1, -1, -1, 0, 0, -1),
    version_dof=10,
    driver_supported=True,
    range_source="SDK mapping l10_r (conflicts with l10/right URDF 2025)",
    **_L10_GROUPS,  # type: ignore[arg-type]
)

# ---------------------------------------------------------------------------------------------
# L20 (classic protocol, 16 actuated joints in 20 slots; slots 11-14 reserved).
# Set order 0x13 (thumb yaw + 4 reserved), 0x14 (tips), 0x11 (base pitch), 0x12 (abduction);
# no reply to sets. Reads 0x01-0x04 carry the same groups as 0x11-0x14.
# Joint index = slot index for slots 0-10, slot - 4 for slots 15-19.
# ---------------------------------------------------------------------------------------------
L20_JOINTS = (
    "thumb_cmc_pitch",
    "index_mcp_pitch",
    "middle_mcp_pitch",
    "ring_mcp_pitch",
    "pinky_mcp_pitch",
    "thumb_abd",
    "index_abd",
    "middle_abd",
    "ring_abd",
    "pinky_abd",
    "thumb_cmc_yaw",
    "thumb_tip",
    "index_tip",
    "middle_tip",
    "ring_tip",
    "pinky_tip",
)
_L20_PITCH = tuple(range(0, 5))
_L20_ABD = tuple(range(5, 10))
_L20_YAW: tuple[int | None, ...] = (10, None, None, None, None)
_L20_TIP = tuple(range(11, 16))
_L20_GROUPS = dict(
    position_set=(
        _g(Cmd.L20_SET_YAW, _L20_YAW),
        _g(Cmd.L20_SET_TIP, _L20_TIP),
        _g(Cmd.L20_SET_PITCH, _L20_PITCH),
        _g(Cmd.L20_SET_ABD, _L20_ABD),
    ),
    position_read=(
        _g(0x01, _L20_PITCH),
        _g(0x02, _L20_ABD),
        _g(0x03, _L20_YAW),
        _g(0x04, _L20_TIP),
    ),
    # 0x05 speed / 0x06 current / 0x07 fault exist but their payload layout is not public.
)
_L20_LOWER_L = (0.0, 0.0, 0.0, 0.0, 0.0, -0.297, -0.26, -0.26, -0.26, -0.26, 0.122, 0.0, 0.0, 0.0, 0.0, 0.0)
_L20_UPPER = (0.87, 1.4, 1.4, 1.4, 1.4, 0.683, 0.26, 0.26, 0.26, 0.26, 1.78, 1.29, 1.08, 1.08, 1.08, 1.08)

L20_LEFT = HandModelSpec(
    model="L20",
    side="left",
    can_id=CAN_ID_LEFT,
    joint_names=L20_JOINTS,
    # SDK mapping.py l20_l (= l20/left URDF).
    lower_rad=_L20_LOWER_L,
    upper_rad=_L20_UPPER,
    direction=(-1,) * 16,
    version_dof=None,
    driver_supported=False,  # two firmware-dependent protocols; classic sets get no reply
    range_source="SDK mapping.py l20_l (= l20/left URDF)",
    **_L20_GROUPS,  # type: ignore[arg-type]
)

L20_RIGHT = HandModelSpec(
    model="L20",
    side="right",
    can_id=CAN_ID_RIGHT,
    joint_names=L20_JOINTS,
    # SDK mapping l20_r: as left except thumb_cmc_yaw lower 0; finger abduction direction 0.
    lower_rad=_L20_LOWER_L[:10] + (0.0,) + _L20_LOWER_L[11:],
    upper_rad=_L20_UPPER,
    direction=(-1, -1, -1, -1, -1, -1, 0, 0, 0, 0, -1, -1, -1, -1, -1, -1),
    version_dof=None,
    driver_supported=False,
    range_source="SDK mapping l20_r",
    **_L20_GROUPS,  # type: ignore[arg-type]
)

SPECS: dict[tuple[str, str], HandModelSpec] = {
    (s.model, s.side): s for s in (O6_RIGHT, O6_LEFT, L10_LEFT, L10_RIGHT, L20_LEFT, L20_RIGHT)
}


def get_spec(model: str, side: str) -> HandModelSpec:
    """The table for ``model`` ("O6", "L10", "L20") and ``side`` ("left" | "right")."""
    key = (str(model).upper(), str(side).lower())
    if key not in SPECS:
        allowed = ", ".join(f"{m}/{s}" for m, s in SPECS)
        raise ValueError(f"unknown LinkerHand model/side {model!r}/{side!r} (known: {allowed})")
    return SPECS[key]


# ---------------------------------------------------------------------------------------------
# Mapping
# ---------------------------------------------------------------------------------------------
def raw_to_rad(spec: HandModelSpec, raw: np.ndarray) -> np.ndarray:
    """Joint angles (rad) for raw values (0-255) per joint, exact linear SDK mapping.

    Inputs outside 0..255 are clipped first.
    """
    r = np.clip(np.asarray(raw, dtype=np.float64).reshape(-1), 0.0, RAW_MAX)
    if r.shape[0] != spec.dof:
        raise ValueError(f"LinkerHand {spec.model}: {r.shape[0]} raw values, {spec.dof} expected")
    d = np.asarray(spec.direction)
    frac = np.where(d == -1, (RAW_MAX - r) / RAW_MAX, r / RAW_MAX)
    return spec.lower + (spec.upper - spec.lower) * frac


def rad_to_raw(spec: HandModelSpec, q_rad: np.ndarray) -> np.ndarray:
    """Raw values (uint8, 0-255) per joint for angles in rad.

    Angles are clipped to ``[lower_rad, upper_rad]``; the exact real-valued raw is rounded to
    the nearest integer with ties to even (``np.rint``), then clipped to 0..255. So
    ``rad_to_raw(raw_to_rad(r)) == r`` for every integer r. Non-finite input is an error.
    """
    q = np.asarray(q_rad, dtype=np.float64).reshape(-1)
    if q.shape[0] != spec.dof:
        raise ValueError(f"LinkerHand {spec.model}: {q.shape[0]} angles, {spec.dof} expected")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"LinkerHand {spec.model}: non-finite joint angle {q.tolist()}")
    lo, hi = spec.lower, spec.upper
    frac = (np.clip(q, lo, hi) - lo) / (hi - lo)
    d = np.asarray(spec.direction)
    exact = np.where(d == -1, RAW_MAX * (1.0 - frac), RAW_MAX * frac)
    return np.clip(np.rint(exact), 0, RAW_MAX).astype(np.uint8)


def quantize(spec: HandModelSpec, q_rad: np.ndarray) -> np.ndarray:
    """The angle (rad) that the raw value nearest to ``q_rad`` represents."""
    return raw_to_rad(spec, rad_to_raw(spec, q_rad))


# ---------------------------------------------------------------------------------------------
# Frame codec
# ---------------------------------------------------------------------------------------------
def _message(spec: HandModelSpec, data: bytes | bytearray) -> can.Message:
    return can.Message(arbitration_id=spec.can_id, is_extended_id=False, data=bytes(data), dlc=len(data))


def _group_payload(group: FrameGroup, per_joint: np.ndarray, fill: int = 0) -> bytes:
    out = bytearray([group.cmd])
    for j in group.joints:
        out.append(fill if j is None else int(per_joint[j]))
    return bytes(out)


def _as_bytes_per_joint(spec: HandModelSpec, values: np.ndarray | int, what: str) -> np.ndarray:
    v = np.asarray(values)
    if v.ndim == 0:
        v = np.full(spec.dof, int(v))
    v = v.reshape(-1)
    if v.shape[0] != spec.dof:
        raise ValueError(f"LinkerHand {spec.model}: {v.shape[0]} {what} values, {spec.dof} expected")
    if np.any(v < 0) or np.any(v > RAW_MAX):
        raise ValueError(f"LinkerHand {spec.model}: {what} values must be 0..255, got {v.tolist()}")
    return v.astype(np.int64)


def encode_position_set(spec: HandModelSpec, raw: np.ndarray) -> list[can.Message]:
    """Frames that set target positions (raw 0-255 per joint), in the SDK's send order.

    Reserved payload bytes (L20 0x13) are sent as 0.
    """
    r = _as_bytes_per_joint(spec, raw, "position")
    return [_message(spec, _group_payload(g, r)) for g in spec.position_set]


def _encode_group_set(spec: HandModelSpec, groups: tuple[FrameGroup, ...], values: np.ndarray | int, what: str) -> list[can.Message]:
    if not groups:
        raise ValueError(f"LinkerHand {spec.model}: {what} layout is not known for this model")
    v = _as_bytes_per_joint(spec, values, what)
    return [_message(spec, _group_payload(g, v)) for g in groups]


def encode_speed_set(spec: HandModelSpec, speed_raw: np.ndarray | int) -> list[can.Message]:
    """Speed set (0x05 on O6): one value 0-255 per joint, or a scalar for all joints.

    Newer-SDK scale: 0.732 RPM (motor) per unit."""
    return _encode_group_set(spec, spec.speed, speed_raw, "speed")


def encode_torque_set(spec: HandModelSpec, torque_raw: np.ndarray | int) -> list[can.Message]:
    """Torque (current) limit set (0x02 on O6): 0-255 per joint or a scalar; newer SDK: 6.5 mA/unit."""
    return _encode_group_set(spec, spec.torque, torque_raw, "torque")


def encode_read_request(spec: HandModelSpec, cmd: int) -> can.Message:
    """A read request: the command byte alone (DLC 1)."""
    return _message(spec, bytes([int(cmd) & 0xFF]))


def read_requests(spec: HandModelSpec, groups: tuple[FrameGroup, ...]) -> list[can.Message]:
    return [encode_read_request(spec, g.cmd) for g in groups]


def _check(data: bytes | bytearray, cmd: int, n_payload: int, what: str) -> bytes:
    b = bytes(data)
    if len(b) < 1:
        raise MalformedFrame(f"{what}: empty frame")
    if b[0] != cmd:
        raise MalformedFrame(f"{what}: command byte 0x{b[0]:02X}, expected 0x{cmd:02X}")
    if len(b) > MAX_CAN_DLC:
        raise MalformedFrame(f"{what} 0x{cmd:02X}: DLC {len(b)} > 8")
    if len(b) < 1 + n_payload:
        raise MalformedFrame(f"{what} 0x{cmd:02X}: DLC {len(b)}, expected >= {1 + n_payload}")
    return b


def decode_group_reply(data: bytes | bytearray, group: FrameGroup, what: str = "reply") -> np.ndarray:
    """Payload bytes of a reply for ``group`` (uint8, one per payload byte incl. reserved).

    Validates the command byte and the DLC (at least 1 + group size; trailing padding up to 8
    bytes is accepted and ignored). Raises :class:`MalformedFrame`.
    """
    b = _check(data, group.cmd, group.size, what)
    return np.frombuffer(b[1 : 1 + group.size], dtype=np.uint8).copy()


def scatter(group: FrameGroup, payload: np.ndarray, out: np.ndarray) -> None:
    """Write a group's payload bytes into the per-joint array ``out`` (reserved bytes dropped)."""
    for k, j in enumerate(group.joints):
        if j is not None:
            out[j] = payload[k]


def _decode_single(spec: HandModelSpec, data: bytes | bytearray, groups: tuple[FrameGroup, ...], what: str) -> np.ndarray:
    """Decode a reply of a model whose ``groups`` is one full frame (O6); per-joint uint8 array."""
    b = bytes(data)
    for g in groups:
        if b[:1] == bytes([g.cmd]):
            payload = decode_group_reply(b, g, what)
            out = np.zeros(spec.dof, dtype=np.uint8)
            scatter(g, payload, out)
            return out
    if not b:
        raise MalformedFrame(f"{what}: empty frame")
    expected = ", ".join(f"0x{g.cmd:02X}" for g in groups) or "none"
    raise MalformedFrame(f"{what}: command byte 0x{b[0]:02X}, expected {expected}")


def decode_position_reply(spec: HandModelSpec, data: bytes | bytearray) -> tuple[FrameGroup, np.ndarray]:
    """Decode a position reply: (its read group, payload bytes of that group).

    For O6 the single 0x01 group carries all joints; use :func:`scatter` to place the payload.
    """
    b = bytes(data)
    for g in spec.position_read:
        if b[:1] == bytes([g.cmd]):
            return g, decode_group_reply(b, g, "position reply")
    if not b:
        raise MalformedFrame("position reply: empty frame")
    raise MalformedFrame(f"position reply: command byte 0x{b[0]:02X} is not a position group of {spec.model}")


def decode_speed_reply(spec: HandModelSpec, data: bytes | bytearray) -> np.ndarray:
    """Speed values (raw) per joint from a full-hand speed reply (O6 0x05)."""
    return _decode_single(spec, data, spec.speed, "speed reply")


def decode_torque_reply(spec: HandModelSpec, data: bytes | bytearray) -> np.ndarray:
    """Torque-limit values (raw) per joint from a full-hand reply (O6 0x02)."""
    return _decode_single(spec, data, spec.torque, "torque reply")


def decode_temperature_reply(spec: HandModelSpec, data: bytes | bytearray) -> np.ndarray:
    """Motor temperatures (degC, uint8) per joint from a full-hand reply (O6 0x33)."""
    return _decode_single(spec, data, spec.temperature, "temperature reply")


def decode_fault_reply(spec: HandModelSpec, data: bytes | bytearray) -> np.ndarray:
    """Fault codes per joint (0 = ok, see :data:`FAULT_NAMES`) from a full-hand reply (O6 0x35)."""
    return _decode_single(spec, data, spec.fault, "fault reply")


@dataclass(frozen=True)
class VersionInfo:
    """Decoded 0x64 reply: ``[0x64, dof, version, batch, side, serial...]``.

    ``side`` is "left" (byte 76 'L'), "right" (82 'R') or None for any other value.
    """

    dof: int
    version: int
    batch: int
    side_byte: int
    serial: bytes

    @property
    def side(self) -> str | None:
        return {76: "left", 82: "right"}.get(self.side_byte)


def encode_version_reply(info: VersionInfo, spec: HandModelSpec) -> can.Message:
    data = bytes([Cmd.VERSION, info.dof & 0xFF, info.version & 0xFF, info.batch & 0xFF, info.side_byte & 0xFF])
    return _message(spec, data + info.serial[: MAX_CAN_DLC - len(data)])


def decode_version_reply(data: bytes | bytearray) -> VersionInfo:
    b = _check(data, Cmd.VERSION, 4, "version reply")
    return VersionInfo(dof=b[1], version=b[2], batch=b[3], side_byte=b[4], serial=bytes(b[5:]))


def encode_group_reply(spec: HandModelSpec, group: FrameGroup, per_joint: np.ndarray) -> can.Message:
    """A reply frame ``[cmd, values...]`` for ``group`` (simulator side)."""
    v = np.clip(np.asarray(per_joint).reshape(-1), 0, RAW_MAX).astype(np.int64)
    return _message(spec, _group_payload(group, v))
