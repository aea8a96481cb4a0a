"""Commands whose implementation is not in this version yet: they say so and exit 2."""

from __future__ import annotations

import typer

_PENDING = {
    "validate": "episode validation is not implemented in this version",
}


def register(app: typer.Typer, have_validate: bool) -> None:
    for name, why in _PENDING.items():
        if name == "validate" and have_validate:
            continue

        def cmd(ctx: typer.Context, _why: str = why) -> None:
            typer.echo(f"error: teledex {ctx.command.name}: {_why}", err=True)
            raise typer.Exit(2)

        app.command(
            name,
            help=f"(not available yet) {why}.",
            context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
        )(cmd)
