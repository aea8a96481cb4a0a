"""The hand-pose retargeter: operator keypoints -> robot hand joint angles, one QP-based solve per frame.

    >>> from teledex.retarget.hand import HandRetargeter
    >>> rt = HandRetargeter("linkerhand_o6_right")              # shipped config, template calibration
    >>> q_rad = rt.step(keypoints_wrist)                         # (21, 3) m, canonical wrist frame
    >>> rt.last_info.iterations, rt.last_info.solve_time_s

Pipeline per :meth:`HandRetargeter.step`:

1. :class:`teledex.retarget.keypoints.KeypointGuard`: NaN / low-confidence keypoints are held,
   then faded back in; a frame with nothing valid holds the robot (no solve).
2. Left/right and frame: the operator's canonical keypoints are mirrored if the operator's hand
   side differs from the robot's, then rotated into the robot base frame (``to_robot``).
3. Calibration (:mod:`teledex.retarget.calibration`): p' = L p + D (segment scales, root offsets).
4. Coupling weights beta_f from the operator's thumb-fingertip distances and the calibrated
   pinch ranges (:mod:`teledex.retarget.costs`).
5. Gauss-Newton / SQP steps (:mod:`teledex.retarget.solver`), one ProxSuite QP each, warm-started
   from the previous frame's solution, which is also theta(t-1) of the smoothness term.
6. Optional output tracker (``smoothing.tracker_w`` > 0, :class:`JointTracker`): a critically
   damped constant-velocity (alpha-beta) tracker on the joint angles. It predicts
   ``y + v`` and corrects by ``alpha`` / ``beta`` of the innovation, so a ramp is followed with
   no steady-state lag while frame-to-frame jitter (the jerk) is cut; joints of a finger in an
   active pinch (coupling weight beta_f) bypass it (``pinch_bypass``) so pinches close without
   delay. The QP's state (warm start, theta(t-1)) stays the unfiltered solution: the tracker is
   open loop and never feeds lag back into the optimisation.

Per-hand configuration is YAML shipped in ``teledex/retarget/configs/<model>.yaml``
(:func:`load_hand_config`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from teledex.hardware.errors import PresetError, RetargetInfeasible, TeledexError
from teledex.retarget.calibration import COUPLED_FINGERS, HandCalibration, template_calibration
from teledex.retarget.keypoints import FINGERS, NUM_KEYPOINTS, TIP_INDICES, KeypointGuard
from teledex.retarget.problem import CouplingIndex, HandKinematics
from teledex.retarget.solver import GaussNewtonQP

CONFIG_VERSION = 1
MIRROR_X = np.diag([-1.0, 1.0, 1.0])

__all__ = [
    "HandConfig",
    "HandRetargeter",
    "RetargetInfeasible",
    "JointTracker",
    "RetargetInfo",
    "available_configs",
    "load_hand_config",
]


# -- configuration -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class HandConfig:
    """Retargeting configuration of one robot hand model (from its YAML file).

    ``chains[f]``: human keypoints (MediaPipe index) of finger f from the root to the tip;
    ``frames[f]``: the robot frame of each; ``point_weights[f]``: alignment weight of each pair.
    ``to_robot_same_side`` (3, 3): rotation from the canonical wrist frame of a human hand of the
    robot's side to the robot base frame. ``theta0``: the robot calibration pose (rad, joints not
    named are 0, clipped into the limits). ``a_align``/``a_couple``/``a_smooth``, ``sigma``,
    ``tau``: cost weights and the pinch activation. ``solver``/``guard``: iteration and
    missing-data settings. ``smoothing``: speed-adaptive smoothness weights (``speed_ref_m``,
    ``speed_alpha``) and the output tracker (``tracker_w``, ``pinch_bypass``), see
    :class:`HandRetargeter`; empty = the constant ``a_smooth`` and no tracker. ``coupling.exclusive_m``: the
    one-finger-at-a-time gating length of the coupling weights (0 = off); ``coupling.weight_<finger>``
    a per-finger factor on beta (default 1).
    """

    model: str
    side: str
    chains: dict[str, tuple[int, ...]]
    frames: dict[str, tuple[str, ...]]
    point_weights: dict[str, tuple[float, ...]]
    to_robot_same_side: np.ndarray
    theta0: dict[str, float]
    a_align: float
    a_couple: float
    a_smooth: float
    sigma: float
    tau: float
    solver: dict[str, float] = field(default_factory=dict)
    guard: dict[str, float] = field(default_factory=dict)
    smoothing: dict[str, float] = field(default_factory=dict)
    coupling: dict[str, float] = field(default_factory=dict)
    source: str = ""

    def to_robot(self, human_side: str) -> np.ndarray:
        """(3, 3) map from the canonical wrist frame of a ``human_side`` hand to the robot base frame."""
        if human_side not in ("left", "right"):
            raise ValueError(f"hand side must be 'left' or 'right', got {human_side!r}")
        w = np.asarray(self.to_robot_same_side, dtype=np.float64)
        return w if human_side == self.side else w @ MIRROR_X

    def all_frames(self) -> list[str]:
        """The robot frames of every pair, finger by finger (the order of the target rows)."""
        return [fr for f in self.chains for fr in self.frames[f]]

    def keypoint_indices(self) -> list[int]:
        return [k for f in self.chains for k in self.chains[f]]

    def weights_array(self) -> np.ndarray:
        return np.array([w for f in self.chains for w in self.point_weights[f]], dtype=np.float64)

    def theta0_array(self, kin: HandKinematics) -> np.ndarray:
        q = np.zeros(kin.n)
        for j, v in self.theta0.items():
            if j not in kin.actuated:
                raise PresetError(self.source or self.model, f"theta0.{j}", "not an actuated joint", kin.actuated)
            q[kin.actuated.index(j)] = float(v)
        return kin.clip(q)

    def robot_chain_positions(self, kin: HandKinematics) -> dict[str, np.ndarray]:
        """Per finger ((len(chain) + 1), 3): the base origin then the chain frames at theta0 (m)."""
        pos = kin.positions(self.theta0_array(kin)).copy()
        rows = {fr: i for i, fr in enumerate(kin.frames)}
        return {f: np.vstack([np.zeros(3), pos[[rows[fr] for fr in self.frames[f]]]]) for f in self.chains}


def _configs_dir() -> Path:
    return Path(str(resources.files("teledex.retarget").joinpath("configs")))


def available_configs() -> list[str]:
    """Robot hand models with a shipped retargeting configuration."""
    d = _configs_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


_ALLOWED = {
    "version", "model", "side", "to_robot", "keypoints", "theta0", "weights", "sigma", "tau", "solver", "guard",
    "smoothing", "coupling",
}  # fmt: skip
_SOLVER_KEYS = {"max_iter", "tol_rad", "damping", "trust_rad", "qp_eps_abs"}
_GUARD_KEYS = {"min_confidence", "fade_frames"}
_SMOOTHING_KEYS = {"speed_ref_m", "speed_alpha", "tracker_w", "pinch_bypass", "a_accel"}
_COUPLING_KEYS = {"exclusive_m", "weight_index", "weight_middle", "weight_ring", "weight_pinky"}
_WEIGHT_KEYS = {"a_align", "a_couple", "a_smooth"}


def _num(file: str, fld: str, v: Any, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise PresetError(file, fld, f"must be a number, got {v!r}")
    if not np.isfinite(v) or (positive and v <= 0) or v < 0:
        raise PresetError(file, fld, f"must be a finite {'positive' if positive else 'non-negative'} number, got {v!r}")
    return float(v)


def _real(file: str, fld: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise PresetError(file, fld, f"must be a finite number, got {v!r}")
    return float(v)


def parse_hand_config(d: Mapping[str, Any], file: str = "<config>") -> HandConfig:
    """Strictly parse a configuration mapping (PresetError names the file and dotted field)."""
    if not isinstance(d, Mapping):
        raise PresetError(file, "", "must be a mapping")
    unknown = sorted(set(d) - _ALLOWED)
    if unknown:
        raise PresetError(file, unknown[0], "unknown key", sorted(_ALLOWED))
    for key in ("version", "model", "side", "keypoints", "weights", "sigma", "tau"):
        if key not in d:
            raise PresetError(file, key, "missing")
    if d["version"] != CONFIG_VERSION:
        raise PresetError(file, "version", f"unsupported version {d['version']!r}", [str(CONFIG_VERSION)])
    side = d["side"]
    if side not in ("left", "right"):
        raise PresetError(file, "side", f"invalid value {side!r}", ["left", "right"])
    kps = d["keypoints"]
    if not isinstance(kps, Mapping) or set(kps) != set(FINGERS):
        raise PresetError(file, "keypoints", "must map each finger to its chain", list(FINGERS))
    chains: dict[str, tuple[int, ...]] = {}
    frames: dict[str, tuple[str, ...]] = {}
    pw: dict[str, tuple[float, ...]] = {}
    for f in FINGERS:
        entries = kps[f]
        if not isinstance(entries, list) or not entries:
            raise PresetError(file, f"keypoints.{f}", "must be a list of [keypoint, frame(, weight)]")
        ks, fs, ws = [], [], []
        for i, e in enumerate(entries):
            if not isinstance(e, list) or len(e) not in (2, 3):
                raise PresetError(file, f"keypoints.{f}[{i}]", "must be [keypoint index, robot frame] or [.., .., weight]")
            k = e[0]
            if isinstance(k, bool) or not isinstance(k, int) or not 0 < k < NUM_KEYPOINTS:
                raise PresetError(file, f"keypoints.{f}[{i}]", f"keypoint index must be 1..20, got {k!r}")
            if not isinstance(e[1], str):
                raise PresetError(file, f"keypoints.{f}[{i}]", "robot frame must be a string")
            ks.append(k)
            fs.append(e[1])
            ws.append(_num(file, f"keypoints.{f}[{i}]", e[2]) if len(e) == 3 else 1.0)
        if ks != sorted(ks) or len(set(ks)) != len(ks):
            raise PresetError(file, f"keypoints.{f}", "keypoints must run from the root to the tip")
        if ks[-1] != TIP_INDICES[FINGERS.index(f)]:
            raise PresetError(file, f"keypoints.{f}", f"the chain must end at the fingertip keypoint {TIP_INDICES[FINGERS.index(f)]}")
        chains[f], frames[f], pw[f] = tuple(ks), tuple(fs), tuple(ws)
    w = d["weights"]
    if not isinstance(w, Mapping) or set(w) != _WEIGHT_KEYS:
        raise PresetError(file, "weights", "must give exactly", sorted(_WEIGHT_KEYS))
    tr = np.asarray(d.get("to_robot", np.eye(3).tolist()), dtype=np.float64)
    if tr.shape != (3, 3) or not np.allclose(tr @ tr.T, np.eye(3), atol=1e-6) or np.linalg.det(tr) < 0:
        raise PresetError(file, "to_robot", "must be a 3x3 rotation matrix")
    theta0 = d.get("theta0") or {}
    if not isinstance(theta0, Mapping):
        raise PresetError(file, "theta0", "must map joint names to angles (rad)")
    solver = d.get("solver") or {}
    guard = d.get("guard") or {}
    smoothing = d.get("smoothing") or {}
    coupling = d.get("coupling") or {}
    for name, sub, keys in (
        ("coupling", coupling, _COUPLING_KEYS),
        ("solver", solver, _SOLVER_KEYS),
        ("guard", guard, _GUARD_KEYS),
        ("smoothing", smoothing, _SMOOTHING_KEYS),
    ):
        if not isinstance(sub, Mapping):
            raise PresetError(file, name, "must be a mapping")
        bad = sorted(set(sub) - keys)
        if bad:
            raise PresetError(file, f"{name}.{bad[0]}", "unknown key", sorted(keys))
    if "tracker_w" in smoothing and not (isinstance(smoothing["tracker_w"], int | float) and 0 <= smoothing["tracker_w"] < 1):
        raise PresetError(file, "smoothing.tracker_w", f"must be in [0, 1), got {smoothing['tracker_w']!r}")
    return HandConfig(
        model=str(d["model"]),
        side=side,
        chains=chains,
        frames=frames,
        point_weights=pw,
        to_robot_same_side=tr,
        theta0={str(k): _real(file, f"theta0.{k}", v) for k, v in theta0.items()},
        a_align=_num(file, "weights.a_align", w["a_align"], positive=True),
        a_couple=_num(file, "weights.a_couple", w["a_couple"]),
        a_smooth=_num(file, "weights.a_smooth", w["a_smooth"]),
        sigma=_num(file, "sigma", d["sigma"], positive=True),
        tau=_real(file, "tau", d["tau"]),
        solver={k: _num(file, f"solver.{k}", v) for k, v in solver.items()},
        guard={k: _num(file, f"guard.{k}", v) for k, v in guard.items()},
        smoothing={k: _num(file, f"smoothing.{k}", v) for k, v in smoothing.items()},
        coupling={k: _num(file, f"coupling.{k}", v) for k, v in coupling.items()},
        source=file,
    )


def load_hand_config(name_or_path: str | Path) -> HandConfig:
    """The shipped configuration of robot hand model ``name`` or a YAML file path."""
    p = Path(name_or_path)
    if p.suffix not in (".yaml", ".yml"):
        p = _configs_dir() / f"{name_or_path}.yaml"
        if not p.exists():
            raise TeledexError(
                f"no retargeting configuration for hand model {name_or_path!r} (shipped: {', '.join(available_configs())})"
            )
    try:
        d = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as e:
        raise PresetError(str(p), "", f"cannot read: {e}") from e
    return parse_hand_config(d, str(p))


class JointTracker:
    """Critically damped constant-velocity tracker on the joint angles (rad), one per joint.

    Per frame: prediction ``p = y + v``, innovation ``r = x - p``, update ``y = p + alpha r``,
    ``v += beta r`` with ``alpha = 1 - w^2``, ``beta = (1 - w)^2`` (both closed-loop poles at
    ``w``, 0 <= w < 1; w = 0 passes the input through). A constant-velocity input is followed
    with zero steady-state lag; the frame-rate jitter is attenuated (w = 0.6: about 2x less
    jerk than the input at ~0.45 frames of lag on a real MediaPipe sequence). ``bypass`` (n,)
    in [0, 1] moves a joint's gains to pass-through (alpha -> 1, beta -> 0) for this frame.
    The output is clipped into ``[lower, upper]``.
    """

    def __init__(self, w: float, lower: np.ndarray, upper: np.ndarray) -> None:
        if not 0.0 <= w < 1.0:
            raise ValueError(f"tracker bandwidth w must be in [0, 1), got {w}")
        self.w = float(w)
        self.alpha = 1.0 - w * w
        self.beta = (1.0 - w) ** 2
        self.lower, self.upper = lower, upper
        n = lower.shape[0]
        self.y = np.zeros(n)
        self.v = np.zeros(n)
        self._r = np.zeros(n)
        self._a = np.zeros(n)
        self._b = np.zeros(n)
        self.started = False

    def reset(self) -> None:
        self.started = False
        self.v[:] = 0.0

    def hold(self) -> None:
        """No new input this frame (held keypoints): keep the output, stop the motion."""
        self.v[:] = 0.0

    def update(self, x: np.ndarray, bypass: np.ndarray | None = None) -> np.ndarray:
        """Filter one frame ``x`` (n,) rad; returns the internal output buffer."""
        if not self.started:
            self.y[:] = x
            self.v[:] = 0.0
            self.started = True
            return self.y
        y, v, r = self.y, self.v, self._r
        y += v  # prediction
        np.subtract(x, y, out=r)
        if bypass is None:
            y += self.alpha * r
            v += self.beta * r
        else:
            a, b = self._a, self._b
            np.multiply(bypass, 1.0 - self.alpha, out=a)
            a += self.alpha
            np.subtract(1.0, bypass, out=b)
            b *= self.beta
            y += a * r
            v += b * r
        np.minimum(np.maximum(y, self.lower, out=y), self.upper, out=y)
        return y


# -- the retargeter -----------------------------------------------------------------------------------
@dataclass
class RetargetInfo:
    """What the last :meth:`HandRetargeter.step` did (one object, updated in place each step).

    ``status``: "converged" / "max_iter" (solver), "held" (no valid keypoint: no solve, the
    previous angles returned); ``keypoint_status`` from the guard ("ok", "partial", "held");
    ``iterations`` Gauss-Newton steps; ``qp_status`` the ProxSuite status of the last QP; cost
    terms at the last linearisation (m^2, m^2, rad^2); ``beta`` coupling weights (index..pinky);
    ``solve_time_s`` the whole step.
    """

    status: str = "not_run"
    keypoint_status: str = ""
    iterations: int = 0
    qp_status: str = ""
    qp_iterations: int = 0
    l_align: float = 0.0
    l_couple: float = 0.0
    l_smooth: float = 0.0
    cost: float = 0.0
    beta: tuple[float, ...] = ()
    solve_time_s: float = 0.0


class HandRetargeter:
    """Retarget operator hand keypoints to one robot hand's actuated joints (rad, model order).

    ``hand_model_name``: a robot hand model with a shipped config (``available_configs()``);
    ``config``: a :class:`HandConfig`, a mapping in the YAML layout or a YAML path (default: the
    shipped one); ``calibration``: a :class:`HandCalibration` for this model (default: the
    template calibration of our synthetic average hand). The operator's hand side is the
    calibration's ``human_side``. Overrides of the config's weights: ``a_align``, ``a_couple``,
    ``a_smooth``, ``max_iter``, ``tracker_w`` (the output tracker's pole, 0 = off; see
    :class:`JointTracker`), ``a_accel`` (the acceleration smoothness weight, 1/rad^2, 0 = off).
    """

    def __init__(
        self,
        hand_model_name: str,
        config: HandConfig | Mapping[str, Any] | str | Path | None = None,
        calibration: HandCalibration | None = None,
        *,
        a_align: float | None = None,
        a_couple: float | None = None,
        a_smooth: float | None = None,
        max_iter: int | None = None,
        tracker_w: float | None = None,
        a_accel: float | None = None,
    ) -> None:
        if config is None:
            cfg = load_hand_config(hand_model_name)
        elif isinstance(config, HandConfig):
            cfg = config
        elif isinstance(config, Mapping):
            cfg = parse_hand_config(config)
        else:
            cfg = load_hand_config(config)
        if cfg.model != hand_model_name:
            raise TeledexError(f"retargeting config {cfg.source or '<given>'} is for {cfg.model!r}, not {hand_model_name!r}")
        self.config = cfg
        self.model_name = hand_model_name
        self.kin = HandKinematics(hand_model_name, cfg.all_frames())
        self.actuated = self.kin.actuated
        self.lower = self.kin.lower.copy()
        self.upper = self.kin.upper.copy()
        calib = calibration if calibration is not None else template_calibration(hand_model_name, cfg)
        if calib.hand_model != hand_model_name:
            raise TeledexError(f"calibration is for hand model {calib.hand_model!r}, not {hand_model_name!r}")
        if {f: list(c) for f, c in calib.chains.items()} != {f: list(c) for f, c in cfg.chains.items()}:
            raise TeledexError(f"calibration keypoint chains do not match the {hand_model_name} configuration")
        self.calibration = calib
        self.human_side = calib.human_side
        self.a_align = cfg.a_align if a_align is None else float(a_align)
        self.a_couple = cfg.a_couple if a_couple is None else float(a_couple)
        self.a_smooth = cfg.a_smooth if a_smooth is None else float(a_smooth)
        self.sigma, self.tau = cfg.sigma, cfg.tau
        self.couple_exclusive_m = float(cfg.coupling.get("exclusive_m", 0.0))
        self.couple_finger_weights = np.array(
            [float(cfg.coupling.get(f"weight_{f}", 1.0)) for f in COUPLED_FINGERS], dtype=np.float64
        )
        self._finger_w_l = [float(x) for x in self.couple_finger_weights]
        # keypoints (21, 3) human canonical -> targets (K, 3) robot base: T = Lk @ p @ W^T + Dk
        lmat, dmat = calib.matrices()
        rows = cfg.keypoint_indices()
        self._Lk = np.ascontiguousarray(lmat[rows])
        self._Dk = np.ascontiguousarray(dmat[rows])
        self._Wt = np.ascontiguousarray(cfg.to_robot(self.human_side).T)
        self._sqrt_w = np.sqrt(cfg.weights_array())
        tips = {f: rows.index(TIP_INDICES[i]) for i, f in enumerate(FINGERS)}
        self.coupling = CouplingIndex(thumb=tips["thumb"], fingers=tuple(tips[f] for f in COUPLED_FINGERS))
        self._tip_rows = [tips["thumb"], *self.coupling.fingers]
        self._rho_min, self._rho_max = calib.rho_arrays()
        self._inv_range = 1.0 / (self._rho_max - self._rho_min)
        self._rho_min_l = [float(x) for x in self._rho_min]
        self._inv_range_l = [float(x) for x in self._inv_range]
        # thumb -> fingertip difference operators on the 21 keypoints and on the K target rows
        self._human_diff = np.zeros((len(COUPLED_FINGERS), NUM_KEYPOINTS))
        for i, k in enumerate(TIP_INDICES[1:]):
            self._human_diff[i, k], self._human_diff[i, TIP_INDICES[0]] = 1.0, -1.0
        self._target_diff = np.ascontiguousarray(self.coupling.difference_matrix(len(rows)))
        self._one_minus_beta = np.zeros(len(COUPLED_FINGERS))
        s = cfg.solver
        self.solver = GaussNewtonQP(
            self.kin,
            self.coupling,
            max_iter=int(max_iter if max_iter is not None else s.get("max_iter", 4)),
            tol_rad=s.get("tol_rad", 1e-3),
            damping=s.get("damping", 1e-9),
            trust_rad=s.get("trust_rad", 0.6),
            qp_eps_abs=s.get("qp_eps_abs", 1e-8),
        )
        g = cfg.guard
        self.guard = KeypointGuard(
            min_confidence=g.get("min_confidence", 0.5),
            fade_frames=int(g.get("fade_frames", 5)),
            initial=calib.static_keypoints,
        )
        self.theta0 = cfg.theta0_array(self.kin)
        # speed-adaptive smoothness: joint j of finger f gets a_smooth / (1 + (v_f / v_ref)^2), with
        # v_f a low-passed speed (m/frame) of finger f's targets
        self.speed_ref_m = float(cfg.smoothing.get("speed_ref_m", 0.0))
        self.speed_alpha = float(cfg.smoothing.get("speed_alpha", 0.5))
        self._finger_of_joint = np.array(
            [next((i for i, f in enumerate(FINGERS) if j.startswith(f)), 0) for j in self.actuated], dtype=np.int64
        )
        self._finger_rows = [
            [r for r, k in enumerate(rows) if k in cfg.chains[f]] for f in FINGERS
        ]
        # output tracker (0 = off) and how strongly an active pinch bypasses it
        tw = float(cfg.smoothing.get("tracker_w", 0.0)) if tracker_w is None else float(tracker_w)
        self.tracker: JointTracker | None = JointTracker(tw, self.lower, self.upper) if tw > 0.0 else None
        self.pinch_bypass = float(cfg.smoothing.get("pinch_bypass", 1.0))
        self._bypass = np.zeros(self.kin.n)
        self._thumb_joints = self._finger_of_joint == 0
        self._pinch_joints = [self._finger_of_joint == i + 1 for i in range(len(COUPLED_FINGERS))]
        self._y = np.zeros(self.kin.n)
        # acceleration term a_accel |theta - (2 theta(t-1) - theta(t-2))|^2 (0 = off)
        self.a_accel = float(cfg.smoothing.get("a_accel", 0.0)) if a_accel is None else float(a_accel)
        self._q_prev2 = np.zeros(self.kin.n)
        self._q_pred = np.zeros(self.kin.n)
        self._prev_targets = np.zeros((len(rows), 3))
        self._have_prev_targets = False
        self._speed = np.zeros(len(FINGERS))
        self._a_smooth_j = np.zeros(self.kin.n)
        # buffers
        self._tmp21 = np.zeros((NUM_KEYPOINTS, 3))
        self._tk = np.zeros((len(rows), 3))
        self._targets = np.zeros((len(rows), 3))
        self._dist = np.zeros(len(COUPLED_FINGERS))
        self._beta = np.zeros(len(COUPLED_FINGERS))
        self._sqrt_beta = np.zeros(len(COUPLED_FINGERS))
        self._r_human = np.zeros((len(COUPLED_FINGERS), 3))
        self._q = np.zeros(self.kin.n)
        self.last_info = RetargetInfo()
        self.frames_solved = 0
        self.frames_held = 0
        self.reset()

    # -- state -----------------------------------------------------------------------------------
    def reset(self, q_rad: np.ndarray | None = None) -> None:
        """Start over from ``q_rad`` (default: the calibration pose theta0); forget held keypoints."""
        self._q[:] = self.theta0 if q_rad is None else self.kin.clip(np.asarray(q_rad, dtype=np.float64))
        self._y[:] = self._q
        self._q_prev2[:] = self._q
        if self.tracker is not None:
            self.tracker.reset()
        self._have_prev_targets = False
        self._speed[:] = 0.0
        self.guard.reset()
        self.solver.reset()
        self.last_info = RetargetInfo()

    @property
    def q(self) -> np.ndarray:
        """The last output (actuated joints, rad; a copy; after the tracker if one is configured)."""
        return self._y.copy()

    @property
    def q_solution(self) -> np.ndarray:
        """The last QP solution before the output tracker (rad; a copy)."""
        return self._q.copy()

    @property
    def targets(self) -> np.ndarray:
        """The calibrated operator keypoints (K, 3) of the last solved frame, robot base frame (m)."""
        return self._targets.copy()

    @property
    def target_frames(self) -> tuple[str, ...]:
        return self.kin.frames

    # -- one frame ---------------------------------------------------------------------------------
    def targets_for(self, kp_clean: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Calibrated targets (K, 3) in the robot base frame for clean canonical keypoints (21, 3)."""
        o = self._targets if out is None else out
        np.dot(self._Lk, kp_clean, out=self._tk)
        np.dot(self._tk, self._Wt, out=o)
        o += self._Dk
        return o

    def step(
        self, keypoints_wrist: np.ndarray, confidence: float | np.ndarray | None = None, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Joint angles (rad, ``self.actuated`` order) for operator keypoints (21, 3) m.

        ``keypoints_wrist``: MediaPipe order, canonical wrist frame of the operator's hand
        (``calibration.human_side``); NaN allowed. ``confidence``: scalar or (21,), compared with
        the configured ``guard.min_confidence``. Returns a new array (or fills ``out``). Raises
        :class:`RetargetInfeasible` (with the QP status) if the solver fails; the state is kept.
        """
        t0 = time.perf_counter()
        clean, kstatus = self.guard.update(keypoints_wrist, confidence)
        info = self.last_info
        if clean is None or kstatus == "held":
            self.frames_held += 1
            if self.tracker is not None:
                self.tracker.hold()
            info.status, info.keypoint_status, info.iterations = "held", kstatus, 0
            info.solve_time_s = time.perf_counter() - t0
            return self._emit(out)
        targets = self.targets_for(clean)
        self._coupling_weights(clean, targets)
        a_smooth = self._smooth_weights(targets)
        pred = None
        if self.a_accel > 0.0:
            pred = self._q_pred
            np.multiply(self._q, 2.0, out=pred)
            pred -= self._q_prev2
        q = self.solver.solve(
            self._q, self._q, targets, self._sqrt_w, self._r_human, self._sqrt_beta,
            self.a_align, self.a_couple, a_smooth, q_pred=pred, a_accel=self.a_accel,
        )  # fmt: skip
        self._q_prev2[:] = self._q
        self._q[:] = q
        if self.tracker is None:
            self._y[:] = q
        else:
            self._y[:] = self.tracker.update(q, self._pinch_bypass_weights() if self.pinch_bypass > 0.0 else None)
        self.frames_solved += 1
        si = self.solver.info
        info.status, info.keypoint_status = si.status, kstatus
        info.iterations, info.qp_status, info.qp_iterations = si.iterations, si.qp_status, si.qp_iterations
        info.l_align, info.l_couple, info.l_smooth, info.cost = si.l_align, si.l_couple, si.l_smooth, si.cost
        info.beta = tuple(float(b) for b in self._beta)
        info.solve_time_s = time.perf_counter() - t0
        return self._emit(out)

    def _coupling_weights(self, clean: np.ndarray, targets: np.ndarray) -> None:
        """beta_f (from the operator's own thumb-fingertip distances) and the targets R_H,f.

        Four fingers: plain Python arithmetic is cheaper than a dozen tiny numpy calls here.
        """
        rh = self._r_human
        np.dot(self._human_diff, clean, out=rh)  # operator thumb -> fingertip vectors (4, 3)
        dist = [math.sqrt(x * x + y * y + z * z) for x, y, z in rh.tolist()]
        sig, tau = self.sigma, self.tau
        gaps = [dist[i] - self._rho_min_l[i] for i in range(4)]
        gmin = min(gaps)
        excl = self.couple_exclusive_m
        beta = self._beta
        for i in range(4):
            rho = 1.0 - gaps[i] * self._inv_range_l[i]
            z = min(60.0, max(-60.0, -sig * (rho - tau)))
            b = 1.0 / (1.0 + math.exp(z))
            if excl > 0.0:
                # the thumb pinches one finger at a time: fingers whose gap (above their
                # calibrated contact distance) exceeds the smallest one fade, e^(-excess / length)
                b *= math.exp(-(gaps[i] - gmin) / excl)
            b *= self._finger_w_l[i]
            beta[i] = b
            self._dist[i] = dist[i]
        np.sqrt(beta, out=self._sqrt_beta)
        np.dot(self._target_diff, targets, out=rh)  # calibrated thumb -> fingertip vectors
        np.subtract(1.0, beta, out=self._one_minus_beta)
        rh *= self._one_minus_beta[:, None]

    def _smooth_weights(self, targets: np.ndarray) -> float | np.ndarray:
        """The smoothness weight of this frame: constant, or per joint from its finger's speed."""
        if self.speed_ref_m <= 0.0 or self.a_smooth <= 0.0:
            return self.a_smooth
        if self._have_prev_targets:
            d = np.linalg.norm(targets - self._prev_targets, axis=1)
            for i, rows in enumerate(self._finger_rows):
                v = float(d[rows].max())
                self._speed[i] += self.speed_alpha * (v - self._speed[i])
        self._prev_targets[:] = targets
        self._have_prev_targets = True
        r = self._speed[self._finger_of_joint] / self.speed_ref_m
        np.multiply(r, r, out=self._a_smooth_j)
        self._a_smooth_j += 1.0
        np.divide(self.a_smooth, self._a_smooth_j, out=self._a_smooth_j)
        return self._a_smooth_j

    def _pinch_bypass_weights(self) -> np.ndarray:
        """(n,) in [0, 1]: per joint min(1, pinch_bypass * beta_f) for the joints of finger f
        (the thumb takes the largest beta): a closing pinch passes the tracker undelayed."""
        bp = self._bypass
        bp[:] = 0.0
        g = self.pinch_bypass
        bmax = 0.0
        for i, m in enumerate(self._pinch_joints):
            b = min(1.0, g * float(self._beta[i]))
            bp[m] = b
            bmax = max(bmax, b)
        bp[self._thumb_joints] = bmax
        return bp

    def _emit(self, out: np.ndarray | None) -> np.ndarray:
        if out is None:
            return self._y.copy()
        out[:] = self._y
        return out

    # -- evaluation helpers (benchmarks, tests) ------------------------------------------------------
    def solve_alignment(self, targets_m: np.ndarray, q_init: np.ndarray | None = None, max_iter: int = 100, tol_rad: float = 1e-7) -> np.ndarray:
        """The optimum of the alignment cost alone for ``targets_m`` (K, 3), solved to convergence.

        No coupling, no smoothness, no iteration cap worth the name; does not touch the
        retargeter's state (its own solver object).
        """
        if not hasattr(self, "_align_solver"):
            self._align_solver = GaussNewtonQP(self.kin, self.coupling, max_iter=max_iter, tol_rad=tol_rad, damping=1e-12, trust_rad=0.5)
        q0 = self.theta0 if q_init is None else q_init
        zeros = np.zeros(len(COUPLED_FINGERS))
        q = self._align_solver.solve(
            q0, q0, targets_m, self._sqrt_w, np.zeros((len(COUPLED_FINGERS), 3)), zeros, 1.0, 0.0, 0.0,
            max_iter=max_iter, tol_rad=tol_rad,
        )  # fmt: skip
        return q.copy()

    def tip_positions(self, q_rad: np.ndarray) -> np.ndarray:
        """Robot fingertip positions (5, 3) m (thumb..pinky) at ``q_rad``."""
        return self.kin.positions(np.asarray(q_rad, dtype=np.float64))[self._tip_rows].copy()

    @property
    def tip_rows(self) -> list[int]:
        return list(self._tip_rows)
