from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from teledex.cli import validate as validate_cli
from teledex.storage.episode import (
    CameraSpec,
    EpisodeReader,
    EpisodeWriter,
    create_session,
    sha256_file,
    writer_alive,
)
from teledex.storage.validate import repair, validate_path
from teledex.storage.video import iter_frames, probe
from teledex.sync.timesync import SyncBundle, TimeSyncManager

W, H = 64, 48
MS = 1_000_000
PERIOD = 100 * MS
N = 20
JOINTS = ["j1", "j2"]
CAM = CameraSpec("top", W, H, 10.0, K=((40.0, 0, 32), (0, 40.0, 24), (0, 0, 1)))


def _img(k: int) -> np.ndarray:
    noise = np.random.default_rng(k).integers(0, 32, size=(H, W, 3))
    return (noise + 3 * (k % 70)).astype(np.uint8)


def _record(session: Path, idx: int, fault: str | None = None) -> Path:
    """A synthetic episode assembled by TimeSyncManager: camera at t, arm samples at t-2 and t+3 ms
    (interpolated), glove at t-4 ms. ``fault``: "stale" = glove silent after frame 5 (stale from
    frame 15); "spread" = glove drops its frame-12 packet (spread 107 ms at frame 12)."""
    m = TimeSyncManager(["cam_top", "arm", "glove"], interpolate={"arm"})
    w = EpisodeWriter(
        session, session.name, idx, m.sources, JOINTS, [CAM],
        {"task": "synthetic", "sync": m.settings(), "record_hz": 10.0}, chunk_rows=8,
    )
    t0 = 10**12
    for k in range(N):
        t = t0 + k * PERIOD
        m.push("cam_top", t, k)
        m.push("arm", t - 2 * MS, np.array([k, 0.0]))
        m.push("arm", t + 3 * MS, np.array([k + 0.05, 0.0]))
        if not (fault == "stale" and k > 5) and not (fault == "spread" and k == 12):
            m.push("glove", t - 4 * MS, k)
        vals, b = m.assemble(t)
        assert w.add_frame(t, vals["arm"], np.zeros(2), vals["arm"], bundle=b, images={"top": _img(k)})
    return w.close()


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    s = create_session(tmp_path_factory.mktemp("data"))
    _record(s, 0)
    _record(s, 1, "stale")
    _record(s, 2, "spread")
    return s


def _app() -> typer.Typer:
    app = typer.Typer()
    validate_cli.register(app)

    @app.command()
    def version() -> None:  # a second command, so "validate" stays a sub-command as in teledex
        pass

    return app


def _run(*args: str) -> tuple[int, str]:
    res = CliRunner().invoke(_app(), ["validate", *args])
    out = res.output + (res.stderr if res.stderr_bytes is not None else "")
    return res.exit_code, out


def _copy_good(session: Path, tmp_path: Path) -> Path:
    dst = tmp_path / session.name / "episode_000000"
    shutil.copytree(session / "episode_000000", dst)
    return dst


def _rehash(ep: Path, name: str) -> None:
    man = json.loads((ep / "manifest.json").read_text())
    man["files"][name] = {"size": (ep / name).stat().st_size, "sha256": sha256_file(ep / name)}
    (ep / "manifest.json").write_text(json.dumps(man))


# -- good data ---------------------------------------------------------------------------


def test_good_episode_validates(session: Path, tmp_path: Path) -> None:
    ep = session / "episode_000000"
    rep = validate_path(ep)
    assert rep.ok, [str(p) for p in rep.all_problems()]
    e = rep.episodes[0]
    assert e.complete and e.frames == N and e.cameras["top"]["decoded"] == N
    assert e.sync is not None and e.sync.success_rate == 1.0
    # arm brackets t-2..t+3 and glove at t-4: spread exactly 7 ms on every frame
    assert e.sync.max_diff_ms_mean == pytest.approx(7.0)
    assert e.sync.max_diff_ms_p99 == pytest.approx(7.0) and e.sync.max_diff_ms_max == pytest.approx(7.0)
    out_json = tmp_path / "r.json"
    code, out = _run(str(ep), "--json", str(out_json))
    assert code == 0, out
    assert "episode_000000" in out and "1 of 1 episode(s) valid" in out
    data = json.loads(out_json.read_text())
    assert data["ok"] is True and data["episodes"][0]["sync"]["success_rate"] == 1.0


def test_session_folder_reports_each_episode(session: Path) -> None:
    rep = validate_path(session.parent)
    assert [Path(e.path).name for e in rep.episodes] == ["episode_000000", "episode_000001", "episode_000002"]
    assert [e.ok for e in rep.episodes] == [True, False, False]
    code, out = _run(str(session))
    assert code == 1 and "1 of 3 episode(s) valid" in out


# -- each fault: exit 1, episode and first bad frame named --------------------------------


