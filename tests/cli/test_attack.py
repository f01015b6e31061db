"""``jamrl attack`` on third-party envs: ``--env MODULE:ID``, ``--wrapper MODULE:CLASS[:JSON]``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from jamrl.cli import main

pytest.importorskip("minigrid")

MINIGRID = "minigrid:MiniGrid-Empty-5x5-v0"  # MODULE:ID: importing minigrid registers the id
IMG = "minigrid.wrappers:ImgObsWrapper"
SHORT = ["--horizon", "10", "--episodes", "2", "--budget", "3"]


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Run ``jamrl ARGS`` in-process; return (exit code, stdout, stderr)."""
    with pytest.raises(SystemExit) as exc:
        main(args)
    captured = capsys.readouterr()
    return exc.value.code, captured.out, captured.err


def test_a_wrapper_from_the_command_line_wraps_the_env(capsys, minigrid_dqn: Path) -> None:
    args = ["attack", "--env", MINIGRID, "--wrapper", IMG, "--victim", f"dqn:{minigrid_dqn}"]
    code, out, err = run([*args, *SHORT, "--json"], capsys)
    assert code == 0, err
    row = json.loads(out)
    assert row["env"] == MINIGRID and row["wrappers"] == [IMG]
    assert row["episodes"] == 2 and row["lengths"] == [10, 10] and max(row["attacks"]) <= 3
    code, _, err = run([*args[:3], "--victim", f"dqn:{minigrid_dqn}", *SHORT], capsys)
    assert code != 0  # without the wrapper the env's Dict is not what the victim reads


def test_wrappers_apply_in_the_order_given_the_last_outermost(capsys, minigrid_dqn) -> None:
    limit = 'gymnasium.wrappers:TimeLimit:{"max_episode_steps": 4}'
    args = ["attack", "--env", MINIGRID, "--victim", f"dqn:{minigrid_dqn}", "--json"]
    code, out, err = run([*args, "--wrapper", IMG, "--wrapper", limit, "--episodes", "2"], capsys)
    assert code == 0, err  # the TimeLimit gives the step limit: no --horizon needed
    row = json.loads(out)
    assert row["lengths"] == [4, 4] and row["horizon"] == 4
    assert row["wrappers"] == [IMG, 'gymnasium.wrappers:TimeLimit:{"max_episode_steps":4}']


