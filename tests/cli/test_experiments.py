"""Tests for jamrl.cli.experiments: the reproduce and sweep commands (on a bare typer app)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from jamrl.cli.common import UsageError as CLIError
from jamrl.cli.experiments import reproduce as reproduce_cmd
from jamrl.cli.experiments import sweep as sweep_cmd

app = typer.Typer()
app.command("reproduce")(reproduce_cmd)
app.command("sweep")(sweep_cmd)


def invoke(*args: str) -> Any:
    return CliRunner().invoke(app, list(args))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["reproduce", "--backend", "slurm"], "unknown --backend 'slurm'"),
        (["reproduce", "--workers", "0"], "--workers must be >= 1"),
        (["reproduce", "--address", "ray://h:1"], "--address is for the ray backend"),
        (["sweep", "nowhere.toml"], "grid file 'nowhere.toml' not found"),
    ],
)
def test_bad_options_raise_cli_errors(args: list[str], message: str) -> None:
    result = invoke(*args)
    assert isinstance(result.exception, CLIError) and message in str(result.exception)


def test_a_malformed_grid_is_a_cli_error_naming_the_field(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text('victims = ["zoo:x"]\ntimings = ["random"]\nnoises = ["loud"]\n')
    result = invoke("sweep", str(grid), "--out", str(tmp_path / "out"))
    assert isinstance(result.exception, CLIError)
    assert "noises[0]: unknown noise 'loud'" in str(result.exception)
    assert not (tmp_path / "out").exists()


def test_sweep_command_runs_a_grid(tmp_path: Path, dqn_cartpole: tuple[Any, Path]) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(
        f'envs = ["CartPole-v1"]\nvictims = ["{dqn_cartpole[1]}"]\n'
        'timings = ["never", "random"]\nbudgets = [2]\nepisodes = 2\n'
    )
    result = invoke("sweep", str(grid), "--out", str(tmp_path / "out"), "--backend", "serial")
    assert result.exit_code == 0, result.output
    assert "report:" in result.output and (tmp_path / "out" / "results.csv").is_file()


def test_a_sweep_with_a_path_adversary_runs(tmp_path: Path, dqn_cartpole: tuple[Any, Path]) -> None:
    import gymnasium as gym
    import numpy as np

    from jamrl.adversary import AdversaryArch, AdversaryPolicy, save_adversary
    from jamrl.experiments.grid import load_grid

    env = gym.make("CartPole-v1")
    arch = AdversaryArch.from_spaces(env.observation_space, env.action_space, 3, 0)
    theta = np.zeros(arch.n_params)
    theta[-1] = 1.0  # always wants to attack; the budget caps it
    meta = {"env": "CartPole-v1"}
    save_adversary(AdversaryPolicy(arch, theta), tmp_path / "advs" / "always", meta)
    grid = tmp_path / "g.toml"
    grid.write_text(
        f'envs = ["CartPole-v1"]\nvictims = ["{dqn_cartpole[1]}"]\n'
        'timings = ["pepg"]\nbudgets = [3]\nepisodes = 2\n'
        '[params]\nadversary = "advs/always"\n'  # relative to the grid file
    )
    (cell,) = load_grid(grid).cells
    assert cell.missing is None and dict(cell.fingerprint).keys() == {"victim", "adversary"}
    result = invoke("sweep", str(grid), "--out", str(tmp_path / "out"), "--backend", "serial")
    assert result.exit_code == 0, result.output
    rows = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert any(",pepg," in r for r in rows[1:]), rows


def test_a_grid_parameter_nothing_takes_is_refused(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text('victims = ["zoo:x"]\ntimings = ["random"]\n[params]\neps = 0.1\n')
    result = invoke("sweep", str(grid), "--out", str(tmp_path / "out"))
    assert isinstance(result.exception, CLIError)
    assert "params.eps: none of the grid's timings or noises takes it" in str(result.exception)


def test_a_rerun_says_it_re_ran_stale_episodes(
    tmp_path: Path, dqn_cartpole: tuple[Any, Path]
) -> None:
    import json
    import sqlite3

    grid = tmp_path / "g.toml"
    grid.write_text(
        f'envs = ["CartPole-v1"]\nvictims = ["{dqn_cartpole[1]}"]\n'
        'timings = ["never"]\nepisodes = 2\n'
    )
    out = tmp_path / "out"
    assert invoke("sweep", str(grid), "--out", str(out), "--backend", "serial").exit_code == 0
    with sqlite3.connect(out / "results.sqlite") as db:  # as if an older numpy made them
        for i, info in list(db.execute("SELECT id, info FROM builds")):
            old = {**json.loads(info), "numpy": "0.9"}
            db.execute("UPDATE builds SET info = ? WHERE id = ?", (json.dumps(old), i))
    result = invoke("sweep", str(grid), "--out", str(out), "--backend", "serial")
    assert result.exit_code == 0, result.output
    assert "re-ran 2 stored episodes made with other versions (numpy 0.9 (now " in result.stderr