def test_stale_source(session: Path) -> None:
    code, out = _run(str(session / "episode_000001"))
    assert code == 1
    assert f"{session.name}/episode_000001: frame 15: sync invalid: stale:glove" in out
    rep = validate_path(session / "episode_000001")
    s = rep.episodes[0].sync
    assert s is not None and s.stale_by_source == {"glove": 5} and s.freshness_failures == 5
    assert s.first_invalid_frame == 6  # spread > 100 ms once the glove goes silent


def test_over_tolerance_frame(session: Path) -> None:
    code, out = _run(str(session / "episode_000002"))
    assert code == 1
    assert f"{session.name}/episode_000002: frame 12: sync invalid: spread>100ms" in out
    s = validate_path(session / "episode_000002").episodes[0].sync
    assert s is not None and s.consistency_failures == 1 and s.valid == N - 1
    assert s.max_diff_ms_max == pytest.approx(7.0)  # stats over valid frames only


def test_corrupted_npz(session: Path, tmp_path: Path) -> None:
    ep = _copy_good(session, tmp_path)
    data = bytearray((ep / "telemetry.npz").read_bytes())
    for i in range(200, 260):
        data[i] ^= 0xFF
    (ep / "telemetry.npz").write_bytes(bytes(data))
    code, out = _run(str(ep))
    assert code == 1
    assert "episode_000000: frame 0: telemetry.npz" in out and "unreadable" in out
    assert "sha256" in out


def test_missing_mp4(session: Path, tmp_path: Path) -> None:
    ep = _copy_good(session, tmp_path)
    (ep / "cam_top.mp4").unlink()
    code, out = _run(str(ep))
    assert code == 1
    assert "episode_000000: frame 0: cam_top.mp4 missing" in out


