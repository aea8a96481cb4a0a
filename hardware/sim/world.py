"""The PyBullet world shared by every simulator: table, Piper (+ LinkerHand O6), task objects, cameras.

World frame: x forward from the robot, y left, z up; origin on the table top under the Piper
base; metres, radians; quaternions (x, y, z, w) as PyBullet gives them.

* PyBullet runs in DIRECT mode (no GUI) with its own client id; every pybullet call is made
  under one lock (pybullet clients are not thread-safe), so plants, render and object queries
  can be used from any thread.
* The physics steps at ``physics_hz`` with a fixed time step, driven by a daemon thread
  (``start()`` / ``stop()``), paced to wall time when ``realtime`` (when more than 0.25 s behind,
  the pacing restarts from now instead of racing to catch up; counted in ``stats()``), or
  as fast as possible otherwise. ``step(n)`` advances by hand when the thread is not running.
* Joints are position-controlled (POSITION_CONTROL, forces = the model's effort limits, speeds
  capped at the model's velocity limits). Mimic joints (O6 DIP / thumb IP, Piper joint8) are
  driven every step to ``multiplier * q_parent + offset`` of the parent's measured position.
* With a hand, the Piper is loaded as the combined model ``piper_<hand>`` (hand ``base`` fixed to
  the ``flange``); its gripper joints still move (the arm plant keeps 7 DoF) but have no geometry.

Scenes: ``bottle_peg_in_hole`` - a 6 cm bottle and a 7 cm square base with a square through-hole,
20 cm apart along y; ``cube_assembly`` - two half-cubes (5 x 5 x 2.5 cm) 10 cm apart along y.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self

import numpy as np

from teledex.hardware.errors import TeledexError
from teledex.hardware.models.gen import HAND_MODELS, build_spec, combined_name
from teledex.hardware.models.loader import model_info, urdf_path

SCENES: tuple[str, ...] = ("bottle_peg_in_hole", "cube_assembly")

TABLE_TOP_Z_M = 0.0
TABLE_SIZE_M = (1.0, 0.8, 0.04)  # x, y, thickness
TABLE_CENTER_XY_M = (0.25, 0.0)
FLOOR_Z_M = -0.75  # so that something knocked off the table comes to rest
ARM_BASE_XYZ_M = (0.0, 0.0, TABLE_TOP_Z_M)

BOTTLE_RADIUS_M = 0.015
BOTTLE_BODY_HEIGHT_M = 0.045
BOTTLE_NECK_RADIUS_M = 0.008
BOTTLE_HEIGHT_M = 0.06  # body + neck
BOTTLE_MASS_KG = 0.06
HOLE_BASE_SIDE_M = 0.07
HOLE_BASE_HEIGHT_M = 0.02
HOLE_SIDE_M = 0.036
HOLE_BASE_MASS_KG = 0.3
HALF_CUBE_SIZE_M = (0.05, 0.05, 0.025)
HALF_CUBE_MASS_KG = 0.05

#: Initial object centres (x, y) on the table per scene (m, world frame).
SCENE_LAYOUT: dict[str, dict[str, tuple[float, float]]] = {
    "bottle_peg_in_hole": {"bottle": (0.30, -0.10), "hole_base": (0.30, 0.10)},
    "cube_assembly": {"half_cube_a": (0.30, -0.05), "half_cube_b": (0.30, 0.05)},
}
OBJECT_HEIGHT_M: dict[str, float] = {
    "bottle": BOTTLE_HEIGHT_M,
    "hole_base": HOLE_BASE_HEIGHT_M,
    "half_cube_a": HALF_CUBE_SIZE_M[2],
    "half_cube_b": HALF_CUBE_SIZE_M[2],
}


def scene_objects(scene: str) -> dict[str, np.ndarray]:
    """Initial centre (x, y, z) of every object of ``scene`` (m, world frame)."""
    if scene not in SCENE_LAYOUT:
        raise TeledexError(f"sim world: unknown scene {scene!r} (known: {', '.join(SCENES)})")
    return {
        n: np.array([x, y, TABLE_TOP_Z_M + OBJECT_HEIGHT_M[n] / 2.0])
        for n, (x, y) in SCENE_LAYOUT[scene].items()
    }


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera: ``eye`` / ``target`` / ``up`` in the world frame (m) - or, when ``link`` is
    set, in that robot link's frame (a camera that moves with the robot) - vertical ``fov_deg``,
    clipping planes ``near_m`` / ``far_m``."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    fov_deg: float = 58.0
    near_m: float = 0.02
    far_m: float = 3.0
    link: str | None = None


CAMERAS: dict[str, CameraSpec] = {
    "top": CameraSpec((0.30, 0.0, 0.85), (0.30, 0.0, 0.0), (1.0, 0.0, 0.0)),
    "front": CameraSpec((1.0, 0.0, 0.5), (0.15, 0.0, 0.18), (0.0, 0.0, 1.0)),
    # on the flange, 6 cm off-axis, looking along the flange z (past the hand / gripper)
    "wrist": CameraSpec(
        (0.06, 0.0, 0.02), (0.06, 0.0, 0.5), (1.0, 0.0, 0.0), fov_deg=70.0, near_m=0.01, link="flange"
    ),
}

TABLE_RGBA = (0.62, 0.46, 0.3, 1.0)
OBJECT_RGBA: dict[str, tuple[float, float, float, float]] = {
    "bottle": (0.1, 0.35, 0.9, 1.0),
    "hole_base": (0.85, 0.2, 0.15, 1.0),
    "half_cube_a": (0.15, 0.7, 0.25, 1.0),
    "half_cube_b": (0.9, 0.75, 0.1, 1.0),
}

_MAX_LAG_S = 0.25


@contextlib.contextmanager
def _quiet_c_stdout() -> Iterator[None]:
    """Send what C code writes to fds 1 and 2 to /dev/null while pybullet loads and connects.

    pybullet prints its build time and "argv[0]=" from C; the CLI owns stdout/stderr.
    """
    fds = []
    for stream in (sys.stdout, sys.stderr):
        try:
            fds.append(stream.fileno())
            stream.flush()
        except (AttributeError, OSError, ValueError):  # replaced stream (e.g. captured): leave it
            continue
    libc = ctypes.CDLL(None)
    saved = [os.dup(fd) for fd in fds]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        yield
    finally:
        libc.fflush(None)
        for fd, keep in zip(fds, saved, strict=True):
            os.dup2(keep, fd)
            os.close(keep)
        os.close(devnull)


def load_pybullet() -> Any:
    """``import pybullet`` without its C-level build-time print reaching our stdout/stderr."""
    with _quiet_c_stdout():
        import pybullet
    return pybullet


class SimPlant:
    """A joint group of the world as a :class:`~teledex.hardware.sim.plant.JointPlant`.

    ``names`` / ``units`` / ``lower`` / ``upper`` describe the group in command order. Targets
    outside the limits are clamped (the physical joint stops there).
    """

    def __init__(
        self,
        world: SimWorld,
        group: str,
        names: tuple[str, ...],
        units: tuple[str, ...],
        lower: np.ndarray,
        upper: np.ndarray,
    ) -> None:
        self._world = world
        self.group = group
        self.names = names
        self.units = units
        self.lower = lower
        self.upper = upper
        self.dof = len(names)

    def set_targets(self, q: np.ndarray) -> None:
        """Command position targets (rad | m, command order)."""
        arr = np.asarray(q, dtype=np.float64).reshape(-1)
        if arr.shape != (self.dof,):
            raise ValueError(f"sim {self.group} plant: expected {self.dof} targets, got shape {np.shape(q)}")
        if not np.isfinite(arr).all():
            raise ValueError(f"sim {self.group} plant: non-finite target {arr.tolist()}")
        self._world._set_group_targets(self.group, np.clip(arr, self.lower, self.upper))

    def targets(self) -> np.ndarray:
        """The last commanded (clamped) targets."""
        return self._world._group_targets(self.group)

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, dq, effort) measured in the physics now (rad | m, rad/s | m/s, N*m | N)."""
        return self._world._group_state(self.group)


