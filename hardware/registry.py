"""Preset ``type`` -> hardware adapter, imported lazily.

Built-in adapters are listed here by module path and imported only when a preset uses them
(so a missing optional package, e.g. pyrealsense2, only matters for presets that need it).
Third-party adapters register a ``HardwareType`` object under the entry-point group
``teledex.hardware`` (the entry-point name is the preset ``type``).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Literal

from teledex.hardware.errors import DeviceUnavailable, PresetError

Role = Literal["arm", "hand", "operator_arm", "operator_hand", "camera"]
ENTRY_POINT_GROUP = "teledex.hardware"


@dataclass(frozen=True)
class HardwareType:
    """One preset ``type`` (``type_name``): its role, config dataclass and a builder ``build(cfg, name) -> device``.

    ``build`` must not open any I/O (``connect()`` does); the device must expose its
    ``features`` (JointFeatures) or ``channel_names`` right after construction.
    """

    type_name: str
    role: Role
    config: Callable[[], type] | type
    build: Callable[[Any, str], Any]

    def config_class(self) -> type:
        c = self.config
        return c if isinstance(c, type) else c()


def _lazy(path: str) -> Callable[..., Any]:
    mod, _, attr = path.partition(":")

    def call(*args: Any, **kwargs: Any) -> Any:
        try:
            m = importlib.import_module(mod)
        except ImportError as exc:
            raise DeviceUnavailable(f"adapter {mod} cannot be imported: {exc}") from exc
        return getattr(m, attr)(*args, **kwargs)

    return call


def _schema(name: str) -> Callable[[], type]:
    def get() -> type:
        from teledex.presets import schema

        return getattr(schema, name)  # type: ignore[no-any-return]

    return get


def _bus(cfg: Any) -> dict[str, Any]:
    return {"channel": cfg.bus.channel, "interface": cfg.bus.interface, "bitrate": cfg.bus.bitrate}


def _build_piper(cfg: Any, name: str) -> Any:
    return _lazy("teledex.hardware.arms.piper:PiperArm")(
        name=name,
        **_bus(cfg),
        speed_percent=cfg.speed_percent,
        max_step_rad=cfg.max_step_rad,
        max_step_gripper_m=cfg.max_step_gripper_m,
        enable_timeout_s=cfg.enable_timeout_s,
        feedback_timeout_s=cfg.feedback_timeout_s,
    )


def _build_linkerhand(cfg: Any, name: str) -> Any:
    return _lazy("teledex.hardware.hands.linkerhand:LinkerHand")(
        name=name,
        **_bus(cfg),
        model=cfg.model,
        side=cfg.side,
        poll_hz=cfg.poll_hz,
        speed_raw=cfg.speed_raw,
        torque_raw=cfg.torque_raw,
        max_step_rad=cfg.max_step_rad,
        timeout_s=cfg.timeout_s,
    )


def _build_leader(cfg: Any, name: str) -> Any:
    return _lazy("teledex.hardware.devices.leader_piper:PiperLeaderDevice")(
        name=name, **_bus(cfg), timeout_s=cfg.timeout_s
    )


def _build_glove(cfg: Any, name: str) -> Any:
    return _lazy("teledex.hardware.devices.glove_udexreal:UdexRealGlove")(
        name=name,
        host=cfg.host,
        port=cfg.port,
        side=cfg.side,
        device_name=cfg.device_name,
        timeout_s=cfg.timeout_s,
    )


def _build_realsense(cfg: Any, name: str) -> Any:
    return _lazy("teledex.hardware.cameras.realsense:RealSenseCamera")(
        name=name, model=cfg.model, serial=cfg.serial, width=cfg.width, height=cfg.height, fps=cfg.fps,
        depth=cfg.depth,
    )


def _build_sim_camera(cfg: Any, name: str) -> Any:
    """A sim camera without a world feed (renders the initial scene); ``SimBackend.build_cameras``
    builds the ones fed from the running world."""
    return _lazy("teledex.hardware.cameras.sim:SimCamera")(
        name=name, view=cfg.view, width=cfg.width, height=cfg.height, fps=cfg.fps
    )


def _build_vr(cfg: Any, name: str) -> Any:
    return _lazy("teledex.hardware.devices.vr_openxr:VrOpenXRHand")(
        name=name,
        host=cfg.host,
        port=cfg.port,
        side=cfg.side,
        timeout_s=cfg.timeout_s,
        clutch_controller=cfg.clutch_controller,
        clutch_input=cfg.clutch_input,
        clutch_threshold=cfg.clutch_threshold,
        transport=cfg.transport,
        ws_path=cfg.ws_path,
        ws_origins=cfg.ws_origins,
    )


def _build_webcam_hand(cfg: Any, name: str) -> Any:
    return _lazy("teledex.hardware.devices.webcam_hand:build_from_config")(cfg, name)


_BUILTIN: dict[str, HardwareType] = {
    t.type_name: t
    for t in (
        HardwareType("piper", "arm", _schema("PiperArmConfig"), _build_piper),
        HardwareType("linkerhand", "hand", _schema("LinkerHandConfig"), _build_linkerhand),
        HardwareType("piper_leader", "operator_arm", _schema("PiperLeaderConfig"), _build_leader),
        HardwareType("udexreal_glove", "operator_hand", _schema("UdexRealGloveConfig"), _build_glove),
        HardwareType("vr_openxr", "operator_hand", _schema("VrOpenXRConfig"), _build_vr),
        HardwareType("webcam_hand", "operator_hand", _schema("WebcamHandConfig"), _build_webcam_hand),
        HardwareType("realsense", "camera", _schema("RealSenseConfig"), _build_realsense),
        HardwareType("sim", "camera", _schema("SimCameraConfig"), _build_sim_camera),
    )
}

_plugins: dict[str, HardwareType] | None = None


def _load_plugins() -> dict[str, HardwareType]:
    global _plugins
    if _plugins is None:
        found: dict[str, HardwareType] = {}
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            try:
                obj = ep.load()
            except Exception:  # a broken plugin must not break built-in presets
                continue
            if isinstance(obj, HardwareType) and obj.type_name not in _BUILTIN:
                found[obj.type_name] = obj
        _plugins = found
    return _plugins


def hardware_type(type_name: str) -> HardwareType:
    if type_name in _BUILTIN:
        return _BUILTIN[type_name]
    plugins = _load_plugins()
    if type_name in plugins:
        return plugins[type_name]
    raise DeviceUnavailable(f"no hardware adapter for type {type_name!r} (known: {', '.join(known_types())})")


def known_types(role: Role | None = None) -> list[str]:
    types = {**_BUILTIN, **_load_plugins()}
    return sorted(t for t, h in types.items() if role is None or h.role == role)


def plugin_config_classes(role: Role) -> list[type]:
    """Config dataclasses of third-party adapters for ``role`` (for the preset parser)."""
    return [h.config_class() for h in _load_plugins().values() if h.role == role]


def build(cfg: Any, name: str) -> Any:
    """Construct (without connecting) the device described by a preset block."""
    return hardware_type(cfg.type).build(cfg, name)


def check_preset_against_hardware(preset: Any, file: str) -> None:
    """Cross-checks that need the adapters' features: mapping sizes and joint names."""
    arm = build(preset.arm, "arm")
    hand = build(preset.hand, "hand")
    dof = arm.features.dof
    for key in ("scale", "offset"):
        vals = getattr(preset.mapping.arm, key)
        if vals and len(vals) != dof:
            raise PresetError(file, f"mapping.arm.{key}", f"has {len(vals)} values, the arm has {dof} joints")
    names = list(hand.features.names)
    for joint in preset.mapping.hand:
        if joint not in names:
            raise PresetError(file, f"mapping.hand.{joint}", "is not a joint of this hand", names)
    if preset.operator.hand is not None and preset.mapping.hand:
        glove = build(preset.operator.hand, "glove")
        channels = list(glove.channel_names)
        for joint, m in preset.mapping.hand.items():
            if m.channel not in channels:
                raise PresetError(
                    file, f"mapping.hand.{joint}.channel", f"{m.channel!r} is not a channel of this glove side",
                    channels,
                )


def config_fields(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
