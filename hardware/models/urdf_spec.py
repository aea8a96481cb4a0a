"""Small data model for the robot descriptions we write ourselves, and its URDF writer.

Frames follow URDF: a joint's ``xyz`` (m) / ``rpy`` (rad, R = Rz(yaw) Ry(pitch) Rx(roll)) place
the child link frame in the parent link frame at joint position 0. Geometry is made of boxes and
cylinders (URDF cylinders lie along their local z); the inertial block of each link is computed
from those primitives with the link's mass spread by volume (uniform density).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Vec3 = tuple[float, float, float]


# -- rotations ---------------------------------------------------------------------------------
def rpy_to_matrix(rpy: Vec3) -> np.ndarray:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (URDF convention), rpy in rad."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    return rz @ ry @ rx


def matrix_to_rpy(rot: np.ndarray) -> Vec3:
    """Inverse of :func:`rpy_to_matrix` (pitch in [-pi/2, pi/2])."""
    r = np.asarray(rot, dtype=np.float64)
    pitch = float(np.arctan2(-r[2, 0], np.hypot(r[0, 0], r[1, 0])))
    if abs(np.cos(pitch)) < 1e-9:
        roll = 0.0
        yaw = float(np.arctan2(-r[0, 1], r[1, 1]))
    else:
        roll = float(np.arctan2(r[2, 1], r[2, 2]))
        yaw = float(np.arctan2(r[1, 0], r[0, 0]))
    return (roll, pitch, yaw)


# -- geometry ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Box:
    """Box with edge lengths ``size_m`` (x, y, z) centred at ``xyz`` (m), rotated by ``rpy``."""

    size_m: Vec3
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)

    @property
    def volume_m3(self) -> float:
        return float(np.prod(self.size_m))

    def inertia_local(self, mass_kg: float) -> np.ndarray:
        a, b, c = self.size_m
        return (mass_kg / 12.0) * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])


@dataclass(frozen=True)
class Cylinder:
    """Cylinder of ``radius_m`` and ``length_m`` along its local z, centred at ``xyz`` (m)."""

    radius_m: float
    length_m: float
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)

    @property
    def volume_m3(self) -> float:
        return float(np.pi * self.radius_m**2 * self.length_m)

    def inertia_local(self, mass_kg: float) -> np.ndarray:
        r, h = self.radius_m, self.length_m
        ixx = mass_kg * (3.0 * r * r + h * h) / 12.0
        return np.diag([ixx, ixx, 0.5 * mass_kg * r * r])


Shape = Box | Cylinder


def cylinder_between(p0: Vec3, p1: Vec3, radius_m: float) -> Cylinder:
    """A cylinder whose axis runs from point ``p0`` to ``p1`` (m, link frame)."""
    a = np.asarray(p0, dtype=np.float64)
    b = np.asarray(p1, dtype=np.float64)
    d = b - a
    length = float(np.linalg.norm(d))
    if length < 1e-9:
        raise ValueError("cylinder_between: the two points coincide")
    z = d / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rpy = matrix_to_rpy(np.column_stack([x, y, z]))
    mid = 0.5 * (a + b)
    return Cylinder(radius_m, length, (float(mid[0]), float(mid[1]), float(mid[2])), rpy)


# -- links and joints --------------------------------------------------------------------------
@dataclass(frozen=True)
class LinkSpec:
    """A rigid body: ``mass_kg``, primitive ``shapes`` (used for visual and collision).

    ``collide=False`` writes visual-only geometry; a link without shapes is a pure frame
    (it gets a tiny inertial so simulators do not invent a default 1 kg).
    """

    name: str
    mass_kg: float = 0.0
    shapes: tuple[Shape, ...] = ()
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)
    collide: bool = True
    visible: bool = True


@dataclass(frozen=True)
class Mimic:
    """``q_joint = multiplier * q_parent + offset`` (rad or m)."""

    joint: str
    multiplier: float
    offset: float = 0.0


@dataclass(frozen=True)
class JointSpec:
    """A joint; ``lower``/``upper`` in rad (revolute) or m (prismatic), ``effort`` N*m or N,
    ``velocity`` rad/s or m/s."""

    name: str
    type: str  # "revolute" | "prismatic" | "fixed"
    parent: str
    child: str
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)
    axis: Vec3 = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0
    velocity: float = 0.0
    mimic: Mimic | None = None


@dataclass(frozen=True)
class RobotSpec:
    name: str
    links: tuple[LinkSpec, ...]
    joints: tuple[JointSpec, ...]
    comment: str = ""

    def joint(self, name: str) -> JointSpec:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(f"robot {self.name!r} has no joint {name!r}")

    def link(self, name: str) -> LinkSpec:
        for lk in self.links:
            if lk.name == name:
                return lk
        raise KeyError(f"robot {self.name!r} has no link {name!r}")


# -- inertia -----------------------------------------------------------------------------------
FRAME_MASS_KG = 1e-4
FRAME_INERTIA = 1e-9


def link_inertial(link: LinkSpec) -> tuple[np.ndarray, np.ndarray]:
    """(centre of mass (3,) m, inertia about the COM (3, 3) kg*m^2) in the link frame."""
    if not link.shapes or link.mass_kg <= 0.0:
        return np.zeros(3), np.eye(3) * FRAME_INERTIA
    vols = np.array([s.volume_m3 for s in link.shapes])
    masses = link.mass_kg * vols / vols.sum()
    centres = np.array([s.xyz for s in link.shapes], dtype=np.float64)
    com = (masses[:, None] * centres).sum(axis=0) / link.mass_kg
    inertia = np.zeros((3, 3))
    for s, m, c in zip(link.shapes, masses, centres, strict=True):
        rot = rpy_to_matrix(s.rpy)
        i_c = rot @ s.inertia_local(float(m)) @ rot.T
        d = c - com
        inertia += i_c + float(m) * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return com, inertia


# -- URDF text ---------------------------------------------------------------------------------
def _f(v: float) -> str:
    v = float(v)
    if abs(v) < 1e-12:
        return "0"
    return format(v, ".9g")


def _v(vs: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(_f(x) for x in vs)


def _geometry(s: Shape) -> str:
    if isinstance(s, Box):
        return f'<box size="{_v(s.size_m)}"/>'
    return f'<cylinder radius="{_f(s.radius_m)}" length="{_f(s.length_m)}"/>'


def to_urdf(spec: RobotSpec) -> str:
    """The URDF text of ``spec`` (deterministic: the same spec gives the same bytes)."""
    out: list[str] = ['<?xml version="1.0"?>']
    out.append("<!-- Generated by teledex.hardware.models.gen - do not edit by hand. -->")
    for line in spec.comment.strip().splitlines():
        out.append(f"<!-- {line.strip().replace('--', '-')} -->" if line.strip() else "<!-- -->")
    out.append(f'<robot name="{spec.name}">')
    materials: dict[tuple[float, ...], str] = {}
    for link in spec.links:
        if link.shapes and link.visible and link.rgba not in materials:
            materials[link.rgba] = f"mat{len(materials)}"
    for rgba, mname in materials.items():
        out.append(f'  <material name="{mname}"><color rgba="{_v(rgba)}"/></material>')
    for link in spec.links:
        out.append(f'  <link name="{link.name}">')
        com, inertia = link_inertial(link)
        mass = link.mass_kg if (link.shapes and link.mass_kg > 0.0) else FRAME_MASS_KG
        out.append("    <inertial>")
        out.append(f'      <origin xyz="{_v(com)}" rpy="0 0 0"/>')
        out.append(f'      <mass value="{_f(mass)}"/>')
        out.append(
            f'      <inertia ixx="{_f(inertia[0, 0])}" ixy="{_f(inertia[0, 1])}" ixz="{_f(inertia[0, 2])}"'
            f' iyy="{_f(inertia[1, 1])}" iyz="{_f(inertia[1, 2])}" izz="{_f(inertia[2, 2])}"/>'
        )
        out.append("    </inertial>")
        for s in link.shapes:
            origin = f'<origin xyz="{_v(s.xyz)}" rpy="{_v(s.rpy)}"/>'
            if link.visible:
                out.append("    <visual>")
                out.append(f"      {origin}")
                out.append(f"      <geometry>{_geometry(s)}</geometry>")
                out.append(f'      <material name="{materials[link.rgba]}"/>')
                out.append("    </visual>")
            if link.collide:
                out.append("    <collision>")
                out.append(f"      {origin}")
                out.append(f"      <geometry>{_geometry(s)}</geometry>")
                out.append("    </collision>")
        out.append("  </link>")
    for j in spec.joints:
        out.append(f'  <joint name="{j.name}" type="{j.type}">')
        out.append(f'    <parent link="{j.parent}"/>')
        out.append(f'    <child link="{j.child}"/>')
        out.append(f'    <origin xyz="{_v(j.xyz)}" rpy="{_v(j.rpy)}"/>')
        if j.type != "fixed":
            out.append(f'    <axis xyz="{_v(j.axis)}"/>')
            out.append(
                f'    <limit lower="{_f(j.lower)}" upper="{_f(j.upper)}"'
                f' effort="{_f(j.effort)}" velocity="{_f(j.velocity)}"/>'
            )
            if j.mimic is not None:
                out.append(
                    f'    <mimic joint="{j.mimic.joint}" multiplier="{_f(j.mimic.multiplier)}"'
                    f' offset="{_f(j.mimic.offset)}"/>'
                )
        out.append("  </joint>")
    out.append("</robot>")
    return "\n".join(out) + "\n"
