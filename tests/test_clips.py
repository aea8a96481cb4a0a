"""The shipped motion clips: reproducible, within limits, smooth, timed together, loadable."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from teledex.hardware.models.loader import load_pinocchio
from teledex.hardware.sim.clips import available_clips, clip_path, load_clip
from teledex.hardware.sim.clips_gen import CLIP_NAMES, build, min_jerk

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


def test_arm_clip_channels_limits_and_smoothness() -> None:
    clip = load_clip("piper_reach_grasp")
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
