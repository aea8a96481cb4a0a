"""Preset schema: frozen dataclasses, one per device ``type``, and the strict parser.

A preset is YAML. Unknown keys, wrong types, missing fields and bad values raise
``PresetError(file, dotted.field, why, allowed)``. Units are in the field names.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from teledex.hardware.errors import PresetError

# ---------------------------------------------------------------------------------------------
# Device blocks. Each has a ``type`` literal used to pick the dataclass.


@dataclass(frozen=True)
class CanBus:
    """python-can transport. ``interface`` socketcan on real hardware; ``virtual`` in simulation."""

    channel: str
    interface: Literal["socketcan", "virtual", "pcan", "slcan", "kvaser", "gs_usb"] = "socketcan"
    bitrate: int = 1_000_000


@dataclass(frozen=True)
class PiperArmConfig:
    """Agilex Piper 6-DoF arm + gripper over CAN (0.001 deg joint units on the wire)."""

    type: Literal["piper"]
    bus: CanBus
    speed_percent: int = 50
    max_step_rad: float = 0.05
    max_step_gripper_m: float = 0.005
    enable_timeout_s: float = 3.0
    feedback_timeout_s: float = 0.25

    def check(self, f: _Ctx) -> None:
        f.range("speed_percent", self.speed_percent, 1, 100)
        f.range("max_step_rad", self.max_step_rad, 1e-4, 0.5)
        f.range("max_step_gripper_m", self.max_step_gripper_m, 1e-5, 0.07)
        f.range("enable_timeout_s", self.enable_timeout_s, 0.05, 60.0)
        f.range("feedback_timeout_s", self.feedback_timeout_s, 0.005, 10.0)


@dataclass(frozen=True)
class LinkerHandConfig:
    """LinkerHand over CAN (ID 0x27 right / 0x28 left, positions 0-255)."""

    type: Literal["linkerhand"]
    model: Literal["O6", "L10", "L20"]
    side: Literal["right", "left"]
    bus: CanBus
    poll_hz: float = 60.0
    speed_raw: int = 255
    torque_raw: int = 255
    max_step_rad: float = 0.08
    timeout_s: float = 0.25

    def check(self, f: _Ctx) -> None:
        f.range("poll_hz", self.poll_hz, 1.0, 500.0)
        f.range("speed_raw", self.speed_raw, 1, 255)
        f.range("torque_raw", self.torque_raw, 1, 255)
        f.range("max_step_rad", self.max_step_rad, 1e-4, 1.0)
        f.range("timeout_s", self.timeout_s, 0.005, 10.0)


@dataclass(frozen=True)
class PiperLeaderConfig:
    """A Piper in teaching-input (leader) mode, read from the control frames it transmits."""

    type: Literal["piper_leader"]
    bus: CanBus
    timeout_s: float = 0.25
    sim_clip: str = "piper_reach_grasp"

    def check(self, f: _Ctx) -> None:
        f.range("timeout_s", self.timeout_s, 0.005, 10.0)
        _check_clip(f, "sim_clip", self.sim_clip)


@dataclass(frozen=True)
class UdexRealGloveConfig:
    """UdexReal glove via the HandDriver app's UDP JSON stream (24 angles per hand, deg)."""

    type: Literal["udexreal_glove"]
    side: Literal["right", "left"]
    host: str = "127.0.0.1"
    port: int = 9762
    device_name: str | None = None
    timeout_s: float = 0.25
    sim_clip: str | None = None

    def check(self, f: _Ctx) -> None:
        f.range("port", self.port, 0, 65535)
        f.range("timeout_s", self.timeout_s, 0.005, 10.0)
        if self.sim_clip is not None:
            _check_clip(f, "sim_clip", self.sim_clip)


