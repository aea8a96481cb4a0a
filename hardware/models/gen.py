"""Generate the shipped URDF files from our Python tables.

    python -m teledex.hardware.models.gen            # rewrite the files next to this module
    python -m teledex.hardware.models.gen --check    # exit 1 if a shipped file is stale

Models: ``piper``, ``linkerhand_o6_right``, ``linkerhand_o6_left`` and the combined arm+hand
models ``piper_linkerhand_o6_right`` / ``piper_linkerhand_o6_left`` (the hand's ``base`` fixed
to the Piper ``flange`` by ``hand_mount``; the Piper gripper joints are kept without geometry so
the arm still takes a 7-DoF command) used by the PyBullet world.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from teledex.hardware.models.linkerhand_l10_table import l10_spec
from teledex.hardware.models.linkerhand_l20_table import l20_spec
from teledex.hardware.models.linkerhand_o6_table import o6_spec
from teledex.hardware.models.piper_table import piper_spec
from teledex.hardware.models.urdf_spec import JointSpec, RobotSpec, to_urdf

#: Pose of the hand ``base`` frame in the Piper ``flange`` frame (m, rad): palm centre on the
#: flange axis, fingers along the flange z, palm facing flange +x.
HAND_MOUNT_XYZ_M = (0.0, 0.0, 0.0)
HAND_MOUNT_RPY_RAD = (0.0, 0.0, 0.0)

ARM_MODELS: tuple[str, ...] = ("piper",)
HAND_MODELS: tuple[str, ...] = (
    "linkerhand_o6_right",
    "linkerhand_o6_left",
    "linkerhand_l10_right",
    "linkerhand_l10_left",
    "linkerhand_l20_right",
    "linkerhand_l20_left",
)
COMBINED_MODELS: tuple[str, ...] = (
    "piper_linkerhand_o6_right",
    "piper_linkerhand_o6_left",
    "piper_linkerhand_l10_right",
    "piper_linkerhand_l10_left",
)
MODEL_NAMES: tuple[str, ...] = ARM_MODELS + HAND_MODELS + COMBINED_MODELS

MODELS_DIR = Path(__file__).resolve().parent


def combined_name(arm: str, hand: str) -> str:
    return f"{arm}_{hand}"


def _combine(arm: RobotSpec, hand: RobotSpec, name: str) -> RobotSpec:
    mount = JointSpec("hand_mount", "fixed", "flange", "base", HAND_MOUNT_XYZ_M, HAND_MOUNT_RPY_RAD)
    comment = (
        f"{arm.name} with {hand.name} mounted on the flange (fixed joint hand_mount); "
        "gripper joints kept without geometry.\n" + arm.comment + hand.comment
    )
    return RobotSpec(name, arm.links + hand.links, arm.joints + (mount,) + hand.joints, comment)


def build_spec(name: str) -> RobotSpec:
    """The model spec called ``name`` (one of :data:`MODEL_NAMES`)."""
    if name == "piper":
        return piper_spec()
    if name.startswith("linkerhand_o6_"):
        return o6_spec(name.rsplit("_", 1)[1], name)
    if name in ("linkerhand_l10_right", "linkerhand_l10_left"):
        return l10_spec(name.rsplit("_", 1)[1], name)
    if name in ("linkerhand_l20_right", "linkerhand_l20_left"):
        return l20_spec(name.rsplit("_", 1)[1], name)
    if name.startswith("piper_linkerhand_o6_"):
        side = name.rsplit("_", 1)[1]
        return _combine(piper_spec(gripper_geometry=False), o6_spec(side), name)
    if name in ("piper_linkerhand_l10_right", "piper_linkerhand_l10_left"):
        side = name.rsplit("_", 1)[1]
        return _combine(piper_spec(gripper_geometry=False), l10_spec(side), name)
    raise KeyError(f"unknown robot model {name!r} (known: {', '.join(MODEL_NAMES)})")


def generate(name: str) -> str:
    """URDF text of model ``name``."""
    return to_urdf(build_spec(name))


def write_all(out_dir: Path | None = None) -> list[Path]:
    """Write every model's ``<name>.urdf`` into ``out_dir`` (default: this package folder)."""
    d = Path(out_dir) if out_dir is not None else MODELS_DIR
    d.mkdir(parents=True, exist_ok=True)
    written = []
    for name in MODEL_NAMES:
        p = d / f"{name}.urdf"
        p.write_text(generate(name), encoding="utf-8")
        written.append(p)
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only compare with the shipped files")
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: the package folder)")
    args = ap.parse_args(argv)
    if args.check:
        d = args.out or MODELS_DIR
        stale = [
            n
            for n in MODEL_NAMES
            if not (d / f"{n}.urdf").exists() or (d / f"{n}.urdf").read_text() != generate(n)
        ]
        if stale:
            sys.stderr.write(f"stale URDF files: {', '.join(stale)}\n")
            return 1
        return 0
    write_all(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
