"""``teledex export lerobot|hdf5`` and the ``validate --format lerobot`` runner.

Exit codes: 0 ok, 1 a source episode (or the dataset) is bad - the episode and frame are
named, 2 usage (bad option, output exists without --append, --append to a dataset whose fps /
features / cameras differ).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape

__all__ = ["register", "run_lerobot_validate"]

export_app = typer.Typer(
    name="export",
    help="Export recorded episodes as a LeRobot v3.0 dataset or ALOHA / robomimic HDF5.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def register(app: typer.Typer) -> None:
    """Add the ``export`` command group (``export lerobot``, ``export hdf5``) to the teledex app."""
    app.add_typer(export_app, name="export")


def _consoles() -> tuple[Console, Console]:
    out = Console(highlight=False, soft_wrap=True, width=None if sys.stdout.isatty() else 120)
    err = Console(stderr=True, highlight=False, soft_wrap=True)
    return out, err


def _usage(err: Console, msg: str) -> typer.Exit:
    err.print(f"error: {escape(msg)}")
    return typer.Exit(2)


@export_app.command("lerobot", help="Export episodes / sessions as a LeRobot v3.0 dataset (parquet + mp4).")
def lerobot_command(
    paths: Annotated[list[Path], typer.Argument(help="Episodes, sessions or folders of sessions.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Dataset root to write.")],
    fps: Annotated[int | None, typer.Option("--fps", help="Dataset rate, Hz (default: the record rate).")] = None,
    codec: Annotated[str | None, typer.Option("--codec", help="h264 (default) or av1 for re-encoded video.")] = None,
    append: Annotated[bool, typer.Option("--append", help="Add episodes to an existing dataset.")] = False,
    allow_gaps: Annotated[
        bool, typer.Option("--allow-gaps", help="Repeat the nearest frame where none is within half a period.")
    ] = False,
    task: Annotated[str | None, typer.Option("--task", help="Task string for every episode (default: recorded).")] = None,
    crf: Annotated[int | None, typer.Option("--crf", help="Re-encode quality (h264 default 23, av1 30).")] = None,
    preset: Annotated[str | None, typer.Option("--preset", help="Encoder speed preset (x264 default veryfast).")] = None,
    reencode: Annotated[bool, typer.Option("--reencode", help="Re-encode video even where a remux is possible.")] = False,
) -> None:
    from teledex.storage.export import AppendMismatch
    from teledex.storage.export.lerobot import EpisodeExport, export_lerobot

    console, err = _consoles()
    if codec is not None and codec not in ("h264", "av1"):
        raise _usage(err, f"--codec must be h264 or av1, got {codec!r}")
    if fps is not None and fps <= 0:
        raise _usage(err, f"--fps must be > 0, got {fps}")

    def show(e: EpisodeExport) -> None:
        vids = ", ".join(f"{c}: {m}" for c, m in e.video.items()) or "no video"
        gaps = f", {e.gaps} gap(s) filled" if e.gaps else ""
        console.print(f"episode {e.episode_index:6d} <- {escape(e.source)}: {e.frames} frames ({vids}{gaps})")

    try:
        res = export_lerobot(paths, out, fps=fps, codec=codec, append=append, allow_gaps=allow_gaps, task=task,
                             crf=crf, preset=preset, reencode=reencode, progress=show)
    except AppendMismatch as e:
        raise _usage(err, str(e)) from e
    rate = res.frames_added / res.seconds if res.seconds > 0 else 0.0
    verb = "appended to" if res.appended else "wrote"
    console.print(
        f"{verb} {escape(str(res.root))}: {len(res.episodes)} episode(s), {res.frames_added} frames at {res.fps} fps "
        f"({res.codec}); dataset now {res.total_episodes} episode(s), {res.total_frames} frames; "
        f"{res.seconds:.1f} s ({rate:.0f} frames/s)"
    )


@export_app.command("hdf5", help="Export episodes / sessions as HDF5 (ALOHA/ACT per-episode files, or robomimic).")
def hdf5_command(
    paths: Annotated[list[Path], typer.Argument(help="Episodes, sessions or folders of sessions.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (robomimic: folder or .hdf5 file).")],
    layout: Annotated[str, typer.Option("--layout", help="aloha (default) or robomimic.")] = "aloha",
    append: Annotated[bool, typer.Option("--append", help="Add episodes to an existing export.")] = False,
    gzip: Annotated[bool, typer.Option("--gzip", help="gzip-compress the image datasets.")] = False,
    task: Annotated[str | None, typer.Option("--task", help="Task string for every episode.")] = None,
) -> None:
    from teledex.storage.export import AppendMismatch
    from teledex.storage.export.hdf5 import LAYOUTS, export_hdf5

    console, err = _consoles()
    if layout not in LAYOUTS:
        raise _usage(err, f"--layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")

    def show(source: str, index: int, frames: int) -> None:
        console.print(f"episode {index:6d} <- {escape(source)}: {frames} frames")

    try:
        res = export_hdf5(paths, out, layout=layout, append=append, compression="gzip" if gzip else None,
                          task=task, progress=show)
    except AppendMismatch as e:
        raise _usage(err, str(e)) from e
    where = res.files[0].parent if layout == "aloha" and res.files else (res.files[0] if res.files else out)
    console.print(
        f"wrote {len(res.episodes)} episode(s), {res.frames} frames ({layout}) to {escape(str(where))} "
        f"in {res.seconds:.1f} s"
    )


def run_lerobot_validate(path: Path, json_out: Path | None = None) -> int:
    """``teledex validate --format lerobot PATH``: print the violations; 0 valid, 1 not, 2 usage."""
    from teledex.storage.export.lerobot_validate import validate_lerobot

    console, err = _consoles()
    if not path.exists():
        err.print(f"error: {escape(str(path))}: no such file or directory")
        return 2
    if not path.is_dir():
        err.print(f"error: {escape(str(path))}: not a dataset folder")
        return 2
    rep = validate_lerobot(path)
    if json_out is not None:
        json_out.write_text(json.dumps(rep.to_dict(), indent=2) + "\n")
    if rep.ok:
        console.print(
            f"{escape(str(path))}: valid LeRobot v3.0 dataset: {rep.episodes} episode(s), {rep.frames} frames, "
            f"{rep.data_files} data file(s), {rep.video_files} video file(s)"
        )
        return 0
    first = rep.first
    assert first is not None
    console.print(f"[red]first violation[/red] {escape(str(first))}")
    for v in rep.violations[1:]:
        console.print(f"[red]violation[/red] {escape(str(v))}")
    more = " (stopped early)" if rep.truncated else ""
    console.print(f"{escape(str(path))}: {len(rep.violations)} violation(s){more}")
    return 1
