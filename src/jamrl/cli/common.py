"""What every ``jamrl`` subcommand shares: the consoles, the usage error, small checks."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.table import Table

from jamrl.errors import JamrlError

console = Console()
err = Console(stderr=True)


class UsageError(JamrlError):
    """Bad command-line input: reported as one ``error: ...`` line and exit code 2."""


def first_line(doc: str | None) -> str:
    return (doc or "").strip().splitlines()[0] if doc else ""


def make_env(env_id: str) -> Any:
    """``gym.make(env_id)``, or a ``UsageError`` that says where the ids are listed."""
    import gymnasium as gym

    from jamrl.envs import register_scenarios

    register_scenarios()
    try:
        return gym.make(env_id)
    except gym.error.Error as exc:
        raise UsageError(
            f"unknown environment {env_id!r} ({exc}); `jamrl list` shows jamrl's"
        ) from exc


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
