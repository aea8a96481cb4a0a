"""``teledex presets list|show``."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.table import Table

from teledex.presets.loader import load_preset, preset_yaml, shipped_presets


def _cameras(p: object) -> str:
    cams = getattr(p, "cameras", {})
    return ", ".join(f"{k} ({v.type} {v.width}x{v.height}@{v.fps})" for k, v in cams.items()) or "-"


def register(app: typer.Typer) -> None:
    presets_app = typer.Typer(help="List and show the shipped hardware presets.", no_args_is_help=True)
    app.add_typer(presets_app, name="presets")

    @presets_app.command("list")
    def list_cmd() -> None:
        """Name, arm, hand, operator devices, cameras and control mode of every shipped preset."""
        table = Table(title="teledex presets")
        for col in ("name", "arm", "hand", "operator", "cameras", "mode"):
            table.add_column(col, no_wrap=col in ("name", "arm", "operator"))
        for name in shipped_presets():
            p = load_preset(name).preset
            ops = [o.type for o in (p.operator.arm, p.operator.hand) if o is not None]
            hand = f"{p.hand.type} {getattr(p.hand, 'model', '')} {getattr(p.hand, 'side', '')}".strip()
            table.add_row(
                name, p.arm.type, hand, ", ".join(ops) or "-", _cameras(p),
                f"{p.control.mode} @ {p.control.rate_hz:g} Hz",
            )
        console = Console()
        if not console.is_terminal:
            console.width = max(console.width, 120)
        console.print(table)

    @presets_app.command("show")
    def show_cmd(
        preset: str = typer.Argument(..., help="A shipped preset name or a path to a YAML file."),
        set_: list[str] = typer.Option([], "--set", help="Override a field: dotted.path=value (repeatable)."),
    ) -> None:
        """The resolved preset (after overrides) as YAML."""
        typer.echo(preset_yaml(load_preset(preset, set_)), nl=False)