@dataclass(frozen=True)
class VrOpenXRConfig:
    """VR hand tracking (OpenXR 26 joints + wrist pose, PICO / Quest) as JSON over UDP or WebSocket.

    ``transport``: ``udp`` (one datagram per packet) or ``websocket`` (the device is a WebSocket
    server on TCP ``host:port`` at path ``ws_path``, one message per packet: what a WebXR page in
    a headset browser can send). ``ws_origins``: browser ``Origin`` values allowed to connect
    (``"*"``: any); empty (default) refuses every browser page, so a web page open on this PC
    cannot drive the robot; native apps (no ``Origin`` header) always connect. ``clutch_controller`` / ``clutch_input``: which controller value engages the arm
    (default the controller of ``side``); pressed at >= ``clutch_threshold``. ``sim_clip``: the
    keypoint clip the simulated headset replays (default ``openxr_hand_<side>``) at ``sim_rate_hz``.
    """

    type: Literal["vr_openxr"]
    side: Literal["right", "left"]
    host: str = "127.0.0.1"
    port: int = 9763
    timeout_s: float = 0.25
    clutch_controller: Literal["right", "left"] | None = None
    clutch_input: Literal["grip", "trigger"] = "grip"
    clutch_threshold: float = 0.5
    sim_clip: str | None = None
    sim_rate_hz: float = 72.0
    transport: Literal["udp", "websocket"] = "udp"
    ws_path: str = "/"
    ws_origins: tuple[str, ...] = ()

    def check(self, f: _Ctx) -> None:
        f.range("port", self.port, 0, 65535)
        f.range("timeout_s", self.timeout_s, 0.005, 10.0)
        f.range("clutch_threshold", self.clutch_threshold, 0.01, 1.0)
        f.range("sim_rate_hz", self.sim_rate_hz, 10.0, 240.0)
        if self.sim_clip is not None:
            _check_keypoint_clip(f, "sim_clip", self.sim_clip)
        if not self.ws_path.startswith("/") or any(not 0x21 <= ord(c) <= 0x7E or c in "?#" for c in self.ws_path):
            f.fail("ws_path", f"{self.ws_path!r} is not a request path ('/...', printable ASCII, no space, '?' or '#')")
        for i, o in enumerate(self.ws_origins):
            if not o or any(not 0x21 <= ord(c) <= 0x7E for c in o):
                f.fail(f"ws_origins[{i}]", f"{o!r} is not an origin such as 'https://example.org'")


@dataclass(frozen=True)
class WebcamHandConfig:
    """A webcam + MediaPipe Hands (optional extra ``teledex[webcam]``): 21 keypoints of one hand.

    ``assumed_depth_m`` / ``hfov_deg`` turn the wrist's image position into a rough metric
    position (only motion relative to the clutch engage pose is used). ``clutch``: ``always``
    (engaged while the hand is tracked) or ``never``. ``mirrored``: flip frames horizontally before
    detection (the selfie view MediaPipe's handedness labels assume; the geometry is flipped
    back). The operator frame has the camera as origin, x towards the operator: for a camera
    facing the operator use ``hybrid.operator_to_base_rpy_deg: [0, 0, 180]``.
    """

    type: Literal["webcam_hand"]
    side: Literal["right", "left"]
    camera_index: int = 0
    width: int = 640
    height: int = 480
    fps: int = 30
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    model_complexity: int = 1
    mirrored: bool = True
    hfov_deg: float = 65.0
    assumed_depth_m: float = 0.5
    clutch: Literal["always", "never"] = "always"
    timeout_s: float = 0.5
    sim_clip: str | None = None
    source: Literal["camera", "sim"] = "camera"  # sim: replay sim_clip as detections (no camera, no MediaPipe)

    def check(self, f: _Ctx) -> None:
        if self.sim_clip is not None:
            _check_keypoint_clip(f, "sim_clip", self.sim_clip)
        f.range("camera_index", self.camera_index, 0, 63)
        f.range("width", self.width, 16, 3840)
        f.range("height", self.height, 16, 2160)
        f.range("fps", self.fps, 1, 120)
        f.range("min_detection_confidence", self.min_detection_confidence, 0.0, 1.0)
        f.range("min_tracking_confidence", self.min_tracking_confidence, 0.0, 1.0)
        f.range("model_complexity", self.model_complexity, 0, 1)
        f.range("hfov_deg", self.hfov_deg, 10.0, 170.0)
        f.range("assumed_depth_m", self.assumed_depth_m, 0.05, 5.0)
        f.range("timeout_s", self.timeout_s, 0.01, 10.0)


