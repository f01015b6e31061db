"""The ``jamrl`` command: one module per subcommand, nothing in the library imports it.

Bad input anywhere (a ``JamrlError`` from the library, a ``UsageError`` here)
exits with code 2 and one ``error: ...`` line, never a traceback; any other
exception is one ``error:`` line too, with exit code 1. ``jamrl --debug ...``
shows the full traceback instead. A ``JamrlWarning`` is one ``warning: ...``
line on stderr, each message once a run.
"""

from __future__ import annotations

import sys
import traceback
import warnings
from collections.abc import Callable
from typing import Annotated, Any

import typer

import jamrl
from jamrl.cli import attack, catalog, common, demo, experiments, harden, timings, train
from jamrl.cli.common import UsageError, console
from jamrl.errors import JamrlError, JamrlWarning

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
    debug: Annotated[
        bool, typer.Option("--debug", help="Show the full traceback of an error.")
    ] = False,
) -> None:
    """jamrl: strategically-timed sensor-jamming attacks against deep-RL agents."""
    common.DEBUG = debug


app.command("attack")(attack.attack)
app.command("list")(catalog.list_)
app.command("envs")(catalog.envs)
app.command("zoo")(catalog.zoo)
app.command("train")(train.train)
app.command("train-adversary")(train.train_adversary)
app.command("harden")(harden.harden)
app.command("demo")(demo.demo)
app.command("reproduce")(experiments.reproduce)
app.command("sweep")(experiments.sweep)
app.command("timings")(timings.timings)


def main(argv: list[str] | None = None) -> None:
    """Entry point: bad input exits 2 with one ``error:`` line, never a traceback."""
    common.DEBUG = False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", JamrlWarning)  # each message once: see _one_line
            warnings.showwarning = _one_line(warnings.showwarning)
            code = app(args=argv, standalone_mode=False)
    except typer.Exit as exc:
        code = exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        print("aborted", file=sys.stderr)
        code = 130
    except (JamrlError, ValueError) as exc:
        _report(exc)
        code = 2
    except OSError as exc:  # an output path that cannot be written, a file that vanished
        _report(exc, _os_message(exc))
        code = 2
    except Exception as exc:
        if not _is_usage_error(exc):
            _report(exc, f"{type(exc).__name__}: {exc} (jamrl --debug ... shows the traceback)")
            code = 1
        elif type(exc).__name__ == "NoArgsIsHelpError":  # bare `jamrl`: show the help
            print(exc.format_message())  # type: ignore[attr-defined]
            code = 0
        else:
            message = exc.format_message().splitlines()[0]  # type: ignore[attr-defined]
            print(f"error: {message} (see --help)", file=sys.stderr)
            code = 2
    raise SystemExit(code if isinstance(code, int) else 0)


def _one_line(show: Callable[..., Any]) -> Callable[..., Any]:
    """``warnings.showwarning`` printing a ``JamrlWarning`` as one ``warning:`` line, once."""
    seen: set[str] = set()

    def show_warning(message: Any, category: type[Warning], *args: Any, **kwargs: Any) -> None:
        if not issubclass(category, JamrlWarning):
            show(message, category, *args, **kwargs)
            return
        text = " ".join(str(message).split())
        if text not in seen:
            seen.add(text)
            print(f"warning: {text}", file=sys.stderr)

    return show_warning


def _report(exc: BaseException, message: str | None = None) -> None:
    """One ``error:`` line on stderr, or the whole traceback under ``--debug``."""
    if common.DEBUG:
        traceback.print_exception(exc)
        return
    text = message if message is not None else str(exc.args[0] if exc.args else exc)
    print(f"error: {' '.join(text.split())}", file=sys.stderr)


def _os_message(exc: OSError) -> str:
    path = f"{exc.filename}: " if exc.filename is not None else ""
    return f"{path}{exc.strerror or exc}"


def _is_usage_error(exc: Exception) -> bool:
    """Typer's (vendored) click usage errors: exit code 2 and a message."""
    return getattr(exc, "exit_code", None) == 2 and hasattr(exc, "format_message")
