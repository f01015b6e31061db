"""Tests for jamrl.cli.timings: the timings command's checks, and one small table."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

from jamrl.cli import main


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        main(["timings", *args])
    captured = capsys.readouterr()
    return exc.value.code, captured.out, captured.err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--rate", "0"], "--rate must be a share of frames in (0, 1)"),
        (["--rate", "1.5"], "--rate must be a share of frames in (0, 1)"),
        (["--noise", "loud"], "unknown noise 'loud'; choose one of:"),
        (["--episodes", "0"], "--episodes must be in [1,"),
        (
            ["--episodes", "3", "--oracle-episodes", "4"],
            "--oracle-episodes must be in [0, --episodes = 3]",
        ),
        (["--table", "t.txt"], "--table t.txt: give a .md path"),
        (["--backend", "slurm"], "unknown --backend 'slurm'"),
        (["--horizon", "0"], "--horizon must be >= 1 step, got 0"),
    ],
)
def test_bad_options_get_one_error_line(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, _, err = run(["--victim", "zoo:banana-dqn", "--out", str(tmp_path / "o"), *args], capsys)
    assert code == 2 and err.startswith("error: ") and message in err, err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_a_victim_without_an_env_or_missing_is_refused(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, _, err = run(["--victim", "model.zip", "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "give --env ENV_ID" in err
    code, _, err = run(["--victim", "zoo:banana-dqnn", "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "no zoo victim 'banana-dqnn'" in err and "Traceback" not in err
    code, _, err = run(["--victim", "zoo:banana-dqn", "--env", "jamrl/ReacherDiscrete-v0",
                        "--out", str(tmp_path / "o")], capsys)  # fmt: skip
    assert code == 2 and "trained on jamrl/Banana-v0" in err


def test_a_small_table_end_to_end(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # rich wraps the printed paths at the console's width (80 when not a terminal); an xdist
    # worker's tmp_path (.../popen-gw0/...) is longer than that
    monkeypatch.setenv("COLUMNS", "400")
    out, table = tmp_path / "store", tmp_path / "docs" / "t.md"
    args = ["--victim", "zoo:banana-dqn", "--noise", "zero", "--episodes", "2", "--rate", "0.1",
            "--oracle-episodes", "0", "--n-envs", "2", "--backend", "serial",
            "--out", str(out), "--table", str(table)]  # fmt: skip
    code, stdout, err = run(args, capsys)
    assert code == 0, err
    assert f"table: {table}" in stdout and (out / "results.sqlite").is_file()
    text = table.read_text()
    assert "| noise | random, H = 10% of T | lin, 10% an episode |" in text
    assert "not run (no oracle)" in text and "jamrl timings --victim zoo:banana-dqn" in text
    cells = json.loads(table.with_suffix(".json").read_text())["cells"]
    assert {c["rate"] for k, c in cells.items() if k.startswith("zero|lin, 10%")} <= {0.1}
    assert cells["zero|always"]["rate"] == 1.0


class LockedCartPole(CartPoleEnv):
    """CartPole holding a lock: no snapshot()/restore() of its own, and no deep copy."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.lock = threading.Lock()


def register(env_id: str, entry_point: Any, **kwargs: Any) -> str:
    if env_id not in gym.registry:
        gym.register(env_id, entry_point, **kwargs)
    return env_id


def test_the_oracle_says_why_it_cannot_run_and_the_rest_runs_to_exit_0(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, dqn_cartpole: tuple[object, Path]
) -> None:
    env = register("jamrl-test/LockedCartPole-v0", LockedCartPole, max_episode_steps=40)
    table = tmp_path / "t.md"
    args = ["--victim", str(dqn_cartpole[1]), "--env", env, "--noise", "zero", "--episodes", "2",
            "--n-envs", "2", "--backend", "serial", "--out", str(tmp_path / "s"),
            "--table", str(table)]  # fmt: skip
    code, stdout, err = run(args, capsys)
    assert code == 0, err
    line = next(x for x in stdout.splitlines() if x.startswith("oracle: "))
    assert line.startswith("oracle: n/a — the oracle timing simulates ahead") and "lock" in line
    zero = next(x for x in table.read_text().splitlines() if x.startswith("| zero |"))
    assert "not run (n/a: the oracle timing simulates ahead" in zero
    assert "LockedCartPole in 'jamrl-test/LockedCartPole-v0'" in zero
    assert "not finished yet" not in zero and zero.count("Δ") == 4  # every other column ran


def test_horizon_sets_the_episodes_length(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, dqn_cartpole: tuple[object, Path]
) -> None:
    env = register("jamrl-test/CartPoleNoCap-v0", "gymnasium.envs.classic_control:CartPoleEnv")
    args = ["--victim", str(dqn_cartpole[1]), "--env", env, "--noise", "zero", "--episodes", "2",
            "--oracle-episodes", "0", "--n-envs", "2", "--backend", "serial",
            "--out", str(tmp_path / "s"), "--table", str(tmp_path / "t.md")]  # fmt: skip
    code, _, err = run(args, capsys)
    assert code == 2 and "has no step limit" in err and "--horizon N" in err
    code, _, err = run([*args, "--horizon", "25"], capsys)
    assert code == 0, err
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["job"]["horizon"] == 25 and data["clean"]["steps"] <= 2 * 25
    assert all(max(c["returns"]) <= 25 for c in data["cells"].values())  # 1 a step, capped
    assert "--horizon 25 --out" in (tmp_path / "t.md").read_text()  # the footer's command
