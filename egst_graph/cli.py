"""The ``egst`` command line: a thin typer layer over the library (imports stay inside commands)."""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="EGST-Graph: ultrasonic SLAM.")


@app.callback()
def main() -> None:
    """EGST-Graph: ultrasonic SLAM (simulate, train, map, evaluate, live)."""


def fail(message: str) -> None:
    """Print a clear error for the user and exit 2: no traceback for bad input."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(2)


@app.command()
def version() -> None:
    """Print the version."""
    from egst_graph import __version__

    typer.echo(__version__)
