"""Calibration math: segment scales s_ij, root offsets delta_i, pinch ranges, the record format."""

from __future__ import annotations

import json

import numpy as np
import pytest

from teledex.retarget.calibration import (
    CALIBRATION_VERSION,
    HandCalibration,
    calibrate_from_captures,
    calibration_matrix,
    compute_calibration,
    pinch_ranges,
    pinch_rho,
    root_offsets,
    segment_scales,
    static_pose,
    template_calibration,
    thumb_finger_distances,
)
from teledex.retarget.costs import pinch_beta
from teledex.retarget.hand import load_hand_config
from teledex.retarget.keypoints import POSES, HumanHandModel, pinch_pose
from teledex.retarget.problem import HandKinematics

CHAINS = {"thumb": (1, 2, 3, 4), "index": (5, 6, 8), "middle": (9, 10, 11, 12), "ring": (13, 16), "pinky": (17, 18, 19, 20)}


def _robot_chain(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {f: np.vstack([np.zeros(3), rng.normal(size=(len(c), 3)) * 0.05]) for f, c in CHAINS.items()}


def _spec_calibrated(p: np.ndarray, scales: dict, offsets: dict) -> dict[int, np.ndarray]:
    """The design's recursion, literally: p'_0 = p_0, p'_1 = p'_0 + s_0 (p_1 - p_0) + delta,
    p'_j = p'_{j-1} + s_{j-1} (p_j - p_{j-1})."""
    out = {0: p[0]}
    for f, chain in CHAINS.items():
        full = [0, *chain]
        prev = p[0]
        for j in range(1, len(full)):
            cur = prev + scales[f][j - 1] * (p[full[j]] - p[full[j - 1]])
            if j == 1:
                cur = cur + offsets[f]
            out[full[j]] = cur
            prev = cur
    return out


def test_scales_are_robot_over_human_segment_lengths() -> None:
    p_bar = HumanHandModel().keypoints(POSES["flat"])
    # a robot chain that is the human one scaled by 1.25 per finger: every s_ij = 1.25
    robot = {f: 1.25 * p_bar[[0, *c]] for f, c in CHAINS.items()}
    s = segment_scales(p_bar, robot, CHAINS)
    for f, c in CHAINS.items():
        assert s[f].shape == (len(c),)
        assert np.allclose(s[f], 1.25)
    # hand-computed: one segment doubled
    robot2 = {f: v.copy() for f, v in robot.items()}
    seg = p_bar[6] - p_bar[5]
    robot2["index"][2] = robot2["index"][1] + 3.0 * seg  # index MCP -> PIP three times the human one
    robot2["index"][3] = robot2["index"][2] + 1.25 * (p_bar[8] - p_bar[6])
    s2 = segment_scales(p_bar, robot2, CHAINS)
    assert s2["index"] == pytest.approx([1.25, 3.0, 1.25])
    with pytest.raises(ValueError, match="shape"):
        segment_scales(p_bar, {**robot, "ring": robot["ring"][:1]}, CHAINS)


def test_static_pose_maps_exactly_onto_the_robot_chain() -> None:
    rng = np.random.default_rng(4)
    p_bar = HumanHandModel().keypoints(POSES["flat"])
    robot = _robot_chain(rng)
    s = segment_scales(p_bar, robot, CHAINS)
    d = root_offsets(p_bar, robot, CHAINS, s)
    lmat, dmat = calibration_matrix(CHAINS, s, d)
    pp = lmat @ p_bar + dmat
    for f, c in CHAINS.items():
        # the root lands on the robot root; every segment has the robot's length (the
        # directions stay the operator's)
        assert np.allclose(pp[c[0]], robot[f][1], atol=1e-12), f
        seg_p = np.linalg.norm(np.diff(pp[[0, *c]], axis=0)[1:], axis=1)
        seg_r = np.linalg.norm(np.diff(robot[f], axis=0)[1:], axis=1)
        assert np.allclose(seg_p, seg_r, atol=1e-12), f


def test_calibration_matrix_equals_the_design_recursion() -> None:
    rng = np.random.default_rng(5)
    p_bar = HumanHandModel().keypoints(POSES["flat"])
    robot = _robot_chain(rng)
    s = segment_scales(p_bar, robot, CHAINS)
    d = root_offsets(p_bar, robot, CHAINS, s)
    lmat, dmat = calibration_matrix(CHAINS, s, d)
    for _ in range(5):
        p = HumanHandModel().keypoints(POSES["fist"]) + rng.normal(scale=0.01, size=(21, 3))
        p[0] = rng.normal(scale=0.01, size=3)  # the wrist need not sit at the origin
        got = lmat @ p + dmat
        ref = _spec_calibrated(p, s, d)
        for k, v in ref.items():
            assert np.allclose(got[k], v, atol=1e-12), k
        # an unmapped keypoint (index DIP, 7) moves with the scale of the PIP -> tip segment
        assert np.allclose(got[7], ref[6] + s["index"][2] * (p[7] - p[6]), atol=1e-12)
        # the ring PIP / DIP (14, 15) lie on the MCP -> tip segment
        assert np.allclose(got[14], ref[13] + s["ring"][1] * (p[14] - p[13]), atol=1e-12)


def test_static_pose_mean_ignores_nan_and_rejects_missing_keypoints() -> None:
    a = HumanHandModel().keypoints(POSES["flat"])
    frames = np.stack([a, a + 0.002, a - 0.002])
    frames[1, 8] = np.nan
    assert np.allclose(static_pose(frames)[8], a[8] - 0.001)  # mean of the two finite samples
    assert np.allclose(static_pose(frames)[3], a[3])
    frames[:, 8] = np.nan
    with pytest.raises(ValueError, match=r"\[8\]"):
        static_pose(frames)


def test_pinch_ranges_rho_and_beta() -> None:
    m = HumanHandModel()
    open_ = m.keypoints(POSES["spread"])
    pinches = np.stack([m.keypoints(pinch_pose(f)) for f in ("index", "middle", "ring", "pinky")])
    d = thumb_finger_distances(np.concatenate([open_[None], pinches]))
    lo, hi = pinch_ranges([open_[None], pinches])
    assert np.allclose(lo, d.min(axis=0)) and np.allclose(hi, d.max(axis=0))
    assert lo[0] == pytest.approx(0.012, abs=1e-3)  # the index pinch pose
    lo_p, hi_p = pinch_ranges([np.concatenate([open_[None], pinches])], percentile=10.0)
    assert (lo_p >= lo - 1e-12).all() and (hi_p <= hi + 1e-12).all()
    assert pinch_rho(lo, lo, hi) == pytest.approx(np.ones(4))
    assert pinch_rho(hi, lo, hi) == pytest.approx(np.zeros(4))
    b = pinch_beta(np.array([0.0, 0.75, 1.0]), sigma=20.0, tau=0.75)
    assert b[1] == pytest.approx(0.5) and b[0] < 1e-6 and b[2] == pytest.approx(1 / (1 + np.exp(-5.0)))
    with pytest.raises(ValueError, match="too small"):
        pinch_ranges([open_[None]])
    with pytest.raises(ValueError, match="no range"):
        pinch_ranges([])


def _calibration() -> HandCalibration:
    rng = np.random.default_rng(6)
    m = HumanHandModel()
    static = np.stack([m.keypoints(POSES["flat"]) + rng.normal(scale=1e-3, size=(21, 3)) for _ in range(4)])
    ranges = [m.keypoints(POSES["spread"])[None], m.keypoints(pinch_pose("index"))[None], m.keypoints(POSES["fist"])[None]]
    return compute_calibration(static, ranges, _robot_chain(rng), CHAINS, "linkerhand_o6_right", "right", device_id="cam0")


def test_calibration_record_round_trips_and_validates(tmp_path) -> None:
    cal = _calibration()
    assert cal.version == CALIBRATION_VERSION and cal.device_id == "cam0" and cal.created_utc
    d = json.loads(json.dumps(cal.to_dict()))
    back = HandCalibration.from_dict(d)
    assert back.to_dict() == cal.to_dict()
    l1, d1 = cal.matrices()
    l2, d2 = back.matrices()
    assert np.array_equal(l1, l2) and np.array_equal(d1, d2)
    p = cal.save(tmp_path / "sub" / "cal.json")
    assert HandCalibration.load(p).to_dict() == cal.to_dict()
    for mutate, match in (
        (lambda x: x.update(version=CALIBRATION_VERSION + 1), "newer"),
        (lambda x: x.update(version="1"), "version"),
        (lambda x: x.pop("scales"), "scales"),
        (lambda x: x["scales"].update(index=[1.0]), "scales.index"),
        (lambda x: x["scales"].update(index=[1.0, -1.0, 1.0]), "positive"),
        (lambda x: x["rho_max_m"].update(index=0.0), "rho_max_m.index"),
        (lambda x: x.update(human_side="up"), "human_side"),
        (lambda x: x.update(static_keypoints_m=[[0.0, 0.0, 0.0]]), "static_keypoints_m"),
    ):
        bad = json.loads(json.dumps(cal.to_dict()))
        mutate(bad)
        with pytest.raises(ValueError, match=match):
            HandCalibration.from_dict(bad)
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ValueError, match="broken.json"):
        HandCalibration.load(tmp_path / "broken.json")


