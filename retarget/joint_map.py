"""Direct joint-space mapping for gloves and leader arms.

Pure functions over arrays; no device I/O. Units: robot joints in rad (m for a gripper),
glove channels in degrees.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LinearJointMap:
    """``q_robot = offset + scale * q_operator`` per joint (then the driver clamps to limits)."""

    scale: np.ndarray
    offset: np.ndarray

    @classmethod
    def identity(cls, dof: int) -> LinearJointMap:
        return cls(np.ones(dof), np.zeros(dof))

    @classmethod
    def from_lists(cls, dof: int, scale: Sequence[float], offset: Sequence[float]) -> LinearJointMap:
        s = np.asarray(scale, dtype=np.float64) if len(scale) else np.ones(dof)
        o = np.asarray(offset, dtype=np.float64) if len(offset) else np.zeros(dof)
        if s.shape != (dof,) or o.shape != (dof,):
            raise ValueError(f"scale/offset must have {dof} values")
        return cls(s, o)

    def __call__(self, q_operator: np.ndarray) -> np.ndarray:
        return self.offset + self.scale * np.asarray(q_operator, dtype=np.float64)


@dataclass(frozen=True)
class ChannelMap:
    """Robot hand joints from glove channels by linear interpolation between two calibrated ends.

    For robot joint ``j``: channel ``index[j]``; the glove value ``in_a[j]`` (deg) maps to
    ``out_a[j]`` (rad) and ``in_b[j]`` to ``out_b[j]``; values beyond the ends are held at the
    ends (no extrapolation past what was calibrated). Joints without a channel keep ``default``.
    """

    index: np.ndarray  # (J,) int channel index or -1
    in_a: np.ndarray
    in_b: np.ndarray
    out_a: np.ndarray
    out_b: np.ndarray
    default: np.ndarray

    @classmethod
    def build(
        cls,
        joint_names: Sequence[str],
        channel_names: Sequence[str],
        spec: Mapping[str, tuple[str, tuple[float, float], tuple[float, float]]],
        default_rad: np.ndarray,
    ) -> ChannelMap:
        """``spec``: joint -> (channel, (in_a_deg, in_b_deg), (out_a_rad, out_b_rad))."""
        n = len(joint_names)
        idx = np.full(n, -1, dtype=np.int64)
        in_a = np.zeros(n)
        in_b = np.ones(n)
        out_a = np.zeros(n)
        out_b = np.zeros(n)
        channels = list(channel_names)
        for j, name in enumerate(joint_names):
            if name not in spec:
                continue
            ch, (a, b), (oa, ob) = spec[name]
            idx[j] = channels.index(ch)
            in_a[j], in_b[j], out_a[j], out_b[j] = a, b, oa, ob
        return cls(idx, in_a, in_b, out_a, out_b, np.asarray(default_rad, dtype=np.float64).copy())

    def __call__(self, channels_deg: np.ndarray) -> np.ndarray:
        values = np.asarray(channels_deg, dtype=np.float64)
        out = self.default.copy()
        have = self.index >= 0
        v = values[self.index[have]]
        u = np.clip((v - self.in_a[have]) / (self.in_b[have] - self.in_a[have]), 0.0, 1.0)
        mapped = self.out_a[have] + u * (self.out_b[have] - self.out_a[have])
        finite = np.isfinite(mapped)
        sel = np.flatnonzero(have)
        out[sel[finite]] = mapped[finite]
        return out
