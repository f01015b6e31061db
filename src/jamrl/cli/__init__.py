"""The ``jamrl`` command: one module per subcommand, nothing in the library imports it.

Bad input anywhere (a ``JamrlError`` from the library, a ``UsageError`` here)
exits with code 2 and one ``error: ...`` line, never a traceback.
"""

from __future__ import annotations

import sys
from typing import Annotated

import typer

import jamrl
from jamrl.cli import attack, catalog, demo, experiments, train
from jamrl.cli.common import UsageError, console
from jamrl.errors import JamrlError

__all__ = ["UsageError", "app", "main"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="How fragile is a trained RL agent when its sensors are jammed at the worst moments?",
)


def _version(value: bool) -> None:
    if value:
        console.print(f"jamrl {jamrl.__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """jamrl: strategically-timed sensor-jamming attacks against deep-RL agents."""


app.command("attack")(attack.attack)
app.command("list")(catalog.list_)
app.command("envs")(catalog.envs)
app.command("zoo")(catalog.zoo)
app.command("train")(train.train)
app.command("train-adversary")(train.train_adversary)
app.command("demo")(demo.demo)
app.command("reproduce")(experiments.reproduce)
app.command("sweep")(experiments.sweep)


def main(argv: list[str] | None = None) -> None:
    """Entry point: bad input exits 2 with one ``error:`` line, never a traceback."""
    try:
        code = app(args=argv, standalone_mode=False)
    except typer.Exit as exc:
        code = exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        print("aborted", file=sys.stderr)
        code = 130
    except (JamrlError, ValueError) as exc:
        print(f"error: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        code = 2
    except Exception as exc:
        if not _is_usage_error(exc):
            raise
        if type(exc).__name__ == "NoArgsIsHelpError":  # bare `jamrl`: show the help
            print(exc.format_message())  # type: ignore[attr-defined]
            code = 0
        else:
            message = exc.format_message().splitlines()[0]  # type: ignore[attr-defined]
            print(f"error: {message} (see --help)", file=sys.stderr)
            code = 2
    raise SystemExit(code if isinstance(code, int) else 0)


def _is_usage_error(exc: Exception) -> bool:
    """Typer's (vendored) click usage errors: exit code 2 and a message."""
    return getattr(exc, "exit_code", None) == 2 and hasattr(exc, "format_message")
