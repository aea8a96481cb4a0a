"""``teledex record``: teleoperate and record synchronized episodes.

With a terminal: a live view (per-source rates, sync validity and max_diff, drops, disk
written, episode time) and keys - space / n end the episode early, r discards it and records
it again, q stops after saving. Without one: plain progress lines, the flags drive it. After
each episode a one-line summary; after the run a table per episode.
Exit codes: 0 ok, 2 bad preset / usage / resume mismatch, 3 device error (what was recorded
is saved first; ``teledex validate`` says what is missing).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import queue
import select
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer
from rich import box
from rich.console import Console, Group
from rich.live import Live
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from teledex.record import EpisodeResult, LiveStatus, SessionResult

__all__ = ["episode_line", "register", "run_record"]

KEYS_HELP = "keys: space/n end episode · r discard + re-record · q stop after saving · Ctrl-C = q"


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def _f(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def episode_line(r: EpisodeResult) -> str:
    """The one-line summary printed after each episode."""
    if r.status == "discarded":
        return f"{r.name} discarded after {r.duration_s:.1f} s ({r.frames} frames) - recording it again"
    stale = sum(r.stale.values())
    cams = " ".join(f"{n}={c.get('fps_measured', 0.0):.1f}fps" for n, c in r.cameras.items())
    line = (
        f"{r.name} {r.status}: {r.frames} frames in {r.duration_s:.2f} s, sync {100.0 * r.success_rate:.1f}% valid, "
        f"max_diff mean/p99/max {_f(r.max_diff_ms_mean)}/{_f(r.max_diff_ms_p99)}/{_f(r.max_diff_ms_max)} ms, "
        f"stale {stale}, inconsistent {r.inconsistent}, dropped {r.dropped_frames}, camera gaps {r.camera_gaps}"
        + (f", {cams}" if cams else "")
        + f", {_mb(r.bytes_written)}, saved in {r.save_s:.2f} s"
    )
    if r.first_invalid_frame is not None:
        line += f"; first invalid frame {r.first_invalid_frame} ({r.first_invalid_reasons})"
    if r.path:
        line += f" -> {r.path}"
    if r.error:
        line += f"; error: {r.error}"
    return line


def episodes_table(res: SessionResult) -> Table:
    t = Table(
        title=f"recorded into {escape(res.session_dir)}", title_justify="left", box=box.SIMPLE_HEAD,
        show_edge=False, collapse_padding=True,
    )
    for col, just in (
        ("episode", "left"),
        ("status", "left"),
        ("frames", "right"),
        ("s", "right"),
        ("valid", "right"),
        ("max_diff ms\nmean/p99/max", "right"),
        ("stale/\nspread", "right"),
        ("drop/\ngap", "right"),
        ("saved\nin s", "right"),
    ):
        t.add_column(col, justify=just, no_wrap=col == "episode")  # type: ignore[arg-type]
    for r in res.episodes:
        status = {"saved": "[green]saved[/green]", "discarded": "[yellow]discard[/yellow]"}.get(
            r.status, f"[red]{r.status}[/red]"
        )
        t.add_row(
            r.name.replace("episode_", ""),
            status,
            str(r.frames),
            f"{r.duration_s:.1f}",
            f"{100.0 * r.success_rate:.0f}%",
            f"{_f(r.max_diff_ms_mean)}/{_f(r.max_diff_ms_p99)}/{_f(r.max_diff_ms_max, 0)}",
            f"{sum(r.stale.values())}/{r.inconsistent}",
            f"{r.dropped_frames}/{r.camera_gaps}",
            f"{r.save_s:.2f}",
        )
    return t


def episodes_lines(res: SessionResult) -> list[str]:
    lines = [f"session {res.session_dir}: {len(res.episodes)} episode(s)"]
    for r in res.episodes:
        lines.append(
            f"  {r.name} {r.status} frames={r.frames} time_s={r.duration_s:.2f} valid={100.0 * r.success_rate:.1f}% "
            f"max_diff_ms mean={_f(r.max_diff_ms_mean)} p99={_f(r.max_diff_ms_p99)} max={_f(r.max_diff_ms_max)} "
            f"stale={sum(r.stale.values())} inconsistent={r.inconsistent} dropped={r.dropped_frames} "
            f"gaps={r.camera_gaps} control_hz={r.control.get('achieved_hz', 0.0):.1f} "
            f"jitter_p99_us={r.control.get('jitter_us_p99', 0.0):.0f} save_s={r.save_s:.2f}"
        )
    return lines


def _status_line(s: LiveStatus) -> str:
    rates = " ".join(f"{k}={v:.0f}" for k, v in s.rates_hz.items())
    valid = f"{100.0 * s.valid / s.frames:.1f}%" if s.frames else "-"
    silent = f" silent={','.join(s.operators_silent)}" if s.operators_silent else ""
    return (
        f"{s.state} ep={s.episode:06d} {s.episode_no}/{s.episodes} t={s.t_episode_s:.1f}/{s.episode_time_s:g}s "
        f"frames={s.frames} valid={valid} max_diff_ms mean={_f(s.max_diff_ms_mean)} p99={_f(s.max_diff_ms_p99)} "
        f"dropped={s.dropped_frames} gaps={s.camera_gaps} disk={_mb(s.bytes_written)} "
        f"control={s.control_hz:.1f}Hz rates_hz {rates}{silent}"
    )


def _live_view(s: LiveStatus, title: str) -> Group:
    head = Text.from_markup(
        f"[bold]{escape(title)}[/bold]  [cyan]{s.state}[/cyan]  episode {s.episode_no}/{s.episodes} "
        f"(index {s.episode})  t = {s.t_episode_s:5.1f} / {s.episode_time_s:g} s"
    )
    t = Table(show_header=True, box=None, pad_edge=False)
    t.add_column("source")
    t.add_column("rate Hz", justify="right")
    for k, v in s.rates_hz.items():
        t.add_row(k, f"{v:.1f}")
    t.add_row("control loop", f"{s.control_hz:.1f} (jitter p99 {s.control_jitter_p99_us:.0f} us)")
    for n, fps in s.camera_fps.items():
        t.add_row(f"camera {n} measured", f"{fps:.1f} fps")
    valid = f"{100.0 * s.valid / s.frames:.1f}%" if s.frames else "-"
    u = Table(show_header=False, box=None, pad_edge=False)
    u.add_column()
    u.add_column(justify="right")
    u.add_row("frames / valid", f"{s.frames} / {valid}")
    u.add_row("max_diff last / mean / p99", f"{_f(s.max_diff_ms_last)} / {_f(s.max_diff_ms_mean)} / {_f(s.max_diff_ms_p99)} ms")
    u.add_row("dropped frames / camera gaps", f"{s.dropped_frames} / {s.camera_gaps}")
    u.add_row("disk written", _mb(s.bytes_written))
    if s.operators_silent:
        u.add_row("[yellow]silent operators[/yellow]", ", ".join(s.operators_silent))
    if s.last_reasons:
        u.add_row("[yellow]last invalid[/yellow]", escape(s.last_reasons))
    return Group(head, t, u, Text(KEYS_HELP, style="dim"))


@contextlib.contextmanager
def _key_reader(commands: queue.Queue[Any], enabled: bool) -> Iterator[None]:
    """Read single keys from a TTY stdin (cbreak mode) into ``commands``; restore on exit."""
    if not enabled:
        yield
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    try:
        old = termios.tcgetattr(fd)
    except termios.error:
        yield
        return
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            r, _, _ = select.select([fd], [], [], 0.1)
            if not r:
                continue
            ch = os.read(fd, 1).decode(errors="ignore").lower()
            cmd = {" ": "end", "n": "end", "r": "discard", "q": "quit"}.get(ch)
            if cmd is not None:
                commands.put(cmd)

    tty.setcbreak(fd)
    th = threading.Thread(target=loop, name="teledex-record-keys", daemon=True)
    th.start()
    try:
        yield
    finally:
        stop.set()
        th.join(1.0)
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def run_record(
    preset: str,
    overrides: list[str],
    sim: bool,
    task: str,
    episodes: int,
    episode_time_s: float,
    reset_time_s: float,
    out: Path,
    resume: Path | None,
    sim_faults: str | None,
    physics: str,
    console: Console,
    operator_grace_s: float = 2.0,
    interactive: bool | None = None,
    assembly: str = "min_spread",
) -> SessionResult:
    """Load, check, connect, record; returns the session result (errors are raised)."""
    from teledex.hardware.errors import PresetError
    from teledex.hardware.rig import Rig
    from teledex.presets.loader import LoadedPreset, load_preset
    from teledex.record import Recorder, RecordOptions, record_rate_hz, run_session, session_cameras
    from teledex.retarget.strategy import make_strategy
    from teledex.storage.episode import check_resume, create_session

    if episodes < 1:
        raise PresetError("--episodes", "", f"must be >= 1, got {episodes}")
    if episode_time_s <= 0 or reset_time_s < 0:
        raise PresetError("--episode-time-s", "", "episode time must be > 0 and reset time >= 0")
    if assembly not in ("nearest", "min_spread"):
        raise PresetError("--sync-assembly", "", f"{assembly!r} is not allowed", ["nearest", "min_spread"])
    loaded = load_preset(preset, overrides)
    if sim_faults:
        if not sim:
            raise PresetError("--sim-faults", "", "faults can only be injected into the simulated rig: add --sim")
        from teledex.hardware.sim.faults import parse_fault_spec

        faults = parse_fault_spec(sim_faults)
        p0 = loaded.preset
        p1 = dataclasses.replace(p0, sim=dataclasses.replace(p0.sim, faults=p0.sim.faults + faults))
        loaded = LoadedPreset(preset=p1, source=loaded.source, overrides=(*loaded.overrides, f"--sim-faults {sim_faults}"))
    p = loaded.preset
    cams = session_cameras(p, sim)
    rate = record_rate_hz(p, sim)
    resolved = loaded.resolved()
    first_index = 0
    if resume is not None:
        first_index = check_resume(resume, resolved, cams, rate)
    opts = RecordOptions(
        task=task,
        episodes=episodes,
        episode_time_s=episode_time_s,
        reset_time_s=reset_time_s,
        operator_grace_s=operator_grace_s,
        assembly=assembly,  # type: ignore[arg-type]
    )
    commands: queue.Queue[Any] = queue.Queue()
    tty = console.is_terminal if interactive is None else interactive
    keys = tty and sys.stdin.isatty()

    def on_sigint(signum: int, frame: Any) -> None:
        if getattr(on_sigint, "hit", False):
            raise KeyboardInterrupt
        on_sigint.hit = True  # type: ignore[attr-defined]
        commands.put("quit")

    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, on_sigint) if main else None
    try:
        with Rig(loaded, sim=sim, physics=physics, cameras=True) as rig:
            glove = rig.operators.get("hand")
            strategy = make_strategy(
                p, rig.arm.features, rig.hand.features, getattr(glove, "channel_names", None), loaded.source
            )
            recorder = Recorder(rig, strategy, loaded, opts, sim=sim, physics=physics)
            recorder.start()  # every source delivers (else DeviceTimeout) before a session is created
            try:
                if resume is not None:
                    session_dir = resume
                else:
                    session_dir = create_session(out, info={"preset": resolved, "cameras": cams, "record_hz": rate})
                title = f"teledex record {p.name}{' --sim' if sim else ''} -> {session_dir}"
                if not tty:
                    console.print(
                        f"recording into {session_dir} (task {task!r}, {episodes} x {episode_time_s:g} s)",
                        highlight=False,
                    )
                last = [0.0]
                n_done = [0]

                def status() -> LiveStatus:
                    return recorder.status(episodes, min(n_done[0] + 1, episodes))

                if tty:
                    with _key_reader(commands, keys), Live(
                        _live_view(status(), title), console=console, refresh_per_second=4, transient=False
                    ) as live:

                        def on_event(kind: str, payload: Any) -> None:
                            if kind == "episode":
                                if payload.status != "discarded":
                                    n_done[0] += 1
                                live.console.print(escape(episode_line(payload)), highlight=False, soft_wrap=True)
                            if time.monotonic() - last[0] > 0.25 or kind != "tick":
                                last[0] = time.monotonic()
                                live.update(_live_view(status(), title))

                        result = run_session(recorder, Path(session_dir), first_index, commands, on_event)
                else:

                    def on_event(kind: str, payload: Any) -> None:
                        if kind == "episode":
                            if payload.status != "discarded":
                                n_done[0] += 1
                            console.print(episode_line(payload), highlight=False, soft_wrap=True)
                        elif kind == "episode_start":
                            console.print(f"episode_{payload:06d} recording", highlight=False)
                        elif kind == "reset":
                            console.print(f"reset: holding for {payload:g} s", highlight=False)
                        elif kind == "tick" and time.monotonic() - last[0] > 1.0:
                            last[0] = time.monotonic()
                            console.print(_status_line(status()), highlight=False, soft_wrap=True)

                    result = run_session(recorder, Path(session_dir), first_index, commands, on_event)
            finally:
                recorder.stop()
    finally:
        if old is not None:
            signal.signal(signal.SIGINT, old)
    if tty:
        console.print(episodes_table(result))
    else:
        for line in episodes_lines(result):
            console.print(line, highlight=False, soft_wrap=True)
    if result.error is not None:
        saved = [r for r in result.episodes if r.path]
        where = (
            f"; the robot was held; {saved[-1].frames} frame(s) of {saved[-1].name} saved in {saved[-1].path} "
            f"(check: teledex validate {saved[-1].path})"
            if saved
            else "; the robot was held; nothing was recorded"
        )
        raise _with_message(result.error, f"{result.error}{where}") from result.error
    return result


def _with_message(err: Exception, msg: str) -> Exception:
    """The same error class with ``msg`` (TeledexError when the class needs other arguments)."""
    from teledex.hardware.errors import TeledexError

    try:
        return type(err)(msg)
    except TypeError:
        return TeledexError(msg)


def register(app: typer.Typer) -> None:
    @app.command("record")
    def record(
        preset: str = typer.Option(..., "--preset", "-p", help="Shipped preset name or YAML path."),
        sim: bool = typer.Option(False, "--sim", help="Run every driver against its wire-level simulator."),
        task: str = typer.Option("", "--task", help="Task description stored with every episode."),
        episodes: int = typer.Option(1, "--episodes", help="Episodes to record."),
        episode_time_s: float = typer.Option(20.0, "--episode-time-s", help="Length of each episode (s)."),
        reset_time_s: float = typer.Option(2.0, "--reset-time-s", help="Pause between episodes; the robot holds (s)."),
        out: Path = typer.Option(Path("data"), "--out", help="Folder for new sessions."),
        resume: Path | None = typer.Option(None, "--resume", help="Add episodes to this session (same settings)."),
        sim_faults: str | None = typer.Option(
            None,
            "--sim-faults",
            help="Inject faults into the simulated rig, e.g. 'glove.stall@5+1.5,camera.drop=2%,glove.clock_offset@3=-200ms'.",
        ),
        set_: list[str] = typer.Option([], "--set", help="Override a preset field: dotted.path=value."),
        operator_grace_s: float = typer.Option(
            2.0, "--operator-grace-s", help="How long an operator device may go silent (robot holds) before the run stops."
        ),
        sync_assembly: str = typer.Option(
            "min_spread",
            "--sync-assembly",
            help="Frame assembly: 'min_spread' (per source the sample just before or after the camera "
            "exposure, the combination with the smallest stamp spread) or 'nearest' (the nearest sample).",
        ),
        physics: str = typer.Option("pybullet", "--physics", hidden=True, help="sim plant: pybullet | kinematic"),
    ) -> None:
        """Teleoperate and record synchronized episodes (telemetry, video, sync report per frame)."""
        console = Console()
        run_record(
            preset, set_, sim, task, episodes, episode_time_s, reset_time_s, out, resume, sim_faults, physics,
            console, operator_grace_s, assembly=sync_assembly,
        )
        sys.stdout.flush()
