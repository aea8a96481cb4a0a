"""The shipped motion clips: reproducible, within limits, smooth, timed together, loadable."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
import pytest

from teledex.hardware.models.loader import load_pinocchio
from teledex.hardware.sim.clips import available_clips, clip_path, load_clip
from teledex.hardware.sim.clips_gen import (
    CLIP_NAMES,
    GRIPPER_CLOSED_M,
    HAND_BOTTLE_TOP_IN_PALM_M,
    HAND_PLACE_CLEARANCE_M,
    build,
    min_jerk,
)

DEG = math.pi / 180.0
PIPER_LIMITS_RAD = np.array([(-150, 150), (0, 180), (-170, 0), (-100, 100), (-70, 70), (-120, 120)]) * DEG
GLOVE_RANGES_DEG = {0: (-60, 0), 1: (-60, 0), 2: (-70, 10), 20: (-35, 20)}
for _b in (4, 8, 12, 16):
    GLOVE_RANGES_DEG.update({_b: (-80, 0), _b + 1: (-100, 0), _b + 2: (-80, 0), _b + 3: (-25, 0)})
UNUSED = (3, 21, 22, 23)


def _at(clip_t: np.ndarray, t_s: float) -> int:
    return int(np.argmin(np.abs(clip_t - t_s)))


@pytest.mark.parametrize("name", CLIP_NAMES)
def test_shipped_clip_equals_regeneration(name: str) -> None:
    fresh = build(name)
    with np.load(clip_path(name), allow_pickle=False) as z:
        assert set(z.files) == {"t_s", "values", "names", "unit"}
        np.testing.assert_allclose(z["t_s"], fresh["t_s"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(z["values"], fresh["values"], rtol=0, atol=1e-9)
        assert z["names"].tolist() == fresh["names"].tolist()
        assert str(z["unit"]) == str(fresh["unit"])


@pytest.mark.parametrize("name", CLIP_NAMES)
def test_loadable_and_looping(name: str) -> None:
    assert name in available_clips()
    clip = load_clip(name)
    assert clip.name == name
    assert clip.values.shape == (clip.t_s.shape[0], len(clip.names))
    assert clip.duration_s == pytest.approx(24.0)
    assert np.all(np.diff(clip.t_s) > 0)
    np.testing.assert_allclose(clip.values[0], clip.values[-1], atol=1e-12)  # loops without a jump
    np.testing.assert_allclose(clip.sample(24.0 + 3.0), clip.sample(3.0), atol=1e-9)
    assert load_clip(str(clip_path(name))).names == clip.names


def _check_arm_limits_and_smoothness(name: str) -> np.ndarray:
    clip = load_clip(name)
    assert clip.names == ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "gripper")
    assert clip.unit == "rad"
    dt = np.diff(clip.t_s)
    assert dt == pytest.approx(np.full_like(dt, 1 / 200.0))
    q = clip.values
    margin = 5 * DEG
    assert np.all(q[:, :6] >= PIPER_LIMITS_RAD[:, 0] + margin)
    assert np.all(q[:, :6] <= PIPER_LIMITS_RAD[:, 1] - margin)
    assert np.all(q[:, 6] >= 0.005) and np.all(q[:, 6] <= 0.065 + 1e-12)  # gripper stroke, m
    vel = np.diff(q, axis=0) / dt[:, None]
    acc = np.diff(vel, axis=0) / dt[1:, None]
    assert np.abs(vel[:, :6]).max() < 1.5  # rad/s
    assert np.abs(acc[:, :6]).max() < 5.0  # rad/s^2
    assert np.abs(vel[:, 6]).max() < 0.1  # m/s
    assert np.abs(acc[:, 6]).max() < 1.0  # m/s^2
    return q


def test_arm_clip_channels_limits_and_smoothness() -> None:
    _check_arm_limits_and_smoothness("piper_reach_grasp")


def test_hand_arm_clip_channels_limits_and_smoothness() -> None:
    q = _check_arm_limits_and_smoothness("piper_reach_grasp_hand")
    assert np.all(q[:, 6] == GRIPPER_CLOSED_M)  # no gripper mounted: held


def test_arm_clip_reaches_the_scene_objects() -> None:
    """The tcp (our Piper model) is at the bottle at the grasp and over the base at the release."""
    clip = load_clip("piper_reach_grasp")
    model, data = load_pinocchio("piper")
    fid = model.getFrameId("tcp")
    idx = [model.joints[model.getJointId(f"joint{i}")].idx_q for i in range(1, 7)]

    def tcp(t_s: float) -> np.ndarray:
        qf = np.zeros(model.nq)
        qf[idx] = clip.sample(t_s)[:6]
        pin.framesForwardKinematics(model, data, qf)
        return data.oMf[fid].translation.copy()

    np.testing.assert_allclose(tcp(6.5), [0.30, -0.10, 0.03], atol=0.005)  # at the bottle
    np.testing.assert_allclose(tcp(14.5), [0.30, 0.10, 0.035], atol=0.005)  # in the base
    assert tcp(10.5)[2] > 0.1  # carried high over the table
    g = clip.values[:, 6]
    t = clip.t_s
    assert np.all(g[(t > 7.0) & (t < 14.0)] < 0.025)  # closed while carrying
    assert g[_at(t, 5.0)] > 0.06 and g[_at(t, 16.0)] > 0.06  # open before the grasp, after the release


# -- the arm clip for the Piper with the LinkerHand O6 -------------------------------------------
HAND_MODEL = "piper_linkerhand_o6_right"
BOTTLE_XY = np.array([0.30, -0.10])
BASE_XY = np.array([0.30, 0.10])
BOTTLE_H_M = 0.06
TIPS = ("thumb_tip", "index_tip", "middle_tip", "ring_tip", "pinky_tip")


def test_hand_arm_clip_puts_the_palm_over_the_bottle() -> None:
    """Pinocchio FK of the combined model (open hand): the palm's grasp point is at the bottle top
    at the grasp and over the base hole at the release, the palm faces down, and no fingertip
    comes near the table at any time."""
    clip = load_clip("piper_reach_grasp_hand")
    model, data = load_pinocchio(HAND_MODEL)
    palm = model.getFrameId("base")
    tips = [model.getFrameId(f) for f in TIPS]
    idx = [model.joints[model.getJointId(f"joint{i}")].idx_q for i in range(1, 7)]

    def fk(t_s: float) -> None:
        qf = np.zeros(model.nq)
        qf[idx] = clip.sample(t_s)[:6]
        pin.framesForwardKinematics(model, data, qf)

    def grasp_point(t_s: float) -> np.ndarray:
        fk(t_s)
        return data.oMf[palm].act(HAND_BOTTLE_TOP_IN_PALM_M)

    np.testing.assert_allclose(grasp_point(6.5), [*BOTTLE_XY, BOTTLE_H_M], atol=0.003)
    np.testing.assert_allclose(grasp_point(14.5), [*BASE_XY, BOTTLE_H_M + HAND_PLACE_CLEARANCE_M], atol=0.003)
    assert grasp_point(10.5)[2] > BOTTLE_H_M + 0.06  # carried high over the table
    fk(6.5)
    assert data.oMf[palm].rotation[:, 0] @ np.array([0.0, 0.0, -1.0]) > 0.8  # palm faces down
    lowest = np.inf
    for t_s in np.arange(0.0, 24.0, 0.05):
        fk(float(t_s))
        lowest = min(lowest, min(float(data.oMf[f].translation[2]) for f in tips))
    assert lowest > 0.025, lowest  # open fingertips (frame origins) stay well above the table top


@dataclass
class HandRun:
    """What one SimWorld run of the hand clip measured (m, world frame)."""

    table_m: dict[str, float] = field(default_factory=dict)  # closest distance to the table per link
    palm_bottle_m: float = math.inf  # closest palm (O6 base) - bottle distance, 6-7 s
    bottle_at_grasp: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # at 6 s
    bottle_carried: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))  # at 10.5 s


@pytest.fixture(scope="module")
def hand_clip_run() -> HandRun:
    """Play piper_reach_grasp_hand through the SimWorld arm plant and the right glove clip through
    the shipped piper_o6 preset's hand map, stepping the physics by hand (not realtime)."""
    from teledex.hardware.sim.world import SimWorld
    from teledex.presets.loader import load_preset
    from teledex.retarget.joint_map import ChannelMap

    arm_clip = load_clip("piper_reach_grasp_hand")
    glove = load_clip("glove_open_close_right")
    preset = load_preset("piper_o6").preset
    world = SimWorld(scene="bottle_peg_in_hole", physics_hz=240.0, realtime=False, arm_q0=arm_clip.values[0, :6])
    try:
        import pybullet as pb  # after SimWorld, which keeps pybullet's C banner off stdout

        arm, hand = world.arm_plant(), world.hand_plant()
        spec = {j: (m.channel, tuple(m.in_deg), tuple(m.out_rad)) for j, m in preset.mapping.hand.items()}
        hand_map = ChannelMap.build(hand.names, glove.names, spec, np.clip(np.zeros(hand.dof), hand.lower, hand.upper))
        cid, robot = world.client_id, world.robot_id
        link_names = {-1: "base_link"}
        for i in range(pb.getNumJoints(robot, physicsClientId=cid)):
            link_names[i] = pb.getJointInfo(robot, i, physicsClientId=cid)[12].decode()
        palm = next(i for i, n in link_names.items() if n == "base")
        bottle = world.object_ids["bottle"]
        out = HandRun()
        table = out.table_m
        n_steps = int(round(arm_clip.duration_s * world.physics_hz))
        for k in range(n_steps):
            t_s = k * world.dt_s
            arm.set_targets(arm_clip.sample(t_s))
            hand.set_targets(hand_map(glove.sample(t_s)))
            world.step(1)
            if k % 4:
                continue
            for cp in pb.getClosestPoints(robot, world.table_id, 0.05, physicsClientId=cid):
                name = link_names[cp[3]]
                table[name] = min(table.get(name, np.inf), float(cp[8]))
            if 6.0 <= t_s <= 7.0:
                for cp in pb.getClosestPoints(robot, bottle, 0.1, linkIndexA=palm, physicsClientId=cid):
                    out.palm_bottle_m = min(out.palm_bottle_m, float(cp[8]))
            if k == int(round(6.0 * world.physics_hz)):
                out.bottle_at_grasp = world.object_poses()["bottle"][0]
            if k == int(round(10.5 * world.physics_hz)):
                out.bottle_carried = world.object_poses()["bottle"][0]
        return out
    finally:
        world.close()