#: operator.hand types that give hand keypoints + a wrist pose (hybrid mode) rather than joint channels
KEYPOINT_OPERATOR_TYPES: tuple[str, ...] = ("vr_openxr", "webcam_hand")


@dataclass(frozen=True)
class RealSenseConfig:
    """Intel RealSense colour (+ depth) stream."""

    type: Literal["realsense"]
    model: Literal["D455", "D405", "D435"] = "D455"
    serial: str | None = None
    width: int = 640
    height: int = 480
    fps: int = 30
    depth: bool = False

    def check(self, f: _Ctx) -> None:
        f.range("width", self.width, 16, 3840)
        f.range("height", self.height, 16, 2160)
        f.range("fps", self.fps, 1, 120)


@dataclass(frozen=True)
class SimCameraConfig:
    """A camera rendered from the PyBullet world (CPU renderer)."""

    type: Literal["sim"]
    view: Literal["top", "front", "wrist"] = "top"
    width: int = 320
    height: int = 240
    fps: int = 30

    def check(self, f: _Ctx) -> None:
        f.range("width", self.width, 16, 1920)
        f.range("height", self.height, 16, 1080)
        f.range("fps", self.fps, 1, 60)


ArmConfig = PiperArmConfig
HandConfig = LinkerHandConfig
OperatorArmConfig = PiperLeaderConfig
OperatorHandConfig = Union[UdexRealGloveConfig, VrOpenXRConfig, WebcamHandConfig]  # noqa: UP007
CameraConfig = Union[RealSenseConfig, SimCameraConfig]  # noqa: UP007  (discriminated by `type`)

# ---------------------------------------------------------------------------------------------
# Mapping, control, record, sim.


@dataclass(frozen=True)
class ArmJointMap:
    """Leader joint -> robot joint: ``q_robot = offset + scale * q_leader`` (units of the joint)."""

    scale: tuple[float, ...] = ()
    offset: tuple[float, ...] = ()


@dataclass(frozen=True)
class GloveChannelMap:
    """One robot hand joint from one glove channel: ``in_deg`` [a, b] maps linearly onto ``out_rad``."""

    channel: str
    in_deg: tuple[float, float]
    out_rad: tuple[float, float]

    def check(self, f: _Ctx) -> None:
        if self.in_deg[0] == self.in_deg[1]:
            f.fail("in_deg", "the two ends must differ")


@dataclass(frozen=True)
class MappingConfig:
    arm: ArmJointMap = ArmJointMap()
    hand: dict[str, GloveChannelMap] = field(default_factory=dict)


@dataclass(frozen=True)
class OperatorConfig:
    arm: OperatorArmConfig | None = None
    hand: OperatorHandConfig | None = None


@dataclass(frozen=True)
class ControlConfig:
    mode: Literal["joint_map", "hybrid"]
    rate_hz: float = 100.0

    def check(self, f: _Ctx) -> None:
        f.range("rate_hz", self.rate_hz, 1.0, 1000.0)


