"""Human hand keypoint conventions: index maps, canonical wrist frame, mirroring, missing data."""

from __future__ import annotations

import numpy as np
import pytest

from teledex.retarget.keypoints import (
    AVP25_TO_MP21,
    FINGER_KEYPOINTS,
    MEDIAPIPE_NAMES,
    OPENXR26_NAMES,
    OPENXR26_TO_MP21,
    POSES,
    TIP_INDICES,
    WEBXR25_TO_MP21,
    HumanHandModel,
    KeypointGuard,
    from_avp25,
    from_openxr26,
    from_webxr25,
    mirror_canonical,
    pinch_pose,
    reflect_points,
    synthetic_clip,
    to_side,
    to_wrist_frame,
    wrist_frame,
)

# MediaPipe joint names -> OpenXR joint names (thumb: CMC = metacarpal, MCP = proximal, IP = distal)
_MP_TO_XR = {
    "wrist": "wrist",
    "thumb_cmc": "thumb_metacarpal",
    "thumb_mcp": "thumb_proximal",
    "thumb_ip": "thumb_distal",
    "thumb_tip": "thumb_tip",
}
for _f, _xf in (("index", "index"), ("middle", "middle"), ("ring", "ring"), ("pinky", "little")):
    _MP_TO_XR.update(
        {
            f"{_f}_mcp": f"{_xf}_proximal",
            f"{_f}_pip": f"{_xf}_intermediate",
            f"{_f}_dip": f"{_xf}_distal",
            f"{_f}_tip": f"{_xf}_tip",
        }
    )


