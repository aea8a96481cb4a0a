"""Generate the shipped motion clips (our own, deterministic) into ``hardware/sim/clips/``.

    python -m teledex.hardware.sim.clips_gen            # rewrite the .npz files
    python -m teledex.hardware.sim.clips_gen --out DIR  # write elsewhere

Clips (keys ``t_s``, ``values``, ``names``, ``unit``; see :mod:`teledex.hardware.sim.clips`):

``piper_reach_grasp`` - 24 s at 200 Hz, channels joint1..joint6 (rad) and ``gripper`` (stroke in
**m**, 0 = closed, 0.07 = open; the clip's single ``unit`` is "rad"). Minimum-jerk segments in
joint space between waypoints solved by inverse kinematics on our Piper model for the
``bottle_peg_in_hole`` scene (tool pointing down, tilted 20 deg away from the base):

    0-1 s home | 1-4 over the bottle, gripper opens | 4-6 descend | 6-7 close | 7-9 lift |
    9-12 over the base | 12-14 place | 14-15 open | 15-17 retreat up | 17-20 home | 20-24 hold

``piper_reach_grasp_hand`` - the same task, channels, rate and length for the Piper with the
LinkerHand O6 mounted on the flange (``piper_linkerhand_o6_right``; fingers along the flange z,
palm facing flange +x). A top grasp: the open palm comes down over the bottle, facing down and
back, the fingers pointing forward and ``HAND_PITCH_RAD`` below the horizontal (the Piper cannot
hold its flange level this close to its base and this low), the thumb on the left. Key poses are
solved by IK of the hand ``base`` (palm) frame on the combined model so that the bottle's top
centre sits at ``HAND_BOTTLE_TOP_IN_PALM_M`` in the palm frame - under the finger roots, between
the middle finger and the closing thumb, clear of the palm - which keeps every fingertip of the
open hand above the table. The ``gripper`` channel holds ``GRIPPER_CLOSED_M`` (no gripper is
mounted; same value as the gripper clip's home, so switching clips makes no jump):

    0-1 s home | 1-4 palm 8 cm over the bottle | 4-6 descend | 6-7 hold (the glove closes the
    hand) | 7-9 lift | 9-12 over the base | 12-14 lower the bottle into the hole | 14-15 hold
    (the glove opens the hand) | 15-17 up | 17-20 home | 20-24 hold

``glove_open_close_right`` / ``glove_open_close_left`` - 24 s at 120 Hz, 24 channels
``r0``..``r23`` / ``l0``..``l23`` in deg, timed to the arm clip: relaxed, opens during the reach
(1-4 s), closes around the bottle (6-7 s), holds, opens at the release (14-15 s), relaxes, a
thumb-index pinch (16.5-19 s), then index, middle, ring and pinky flex one by one (19-23.4 s).
Channel semantics (our convention, flexion NEGATIVE): c0 thumb IP, c1 thumb MP, c2 thumb CM
pitch, c20 thumb CM yaw (negative = opposition, toward the palm); index c4 DIP, c5 PIP, c6 MP
pitch, c7 MP yaw (spread, negative = away from the middle finger); middle c8..c11, ring c12..c15,
pinky c16..c19 in the same order; c3, c21, c22, c23 = 0 (unused). PIP and DIP are coupled to
MP flexion (PIP = 1.2 MP, DIP = 0.65 PIP) as in a real hand. Left and right carry the same
anatomical angles.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from teledex.hardware.sim.world import OBJECT_HEIGHT_M, TABLE_TOP_Z_M, scene_objects

CLIPS_DIR = Path(__file__).resolve().parent / "clips"
CLIP_NAMES: tuple[str, ...] = (
    "piper_reach_grasp",
    "piper_reach_grasp_hand",
    "glove_open_close_right",
    "glove_open_close_left",
)

DURATION_S = 24.0
ARM_RATE_HZ = 200.0
GLOVE_RATE_HZ = 120.0
ARM_CHANNELS: tuple[str, ...] = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "gripper")

#: Arm home (rad): near the folded rest pose but clear of the J2/J3 limits.
ARM_HOME_RAD = np.array([0.0, 0.2, -0.25, 0.0, 0.3, 0.0])
GRIPPER_CLOSED_M = 0.01  # home
GRIPPER_OPEN_M = 0.065
GRIPPER_GRASP_M = 0.02  # commanded; the 30 mm bottle stops the fingers first
TOOL_TILT_RAD = 0.35
APPROACH_Z_M = 0.12  # tcp height over the objects
GRASP_Z_M = 0.03  # tcp height at the grasp (bottle centre)
PLACE_Z_M = 0.035

#: The hand clip: model, IK frame (the O6 palm frame: origin at the wrist on the flange, fingers
#: +z, palm normal +x, thumb +y for the right hand).
HAND_ROBOT_MODEL = "piper_linkerhand_o6_right"
HAND_IK_FRAME = "base"
HAND_PITCH_RAD = 0.45  # fingers below the horizontal (about 26 deg)
#: Bottle top centre in the palm frame at the grasp and the place (m): 12 mm off the palm face
#: (x = 0.014) along its normal, under the middle finger (y), just short of the finger roots
#: (MCP joints at z = 0.093..0.103) so the fingers close around the far side of the bottle and
#: the thumb (root at z = 0.033) on the near side.
HAND_BOTTLE_TOP_IN_PALM_M = np.array([0.026, 0.005, 0.105])
HAND_APPROACH_DZ_M = 0.08  # palm raised over the grasp / place pose before and after
HAND_PLACE_CLEARANCE_M = 0.005  # bottle bottom over the table when the hand opens (in the hole)
#: IK seed for the hand poses (rad): elbow up, wrist rolled so that the palm faces down.
HAND_IK_SEED_RAD = np.array([0.0, 1.2, -1.0, 0.0, 0.5, -1.5])
#: Joint-limit margin every key pose of the hand clip keeps (rad).
HAND_LIMIT_MARGIN_RAD = float(np.deg2rad(8.0))


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 0 -> 1 for tau in [0, 1] (zero velocity and acceleration at both ends)."""
    t = np.clip(tau, 0.0, 1.0)
    return t**3 * (10.0 - 15.0 * t + 6.0 * t * t)