@dataclass(frozen=True)
class HybridConfig:
    """``control.mode: hybrid``: hand by the keypoint retargeter, arm by Cartesian relative motion.

    Arm (see :mod:`teledex.retarget.arm`): ``ee_frame`` of ``arm_model`` (default: the model of
    the arm type) follows the operator's wrist motion relative to the clutch-engage pose, scaled
    by ``position_scale`` and rotated into the robot base by ``operator_to_base_rpy_deg`` (roll,
    pitch, yaw; R = Rz Ry Rx); target positions are clamped into the base-frame box
    ``workspace_min_m`` .. ``workspace_max_m``; Cartesian speed capped at ``max_linear_m_s`` /
    ``max_angular_rad_s``, joint speed at ``velocity_limit_scale`` x the model's limits.
    ``null_space_weight`` (dimensionless: rad^2 of orientation error accepted per rad^2 of joint
    motion; 0 = exact 6-D tracking) pulls the arm towards its clutch-engage configuration in the
    joint directions that rotate the end-effector by less than ``null_space_threshold`` rad per
    rad of joint motion (near a wrist singularity: on the Piper with joint 5 small, joints 4 and 6
    counter-rotating); there the operator's orientation is followed only partly instead of
    spinning the wrist, while their position and the well-conditioned rotations are still
    tracked exactly (see :func:`teledex.retarget.arm.weak_mode_metric`).
    Hand: ``hand_config`` a retargeter YAML (default: the one shipped with the hand model);
    ``max_failed_frames`` consecutive infeasible retargeting frames are held before the run stops.
    ``ready_pose``: arm joint targets (the arm's units, every joint) the arm first moves to in
    joint space at ``ready_speed_rad_s`` before the clutch can engage (empty: start where it is).
    """

    arm_model: str | None = None
    ee_frame: str = "flange"
    position_scale: float = 1.0
    operator_to_base_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    follow_orientation: bool = True
    max_linear_m_s: float = 0.6
    max_angular_rad_s: float = 2.5
    velocity_limit_scale: float = 0.8
    workspace_min_m: tuple[float, float, float] = (-0.7, -0.7, 0.0)
    workspace_max_m: tuple[float, float, float] = (0.7, 0.7, 0.8)
    null_space_weight: float = 0.3
    null_space_threshold: float = 0.4
    hand_config: str | None = None
    max_failed_frames: int = 20
    ready_pose: tuple[float, ...] = ()
    ready_speed_rad_s: float = 0.8

    def check(self, f: _Ctx) -> None:
        f.range("ready_speed_rad_s", self.ready_speed_rad_s, 0.01, 5.0)
        f.range("position_scale", self.position_scale, 0.01, 10.0)
        f.range("max_linear_m_s", self.max_linear_m_s, 0.001, 5.0)
        f.range("max_angular_rad_s", self.max_angular_rad_s, 0.001, 20.0)
        f.range("velocity_limit_scale", self.velocity_limit_scale, 0.01, 1.0)
        f.range("null_space_weight", self.null_space_weight, 0.0, 100.0)
        f.range("null_space_threshold", self.null_space_threshold, 0.01, 2.0)
        f.range("max_failed_frames", self.max_failed_frames, 1, 100000)
        for k in range(3):
            if self.workspace_min_m[k] >= self.workspace_max_m[k]:
                f.fail("workspace_max_m", f"must exceed workspace_min_m on every axis (axis {k})")


@dataclass(frozen=True)
class RecordConfig:
    rate_hz: float = 30.0
    codec: Literal["libx264"] = "libx264"
    crf: int = 23

    def check(self, f: _Ctx) -> None:
        f.range("rate_hz", self.rate_hz, 1.0, 240.0)
        f.range("crf", self.crf, 0, 51)


#: which simulated source a fault hits, and which fault kinds each one supports
SIM_FAULT_SOURCES: dict[str, tuple[str, ...]] = {
    "arm": ("stall",),
    "hand": ("stall",),
    "leader": ("stall",),
    "glove": ("stall", "drop", "clock_offset"),
    "camera": ("stall", "drop"),
}


@dataclass(frozen=True)
class SimFault:
    """One fault injected into the simulated rig (``--sim`` only); times from the start of each episode.

    ``stall``: the source goes silent from ``at_s`` for ``duration_s`` (s). ``drop``: each
    packet / frame is lost with probability ``rate`` (0..1). ``clock_offset``: from ``at_s`` on,
    the source's own clock (the glove's ``TimestampMs``) reads ``offset_ms`` off.
    """

    source: Literal["arm", "hand", "leader", "glove", "camera"]
    kind: Literal["stall", "drop", "clock_offset"]
    at_s: float = 0.0
    duration_s: float = 0.0
    rate: float = 0.0
    offset_ms: float = 0.0

    def check(self, f: _Ctx) -> None:
        allowed = SIM_FAULT_SOURCES[self.source]
        if self.kind not in allowed:
            f.fail("kind", f"{self.kind!r} cannot be injected into the {self.source}", list(allowed))
        f.range("at_s", self.at_s, 0.0, 86400.0)
        if self.kind == "stall":
            f.range("duration_s", self.duration_s, 1e-3, 86400.0)
        if self.kind == "drop":
            f.range("rate", self.rate, 1e-6, 1.0)
        if self.kind == "clock_offset" and self.offset_ms == 0.0:
            f.fail("offset_ms", "a clock_offset fault needs a non-zero offset_ms")