class SimWorld:
    """The simulated work cell. See the module docstring for frames, units and threading."""

    def __init__(
        self,
        scene: str = "bottle_peg_in_hole",
        physics_hz: float = 240.0,
        hand_model: str | None = "linkerhand_o6_right",
        realtime: bool = True,
        arm_model: str = "piper",
        arm_q0: np.ndarray | None = None,
    ) -> None:
        pybullet = load_pybullet()
        from pybullet_utils import bullet_client

        if scene not in SCENE_LAYOUT:
            raise TeledexError(f"sim world: unknown scene {scene!r} (known: {', '.join(SCENES)})")
        if hand_model is not None and hand_model not in HAND_MODELS:
            raise TeledexError(
                f"sim world: unknown hand model {hand_model!r} (known: {', '.join(HAND_MODELS)})"
            )
        if arm_model != "piper":
            raise TeledexError(f"sim world: unknown arm model {arm_model!r} (known: piper)")
        if not (10.0 <= float(physics_hz) <= 10000.0):
            raise TeledexError(f"sim world: physics_hz {physics_hz} outside 10..10000 Hz")
        self.scene = scene
        self.physics_hz = float(physics_hz)
        self.dt_s = 1.0 / self.physics_hz
        self.hand_model = hand_model
        self.arm_model = arm_model
        self.realtime = bool(realtime)
        self.robot_model = combined_name(arm_model, hand_model) if hand_model else arm_model
        self._pb = pybullet
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._steps = 0
        self._counters: Counter[str] = Counter()
        self._closed = False
        with _quiet_c_stdout():
            self._p: Any = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        self.client_id: int = int(self._p._client)
        with self._lock:
            self._build(arm_q0)

    # -- building ----------------------------------------------------------------------------
    def _build(self, arm_q0: np.ndarray | None) -> None:
        p, pb = self._p, self._pb
        p.resetSimulation()
        p.setGravity(0.0, 0.0, -9.81)
        p.setTimeStep(self.dt_s)
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt_s, numSubSteps=0)
        # table (static box, top at TABLE_TOP_Z_M)
        half = (TABLE_SIZE_M[0] / 2, TABLE_SIZE_M[1] / 2, TABLE_SIZE_M[2] / 2)
        col = p.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
        vis = p.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_RGBA)
        self.table_id = p.createMultiBody(
            0.0, col, vis, [TABLE_CENTER_XY_M[0], TABLE_CENTER_XY_M[1], TABLE_TOP_Z_M - half[2]]
        )
        floor = p.createCollisionShape(pb.GEOM_PLANE)
        self.floor_id = p.createMultiBody(0.0, floor, -1, [0.0, 0.0, FLOOR_Z_M])
        # robot
        self.robot_id = p.loadURDF(
            str(urdf_path(self.robot_model)),
            basePosition=ARM_BASE_XYZ_M,
            useFixedBase=True,
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
        )
        spec = build_spec(self.robot_model)
        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {spec.links[0].name: -1}
        for i in range(p.getNumJoints(self.robot_id)):
            info = p.getJointInfo(self.robot_id, i)
            self._joint_index[info[1].decode()] = i
            self._link_index[info[12].decode()] = i
        self._effort = {j.name: j.effort for j in spec.joints if j.type != "fixed"}
        self._velocity = {j.name: j.velocity for j in spec.joints if j.type != "fixed"}
        # groups
        arm = model_info(self.arm_model)
        self._arm_joints = arm.actuated[:6]
        self._gripper_joints = arm.gripper_joints
        self._groups: dict[str, tuple[str, ...]] = {"arm": self._arm_joints + arm.gripper_joints[:1]}
        info = model_info(self.robot_model)
        self._mimic = dict(info.mimic)
        self._limits = dict(info.limits)
        if self.hand_model is not None:
            self._groups["hand"] = model_info(self.hand_model).actuated
        self._targets: dict[str, np.ndarray] = {}
        q_arm = np.zeros(6) if arm_q0 is None else np.asarray(arm_q0, dtype=np.float64).reshape(6)
        init: dict[str, float] = {j: float(v) for j, v in zip(self._arm_joints, q_arm, strict=True)}
        for j in self._joint_index:
            if j in self._limits:
                lo, hi = self._limits[j]
                init[j] = float(np.clip(init.get(j, 0.0), lo, hi))
        for j, v in init.items():
            p.resetJointState(self.robot_id, self._joint_index[j], v, 0.0)
        for group, names in self._groups.items():
            self._targets[group] = np.array([init[n] for n in names])
            self._apply_targets(names, self._targets[group])
        self._mimic_names = tuple(self._mimic)
        self._mimic_idx = [self._joint_index[j] for j in self._mimic_names]
        self._mimic_parent_idx = [self._joint_index[self._mimic[j][0]] for j in self._mimic_names]
        self._mimic_mult = np.array([self._mimic[j][1] for j in self._mimic_names])
        self._mimic_off = np.array([self._mimic[j][2] for j in self._mimic_names])
        self._mimic_lo = np.array([self._limits[j][0] for j in self._mimic_names])
        self._mimic_hi = np.array([self._limits[j][1] for j in self._mimic_names])
        self._mimic_force = [self._effort[j] for j in self._mimic_names]
        self._drive_mimics()
        # objects
        self.object_ids: dict[str, int] = {}
        for name, centre in scene_objects(self.scene).items():
            self.object_ids[name] = self._make_object(name, centre)

    def _make_object(self, name: str, centre: np.ndarray) -> int:
        p, pb = self._p, self._pb
        if name == "bottle":
            h_body = BOTTLE_BODY_HEIGHT_M
            h_neck = BOTTLE_HEIGHT_M - h_body
            z_body = -BOTTLE_HEIGHT_M / 2 + h_body / 2
            z_neck = BOTTLE_HEIGHT_M / 2 - h_neck / 2
            kw = dict(
                shapeTypes=[pb.GEOM_CYLINDER, pb.GEOM_CYLINDER],
                radii=[BOTTLE_RADIUS_M, BOTTLE_NECK_RADIUS_M],
                lengths=[h_body, h_neck],
            )
            col = p.createCollisionShapeArray(**kw, collisionFramePositions=[[0, 0, z_body], [0, 0, z_neck]])
            vis = p.createVisualShapeArray(**kw, visualFramePositions=[[0, 0, z_body], [0, 0, z_neck]])
            mass = BOTTLE_MASS_KG
        elif name == "hole_base":
            s, hs, h = HOLE_BASE_SIDE_M, HOLE_SIDE_M, HOLE_BASE_HEIGHT_M
            w = (s - hs) / 2.0
            off = hs / 2.0 + w / 2.0
            half = [
                [s / 2, w / 2, h / 2],
                [s / 2, w / 2, h / 2],
                [w / 2, hs / 2, h / 2],
                [w / 2, hs / 2, h / 2],
            ]
            pos = [[0, off, 0], [0, -off, 0], [off, 0, 0], [-off, 0, 0]]
            kw = dict(shapeTypes=[pb.GEOM_BOX] * 4, halfExtents=half)
            col = p.createCollisionShapeArray(**kw, collisionFramePositions=pos)
            vis = p.createVisualShapeArray(**kw, visualFramePositions=pos)
            mass = HOLE_BASE_MASS_KG
        else:
            cube_half = [v / 2 for v in HALF_CUBE_SIZE_M]
            col = p.createCollisionShape(pb.GEOM_BOX, halfExtents=cube_half)
            vis = p.createVisualShape(pb.GEOM_BOX, halfExtents=cube_half)
            mass = HALF_CUBE_MASS_KG
        body = p.createMultiBody(mass, col, vis, centre.tolist())
        p.changeVisualShape(body, -1, rgbaColor=OBJECT_RGBA[name])
        p.changeDynamics(body, -1, lateralFriction=0.9)
        return int(body)

    def reset_scene(self) -> None:
        """Put every task object back at its initial pose, at rest."""
        with self._lock:
            self._check_open()
            for name, centre in scene_objects(self.scene).items():
                b = self.object_ids[name]
                self._p.resetBasePositionAndOrientation(b, centre.tolist(), [0.0, 0.0, 0.0, 1.0])
                self._p.resetBaseVelocity(b, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    # -- control (lock held) -------------------------------------------------------------------
    def _apply_targets(self, names: tuple[str, ...], q: np.ndarray) -> None:
        p, pb = self._p, self._pb
        for n, v in zip(names, q, strict=True):
            p.setJointMotorControl2(
                self.robot_id,
                self._joint_index[n],
                pb.POSITION_CONTROL,
                targetPosition=float(v),
                force=self._effort[n],
                maxVelocity=self._velocity[n],
            )

    def _drive_mimics(self) -> None:
        if not self._mimic_idx:
            return
        p = self._p
        states = p.getJointStates(self.robot_id, self._mimic_parent_idx)
        q_par = np.array([s[0] for s in states])
        tgt = np.clip(self._mimic_mult * q_par + self._mimic_off, self._mimic_lo, self._mimic_hi)
        p.setJointMotorControlArray(
            self.robot_id,
            self._mimic_idx,
            self._pb.POSITION_CONTROL,
            targetPositions=tgt.tolist(),
            forces=self._mimic_force,
        )

    def _step_locked(self) -> None:
        self._drive_mimics()
        self._p.stepSimulation()
        self._steps += 1

    # -- plants ----------------------------------------------------------------------------------
    def _set_group_targets(self, group: str, q: np.ndarray) -> None:
        with self._lock:
            self._check_open()
            names = self._groups[group]
            joint_q = q.copy()
            if group == "arm":
                joint_q[6] = q[6] / 2.0  # stroke -> each finger
            self._targets[group] = q.copy()
            self._apply_targets(names, joint_q)

    def _group_targets(self, group: str) -> np.ndarray:
        with self._lock:
            return self._targets[group].copy()

    def _group_state(self, group: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self._lock:
            self._check_open()
            if group == "arm":
                names = self._arm_joints + self._gripper_joints
            else:
                names = self._groups[group]
            states = self._p.getJointStates(self.robot_id, [self._joint_index[n] for n in names])
        q = np.array([s[0] for s in states])
        dq = np.array([s[1] for s in states])
        eff = np.array([s[3] for s in states])
        if group == "arm":
            q = np.concatenate([q[:6], [q[6] + q[7]]])
            dq = np.concatenate([dq[:6], [dq[6] + dq[7]]])
            eff = np.concatenate([eff[:6], [0.5 * (eff[6] + eff[7])]])
        return q, dq, eff

    def arm_plant(self) -> SimPlant:
        """The Piper: 7 DoF = joint1..joint6 (rad) + gripper stroke (m, 0..0.07, split on the fingers)."""
        arm = model_info(self.arm_model)
        lo = np.array([self._limits[j][0] for j in self._arm_joints] + [0.0])
        hi = np.array([self._limits[j][1] for j in self._arm_joints] + [arm.gripper_stroke_m])
        return SimPlant(self, "arm", self._arm_joints + ("gripper",), ("rad",) * 6 + ("m",), lo, hi)

    def hand_plant(self) -> SimPlant:
        """The hand's actuated joints in command order (rad); mimic joints follow in the physics."""
        if "hand" not in self._groups:
            raise TeledexError("sim world: no hand model loaded (hand_model=None)")
        names = self._groups["hand"]
        lo = np.array([self._limits[j][0] for j in names])
        hi = np.array([self._limits[j][1] for j in names])
        return SimPlant(self, "hand", names, ("rad",) * len(names), lo, hi)

    def joint_positions(self) -> dict[str, float]:
        """Every moving robot joint's measured position (rad | m), by name."""
        with self._lock:
            self._check_open()
            names = [n for n in self._joint_index if n in self._limits]
            states = self._p.getJointStates(self.robot_id, [self._joint_index[n] for n in names])
        return {n: float(s[0]) for n, s in zip(names, states, strict=True)}

    def reset_arm(self, q: np.ndarray) -> None:
        """Teleport the arm to ``q`` (7 values like the arm plant) and hold it there."""
        q = np.asarray(q, dtype=np.float64).reshape(7)
        with self._lock:
            self._check_open()
            vals = list(q[:6]) + [q[6] / 2.0, q[6] / 2.0]
            for n, v in zip(self._arm_joints + self._gripper_joints, vals, strict=True):
                self._p.resetJointState(self.robot_id, self._joint_index[n], float(v), 0.0)
        self.arm_plant().set_targets(q)

    # -- poses -----------------------------------------------------------------------------------
    def link_pose(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """World pose (position m, quaternion x,y,z,w) of a robot link frame, e.g. "tcp", "flange",
        "base" (the hand palm), "index_tip"."""
        with self._lock:
            self._check_open()
            if link not in self._link_index:
                raise TeledexError(f"sim world: robot {self.robot_model!r} has no link {link!r}")
            idx = self._link_index[link]
            if idx < 0:
                pos, quat = self._p.getBasePositionAndOrientation(self.robot_id)
            else:
                st = self._p.getLinkState(self.robot_id, idx, computeForwardKinematics=True)
                pos, quat = st[4], st[5]
        return np.array(pos), np.array(quat)

    def object_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Every task object's centre pose: name -> (position (3,) m, quaternion (x, y, z, w))."""
        with self._lock:
            self._check_open()
            out = {}
            for n, b in self.object_ids.items():
                pos, quat = self._p.getBasePositionAndOrientation(b)
                out[n] = (np.array(pos), np.array(quat))
        return out

    # -- cameras ---------------------------------------------------------------------------------
    def _camera(self, camera: str) -> CameraSpec:
        if camera not in CAMERAS:
            raise TeledexError(f"sim world: unknown camera {camera!r} (known: {', '.join(CAMERAS)})")
        return CAMERAS[camera]

    def _camera_world(self, camera: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cam = self._camera(camera)
        eye, target, up = (np.array(v, dtype=np.float64) for v in (cam.eye, cam.target, cam.up))
        if cam.link is not None:
            pos, quat = self.link_pose(cam.link)
            rot = np.array(self._p.getMatrixFromQuaternion(quat.tolist())).reshape(3, 3)
            eye, target, up = rot @ eye + pos, rot @ target + pos, rot @ up
        return eye, target, up

    def camera_pose(self, camera: str = "top") -> np.ndarray:
        """(4, 4) pose of the camera in the world, OpenCV axes (x right, y down, z forward), m."""
        with self._lock:
            eye, target, up = self._camera_world(camera)
        z = target - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, up)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        t = np.eye(4)
        t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, eye
        return t

    def _projection(self, width: int, height: int, camera: str) -> list[float]:
        cam = self._camera(camera)
        return list(self._pb.computeProjectionMatrixFOV(cam.fov_deg, width / height, cam.near_m, cam.far_m))

    def intrinsics(self, width: int = 320, height: int = 240, camera: str = "top") -> dict[str, float]:
        """Pinhole intrinsics (pixels) of ``camera`` at ``width`` x ``height``, derived from the
        OpenGL projection matrix (column-major): fx = P00 W/2, fy = P11 H/2, cx = W (1 - P20) / 2,
        cy = H (1 + P21) / 2 (P20 = P21 = 0 for our symmetric frusta). No distortion."""
        if width <= 0 or height <= 0:
            raise ValueError(f"sim camera {camera!r}: bad size {width}x{height}")
        pm = self._projection(width, height, camera)
        return {
            "fx": pm[0] * width / 2.0,
            "fy": pm[5] * height / 2.0,
            "cx": width * (1.0 - pm[8]) / 2.0,
            "cy": height * (1.0 + pm[9]) / 2.0,
        }

    def render(
        self, width: int = 320, height: int = 240, camera: str = "top"
    ) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 (H, W, 3), depth float32 (H, W) in m along the optical axis) from ``camera``
        with the CPU renderer (ER_TINY_RENDERER). Row 0 is the top of the image."""
        if width <= 0 or height <= 0:
            raise ValueError(f"sim camera {camera!r}: bad size {width}x{height}")
        cam = self._camera(camera)
        proj = self._projection(width, height, camera)
        with self._lock:
            self._check_open()
            eye, target, up = self._camera_world(camera)
            view = self._pb.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())
            _, _, rgba, zbuf, _ = self._p.getCameraImage(
                width,
                height,
                viewMatrix=view,
                projectionMatrix=proj,
                renderer=self._pb.ER_TINY_RENDERER,
                flags=self._pb.ER_NO_SEGMENTATION_MASK,
                lightDirection=[0.4, -0.3, 1.0],
                shadow=0,
            )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
        zb = np.asarray(zbuf, dtype=np.float64).reshape(height, width)
        n, f = cam.near_m, cam.far_m
        depth = (f * n / (f - (f - n) * zb)).astype(np.float32)
        return rgb, depth

    # -- stepping --------------------------------------------------------------------------------
    @property
    def steps(self) -> int:
        """Physics steps taken so far."""
        with self._lock:
            return self._steps

    @property
    def sim_time_s(self) -> float:
        """Simulated time since the world was built (s) = steps / physics_hz."""
        return self.steps * self.dt_s

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` fixed steps now (in the calling thread)."""
        with self._lock:
            self._check_open()
            for _ in range(int(n)):
                self._step_locked()

    def stats(self) -> dict[str, int]:
        with self._lock:
            return {"steps": self._steps, **self._counters}

    def _check_open(self) -> None:
        if self._closed:
            raise TeledexError("sim world: already closed")

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                if self._closed:
                    return
                self._step_locked()
            if self.realtime:
                next_t += self.dt_s
                delay = next_t - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
                elif delay < -_MAX_LAG_S:
                    with self._lock:
                        self._counters["lag_resets"] += 1
                    next_t = time.monotonic()
            else:
                time.sleep(0)  # let other threads take the lock

    def start(self) -> None:
        """Start the physics thread (idempotent)."""
        self._check_open()
        if self.running:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="teledex-sim-world", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the physics thread; the world stays inspectable (render, state) until ``close()``."""
        self._stop.set()
        t = self._thread
        if t is not None:
            t.join(timeout=timeout_s)
        self._thread = None

    def close(self) -> None:
        """Stop and release the PyBullet client (idempotent)."""
        self.stop()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._p.disconnect()
            except self._pb.error:
                pass

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            if not getattr(self, "_closed", True):
                self.close()
        except Exception:
            pass
