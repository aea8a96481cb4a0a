"""Hardware roles: the data types and Protocols every adapter meets.

Units: joint positions in rad for revolute joints and m for prismatic ones (the Piper gripper
stroke), velocities in rad/s or m/s, efforts in N*m or N. Every sample carries
``t_capture_ns``: ``time.monotonic_ns()`` of this process at the moment the sample was taken
from the transport (or the device stamp mapped onto that clock).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class JointFeatures:
    """What a joint group is, known without connecting.

    ``names`` in command order, ``units`` per joint ("rad" or "m"), ``lower``/``upper`` limits
    in those units, ``max_step`` the largest change per control tick the driver lets through.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    max_step: np.ndarray

    @property
    def dof(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class JointState:
    """Measured joint state. ``q`` (rad | m), ``dq`` (rad/s | m/s), ``effort`` (N*m | N) or None."""

    q: np.ndarray
    dq: np.ndarray
    t_capture_ns: int
    effort: np.ndarray | None = None


@dataclass(frozen=True)
class Applied:
    """The command actually sent after clamping: this is what gets recorded as the action.

    ``q`` the sent targets; ``requested`` what the caller asked for; ``clamped_limit`` /
    ``clamped_step`` per-joint masks of which limit changed the value.
    """

    q: np.ndarray
    requested: np.ndarray
    clamped_limit: np.ndarray
    clamped_step: np.ndarray
    t_sent_ns: int

    @property
    def any_clamped(self) -> bool:
        return bool(self.clamped_limit.any() or self.clamped_step.any())


@dataclass(frozen=True)
class Intent:
    """What the operator wants, normalised from any operator device.

    Either ``joint_targets`` (gloves, leader arms: a dict from robot joint group -> array in
    that group's joint order and units) or ``keypoints`` ((21, 3) m, MediaPipe order, canonical
    wrist frame) with ``wrist_pose`` ((4, 4) homogeneous, m, operator world frame).
    ``raw`` holds the device's own channels (e.g. 24 glove angles in deg) for recording and
    calibration; ``buttons`` e.g. {"clutch": True}. ``confidence`` (21,) in [0, 1] per keypoint
    (None: all trusted); untrustworthy keypoints are also NaN in ``keypoints``.
    """

    t_capture_ns: int
    source: str
    joint_targets: dict[str, np.ndarray] = field(default_factory=dict)
    keypoints: np.ndarray | None = None
    wrist_pose: np.ndarray | None = None
    raw: np.ndarray | None = None
    buttons: dict[str, bool] = field(default_factory=dict)
    seq: int = 0
    confidence: np.ndarray | None = None


@dataclass(frozen=True)
class Frame:
    """One camera image. ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 m or None."""

    rgb: np.ndarray
    t_capture_ns: int
    seq: int
    depth: np.ndarray | None = None


@runtime_checkable
class Device(Protocol):
    name: str

    def connect(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class JointDevice(Device, Protocol):
    """An Arm or a Hand: a position-controlled joint group."""

    features: JointFeatures

    def read(self) -> JointState: ...

    def send(self, target: np.ndarray) -> Applied: ...

    def hold(self) -> Applied: ...


class Arm(JointDevice, Protocol):
    """A robot arm (joints, plus its gripper if it has one)."""


class Hand(JointDevice, Protocol):
    """A dexterous hand (actuated joints only; mimic joints are the model's business)."""


@runtime_checkable
class OperatorDevice(Device, Protocol):
    """A glove, leader arm, VR hand or camera hand. ``read`` returns the newest Intent or None."""

    def read(self) -> Intent | None: ...


@runtime_checkable
class Camera(Device, Protocol):
    width: int
    height: int
    fps: float

    def read_latest(self) -> Frame | None: ...
