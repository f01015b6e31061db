"""What every ``jamrl`` subcommand shares: the consoles, the usage error, small checks."""

from __future__ import annotations

import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from jamrl.errors import JamrlError

console = Console()
err = Console(stderr=True)
DEBUG = False
"""``jamrl --debug``: errors show their traceback instead of one line."""


class UsageError(JamrlError):
    """Bad command-line input: reported as one ``error: ...`` line and exit code 2."""


def first_line(doc: str | None) -> str:
    return (doc or "").strip().splitlines()[0] if doc else ""


def make_env(env_id: str) -> Any:
    """``gym.make(env_id)`` (``atari:ID`` too), or a ``UsageError`` that says where ids are."""
    import gymnasium as gym

    from jamrl.envs.make import make_env as make

    try:
        return make(env_id)
    except gym.error.Error as exc:
        raise UsageError(
            f"unknown environment {env_id!r} ({exc}); `jamrl list` shows jamrl's"
        ) from exc


def check_out_folder(folder: Path, files: Iterable[str] = (), label: str | None = None) -> None:
    """``UsageError`` now, before any work, unless ``folder`` can hold ``files``.

    The folder may not exist yet (it is made later): its nearest existing parent
    must then be a folder that a file can be created in. Nothing is left behind.
    ``label`` starts the message (default ``--out FOLDER``).
    """
    shown = label or f"--out {folder}"
    existing = folder.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{shown}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing, prefix=".jamrl-write-check-"):
            pass
    except OSError as exc:
        raise UsageError(f"{shown}: cannot write in {existing} ({exc.strerror or exc})") from exc
    for name in files:
        if (folder / name).is_dir():
            raise UsageError(f"{shown}: {folder / name} is a folder; jamrl writes a file there")


def check_out_prefix(prefix: Path, suffixes: Iterable[str]) -> None:
    """``check_out_folder`` for an entry ``PREFIX``: its folder, and ``PREFIX`` + each suffix."""
    check_out_folder(prefix.parent, [prefix.name + s for s in suffixes], f"--out {prefix}")


def result_table(rows: list[dict[str, Any]], title: str) -> Table:
    table = Table(title=title)
    for col in (
        "attack",
        "return (mean ± std)",
        "attacks/ep",
        "attack rate",
        "episodes",
    ):
        table.add_column(col, justify="left" if col == "attack" else "right")
    for r in rows:
        table.add_row(
            r["label"],
            f"{r['mean_return']:.2f} ± {r['std_return']:.2f}",
            f"{r['mean_attacks']:.1f}",
            f"{100 * r['attack_rate']:.1f}%",
            str(r["episodes"]),
        )
    return table
