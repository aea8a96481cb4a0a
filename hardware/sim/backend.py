"""``--sim``: the far side of every driver, simulated on this machine.

For each preset block the backend rewrites the transport to a private python-can virtual
channel (or an ephemeral UDP port) and starts the matching wire-level simulator, backed by
one PyBullet world. The drivers themselves are the real ones, unchanged.

Faults (the preset's ``sim.faults``; see ``teledex.hardware.sim.faults``) are injected on the
far side of the drivers; their schedule restarts with ``restart_faults()``. Cameras
(``build_cameras``) render the world in their own processes, fed by ``camera_snapshot``.
"""

from __future__ import annotations

import dataclasses
import uuid
from typing import Any

from teledex.presets.schema import Preset


class SimBackend:
    """Owns the simulated world and the protocol simulators of one rig.

    ``physics``: "pybullet" (the shared world; default) or "kinematic" (first-order joint
    models, no physics engine: for fast tests of the wire path only).
    """

    def __init__(self, preset: Preset, physics: str = "pybullet", realtime: bool = True) -> None:
        if physics not in ("pybullet", "kinematic"):
            raise ValueError(f"physics must be 'pybullet' or 'kinematic', not {physics!r}")
        self.preset = preset
        self.physics = physics
        self.realtime = realtime
        self.token = uuid.uuid4().hex[:8]
        self.world: Any = None
        self._sims: list[Any] = []
        from teledex.hardware.sim.faults import FaultClock, FaultInjector

        self.faults = tuple(preset.sim.faults)
        self.fault_clock = FaultClock()
        self.injector = FaultInjector(self.faults, self.fault_clock)
        self.glove_relay: Any = None
        self.by_source: dict[str, Any] = {}

    # -- transport rewriting -----------------------------------------------------------------
    def channel(self, name: str) -> str:
        return f"teledex-sim-{self.token}-{name}"

    def rewrite(self, cfg: Any) -> Any:
        """The preset block as the driver should see it in simulation."""
        if cfg is None:
            return None
        if hasattr(cfg, "bus"):
            bus = dataclasses.replace(cfg.bus, interface="virtual", channel=self.channel(cfg.bus.channel))
            return dataclasses.replace(cfg, bus=bus)
        if getattr(cfg, "type", None) == "udexreal_glove":
            return dataclasses.replace(cfg, host="127.0.0.1", port=0)
        if getattr(cfg, "type", None) == "vr_openxr":
            return dataclasses.replace(cfg, host="127.0.0.1", port=0)
        if getattr(cfg, "type", None) == "webcam_hand":
            return dataclasses.replace(cfg, source="sim")  # the clip replayed as detections, in-process
        return cfg

    # -- lifecycle -----------------------------------------------------------------------------
    def start_world(self) -> None:
        if self.physics != "pybullet" or self.world is not None:
            return
        from teledex.hardware.sim.world import SimWorld

        hand = self.preset.hand
        self.world = SimWorld(
            scene=self.preset.sim.scene,
            physics_hz=self.preset.sim.physics_hz,
            hand_model=f"linkerhand_{hand.model.lower()}_{hand.side}",
            realtime=self.realtime,
        )
        self.world.start()

    def _plant(self, group: str) -> Any:
        if self.world is None:
            return None  # the simulator's own kinematic plant
        return self.world.arm_plant() if group == "arm" else self.world.hand_plant()

    def start_robot_sims(self, arm_cfg: Any, hand_cfg: Any) -> None:
        """Start the arm and hand simulators (before the drivers connect: they enable on connect)."""
        from teledex.hardware.arms.piper_sim import PiperSimulator
        from teledex.hardware.hands.linkerhand_sim import LinkerHandSimulator

        arm_sim = PiperSimulator(arm_cfg.bus.channel, interface="virtual", plant=self._plant("arm"))
        arm_sim.start()
        self._sims.append(arm_sim)
        self.by_source["arm"] = arm_sim
        self.injector.attach("arm", arm_sim)
        hand_sim = LinkerHandSimulator(
            hand_cfg.bus.channel, interface="virtual", model=hand_cfg.model, side=hand_cfg.side,
            plant=self._plant("hand"),
        )
        hand_sim.start()
        self._sims.append(hand_sim)
        self.by_source["hand"] = hand_sim
        self.injector.attach("hand", hand_sim)

    def start_operator_sims(self, leader_cfg: Any, leader: Any, glove_cfg: Any, glove: Any) -> None:
        """Start the operator replays (after the drivers bound their sockets)."""
        from teledex.hardware.sim.clips import load_clip

        if leader_cfg is not None:
            from teledex.hardware.arms.piper_sim import PiperLeaderSimulator

            sim = PiperLeaderSimulator(leader_cfg.bus.channel, clip=load_clip(leader_cfg.sim_clip), interface="virtual")
            sim.start()
            self._sims.append(sim)
            self.by_source["leader"] = sim
            self.injector.attach("leader", sim)
        if glove_cfg is not None and glove_cfg.type == "vr_openxr":
            from teledex.hardware.devices.vr_openxr_sim import VrOpenXRSimulator
            from teledex.hardware.sim.keypoint_clips import load_keypoint_clip

            clip = load_keypoint_clip(glove_cfg.sim_clip or f"openxr_hand_{glove_cfg.side}")
            vsim = VrOpenXRSimulator("127.0.0.1", glove.port, clip, side=glove_cfg.side, rate_hz=glove_cfg.sim_rate_hz,
                                     transport=glove_cfg.transport, ws_path=glove_cfg.ws_path)
            vsim.start()
            self._sims.append(vsim)
            self.by_source["vr"] = vsim
            glove_cfg = None  # a headset, not a glove
        elif glove_cfg is not None and glove_cfg.type != "udexreal_glove":
            glove_cfg = None  # e.g. webcam_hand: simulated in-process by its own detector (source: sim)
        if glove_cfg is not None:
            from teledex.hardware.devices.glove_udexreal_sim import GloveSimulator

            clip_name = glove_cfg.sim_clip or f"glove_open_close_{glove_cfg.side}"
            port = glove.port
            if any(f.source == "glove" for f in self.faults):
                from teledex.hardware.sim.faults import GloveRelay

                self.glove_relay = GloveRelay(("127.0.0.1", glove.port), self.faults, self.fault_clock).start()
                port = self.glove_relay.port
            gsim = GloveSimulator("127.0.0.1", port, clip=load_clip(clip_name), side=glove_cfg.side)
            gsim.start()
            self._sims.append(gsim)
            self.by_source["glove"] = gsim

    def simulators(self) -> list[Any]:
        return list(self._sims)

    # -- faults and cameras ----------------------------------------------------------------
    def restart_faults(self, t0_ns: int | None = None) -> None:
        """Restart the fault schedule (its ``at_s`` times) at ``t0_ns`` (default now)."""
        self.fault_clock.restart(t0_ns)

    def fault_counters(self) -> dict[str, int]:
        """What the injectors did so far (stalls started, datagrams dropped / shifted)."""
        out = dict(self.injector.counters)
        if self.glove_relay is not None:
            out.update({f"glove_relay:{k}": v for k, v in self.glove_relay.counters.items()})
        return out

    def camera_snapshot(self) -> tuple[dict[str, float], dict[str, Any]]:
        """Robot joints (rad | m, by joint name) and object poses now, for a simulated camera.

        With the PyBullet world: everything, read under one lock hold. With kinematic plants:
        the arm (``"gripper"`` = stroke, m) and the hand's actuated joints; objects stay put.
        """
        if self.world is not None:
            from teledex.hardware.cameras.sim import world_snapshot

            return world_snapshot(self.world)
        joints: dict[str, float] = {}
        arm = self.by_source.get("arm")
        if arm is not None:
            q = arm.q()
            joints.update({f"joint{i + 1}": float(q[i]) for i in range(6)})
            joints["gripper"] = float(q[6])
        hand = self.by_source.get("hand")
        if hand is not None:
            q, _, _ = hand.plant.state()
            joints.update({n: float(v) for n, v in zip(hand.spec.joint_names, q, strict=True)})
        return joints, {}

    def build_cameras(self) -> dict[str, Any]:
        """The preset's ``sim.cameras`` as ``SimCamera`` devices fed from this backend (not connected)."""
        from teledex.hardware.cameras.sim import SimCamera

        hand = self.preset.hand
        out: dict[str, Any] = {}
        for i, (name, cfg) in enumerate(self.preset.sim.cameras.items()):
            out[name] = SimCamera(
                name=name,
                view=cfg.view,
                width=cfg.width,
                height=cfg.height,
                fps=cfg.fps,
                snapshot=self.camera_snapshot,
                scene=self.preset.sim.scene,
                hand_model=f"linkerhand_{hand.model.lower()}_{hand.side}",
                physics_hz=self.preset.sim.physics_hz,
                faults=self.faults,
                fault_clock=self.fault_clock,
                seed=i,
            )
        return out

    def stop(self) -> None:
        self.injector.stop()
        if self.glove_relay is not None:
            self.glove_relay.stop()
            self.glove_relay = None
        while self._sims:
            sim = self._sims.pop()
            try:
                sim.stop()
            except Exception:  # stopping must go on for the others
                pass
        if self.world is not None:
            self.world.close()  # stops the physics thread and releases the PyBullet client
            self.world = None