@pytest.mark.parametrize("model", ["linkerhand_o6_right", "linkerhand_l20_left"])
def test_calibrate_from_captures_maps_static_pose_onto_theta0(model: str) -> None:
    m = HumanHandModel(scale=0.9)
    side = model.rsplit("_", 1)[1]
    static = m.keypoints(POSES["flat"])[None]
    caps = {"open": m.keypoints(POSES["spread"])[None], "pinch": m.keypoints(pinch_pose("index", m))[None]}
    if side == "left":
        static = static * np.array([-1.0, 1.0, 1.0])
        caps = {k: v * np.array([-1.0, 1.0, 1.0]) for k, v in caps.items()}
    cal = calibrate_from_captures(model, static, caps, device_id="dev")
    assert cal.hand_model == model and cal.human_side == side and cal.meta["range_captures"] == ["open", "pinch"]
    cfg = load_hand_config(model)
    kin = HandKinematics(model, cfg.all_frames())
    lmat, dmat = cal.matrices()
    targets = (lmat @ static[0]) @ cfg.to_robot(side).T + dmat
    fk = kin.positions(cfg.theta0_array(kin))
    rows = cfg.keypoint_indices()
    tk = targets[rows]
    i = 0
    for f, c in cfg.chains.items():
        n = len(c)
        assert np.allclose(tk[i], fk[i], atol=1e-9), f  # roots coincide at the static pose
        ls_t = np.linalg.norm(np.diff(tk[i : i + n], axis=0), axis=1)
        ls_r = np.linalg.norm(np.diff(fk[i : i + n], axis=0), axis=1)
        assert np.allclose(ls_t, ls_r, atol=1e-9), f  # segment lengths are the robot's
        i += n


def test_template_calibration_is_usable() -> None:
    cal = template_calibration("linkerhand_l10_right")
    assert cal.source == "template"
    lo, hi = cal.rho_arrays()
    assert (hi > lo + 0.05).all()
    assert all(np.all(np.asarray(s) > 0.2) and np.all(np.asarray(s) < 5.0) for s in cal.scales.values())