def test_hand_arm_clip_keeps_the_hand_off_the_table(hand_clip_run: HandRun) -> None:
    moving = {n: d for n, d in hand_clip_run.table_m.items() if n != "base_link"}  # the arm's base stands on the table
    assert min(moving.values()) < 0.03, moving  # the fingers do come close at the grasp
    worst = min(moving, key=moving.__getitem__)
    assert moving[worst] >= -0.002, f"{worst} penetrates the table by {-moving[worst] * 1000:.1f} mm"
    # stricter: nothing even touches it (the gripper clip played with the O6 pushes the index
    # finger onto the table, which the physics resolves to about -2 mm)
    assert moving[worst] > 0.005, f"{worst} comes within {moving[worst] * 1000:.1f} mm of the table"


def test_hand_arm_clip_brings_the_palm_to_the_bottle(hand_clip_run: HandRun) -> None:
    bottle0 = np.array([*BOTTLE_XY, BOTTLE_H_M / 2])
    np.testing.assert_allclose(hand_clip_run.bottle_at_grasp, bottle0, atol=0.005)  # not knocked
    assert hand_clip_run.palm_bottle_m < 0.03  # palm within a few cm while the hand closes


def test_hand_arm_clip_with_the_glove_clip_lifts_the_bottle(hand_clip_run: HandRun) -> None:
    """With the glove clip closing the O6 (the preset's map) the bottle comes up with the hand."""
    carried = hand_clip_run.bottle_carried
    assert carried[2] > BOTTLE_H_M / 2 + 0.04, carried


