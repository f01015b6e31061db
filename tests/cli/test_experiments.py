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