@dataclass(frozen=True)
class SimConfig:
    scene: Literal["bottle_peg_in_hole", "cube_assembly"] = "bottle_peg_in_hole"
    physics_hz: float = 240.0
    cameras: dict[str, SimCameraConfig] = field(default_factory=dict)
    faults: tuple[SimFault, ...] = ()

    def check(self, f: _Ctx) -> None:
        f.range("physics_hz", self.physics_hz, 60.0, 2000.0)


@dataclass(frozen=True)
class Preset:
    name: str
    arm: ArmConfig
    hand: HandConfig
    operator: OperatorConfig
    control: ControlConfig
    description: str = ""
    cameras: dict[str, CameraConfig] = field(default_factory=dict)
    mapping: MappingConfig = MappingConfig()
    record: RecordConfig = RecordConfig()
    sim: SimConfig = SimConfig()
    hybrid: HybridConfig = HybridConfig()
    calibration: str | None = None  # operator calibration file; default: the per-device user file

    def check(self, f: _Ctx) -> None:
        hand_op = self.operator.hand
        if self.control.mode == "hybrid":
            if hand_op is None or hand_op.type not in KEYPOINT_OPERATOR_TYPES:
                f.fail("operator.hand", "hybrid mode needs a hand-tracking operator", list(KEYPOINT_OPERATOR_TYPES))
            if self.operator.arm is not None:
                f.fail("operator.arm", "hybrid mode drives the arm from the hand's wrist pose; remove operator.arm")
        if self.control.mode == "joint_map":
            if hand_op is not None and hand_op.type in KEYPOINT_OPERATOR_TYPES:
                f.fail("control.mode", f"a {hand_op.type} operator gives hand keypoints: use mode hybrid", ["hybrid"])
            if self.operator.arm is None and self.operator.hand is None:
                f.fail("operator", "joint_map mode needs operator.arm and/or operator.hand")
            if self.operator.hand is not None and not self.mapping.hand:
                f.fail("mapping.hand", "a glove operator needs a channel map (robot joint -> glove channel)")


def _check_keypoint_clip(f: _Ctx, key: str, name: str) -> None:
    """A simulated hand-tracking operator's clip: a shipped keypoint clip or an existing .npz path."""
    from pathlib import Path

    from teledex.hardware.sim.keypoint_clips import CLIP_NAMES

    if name not in CLIP_NAMES and not (name.endswith(".npz") and Path(name).is_file()):
        f.fail(key, f"no shipped keypoint clip {name!r} and no such .npz file", list(CLIP_NAMES))


def _check_clip(f: _Ctx, key: str, name: str) -> None:
    """A simulated operator's clip: a shipped clip name or an existing .npz path."""
    from pathlib import Path

    from teledex.hardware.sim.clips import available_clips

    shipped = available_clips()
    if name not in shipped and not (name.endswith(".npz") and Path(name).is_file()):
        f.fail(key, f"no shipped clip {name!r} and no such .npz file", shipped)


# ---------------------------------------------------------------------------------------------
# The strict parser.


class _Ctx:
    """Where we are in the document, for error messages."""

    def __init__(self, file: str, path: str) -> None:
        self.file = file
        self.path = path

    def sub(self, key: str | int) -> _Ctx:
        if isinstance(key, int):
            return _Ctx(self.file, f"{self.path}[{key}]")
        return _Ctx(self.file, f"{self.path}.{key}" if self.path else key)

    def fail(self, key: str | None, why: str, allowed: typing.Sequence[str] | None = None) -> typing.NoReturn:
        where = self.sub(key).path if key else self.path
        raise PresetError(self.file, where, why, allowed)

    def range(self, key: str, value: float, lo: float, hi: float) -> None:
        if not (lo <= value <= hi):
            self.fail(key, f"{value!r} is out of range [{lo}, {hi}]")


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    if origin in (tuple,):
        return "a list"
    if origin in (dict,):
        return "a mapping"
    return getattr(tp, "__name__", str(tp))