@pytest.mark.parametrize(
    ("wrapper", "message"),
    [
        ("no_such_module_xyz:Wrap", "cannot import module 'no_such_module_xyz'"),
        ("minigrid.wrappers:NoSuchWrapper", "module 'minigrid.wrappers' has no 'NoSuchWrapper'"),
        ("gymnasium:make", "is a function, not a gymnasium.Wrapper subclass"),
        ("gymnasium.wrappers:FilterObservation:{bad", "keyword arguments are not valid JSON"),
        ("ImgObsWrapper", "expected MODULE:CLASS or MODULE:CLASS:JSON-KWARGS"),
    ],
)
def test_a_bad_wrapper_is_one_error_line_and_exit_2(capsys, wrapper: str, message: str) -> None:
    args = ["attack", "--env", MINIGRID, "--wrapper", wrapper, "--victim", "dqn:missing.zip"]
    code, _, err = run(args, capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith(f"error: --wrapper {wrapper!r}: ") and message in lines[0]


def test_a_wrapper_that_cannot_wrap_the_env_is_one_error_line(capsys, minigrid_dqn) -> None:
    wrapper = 'gymnasium.wrappers:FilterObservation:{"filter_keys": ["nope"]}'
    args = ["attack", "--env", MINIGRID, "--wrapper", wrapper, "--victim", f"dqn:{minigrid_dqn}"]
    code, _, err = run([*args, *SHORT], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert "error: wrapper 'gymnasium.wrappers:FilterObservation:" in lines[0]
    assert "cannot wrap MiniGrid-Empty-5x5-v0: ValueError" in lines[0]


def test_an_unknown_env_is_a_whole_sentence_naming_the_module_form(capsys) -> None:
    code, _, err = run(["attack", "--env", "MiniGrid-Empty-5x5-v9", "--victim", "x.zip"], capsys)
    line = err.strip()
    assert code == 2 and "\n" not in line
    assert line.startswith("error: unknown environment 'MiniGrid-Empty-5x5-v9' (")
    assert "named MODULE:ENV_ID, which imports MODULE first" in line
    assert "--env minigrid:MiniGrid-Empty-5x5-v0" in line and line.endswith(").")


def test_a_registration_module_that_cannot_be_imported_is_one_error_line(capsys) -> None:
    args = ["attack", "--env", "no_such_env_module_xyz:Thing-v0", "--victim", "x.zip"]
    code, _, err = run(args, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith(
        "error: environment 'no_such_env_module_xyz:Thing-v0': cannot import "
        "'no_such_env_module_xyz', the module that registers it (ModuleNotFoundError"
    )


def test_the_help_says_that_importing_a_module_runs_its_code(capsys, monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "200")  # no word broken across lines
    code, out, _ = run(["attack", "--help"], capsys)
    text = " ".join(out.replace("│", " ").split())  # rich draws the options in a box
    assert code == 0 and "--wrapper" in text and "MODULE:CLASS:JSON-KWARGS" in text
    assert "Importing MODULE runs its code" in text
    assert "MODULE:ID for an env another package registers" in text


@pytest.fixture(scope="module")
def cartpole_ppo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained SB3 PPO on CartPole: episodes of varied length that often end early."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    path = tmp_path_factory.mktemp("cartpole") / "ppo.zip"
    PPO("MlpPolicy", gym.make("CartPole-v1"), seed=0, device="cpu").save(path)
    return path


def test_attack_reports_the_seed_paired_damage_against_its_clean_twin(capsys, cartpole_ppo):
    args = ["attack", "--env", "CartPole-v1", "--victim", f"ppo:{cartpole_ppo}"]
    args += ["--timing", "lin", "--rate", "0.05", "--episodes", "10", "--horizon", "200"]
    code, out, err = run([*args, "--json"], capsys)
    assert code == 0, err
    row = json.loads(out)
    clean, attacked = np.array(row["clean"]["returns"]), np.array(row["returns"])
    damage = row["damage"]
    assert len(clean) == 10 and damage["episodes"] == 10 and damage["note"] is None
    assert damage["mean"] == pytest.approx(float(np.mean(attacked - clean)))
    assert damage["low"] <= damage["mean"] <= damage["high"] and damage["confidence"] == 0.95
    code, out, err = run(args, capsys)
    assert code == 0, err
    text = " ".join(out.split())
    assert re.search(r"damage [-+]\d+\.\d\d \[[-+]\d+\.\d\d, [-+]\d+\.\d\d\] over 10 "
                     r"episodes \(seed-paired\)", text), text  # fmt: skip
    assert "clean twin" in text and "clean twin: 10/10 episodes after" in err


def test_below_ten_episodes_the_damage_has_no_interval_and_no_clean_skips_it(capsys, cartpole_ppo):
    args = ["attack", "--env", "CartPole-v1", "--victim", f"ppo:{cartpole_ppo}", "--episodes", "3"]
    code, out, err = run([*args, "--timing", "random", "--horizon", "50"], capsys)
    assert code == 0, err
    assert "over 3 episodes (seed-paired; n = 3, no interval)" in " ".join(out.split())
    code, out, err = run([*args, "--no-clean", "--json"], capsys)
    assert code == 0, err
    row = json.loads(out)
    assert "clean" not in row and "damage" not in row and "clean twin" not in err


def test_damage_without_spread_says_all_equal(capsys, minigrid_dqn: Path) -> None:
    args = ["attack", "--env", MINIGRID, "--wrapper", IMG, "--victim", f"dqn:{minigrid_dqn}"]
    code, out, err = run([*args, "--horizon", "10", "--episodes", "10"], capsys)
    assert code == 0, err  # the untrained DQN never reaches the goal, attacked or not
    assert "damage +0.00 over 10 episodes (seed-paired; all equal)" in " ".join(out.split())


def test_json_under_a_rate_reports_the_rate_and_no_beta(capsys, cartpole_ppo) -> None:
    args = ["attack", "--env", "CartPole-v1", "--victim", f"ppo:{cartpole_ppo}", "--no-clean"]
    code, out, err = run([*args, "--timing", "lin", "--rate", "0.1", "--episodes", "3", "--json"],
                         capsys)  # fmt: skip
    assert code == 0, err
    row = json.loads(out)
    rate = row["rate"]
    assert "beta" not in row["params"] and rate["target"] == 0.1 and rate["over"] == "episode"
    assert rate["achieved"] == row["attack_rate"] and abs(row["attack_rate"] - 0.1) <= 0.01
    # the episodes end early, so it was landed: every try is reported, the kept one played
    tries = rate["landing"]["tries"]
    assert tries[0]["rate"] == 0.1 and len(tries) > 1
    assert row["params"]["rate"] == rate["landing"]["episode_rate"] != 0.1
    assert sum(row["attacks"]) / sum(row["lengths"]) == pytest.approx(row["attack_rate"])