def keyframe_track(t_s: np.ndarray, keys: list[tuple[float, np.ndarray]]) -> np.ndarray:
    """Piecewise minimum-jerk interpolation through ``keys`` [(time s, values (C,))], holding the
    first/last values outside; consecutive keys with the same values give a hold."""
    times = np.array([k[0] for k in keys])
    if np.any(np.diff(times) <= 0):
        raise ValueError("keyframe times must increase")
    vals = np.array([k[1] for k in keys], dtype=np.float64)
    out = np.empty((t_s.shape[0], vals.shape[1]))
    out[:] = vals[0]
    for i in range(len(keys) - 1):
        t0, t1 = times[i], times[i + 1]
        m = (t_s >= t0) & (t_s <= t1)
        s = min_jerk((t_s[m] - t0) / (t1 - t0))[:, None]
        out[m] = vals[i] + s * (vals[i + 1] - vals[i])
    out[t_s > times[-1]] = vals[-1]
    return out


# -- arm -----------------------------------------------------------------------------------------
def _tool_rotation(p_xy: np.ndarray, tilt_rad: float) -> np.ndarray:
    """Tool (tcp) rotation: z down, leaning ``tilt_rad`` away from the base about the tcp y axis,
    which stays horizontal and tangential so the fingers close horizontally."""
    yaw = float(np.arctan2(p_xy[1], p_xy[0]))
    radial = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0]) * np.cos(tilt_rad) + radial * np.sin(tilt_rad)
    x = radial - z * float(radial @ z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


class _FrameIK:
    """Damped least-squares IK of one frame of a Piper model (the 6 arm joints; any other joint,
    e.g. the hand's, held at 0)."""

    def __init__(self, model_name: str = "piper", frame: str = "tcp") -> None:
        import pinocchio as pin

        from teledex.hardware.models.loader import load_pinocchio

        self.pin = pin
        self.model, self.data = load_pinocchio(model_name)
        self.fid = self.model.getFrameId(frame)
        self.idx = [self.model.joints[self.model.getJointId(f"joint{i}")].idx_q for i in range(1, 7)]
        self.lo = self.model.lowerPositionLimit[self.idx]
        self.hi = self.model.upperPositionLimit[self.idx]
        self.label = f"{model_name} {frame}"

    def fk(self, q6: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,) m, rotation (3, 3)) of the frame in the world at arm joints ``q6`` (rad)."""
        q = np.zeros(self.model.nq)
        q[self.idx] = q6
        self.pin.framesForwardKinematics(self.model, self.data, q)
        m = self.data.oMf[self.fid]
        return m.translation.copy(), m.rotation.copy()

    def solve(self, pos: np.ndarray, rot: np.ndarray, seed: np.ndarray) -> np.ndarray:
        pin = self.pin
        target = pin.SE3(rot, np.asarray(pos, dtype=np.float64))
        q6 = np.asarray(seed, dtype=np.float64).copy()
        q = np.zeros(self.model.nq)
        err = np.full(6, np.inf)
        for _ in range(200):
            q[self.idx] = q6
            pin.framesForwardKinematics(self.model, self.data, q)
            err = pin.log6(self.data.oMf[self.fid].actInv(target)).vector
            if np.linalg.norm(err) < 1e-10:
                break
            jac = pin.computeFrameJacobian(self.model, self.data, q, self.fid, pin.LOCAL)[:, self.idx]
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), err)
            q6 = np.clip(q6 + dq, self.lo, self.hi)
        if np.linalg.norm(err) > 1e-6:
            raise RuntimeError(
                f"clips_gen: IK of {self.label} did not converge for {np.round(pos, 3).tolist()}"
            )
        return q6


def arm_waypoints() -> dict[str, np.ndarray]:
    """Named arm joint waypoints (rad) for the bottle_peg_in_hole scene."""
    objs = scene_objects("bottle_peg_in_hole")
    bottle, base = objs["bottle"][:2], objs["hole_base"][:2]
    ik = _FrameIK("piper", "tcp")
    seed = np.array([0.0, 1.4, -1.0, 0.0, 0.8, 0.0])
    out = {"home": ARM_HOME_RAD.copy()}
    for name, xy, z in (
        ("over_bottle", bottle, APPROACH_Z_M),
        ("grasp", bottle, GRASP_Z_M),
        ("over_base", base, APPROACH_Z_M),
        ("place", base, PLACE_Z_M),
    ):
        out[name] = ik.solve(np.array([xy[0], xy[1], z]), _tool_rotation(xy, TOOL_TILT_RAD), seed)
    return out


def arm_clip() -> dict[str, np.ndarray]:
    t = np.round(np.arange(int(round(DURATION_S * ARM_RATE_HZ)) + 1) / ARM_RATE_HZ, 9)
    w = arm_waypoints()

    def k(t_s: float, pose: str, grip: float) -> tuple[float, np.ndarray]:
        return (t_s, np.concatenate([w[pose], [grip]]))

    keys = [
        k(0.0, "home", GRIPPER_CLOSED_M),
        k(1.0, "home", GRIPPER_CLOSED_M),
        k(4.0, "over_bottle", GRIPPER_OPEN_M),
        k(6.0, "grasp", GRIPPER_OPEN_M),
        k(7.0, "grasp", GRIPPER_GRASP_M),
        k(9.0, "over_bottle", GRIPPER_GRASP_M),
        k(12.0, "over_base", GRIPPER_GRASP_M),
        k(14.0, "place", GRIPPER_GRASP_M),
        k(15.0, "place", GRIPPER_OPEN_M),
        k(17.0, "over_base", GRIPPER_OPEN_M),
        k(20.0, "home", GRIPPER_CLOSED_M),
        k(DURATION_S, "home", GRIPPER_CLOSED_M),
    ]
    return {
        "t_s": t,
        "values": keyframe_track(t, keys),
        "names": np.array(ARM_CHANNELS),
        "unit": np.array("rad"),
    }


def hand_rotation(p_xy: np.ndarray, pitch_rad: float = HAND_PITCH_RAD) -> np.ndarray:
    """World rotation of the O6 palm frame for the top grasp at ``p_xy`` (m): fingers (z) along
    the radial direction from the Piper base, pitched ``pitch_rad`` down; palm normal (x) down
    and back; thumb (y) horizontal, to the left of the radial direction."""
    yaw = float(np.arctan2(p_xy[1], p_xy[0]))
    radial = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    z = radial * np.cos(pitch_rad) - up * np.sin(pitch_rad)
    x = -up * np.cos(pitch_rad) - radial * np.sin(pitch_rad)
    return np.column_stack([x, np.cross(z, x), z])


def hand_key_targets() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Cartesian key poses of the O6 palm frame (position m, rotation) in the world for the
    ``bottle_peg_in_hole`` scene, from the objects' initial positions."""
    objs = scene_objects("bottle_peg_in_hole")
    bottle, base = objs["bottle"], objs["hole_base"]
    top_z = TABLE_TOP_Z_M + OBJECT_HEIGHT_M["bottle"]  # bottle standing on the table
    up = np.array([0.0, 0.0, HAND_APPROACH_DZ_M])

    def palm(top_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rot = hand_rotation(top_w[:2])
        return top_w - rot @ HAND_BOTTLE_TOP_IN_PALM_M, rot

    grasp_top = np.array([bottle[0], bottle[1], top_z])
    place_top = np.array([base[0], base[1], top_z + HAND_PLACE_CLEARANCE_M])
    return {
        "over_bottle": palm(grasp_top + up),
        "grasp": palm(grasp_top),
        "over_base": palm(place_top + up),
        "place": palm(place_top),
    }


def hand_arm_waypoints() -> dict[str, np.ndarray]:
    """Named arm joint waypoints (rad) of ``piper_reach_grasp_hand``, by IK of the O6 palm frame
    on the combined Piper + O6 model; every pose keeps ``HAND_LIMIT_MARGIN_RAD`` to the limits."""
    ik = _FrameIK(HAND_ROBOT_MODEL, HAND_IK_FRAME)
    out = {"home": ARM_HOME_RAD.copy()}
    for name, (pos, rot) in hand_key_targets().items():
        q6 = ik.solve(pos, rot, HAND_IK_SEED_RAD)
        if np.any(q6 < ik.lo + HAND_LIMIT_MARGIN_RAD) or np.any(q6 > ik.hi - HAND_LIMIT_MARGIN_RAD):
            raise RuntimeError(
                f"clips_gen: hand pose {name!r} needs arm joints {np.round(q6, 3).tolist()} rad, "
                f"within {HAND_LIMIT_MARGIN_RAD:.3f} rad of the Piper limits"
            )
        out[name] = q6
    return out


def hand_arm_clip() -> dict[str, np.ndarray]:
    """``piper_reach_grasp_hand``: joint1..6 (rad) + a constant gripper stroke (m) at 200 Hz,
    timed to the glove clips (hand open 4-6 s, closed 7-14 s, open again by 15 s)."""
    t = np.round(np.arange(int(round(DURATION_S * ARM_RATE_HZ)) + 1) / ARM_RATE_HZ, 9)
    w = hand_arm_waypoints()

    def k(t_s: float, pose: str) -> tuple[float, np.ndarray]:
        return (t_s, np.concatenate([w[pose], [GRIPPER_CLOSED_M]]))

    keys = [
        k(0.0, "home"),
        k(1.0, "home"),
        k(4.0, "over_bottle"),
        k(6.0, "grasp"),
        k(7.0, "grasp"),
        k(9.0, "over_bottle"),
        k(12.0, "over_base"),
        k(14.0, "place"),
        k(15.0, "place"),
        k(17.0, "over_base"),
        k(20.0, "home"),
        k(DURATION_S, "home"),
    ]
    return {
        "t_s": t,
        "values": keyframe_track(t, keys),
        "names": np.array(ARM_CHANNELS),
        "unit": np.array("rad"),
    }


# -- glove ---------------------------------------------------------------------------------------
FINGER_BASE = {"index": 4, "middle": 8, "ring": 12, "pinky": 16}  # DIP, PIP, MP pitch, MP yaw
SPREAD_DEG = {"index": -12.0, "middle": -3.0, "ring": -8.0, "pinky": -16.0}
MP_FULL_DEG = -70.0
PIP_PER_MP = 1.2
DIP_PER_PIP = 0.65


def glove_pose(flex: dict[str, float], thumb_flex: float, thumb_opp: float, spread: float) -> np.ndarray:
    """24 glove channels (deg) from synergies in [0, 1]: per-finger ``flex``, thumb flexion,
    thumb opposition, finger spread."""
    c = np.zeros(24)
    for f, b in FINGER_BASE.items():
        mp = MP_FULL_DEG * flex[f]
        pip = PIP_PER_MP * mp
        c[b] = DIP_PER_PIP * pip
        c[b + 1] = pip
        c[b + 2] = mp
        c[b + 3] = SPREAD_DEG[f] * spread * (1.0 - flex[f])
    c[0] = -45.0 * thumb_flex  # IP
    c[1] = -50.0 * thumb_flex  # MP
    c[2] = 5.0 - 60.0 * thumb_flex  # CM pitch
    c[20] = 15.0 - 45.0 * thumb_opp  # CM yaw
    return c


def _fingers(v: float, **over: float) -> dict[str, float]:
    d = {f: v for f in FINGER_BASE}
    d.update(over)
    return d


def glove_keys() -> list[tuple[float, np.ndarray]]:
    relaxed = glove_pose(_fingers(0.2), 0.2, 0.25, 0.3)
    open_ = glove_pose(_fingers(0.0), 0.0, 0.0, 1.0)
    grasp = glove_pose(_fingers(0.75), 0.6, 0.9, 0.2)
    pinch = glove_pose(_fingers(0.2, index=0.55, middle=0.3), 0.55, 1.0, 0.2)
    keys = [
        (0.0, relaxed),
        (1.0, relaxed),
        (4.0, open_),
        (6.0, open_),
        (7.0, grasp),
        (14.0, grasp),
        (15.0, open_),
        (16.5, relaxed),
        (17.5, pinch),
        (18.0, pinch),
        (19.0, relaxed),
    ]
    t = 19.0
    order = list(FINGER_BASE)
    for i, f in enumerate(order):
        flexed = _fingers(0.2)
        flexed[f] = 1.0
        for nb in (order[i - 1] if i > 0 else None, order[i + 1] if i + 1 < len(order) else None):
            if nb is not None:
                flexed[nb] = 0.35  # neighbouring fingers come along a little
        keys.append((t + 0.55, glove_pose(flexed, 0.2, 0.25, 0.3)))
        keys.append((t + 1.1, relaxed))
        t += 1.1
    keys.append((DURATION_S, relaxed))
    return keys


def glove_clip(side: str) -> dict[str, np.ndarray]:
    if side not in ("right", "left"):
        raise ValueError(f"glove side must be 'right' or 'left', got {side!r}")
    t = np.round(np.arange(int(round(DURATION_S * GLOVE_RATE_HZ)) + 1) / GLOVE_RATE_HZ, 9)
    prefix = side[0]
    names = np.array([f"{prefix}{i}" for i in range(24)])
    return {"t_s": t, "values": keyframe_track(t, glove_keys()), "names": names, "unit": np.array("deg")}


def build(name: str) -> dict[str, np.ndarray]:
    """Arrays of clip ``name`` (keys t_s, values, names, unit)."""
    if name == "piper_reach_grasp":
        return arm_clip()
    if name == "piper_reach_grasp_hand":
        return hand_arm_clip()
    if name.startswith("glove_open_close_"):
        return glove_clip(name.rsplit("_", 1)[1])
    raise KeyError(f"unknown clip {name!r} (known: {', '.join(CLIP_NAMES)})")


def write_all(out_dir: Path | None = None) -> list[Path]:
    d = Path(out_dir) if out_dir is not None else CLIPS_DIR
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in CLIP_NAMES:
        p = d / f"{name}.npz"
        arrays: dict[str, Any] = build(name)
        np.savez_compressed(p, **arrays)
        paths.append(p)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="generate the shipped teledex motion clips")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: the package clips/)")
    args = ap.parse_args(argv)
    write_all(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
