"""Opt-in: load our export with LeRobot itself (``LeRobotDataset(repo_id, root=...)``, offline) and
read every frame. Skipped when lerobot is not importable (it needs torch; not a teledex dependency)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.lerobot

W, H = 64, 48


def _img(k: int) -> np.ndarray:
    a = np.broadcast_to(20 + (k * 7) % 150 + np.linspace(0, 40, W)[None, :, None], (H, W, 3))
    return a.astype(np.uint8)


def test_lerobot_dataset_reads_every_frame(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    pytest.importorskip("torch")
    lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")

    from teledex.storage.episode import CameraSpec, EpisodeReader, EpisodeWriter
    from teledex.storage.export.lerobot import export_lerobot

    s = tmp_path / "rec" / "session_2025-03-01_00-00-00"
    s.mkdir(parents=True)
    srcs = []
    for e, n in enumerate((25, 18)):
        w = EpisodeWriter(s, s.name, e, ["cam_top", "arm"], ["a", "b", "c"], [CameraSpec("top", W, H, 30.0)],
                          {"task": f"task {e}"}, fsync=False)
        for i in range(n):
            t = 10**12 + e * 10**10 + int(round(i * 1e9 / 30))
            while not w.add_frame(t, np.array([i, e, -i], np.float32), np.zeros(3), np.array([i, 0, 1], np.float32),
                                  stamps={"cam_top": t, "arm": t}, images={"top": _img(i)}):
                pass
        srcs.append(w.close())
    root = tmp_path / "ds"
    export_lerobot([s], root, fps=30)

    ds = lerobot_dataset.LeRobotDataset("teledex/test", root=root)
    assert ds.num_episodes == 2 and len(ds) == 43 and ds.fps == 30
    k = 0
    for e, src in enumerate(srcs):
        tele = EpisodeReader(src).telemetry
        for j in range(len(tele["t_ns"])):
            item = ds[k]
            assert int(item["episode_index"]) == e and int(item["frame_index"]) == j and int(item["index"]) == k
            np.testing.assert_array_equal(item["observation.state"].numpy(), tele["qpos"][j])
            np.testing.assert_array_equal(item["action"].numpy(), tele["action"][j])
            assert item["task"] == f"task {e}"
            frame = item["observation.images.top"]
            assert tuple(frame.shape) == (3, H, W)
            got = (frame.permute(1, 2, 0).numpy() * 255).astype(int)
            assert np.abs(got - _img(j)).mean() < 4.0, (e, j)
            k += 1
    if os.environ.get("TELEDEX_LEROBOT_VERBOSE"):
        print(ds)