def _rot(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def test_index_maps_match_the_joint_names() -> None:
    assert len(OPENXR26_TO_MP21) == len(WEBXR25_TO_MP21) == 21
    assert AVP25_TO_MP21 == WEBXR25_TO_MP21
    for mp_name, xr_idx in zip(MEDIAPIPE_NAMES, OPENXR26_TO_MP21, strict=True):
        assert OPENXR26_NAMES[xr_idx] == _MP_TO_XR[mp_name]
    # WebXR / Vision Pro = OpenXR without PALM
    assert list(WEBXR25_TO_MP21) == [i - 1 for i in OPENXR26_TO_MP21]
    # the facts-file lists, literally
    assert list(OPENXR26_TO_MP21) == [1, 2, 3, 4, 5, 7, 8, 9, 10, 12, 13, 14, 15, 17, 18, 19, 20, 22, 23, 24, 25]
    assert list(WEBXR25_TO_MP21) == [0, 1, 2, 3, 4, 6, 7, 8, 9, 11, 12, 13, 14, 16, 17, 18, 19, 21, 22, 23, 24]


def test_from_openxr_and_webxr_remap_positions() -> None:
    rng = np.random.default_rng(1)
    xr = rng.normal(size=(26, 7))  # position + quaternion per joint
    mp = from_openxr26(xr)
    assert mp.shape == (21, 3)
    assert np.array_equal(mp, xr[list(OPENXR26_TO_MP21), :3])
    assert np.array_equal(from_webxr25(xr[1:]), mp)
    assert np.array_equal(from_avp25(xr[1:, :3]), mp)
    batch = rng.normal(size=(4, 26, 3))
    assert from_openxr26(batch).shape == (4, 21, 3)
    with pytest.raises(ValueError, match="OpenXR"):
        from_openxr26(np.zeros((25, 3)))
    with pytest.raises(ValueError, match="WebXR"):
        from_webxr25(np.zeros((26, 3)))


def test_canonical_wrist_frame_definition_and_invariance() -> None:
    rng = np.random.default_rng(2)
    kp = HumanHandModel().keypoints(POSES["spread"])
    rot, o = wrist_frame(kp)
    assert np.allclose(rot.T @ rot, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1.0)
    assert np.allclose(o, kp[0])
    z = (kp[9] - kp[0]) / np.linalg.norm(kp[9] - kp[0])
    assert np.allclose(rot[:, 2], z)
    assert rot[:, 1] @ (kp[5] - kp[9]) > 0 and abs(rot[:, 1] @ z) < 1e-12
    c = to_wrist_frame(kp)
    assert np.allclose(c[0], 0) and np.allclose(c[9, :2], 0) and c[9, 2] > 0
    assert abs(c[5, 0]) < 1e-12 and c[5, 1] > 0
    # any rigid motion of the input gives the same canonical keypoints
    for _ in range(5):
        r, t = _rot(rng), rng.normal(size=3)
        assert np.allclose(to_wrist_frame(kp @ r.T + t), c, atol=1e-12)
    assert to_wrist_frame(np.stack([kp, kp @ r.T])).shape == (2, 21, 3)


def test_wrist_frame_rejects_degenerate_input() -> None:
    kp = HumanHandModel().keypoints(POSES["open"])
    bad = kp.copy()
    bad[9] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        wrist_frame(bad)
    bad = kp.copy()
    bad[9] = bad[0]
    with pytest.raises(ValueError, match="coincide"):
        wrist_frame(bad)
    with pytest.raises(ValueError, match="21, 3"):
        wrist_frame(kp[:20])


def test_right_hand_palm_is_plus_x_and_mirror_is_x_negation() -> None:
    m = HumanHandModel()
    open_, fist = m.keypoints(POSES["open"]), m.keypoints(POSES["fist"])
    for tip in TIP_INDICES[1:]:
        assert fist[tip, 0] > open_[tip, 0] + 0.02  # right hand: fingers curl toward +x
    assert open_[4, 1] > 0.03  # thumb on the +y (index) side
    rng = np.random.default_rng(3)
    world = open_ @ _rot(rng).T + rng.normal(size=3)
    mirrored_world = reflect_points(world, axis=1)  # a left hand
    assert np.allclose(to_wrist_frame(mirrored_world), mirror_canonical(to_wrist_frame(world)), atol=1e-12)
    left = mirror_canonical(fist)
    for tip in TIP_INDICES[1:]:
        assert left[tip, 0] < -0.02  # a left hand curls toward -x (x points out of its back)
    assert np.array_equal(to_side(fist, "right", "right"), fist)
    assert np.array_equal(to_side(fist, "right", "left"), left)
    with pytest.raises(ValueError):
        to_side(fist, "right", "up")


def test_guard_holds_invalid_keypoints_and_fades_them_back() -> None:
    init = HumanHandModel().keypoints(POSES["flat"])
    g = KeypointGuard(min_confidence=0.5, fade_frames=3, initial=init)
    a = HumanHandModel().keypoints(POSES["open"])
    out, st = g.update(a)
    assert st == "ok" and np.array_equal(out, a)
    b = a + 0.01
    nan_frame = b.copy()
    nan_frame[8] = np.nan
    out, st = g.update(nan_frame)
    assert st == "partial" and np.isfinite(out).all()
    assert np.array_equal(out[8], a[8])  # held at its last output
    assert np.array_equal(out[7], b[7])
    out, st = g.update(nan_frame)
    assert np.array_equal(out[8], a[8])
    # back: fade from the held value over 3 frames (w = 1/4, 2/4, 3/4), then pass through
    for w in (0.25, 0.5, 0.75):
        out, st = g.update(b)
        assert st == "partial"
        assert np.allclose(out[8], a[8] + w * (b[8] - a[8]))
    out, st = g.update(b)
    assert st == "ok" and np.array_equal(out, b)
    # a whole frame missing: everything held
    out, st = g.update(np.full((21, 3), np.nan))
    assert st == "held" and np.array_equal(out, b)
    assert g.invalid_count == 2 + 21


def test_guard_confidence_threshold_scalar_and_per_keypoint() -> None:
    a = HumanHandModel().keypoints(POSES["open"])
    g = KeypointGuard(min_confidence=0.6, fade_frames=0, initial=a)
    out, st = g.update(a + 0.02, confidence=0.3)
    assert st == "held" and np.array_equal(out, a)
    conf = np.ones(21)
    conf[4] = 0.1
    conf[12] = np.nan
    out, st = g.update(a + 0.02, confidence=conf)
    assert st == "partial"
    assert np.array_equal(out[4], a[4]) and np.array_equal(out[12], a[12])
    assert np.allclose(out[8], a[8] + 0.02)
    assert not g.valid_mask[4] and g.valid_mask[8]
    out, st = g.update(a + 0.02, confidence=1.0)  # fade_frames=0: straight back
    assert st == "ok" and np.allclose(out, a + 0.02)
    with pytest.raises(ValueError, match="confidence"):
        g.update(a, confidence=np.ones(5))
    with pytest.raises(ValueError, match="21, 3"):
        g.update(a[:5])


def test_guard_without_initial_pose_waits_for_every_keypoint() -> None:
    g = KeypointGuard(fade_frames=2)
    a = HumanHandModel().keypoints(POSES["open"])
    p = a.copy()
    p[3] = np.nan
    out, st = g.update(p)
    assert out is None and st == "empty"
    out, st = g.update(a)
    assert st == "ok" and np.array_equal(out, a)  # first sample of keypoint 3: no fade
    g.reset()
    assert g.update(p)[1] == "empty"


def test_synthetic_hand_pinch_and_clip() -> None:
    m = HumanHandModel()
    p = pinch_pose("index")
    kp = m.keypoints(p)
    assert np.linalg.norm(kp[8] - kp[4]) == pytest.approx(0.012, abs=1e-3)
    clip = synthetic_clip(60, noise_m=0.0, keyframes=("open", "fist"))
    assert clip.shape == (60, 21, 3) and np.isfinite(clip).all()
    assert np.allclose(clip[0], m.keypoints(POSES["open"]))
    assert np.allclose(clip[-1], m.keypoints(POSES["fist"]), atol=1e-9)
    for f, idx in FINGER_KEYPOINTS.items():
        assert len(idx) == 4, f
