"""A rig: the arm, hand and operator devices of one preset, connected in the right order.

``Rig(loaded, sim=True)`` runs every real driver against the wire-level simulators of
``teledex.hardware.sim.backend``. Closing always holds the robot first (the safe stop).
``cameras=True`` also builds and connects the cameras (the preset's ``cameras``, or under
``--sim`` its ``sim.cameras`` rendered from the simulated world); teleop leaves them off.
"""

from __future__ import annotations

from types import TracebackType
from typing import Any, Self

from teledex.hardware import registry
from teledex.presets.loader import LoadedPreset

#: device names of the hand operators by preset type (they appear in error messages)
_OPERATOR_NAMES = {"udexreal_glove": "glove", "vr_openxr": "vr", "webcam_hand": "webcam"}


class Rig:
    def __init__(
        self, loaded: LoadedPreset, sim: bool = False, physics: str = "pybullet", cameras: bool = False
    ) -> None:
        from teledex.hardware.sim.backend import SimBackend

        self.loaded = loaded
        p = loaded.preset
        self.backend = SimBackend(p, physics=physics) if sim else None
        rw = self.backend.rewrite if self.backend else (lambda c: c)
        self.arm_cfg = rw(p.arm)
        self.hand_cfg = rw(p.hand)
        self.leader_cfg = rw(p.operator.arm)
        self.glove_cfg = rw(p.operator.hand)
        self.arm: Any = registry.build(self.arm_cfg, "arm")
        self.hand: Any = registry.build(self.hand_cfg, "hand")
        self.operators: dict[str, Any] = {}
        if self.leader_cfg is not None:
            self.operators["arm"] = registry.build(self.leader_cfg, "leader")
        if self.glove_cfg is not None:
            self.operators["hand"] = registry.build(self.glove_cfg, _OPERATOR_NAMES.get(self.glove_cfg.type, "glove"))
        from teledex.operator_calibration import resolve_calibration

        #: the operator calibration teleop / record use (None: uncalibrated); see calibration_info()
        self.calibration: Any = resolve_calibration(p, sim, loaded.source)
        self.cameras: dict[str, Any] = {}
        self.camera_cfgs: dict[str, Any] = {}
        if cameras:
            if self.backend is not None:
                self.camera_cfgs = dict(p.sim.cameras)
                self.cameras = self.backend.build_cameras()
            else:
                self.camera_cfgs = dict(p.cameras)
                self.cameras = {n: registry.build(c, n) for n, c in p.cameras.items()}
        self._open: list[Any] = []

    def calibration_info(self) -> dict[str, Any] | None:
        """The loaded operator calibration (path, sha256, device id, version ...) for metadata, or None."""
        return None if self.calibration is None else self.calibration.info()

    @property
    def robot(self) -> dict[str, Any]:
        return {"arm": self.arm, "hand": self.hand}

    def connect(self) -> None:
        try:
            if self.backend is not None:
                self.backend.start_world()
                self.backend.start_robot_sims(self.arm_cfg, self.hand_cfg)
            for dev in (self.arm, self.hand, *self.operators.values()):
                dev.connect()
                self._open.append(dev)
            if self.backend is not None:
                self.backend.start_operator_sims(
                    self.leader_cfg, self.operators.get("arm"), self.glove_cfg, self.operators.get("hand")
                )
            for dev in self.cameras.values():
                dev.connect()
                self._open.append(dev)
            for dev in (*self.operators.values(), *self.cameras.values()):
                wait_first = getattr(dev, "wait_first", None)
                if wait_first is not None:
                    wait_first(max(1.0, 4 * getattr(dev, "timeout_s", 0.25)))
            if self.backend is not None:
                self.backend.restart_faults()  # sim fault times count from here (or each episode)
        except BaseException:
            self.close()
            raise

    def hold(self) -> None:
        """Hold the robot where it is (never cuts power)."""
        for dev in (self.arm, self.hand):
            if dev in self._open:
                dev.hold()

    def close(self) -> None:
        errors: list[BaseException] = []
        try:
            self.hold()
        except Exception as exc:  # keep closing; report after
            errors.append(exc)
        while self._open:
            dev = self._open.pop()
            try:
                dev.close()
            except Exception as exc:
                errors.append(exc)
        if self.backend is not None:
            self.backend.stop()
        if errors:
            raise errors[0]

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