def test_truncated_mp4(session: Path, tmp_path: Path) -> None:
    ep = _copy_good(session, tmp_path)
    data = (ep / "cam_top.mp4").read_bytes()
    (ep / "cam_top.mp4").write_bytes(data[: len(data) // 2])
    n = probe(ep / "cam_top.mp4").frames
    assert 0 <= n < N
    code, out = _run(str(ep))
    assert code == 1
    assert f"episode_000000: frame {n}: cam_top.mp4 decodes {n} frames, telemetry has {N} rows" in out


def test_frame_count_mismatch(session: Path, tmp_path: Path) -> None:
    ep = _copy_good(session, tmp_path)
    with np.load(ep / "telemetry.npz") as z:
        tele = {k: z[k][:17] for k in z.files}
    np.savez(ep / "telemetry.npz", **tele)
    _rehash(ep, "telemetry.npz")  # the files are intact; only the counts disagree
    code, out = _run(str(ep))
    assert code == 1
    assert f"episode_000000: frame 17: cam_top.mp4 decodes {N} frames, telemetry has 17 rows" in out
    assert "sha256" not in out


def test_valid_flag_is_rechecked_from_stamps(tmp_path: Path) -> None:
    w = EpisodeWriter(tmp_path, "s", 0, ["a", "b"], JOINTS, [], {"sync": {"freshness_s": 1.0, "tolerance_ms": 100.0}})
    for k in range(5):
        t = 10**12 + k * PERIOD
        b_ns = t - (2000 * MS if k == 3 else 1 * MS)
        lie = SyncBundle(t, True, 1.0, {"a": t, "b": b_ns})  # claims valid, and 1 ms
        w.add_frame(t, np.zeros(2), np.zeros(2), np.zeros(2), bundle=lie)
    rep = validate_path(w.close())
    texts = [str(p) for p in rep.all_problems()]
    assert any("frame 3: stored max_diff 1.000 ms is below" in t for t in texts), texts
    assert any("frame 3: marked valid but stale:b" in t for t in texts), texts
    assert any("frame 3: marked valid but spread" in t for t in texts), texts


def test_usage_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, session: Path) -> None:
    code, out = _run(str(tmp_path / "nope"))
    assert code == 2 and "no such file" in out
    (tmp_path / "empty").mkdir()
    code, out = _run(str(tmp_path / "empty"))
    assert code == 1 and "no episode" in out
    real = validate_cli.importlib.util.find_spec
    monkeypatch.setattr(
        validate_cli.importlib.util, "find_spec", lambda name, *a: None if name == "matplotlib" else real(name, *a)
    )
    code, out = _run(str(session / "episode_000000"), "--plot", str(tmp_path / "p.png"))
    assert code == 2 and "matplotlib" in out and not (tmp_path / "p.png").exists()


def test_plot(session: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    code, out = _run(str(session), "--plot", str(tmp_path / "p.png"))
    assert code == 1 and (tmp_path / "p.png").stat().st_size > 1000


# -- crash and repair --------------------------------------------------------------------

WRITER = r"""
import os, sys, time
import numpy as np
from teledex.storage.episode import CameraSpec, EpisodeWriter

out = sys.argv[1]
w = EpisodeWriter(out, "sess", 0, ["cam_top", "arm"], ["j1", "j2"], [CameraSpec("top", 64, 48, 10.0)],
                  {"task": "kill me"}, chunk_rows=10)
print("pids", os.getpid(), w.encoders["top"].pid, flush=True)
t0 = time.monotonic_ns()
for k in range(100000):
    t = t0 + k * 100_000_000
    img = (np.random.default_rng(k).integers(0, 32, size=(48, 64, 3)) + 3 * (k % 70)).astype(np.uint8)
    while not w.add_frame(t, np.full(2, k), np.zeros(2), np.zeros(2), stamps={"cam_top": t, "arm": t - 1000},
                          images={"top": img}):
        time.sleep(0.005)
    if (k + 1) % 10 == 0:
        deadline = time.monotonic() + 10
        while w.chunks_written < (k + 1) // 10 and time.monotonic() < deadline:
            time.sleep(0.002)
        while w.encoders["top"].backlog() and time.monotonic() < deadline:
            time.sleep(0.002)
        print("chunks", w.chunks_written, flush=True)
    time.sleep(0.002)
"""


def _crash_writer(out: Path, chunks: int, kill_encoder: bool) -> Path:
    """Run a writer in a subprocess and SIGKILL it (and optionally its encoder) mid-episode."""
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(out)], stdout=subprocess.PIPE, text=True,
    )
    lines: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line.strip())

    threading.Thread(target=pump, daemon=True).start()
    try:
        first = lines.get(timeout=60).split()
        assert first[0] == "pids", first
        writer_pid, encoder_pid = int(first[1]), int(first[2])
        deadline = time.monotonic() + 60
        while True:
            line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            if line == f"chunks {chunks}":
                break
        os.kill(writer_pid, signal.SIGKILL)
        if kill_encoder:
            os.kill(encoder_pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    partial = out / "episode_000000.partial"
    deadline = time.monotonic() + 30  # an orphaned encoder finishes its file, then lets go
    while writer_alive(partial):
        assert time.monotonic() < deadline, "encoder still holds the episode lock"
        time.sleep(0.05)
    return partial


@pytest.mark.parametrize("kill_encoder", [False, True], ids=["writer-killed", "writer-and-encoder-killed"])
def test_sigkill_then_repair(tmp_path: Path, kill_encoder: bool) -> None:
    out = tmp_path / "sess"
    out.mkdir()
    partial = _crash_writer(out, chunks=4, kill_encoder=kill_encoder)
    assert partial.is_dir() and not (out / "episode_000000").exists()
    code, text = _run(str(out))
    assert code == 1
    assert "sess/episode_000000.partial: frame" in text and "incomplete" in text
    assert "missing: telemetry.npz, manifest.json" in text
    r = EpisodeReader(partial)
    rows = r.n_frames
    assert rows >= 40 and rows % 10 == 0
    video = probe(partial / "cam_top.mp4").frames
    assert video > 0

    code, text = _run(str(out), "--repair")
    assert code == 0, text
    assert "repaired" in text
    final = out / "episode_000000"
    assert final.is_dir() and not partial.exists()
    rep = validate_path(final)
    assert rep.ok, [str(p) for p in rep.all_problems()]
    kept = rep.episodes[0].frames
    assert kept == min(rows, video) and kept > 0
    ep = EpisodeReader(final)
    assert ep.complete and ep.manifest is not None and ep.manifest["repaired"] is True
    assert ep.metadata["timesteps"] == kept and ep.metadata["repaired"]["rows_found"] == rows
    np.testing.assert_array_equal(ep.telemetry["qpos"][:, 0], np.arange(kept))
    # frame k still belongs to row k after the repair (mean level encodes k), pts = k
    levels = [int(round((float(f.mean()) - 15.5) / 3)) for f in iter_frames(final / "cam_top.mp4")]
    assert levels == list(range(kept))
    import av

    with av.open(str(final / "cam_top.mp4")) as ic:
        assert [f.pts for f in ic.decode(ic.streams.video[0])] == list(range(kept))
    assert not (final / "telemetry.chunks").exists() and not (final / ".writer.lock").exists()


def test_repair_leaves_live_writer_alone(tmp_path: Path) -> None:
    w = EpisodeWriter(tmp_path, "s", 0, ["a"], JOINTS, [], chunk_rows=2)
    for k in range(4):
        w.add_frame(10**9 + k, np.zeros(2), np.zeros(2), np.zeros(2), stamps={"a": 10**9 + k})
    res = repair(tmp_path)
    assert len(res) == 1 and not res[0].ok and "live process" in str(res[0].error)
    assert "still being written" in str(validate_path(tmp_path).all_problems()[0])
    w.abandon()
    res = repair(tmp_path)
    assert res[0].ok and res[0].frames_kept == 4
    assert validate_path(tmp_path / "episode_000000").ok
    assert repair(tmp_path) == []
