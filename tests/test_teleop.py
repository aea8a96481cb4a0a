"""End to end: shipped presets through the real drivers against the wire-level simulators."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from teledex.cli.app import run
from teledex.hardware.errors import DeviceTimeout
from teledex.hardware.rig import Rig
from teledex.presets import load_preset, shipped_presets
from teledex.retarget.strategy import make_strategy
from teledex.teleop import TeleopSession, TickResult


def _session(rig: Rig) -> TeleopSession:
    p = rig.loaded.preset
    glove = rig.operators.get("hand")
    strat = make_strategy(
        p, rig.arm.features, rig.hand.features, getattr(glove, "channel_names", None), calibration=rig.calibration
    )
    return TeleopSession(rig, strat, p.control.rate_hz)


@pytest.mark.parametrize("name", shipped_presets())
def test_every_shipped_preset_runs_a_few_ticks_in_sim(name: str) -> None:
    loaded = load_preset(name)
    with Rig(loaded, sim=True) as rig:
        session = _session(rig)
        for _ in range(30):
            session.loop.wait()
            res = session.tick()
        for g, dev in rig.robot.items():
            assert res.applied[g].q.shape == (dev.features.dof,)
            assert np.all(res.applied[g].q >= dev.features.lower - 1e-9)
            assert np.all(res.applied[g].q <= dev.features.upper + 1e-9)
        s = session.summary()
        assert s.frames.get("operator.arm", 0) > 0 or "arm" not in rig.operators
        assert s.frames.get("operator.hand", 0) > 0 or "hand" not in rig.operators


@pytest.mark.slow
def test_teleop_10s_follows_the_operators_with_bounded_error() -> None:
    loaded = load_preset("piper_o6")
    with Rig(loaded, sim=True) as rig:
        session = _session(rig)
        last = {}

        def on_tick(res: TickResult) -> None:
            last["res"] = res
            if res.intents.get("arm") is not None:
                last["leader"] = res.intents["arm"]

        summary = session.run(10.0, None, on_tick)
        # at the end the robot holds; let it settle, then it must sit where it was last commanded
        time.sleep(0.5)
        res = last["res"]
        for g, dev in rig.robot.items():
            q = dev.read().q
            err = np.abs(q - res.applied[g].q)
            # the hand may be closed on the bottle at t = 10 s (the clip grasps at 6-14 s): contact
            # keeps its fingers short of the command, so it gets a wider bound than the free arm
            tol = np.where(np.asarray(dev.features.units) == "m", 0.004, np.deg2rad(3.0 if g == "arm" else 10.0))
            assert np.all(err < tol), (g, err)
        # the arm followed the leader: the last command is the leader's last target (within one step limit)
        leader = last["leader"].joint_targets["arm"]
        np.testing.assert_allclose(res.applied["arm"].q, leader, atol=0.05)
    track = {t.group: t for t in summary.tracking}
    assert track["arm"].p99 < 10.0  # deg: 100 Hz commands of a smooth clip
    assert track["hand"].p99 < 30.0
    assert summary.loop.ticks > 500
    assert summary.frames["operator.arm"] > 500 and summary.frames["operator.hand"] > 500
    # the arm moved: the clip reaches far from home
    assert track["arm"].max > 0.0


def test_stale_operator_stops_with_device_timeout_and_holds() -> None:
    loaded = load_preset("piper_o6")
    with Rig(loaded, sim=True, physics="kinematic") as rig:
        session = _session(rig)
        for _ in range(10):
            session.loop.wait()
            session.tick()
        glove_sim = next(s for s in rig.backend.simulators() if type(s).__name__ == "GloveSimulator")
        glove_sim.stop()
        held = threading.Event()
        orig = rig.hold

        def hold() -> None:
            held.set()
            orig()

        rig.hold = hold  # type: ignore[method-assign]
        with pytest.raises(DeviceTimeout) as ei:
            session.run(5.0)
        assert "glove" in str(ei.value)
        assert held.is_set()


def test_cli_teleop_kinematic_short_run(capsys: pytest.CaptureFixture[str]) -> None:
    code = run(["teleop", "--preset", "piper_o6", "--sim", "--duration", "1.5", "--physics", "kinematic"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "rate_hz=" in out and "tracking arm" in out and "frames:" in out


@pytest.mark.slow
def test_ctrl_c_holds_and_closes_cleanly() -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "teledex.cli.app", "teleop", "--preset", "piper_o6", "--sim", "--physics", "kinematic"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    assert proc.stdout is not None
    deadline = time.monotonic() + 60
    line = ""
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("t="):
            break
    assert line.startswith("t="), "teleop never reported a running loop"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "rate_hz=" in out and "tracking arm" in out
