"""rl-zoo3 folders: env and VecNormalize rebuilt by rl_zoo3, scores as ``evaluate_policy``."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from jamrl.attack import AttackSpec
from jamrl.cli import main
from jamrl.envs.rlzoo import read_folder
from jamrl.errors import VictimError
from jamrl.evaluation import evaluate
from jamrl.victims.base import processing_of
from jamrl.victims.load import entry_env, load_victim
from jamrl.victims.processing import FrozenNormalize

# rl_zoo3 is imported where it is used (the folder fixture, jamrl's loaders), not at collection.
pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("rl_zoo3") is None, reason="rl_zoo3 is not installed"
)

HYPERPARAMS = """\
CartPole-v1:
  n_envs: 2
  n_timesteps: 2000
  policy: MlpPolicy
  normalize: true
  n_steps: 64
"""
SEEDS = range(3)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """``python -m rl_zoo3.train --algo ppo --env CartPole-v1 -n 2000`` with normalize: true."""
    from rl_zoo3.train import train

    tmp = tmp_path_factory.mktemp("rlzoo")
    (tmp / "hp.yml").write_text(HYPERPARAMS)
    argv = ["rl_zoo3.train", "--algo", "ppo", "--env", "CartPole-v1", "-n", "2000"]
    argv += ["-f", str(tmp / "logs"), "--eval-freq", "-1", "-conf", str(tmp / "hp.yml")]
    argv += ["--seed", "0", "--log-interval", "-1", "--verbose", "0"]
    old = sys.argv
    sys.argv = argv
    try:
        train()
    finally:
        sys.argv = old
    return tmp / "logs" / "ppo" / "CartPole-v1_1"


def _evaluate_policy(folder: Path) -> list[tuple[float, int]]:
    model = PPO.load(folder / "CartPole-v1.zip", device="cpu")
    out = []
    for seed in SEEDS:
        venv = DummyVecEnv([lambda: Monitor(gym.make("CartPole-v1"))])
        venv = VecNormalize.load(str(folder / "CartPole-v1" / "vecnormalize.pkl"), venv)
        venv.training, venv.norm_reward = False, False
        venv.seed(seed)
        r, n = evaluate_policy(
            model, venv, n_eval_episodes=1, deterministic=True, return_episode_rewards=True
        )
        out.append((float(r[0]), int(n[0])))  # type: ignore[index]
    return out


def test_the_folder_is_read_as_rl_zoo3_saved_it(folder: Path) -> None:
    f = read_folder(folder)
    assert f.env_id == "CartPole-v1" and f.model == folder / "CartPole-v1.zip"
    assert f.hyperparams["normalize"] is True
    assert read_folder(folder / "CartPole-v1.zip").model == f.model
    assert entry_env(f"rlzoo:{folder}") == f"rlzoo:{folder}"


def test_vecnormalize_statistics_are_the_victims_frozen_processing(folder: Path) -> None:
    victim = load_victim(f"rlzoo:{folder}")
    proc = processing_of(victim)
    assert proc is not None and len(proc.stages) == 1
    stage = proc.stages[0]
    assert isinstance(stage, FrozenNormalize)
    saved = VecNormalize.load(
        str(folder / "CartPole-v1" / "vecnormalize.pkl"),
        DummyVecEnv([lambda: gym.make("CartPole-v1")]),
    )
    np.testing.assert_array_equal(stage.mean, saved.obs_rms.mean)
    np.testing.assert_array_equal(stage.var, saved.obs_rms.var)
    assert stage.clip == saved.clip_obs
    assert not np.allclose(saved.obs_rms.var, 1)  # the statistics are real, not the identity


def test_clean_runs_match_evaluate_policy_with_vecnormalize(folder: Path) -> None:
    want = _evaluate_policy(folder)
    victim = load_victim(f"rlzoo:{folder}")
    runs = [evaluate(victim, f"rlzoo:{folder}", episodes=1, seed=s) for s in SEEDS]
    assert [(float(r.returns[0]), int(r.lengths[0])) for r in runs] == want
    model = PPO.load(folder / "CartPole-v1.zip", device="cpu")
    raw = evaluate(model, "CartPole-v1", episodes=3)
    assert raw.returns.tolist() != [w for w, _ in want]  # without its statistics it differs


def test_normalised_runs_do_not_depend_on_n_envs(folder: Path) -> None:
    victim = load_victim(f"rlzoo:{folder}")
    spec = AttackSpec("random", "gaussian", budget=10)
    one = evaluate(victim, f"rlzoo:{folder}", spec, episodes=4, n_envs=1)
    two = evaluate(victim, f"rlzoo:{folder}", spec, episodes=4, n_envs=3)
    assert one.returns.tolist() == two.returns.tolist()


def test_the_oracle_simulates_on_the_folders_env_through_its_normalisation(folder: Path) -> None:
    victim = load_victim(f"rlzoo:{folder}")  # Monitor, CartPole, frozen VecNormalize
    env, kw = f"rlzoo:{folder}", {"episodes": 2, "seed": 5, "horizon": 80}
    clean = evaluate(victim, env, **kw)
    spec = AttackSpec("oracle", "zero", budget=5, lookahead=6, burst=1, threshold=float("inf"))
    never = evaluate(victim, env, spec, **kw)
    # simulating every step on the folder's own env leaves no trace on the real episode
    assert never.returns.tolist() == clean.returns.tolist() == [80.0, 80.0]


def test_the_cli_takes_the_folder_and_its_env(folder: Path, capsys) -> None:
    args = ["attack", "--victim", f"rlzoo:{folder}", "--timing", "always", "--noise", "zero"]
    with pytest.raises(SystemExit) as exc:
        main([*args, "--episodes", "2", "--budget", "5", "--json"])
    out = capsys.readouterr()
    assert exc.value.code == 0, out.err
    row = json.loads(out.out)
    assert row["env"] == f"rlzoo:{folder}" and row["attack_at"] == "sensor"
    assert row["attacks"] == [5, 5]


def test_a_folder_without_config_or_model_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(VictimError, match="not an rl-zoo3 experiment folder"):
        read_folder(tmp_path)
    (tmp_path / "CartPole-v1").mkdir()
    (tmp_path / "CartPole-v1" / "config.yml").write_text("{}\n")
    with pytest.raises(VictimError, match="holds no model"):
        read_folder(tmp_path)
    with pytest.raises(VictimError, match="not found"):
        read_folder(tmp_path / "nothing")


def test_a_sweep_runs_an_rlzoo_folder_as_its_own_env(folder: Path, tmp_path: Path) -> None:
    from jamrl.experiments.engine import sweep
    from jamrl.experiments.store import STORE_NAME, Store

    grid = tmp_path / "g.toml"
    grid.write_text(
        f'victims = ["rlzoo:{folder}"]\ntimings = ["never", "random"]\nnoises = ["zero"]\n'
        "budgets = [5]\nepisodes = 2\nn_envs = 2\n"
    )
    result = sweep(grid, tmp_path / "out", backend="serial")
    assert not result.run.failures and result.run.episodes == 4
    clean = next(c for c in result.grid.cells if not c.attacked)
    assert clean.env == f"rlzoo:{folder}" and clean.missing is None
    with Store(tmp_path / "out" / STORE_NAME) as store:
        got = [e.ret for e in store.episodes(clean)]
    direct = evaluate(load_victim(f"rlzoo:{folder}"), f"rlzoo:{folder}", episodes=2, seed=0)
    assert got == direct.returns.tolist()


def test_an_rlzoo_fingerprint_follows_the_model_and_its_statistics(
    folder: Path, tmp_path: Path
) -> None:
    import shutil

    from jamrl.victims.load import victim_fingerprint

    copy = tmp_path / "run"
    shutil.copytree(folder, copy)
    first = victim_fingerprint(f"rlzoo:{copy}")
    assert first is not None and first == victim_fingerprint(f"rlzoo:{folder}")
    with (copy / "CartPole-v1" / "vecnormalize.pkl").open("ab") as f:
        f.write(b"\0")  # other normalisation statistics: another victim
    assert victim_fingerprint(f"rlzoo:{copy}") not in (None, first)
    assert victim_fingerprint(f"rlzoo:{tmp_path / 'gone'}") is None


# --- files that would run code ----------------------------------------------------------------


def _copy(folder: Path, to: Path) -> Path:
    import shutil

    shutil.copytree(folder, to)
    return to


def _append_to_config(folder: Path, key: str, yaml_value: str) -> Path:
    """Add ``key: yaml_value`` to the folder's ``config.yml`` (an OrderedDict, as rl-zoo3's)."""
    config = folder / "CartPole-v1" / "config.yml"
    config.write_text(config.read_text() + f"  - - {key}\n    - {yaml_value}\n")
    return config


def test_a_config_whose_yaml_would_write_a_file_is_refused(folder: Path, tmp_path: Path) -> None:
    from jamrl.envs.make import make_env
    from jamrl.victims.load import TrustedPickleWarning

    copy = _copy(folder, tmp_path / "run")
    target = tmp_path / "written"
    config = _append_to_config(copy, "pwn", f'!!python/object/apply:os.system ["touch {target}"]')
    line = config.read_text().count("\n")
    for load in (lambda: load_victim(f"rlzoo:{copy}"), lambda: make_env(f"rlzoo:{copy}")):
        with pytest.raises(VictimError) as exc:
            load()
        assert str(exc.value) == (
            f"{config}: refused the YAML tag !!python/object/apply:os.system (line {line}): "
            "jamrl reads rl-zoo3 files without running code; load a folder you trust with "
            "--trust-pickle (trust_pickle=True)"
        )
        assert not target.exists()
    with pytest.warns(TrustedPickleWarning, match="rl_zoo3's and Stable-Baselines3's own"):
        victim = load_victim(f"rlzoo:{copy}", trust_pickle=True)
    assert target.exists()  # rl_zoo3's loader ran it: the test can fail
    runs = evaluate(victim, f"rlzoo:{copy}", episodes=1, seed=0)  # the env: trusted now too
    assert (
        runs.returns.tolist()
        == evaluate(load_victim(f"rlzoo:{folder}"), f"rlzoo:{folder}", episodes=1).returns.tolist()
    )


def test_args_and_statistics_that_would_run_code_are_refused(folder: Path, tmp_path: Path) -> None:
    import pickle

    target = tmp_path / "written"
    copy = _copy(folder, tmp_path / "args")
    args = copy / "CartPole-v1" / "args.yml"
    args.write_text(
        args.read_text() + f'  - - pwn\n    - !!python/object/apply:os.system ["touch {target}"]\n'
    )
    with pytest.raises(
        VictimError, match=rf"^{args}: refused the YAML tag !!python/object/apply:os.system"
    ):
        load_victim(f"rlzoo:{copy}")
    copy = _copy(folder, tmp_path / "stats")
    stats = copy / "CartPole-v1" / "vecnormalize.pkl"
    stats.write_bytes(pickle.dumps(os.system))
    with pytest.raises(VictimError, match=rf"^{stats}: the pickle names posix.system"):
        load_victim(f"rlzoo:{copy}")
    assert not target.exists()
    from jamrl.envs.make import make_env

    make_env(f"rlzoo:{copy}").close()  # the env alone never reads the statistics


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        (
            "normalize",
            "__import__('os').getpid()",
            "is not a dict of literals; jamrl does not eval",
        ),
        ("env_wrapper", "os.system", "its env_wrapper 'os.system' is not a wrapper of"),
        ("vec_env_wrapper", "gymnasium.Wrapper", "is not a VecEnvWrapper"),
    ],
)
def test_settings_rl_zoo3_would_eval_or_call_are_refused(folder, tmp_path, key, value, message):
    copy = _copy(folder, tmp_path / "run")
    config = copy / "CartPole-v1" / "config.yml"
    text = config.read_text().replace("  - - normalize\n    - true\n", "")
    config.write_text(text + f"  - - {key}\n    - {json.dumps(value)}\n")
    with pytest.raises(VictimError, match=message):
        load_victim(f"rlzoo:{copy}")


def test_the_cli_refuses_a_folder_that_would_run_code_unless_trusted(folder, tmp_path, capsys):
    copy = _copy(folder, tmp_path / "run")
    target = tmp_path / "written"
    _append_to_config(copy, "pwn", f'!!python/object/apply:os.system ["touch {target}"]')
    args = ["attack", "--victim", f"rlzoo:{copy}", "--episodes", "1", "--json"]
    with pytest.raises(SystemExit) as exc:
        main(args)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and not target.exists()
    assert err.startswith("error: ") and err.count("\n") == 1 and "!!python/object/apply" in err
    with pytest.raises(SystemExit) as exc:
        main([*args, "--trust-pickle"])
    out = capsys.readouterr()
    assert exc.value.code == 0, out.err
    assert target.exists() and json.loads(out.out)["episodes"] == 1
    assert [line for line in out.err.splitlines() if line.startswith("warning")] == [
        f"warning: --trust-pickle: {copy} is unpickled by rl_zoo3's and Stable-Baselines3's own "
        "loaders; a pickle can run any code, so load only files you trust"
    ]


def _attack(args: list[str], capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        main(["attack", *args])
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def test_the_folders_own_env_id_is_the_folders_env(folder: Path, capsys) -> None:
    base = ["--victim", f"rlzoo:{folder}", "--timing", "random", "--budget", "5", "--json"]
    base += ["--episodes", "2", "--seed", "3"]
    code, out, err = _attack([*base, "--env", "CartPole-v1"], capsys)
    assert code == 0, err  # refused before: "trained on rlzoo:DIR, not CartPole-v1"
    named = json.loads(out)
    code, out, err = _attack([*base, "--env", f"rlzoo:{folder}"], capsys)
    assert code == 0, err
    folders = json.loads(out)
    assert named["env"] == folders["env"] == f"rlzoo:{folder}"  # Monitor and VecNormalize too
    assert named["returns"] == folders["returns"] and named["attacks"] == folders["attacks"]


def test_another_env_than_the_folders_is_still_refused(folder: Path, capsys) -> None:
    code, _, err = _attack(["--victim", f"rlzoo:{folder}", "--env", "Acrobot-v1"], capsys)
    assert code == 2 and err.count("\n") == 1
    assert f"was trained on rlzoo:{folder}, not Acrobot-v1" in err


def test_an_atari_folders_own_env_id_is_the_game_inside_its_wrappers(tmp_path: Path) -> None:
    """``--env PongNoFrameskip-v4`` for a folder trained on it: the folder's AtariWrapper
    (84x84 grey frames), not the raw 210x160 RGB game."""
    pytest.importorskip("ale_py")
    import yaml

    from jamrl.cli.common import victim_env

    run = tmp_path / "a2c" / "PongNoFrameskip-v4_1"
    (run / "PongNoFrameskip-v4").mkdir(parents=True)
    config = {
        "env_wrapper": ["stable_baselines3.common.atari_wrappers.AtariWrapper"],
        "frame_stack": 4,
        "policy": "CnnPolicy",
    }
    (run / "PongNoFrameskip-v4" / "config.yml").write_text(yaml.dump(config))
    (run / "PongNoFrameskip-v4.zip").write_bytes(b"the env alone never reads the model")
    env, space, _ = victim_env(f"rlzoo:{run}", "PongNoFrameskip-v4")
    assert env == f"rlzoo:{run}" and space.shape == (84, 84, 1)
    other = victim_env(f"rlzoo:{run}", "BreakoutNoFrameskip-v4", need_limit=False)
    assert other[0] == "BreakoutNoFrameskip-v4"  # another game: the provenance check refuses it