def _parse(tp: Any, value: Any, ctx: _Ctx) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if tp is type(None):
        if value is not None:
            ctx.fail(None, f"expected null, got {value!r}")
        return None
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed or isinstance(value, bool) != isinstance(allowed[0], bool):
            ctx.fail(None, f"{value!r} is not allowed", [str(a) for a in allowed])
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        non_none = [a for a in args if a is not type(None)]
        dc_args = [a for a in non_none if dataclasses.is_dataclass(a)]
        if len(dc_args) > 1:  # discriminated by `type`
            return _parse_discriminated(dc_args, value, ctx)
        if len(non_none) == 1:
            return _parse(non_none[0], value, ctx)
        for a in non_none:
            try:
                return _parse(a, value, ctx)
            except PresetError:
                continue
        ctx.fail(None, f"expected {_type_name(tp)}, got {type(value).__name__} {value!r}")
    if dataclasses.is_dataclass(tp):
        if "type" in {f.name for f in dataclasses.fields(tp)}:
            return _parse_discriminated([tp], value, ctx)
        return _parse_dataclass(tp, value, ctx)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            ctx.fail(None, f"expected a list, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_parse(args[0], v, ctx.sub(i)) for i, v in enumerate(value))
        if len(value) != len(args):
            ctx.fail(None, f"expected a list of {len(args)} values, got {len(value)}")
        return tuple(_parse(a, v, ctx.sub(i)) for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict:
        kt, vt = get_args(tp)
        if not isinstance(value, dict):
            ctx.fail(None, f"expected a mapping, got {type(value).__name__} {value!r}")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                ctx.fail(None, f"keys must be strings, got {k!r}")
            out[k] = _parse(vt, v, ctx.sub(k))
        return out
    if tp is bool:
        if not isinstance(value, bool):
            ctx.fail(None, f"expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            ctx.fail(None, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            ctx.fail(None, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            ctx.fail(None, f"expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str) or not value:
            ctx.fail(None, f"expected a non-empty string, got {value!r}")
        return value
    raise TypeError(f"preset schema: unsupported type {tp!r} at {ctx.path}")  # a bug in the schema


def _parse_discriminated(classes: list[Any], value: Any, ctx: _Ctx) -> Any:
    if not isinstance(value, dict):
        ctx.fail(None, f"expected a mapping, got {type(value).__name__} {value!r}")
    by_type = {get_args(get_type_hints(c)["type"])[0]: c for c in classes}
    from teledex.hardware import registry

    roles = {registry.hardware_type(t).role for t in by_type if t in registry.known_types()}
    for role in roles:
        for extra in registry.plugin_config_classes(role):
            by_type.setdefault(get_args(get_type_hints(extra)["type"])[0], extra)
    if "type" not in value:
        ctx.fail("type", "missing field", sorted(by_type))
    t = value["type"]
    if t not in by_type:
        ctx.fail("type", f"unknown device type {t!r}", sorted(by_type))
    return _parse_dataclass(by_type[t], value, ctx)


def _parse_dataclass(cls: Any, value: Any, ctx: _Ctx) -> Any:
    if not isinstance(value, dict):
        ctx.fail(None, f"expected a mapping, got {type(value).__name__} {value!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k in value:
        if k not in fields:
            ctx.fail(str(k), "unknown key", sorted(fields))
    kwargs = {}
    for name, f in fields.items():
        if name in value:
            kwargs[name] = _parse(hints[name], value[name], ctx.sub(name))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            ctx.fail(name, "missing field")
    obj = cls(**kwargs)
    check = getattr(obj, "check", None)
    if check is not None:
        check(ctx)
    return obj


def parse_preset(data: Any, file: str) -> Preset:
    """Validate a loaded YAML document into a frozen ``Preset`` (raises PresetError)."""
    return typing.cast(Preset, _parse_dataclass(Preset, data, _Ctx(file, "")))


def to_plain(obj: Any) -> Any:
    """A dataclass tree back to plain dicts/lists (for YAML/JSON output)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    return obj
