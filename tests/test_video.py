from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest

from teledex.storage.video import (
    VideoEncoder,
    count_frames,
    iter_frames,
    probe,
    read_frame,
    remux_prefix,
    transcode_prefix,
)

W, H = 64, 48


def _img(k: int) -> np.ndarray:
    """A noisy frame (so it does not compress to nothing) whose mean brightness encodes k."""
    noise = np.random.default_rng(k).integers(0, 32, size=(H, W, 3))
    return (noise + 3 * k).astype(np.uint8)


def _level(img: np.ndarray) -> int:
    return int(round((float(img.mean()) - 15.5) / 3))


@pytest.fixture(scope="module")
def encoded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    path = tmp_path_factory.mktemp("vid") / "cam_top.mp4"
    enc = VideoEncoder(path, W, H, 30, name="top", queue_frames=64)
    for k in range(40):
        assert enc.put(_img(k))
    stats = enc.close()
    return path, stats


def test_encode_roundtrip(encoded: tuple[Path, object]) -> None:
    path, stats = encoded
    assert stats.frames_written == 40 and stats.frames_put == 40 and stats.dropped == 0  # type: ignore[attr-defined]
    assert stats.error is None  # type: ignore[attr-defined]
    p = probe(path)
    assert p.frames == 40 and p.error is None
    assert (p.width, p.height, p.codec, p.pix_fmt) == (W, H, "h264", "yuv420p")
    assert p.fps == pytest.approx(30.0)
    assert count_frames(path) == 40
    # frame k <-> put k, in order
    assert [_level(f) for f in iter_frames(path)] == list(range(40))
    assert _level(read_frame(path, 17)) == 17
    with pytest.raises(IndexError):
        read_frame(path, 40)


def test_constant_frame_rate_pts(encoded: tuple[Path, object]) -> None:
    import av

    path, _ = encoded
    with av.open(str(path)) as ic:
        st = ic.streams.video[0]
        assert st.time_base.numerator == 1 and st.time_base.denominator == 30
        pts = [f.pts for f in ic.decode(st)]
    assert pts == list(range(40))


def test_truncated_file_decodes_a_prefix(encoded: tuple[Path, object], tmp_path: Path) -> None:
    path, _ = encoded
    data = path.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) * 6 // 10])
    p = probe(cut)
    assert 0 < p.frames < 40
    assert [_level(f) for f in iter_frames(cut)] == list(range(p.frames))
    # re-encode that prefix into a clean file
    fixed = tmp_path / "fixed.mp4"
    n = transcode_prefix(cut, fixed, p.frames - 1, 30)
    assert n == p.frames - 1
    q = probe(fixed)
    assert q.frames == n and q.error is None
    garbage = tmp_path / "garbage.mp4"
    garbage.write_bytes(b"\0" * 1000)
    assert probe(garbage).frames == 0 and probe(garbage).error
    assert probe(tmp_path / "nope.mp4").error == "file missing"


def test_put_never_blocks_and_counts_drops(tmp_path: Path) -> None:
    enc = VideoEncoder(tmp_path / "d.mp4", W, H, 30, queue_frames=4)
    assert enc.pid is not None
    os.kill(enc.pid, signal.SIGSTOP)  # freeze the encoder: the ring must fill up
    try:
        results = [enc.put(_img(k)) for k in range(10)]
    finally:
        os.kill(enc.pid, signal.SIGCONT)
    assert results == [True] * 4 + [False] * 6
    assert not enc.has_space() or enc.backlog() < 4
    stats = enc.close()
    assert stats.frames_put == 4 and stats.dropped == 6 and stats.frames_written == 4
    assert stats.ring_high_water == 4
    assert [_level(f) for f in iter_frames(tmp_path / "d.mp4")] == [0, 1, 2, 3]


def test_bad_input(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="even"):
        VideoEncoder(tmp_path / "x.mp4", 63, 48, 30)
    enc = VideoEncoder(tmp_path / "y.mp4", W, H, 30, name="wrist")
    with pytest.raises(ValueError, match="wrist"):
        enc.put(np.zeros((H, W), np.uint8))
    enc.close()
    with pytest.raises(RuntimeError):
        enc.put(_img(0))
    with pytest.raises(OSError, match="no_such_dir"):
        VideoEncoder(tmp_path / "no_such_dir" / "z.mp4", W, H, 30)


def test_remux_prefix(encoded: tuple[Path, object], tmp_path: Path) -> None:
    import av

    path, _ = encoded
    dst = tmp_path / "r.mp4"
    assert remux_prefix(path, dst, 25, 30) == 25
    assert probe(dst).frames == 25 and probe(dst).error is None
    assert [_level(f) for f in iter_frames(dst)] == list(range(25))
    with av.open(str(dst)) as ic:
        assert [f.pts for f in ic.decode(ic.streams.video[0])] == list(range(25))