@pytest.mark.parametrize("side", ["right", "left"])
def test_glove_clip_channels_ranges_coupling(side: str) -> None:
    clip = load_clip(f"glove_open_close_{side}")
    assert clip.names == tuple(f"{side[0]}{i}" for i in range(24))
    assert clip.unit == "deg"
    dt = np.diff(clip.t_s)
    assert dt == pytest.approx(np.full_like(dt, 1 / 120.0))
    v = clip.values
    for c, (lo, hi) in GLOVE_RANGES_DEG.items():
        assert v[:, c].min() >= lo and v[:, c].max() <= hi, c
    for c in UNUSED:
        assert np.all(v[:, c] == 0.0)
    for b in (4, 8, 12, 16):  # PIP and DIP follow MP flexion
        np.testing.assert_allclose(v[:, b + 1], 1.2 * v[:, b + 2], atol=1e-9)
        np.testing.assert_allclose(v[:, b], 0.65 * v[:, b + 1], atol=1e-9)
        assert v[:, b + 2].min() < -60  # each finger flexes fully at least once
    vel = np.diff(v, axis=0) / dt[:, None]
    acc = np.diff(vel, axis=0) / dt[1:, None]
    assert np.abs(vel).max() < 400.0  # deg/s
    assert np.abs(acc).max() < 3000.0  # deg/s^2


def test_glove_clip_is_timed_with_the_arm_clip() -> None:
    glove = load_clip("glove_open_close_right")
    t = glove.t_s
    mp = glove.values[:, [6, 10, 14, 18]]  # MP pitch of the four fingers
    assert np.all(mp[_at(t, 5.0)] > -1.0)  # open while the arm descends
    assert np.all(mp[(t > 7.0) & (t < 14.0)] < -45.0)  # closed around the bottle
    assert np.all(mp[_at(t, 15.2)] > -5.0)  # opened at the release
    assert glove.values[_at(t, 17.75), 20] < -25.0  # thumb opposed in the pinch
    # finger-by-finger: index, middle, ring, pinky peak in that order
    peaks = [float(t[(t > 19.0)][np.argmin(mp[t > 19.0, i])]) for i in range(4)]
    assert peaks == sorted(peaks) and peaks[-1] - peaks[0] > 3.0
    np.testing.assert_allclose(load_clip("glove_open_close_left").values, glove.values)


def test_min_jerk_profile() -> None:
    s = min_jerk(np.linspace(0, 1, 101))
    assert s[0] == 0.0 and s[-1] == 1.0 and s[50] == pytest.approx(0.5)
    assert np.all(np.diff(s) >= 0)
