"""``jamrl demo``: a CartPole DQN (trained once, cached) under every timing x noise."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from jamrl.cli.common import UsageError, console, err, result_table
from jamrl.cli.progress import progress_bar


def demo(
    episodes: Annotated[int, typer.Option(help="Episodes per cell.")] = 10,
    cache: Annotated[Path, typer.Option(help="Where the trained CartPole victim is kept.")] = Path(
        ".jamrl-cache"
    ),
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """Train (once, cached) a CartPole DQN and attack it with every timing x noise."""
    from jamrl.demo import run_demo

    if episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {episodes}")
    with progress_bar("demo", unit="cells") as update:
        rows = run_demo(cache, episodes, log=err.print, progress=update)
    if as_json:
        sys.stdout.write(json.dumps(rows) + "\n")
    else:
        console.print(result_table(rows, f"CartPole-v1 · SB3 DQN · {episodes} episodes per cell"))
