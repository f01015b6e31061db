"""Every script under ``examples/`` runs to the end: the docs show exactly these scripts.

Each runs in its own interpreter (this one's, ``sys.executable``) from the repository
root with ``MUJOCO_GL=egl``, as a reader would run it, on one thread (``OMP_NUM_THREADS=1``:
the suite runs on one xdist worker per core, and torch's threads would fight the other's).
``examples/*.toml`` are grids, read by ``tests/experiments/test_grid.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))


def _cleanrl(lines: list[str]) -> None:
    assert len(lines) == 2, lines
    assert lines[0].startswith("random/fgsm/H=40/eps=0.1: ") and "over 5 episodes" in lines[0]
    assert lines[1].startswith("lin/zero: ")


def _quickstart(lines: list[str]) -> None:
    assert lines[0].startswith("wma/zero/H=40: ") and "over 4 episodes" in lines[0]
    assert "'budget': 40" in lines[1]


CHECKS: dict[str, Callable[[list[str]], None]] = {
    "cleanrl_agent.py": _cleanrl,
    "quickstart.py": _quickstart,
}
"""What some examples print, beyond running to the end."""


def test_there_are_examples() -> None:
    assert len(EXAMPLES) >= 3
    assert set(CHECKS) <= {p.name for p in EXAMPLES}


@pytest.mark.parametrize("script", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_the_example_runs(script: Path) -> None:
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    run = subprocess.run(
        [sys.executable, str(script)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert run.returncode == 0, f"{script.name} exited {run.returncode}:\n{run.stdout}{run.stderr}"
    check = CHECKS.get(script.name)
    if check is not None:
        check(run.stdout.splitlines())
