"""Tests for the backends: task results, errors, argument checks."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from jamrl.evaluation import evaluate
from jamrl.experiments.grid import make_cell
from jamrl.experiments.runners import Task, default_workers, execute, run_task
from jamrl.specs import load_victim


def test_run_task_matches_evaluate(dqn_cartpole: tuple[Any, Path]) -> None:
    victim = str(dqn_cartpole[1])
    cell = make_cell("CartPole-v1", victim, "lin", "fgsm", 3, {"beta": 0.3})
    result = run_task(Task(cell, 5, 3, n_envs=2))
    assert result.error is None and result.task.seeds == [5, 6, 7]
    spec = cell.attack_spec()
    direct = evaluate(load_victim(victim), "CartPole-v1", spec, episodes=3, seed=5)
    assert result.returns == direct.returns.tolist()
    assert result.attacks == direct.attacks.tolist() and max(result.attacks) <= 3
    assert result.lengths == direct.lengths.tolist()


def test_run_task_reports_errors_instead_of_raising(dqn_cartpole: tuple[Any, Path]) -> None:
    cell = make_cell("MountainCar-v0", str(dqn_cartpole[1]), "random", "zero")
    result = run_task(Task(cell, 0, 1))
    assert result.error is not None and "VictimError" in result.error and result.returns == []


def test_serial_backend_and_argument_checks(dqn_cartpole: tuple[Any, Path]) -> None:
    cell = make_cell("CartPole-v1", str(dqn_cartpole[1]), "random", "zero", 2)
    info: dict[str, Any] = {}
    results = list(execute([Task(cell, 0, 2), Task(cell, 2, 1)], "serial", info=info))
    assert [r.task.seed for r in results] == [0, 2] and info == {"backend": "serial", "workers": 1}
    assert list(execute([], "local")) == []
    with pytest.raises(ValueError, match="unknown --backend"):
        execute([], "slurm")
    with pytest.raises(ValueError, match="workers"):
        execute([], "local", workers=0)
    with pytest.raises(ValueError, match="ray"):
        execute([], "local", address="ray://x:1")
    assert default_workers() >= 1
