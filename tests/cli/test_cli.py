"""Tests for the ``jamrl`` command: smoke runs, every error path, --version, list."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import jamrl
from jamrl.cli import main

KEYS = {
    "mean_return",
    "std_return",
    "returns",
    "attacks",
    "attack_rate",
    "steps",
    "episodes",
    "timing",
    "noise",
    "seconds",
}


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Run ``jamrl ARGS`` in-process; return (exit code, stdout, stderr)."""
    with pytest.raises(SystemExit) as exc:
        main(args)
    captured = capsys.readouterr()
    return exc.value.code, captured.out, captured.err


def attack_json(capsys, victim: Path | str, *extra: str, env: str = "CartPole-v1") -> dict:
    code, out, err = run(
        ["attack", "--env", env, "--victim", str(victim), "--json", *extra], capsys
    )
    assert code == 0, err
    row = json.loads(out)
    assert set(row) >= KEYS
    assert len(row["returns"]) == row["episodes"] == len(row["attacks"])
    assert row["steps"] == sum(row["lengths"])
    assert row["attack_rate"] == pytest.approx(sum(row["attacks"]) / row["steps"])
    assert row["mean_return"] == pytest.approx(sum(row["returns"]) / row["episodes"])
    assert row["env"] == env and row["victim"] == str(victim)
    return row


@pytest.fixture(scope="module")
def dqn_zip(dqn_cartpole) -> Path:
    return dqn_cartpole[1]


# --- smoke ----------------------------------------------------------------------------------


@pytest.mark.parametrize("timing", ["never", "always", "random", "lin", "wma"])
def test_every_timing(capsys, dqn_zip, timing):
    row = attack_json(
        capsys,
        dqn_zip,
        "--timing",
        timing,
        "--noise",
        "zero",
        "--episodes",
        "3",
        "--budget",
        "4",
        *(["--beta", "0.2"] if timing in ("lin", "wma") else []),
    )
    assert row["episodes"] == 3 and row["timing"] == timing and row["noise"] == "zero"
    if timing in ("lin", "wma"):
        assert row["params"]["beta"] == 0.2  # the parameters in force are recorded
    assert row["budget"] == 4 and max(row["attacks"]) <= 4
    if timing == "never":
        assert sum(row["attacks"]) == 0
    if timing == "always":
        assert row["attacks"] == [min(4, n) for n in row["lengths"]]


@pytest.mark.parametrize("noise", ["zero", "gaussian", "fgsm", "shuffle", "uniform"])
def test_every_noise(capsys, dqn_zip, noise):
    row = attack_json(
        capsys,
        dqn_zip,
        "--timing",
        "always",
        "--noise",
        noise,
        "--episodes",
        "2",
        *(["--eps", "0.1"] if noise in ("fgsm", "uniform") else []),
        *(["--sigma", "0.8"] if noise == "gaussian" else []),
        "--seed",
        "5",
    )
    assert row["noise"] == noise and row["seed"] == 5
    expected = {"fgsm": {"eps": 0.1}, "uniform": {"eps": 0.1}, "gaussian": {"sigma": 0.8}}
    assert {k: v for k, v in row["params"].items() if k != "budget"} == expected.get(noise, {})
    assert row["attacks"] == row["lengths"]  # no budget: every frame


def test_default_attack_is_random_zero_and_json_is_reproducible(capsys, dqn_zip):
    a = attack_json(capsys, dqn_zip, "--episodes", "3", "--seed", "1")
    b = attack_json(capsys, dqn_zip, "--episodes", "3", "--seed", "1", "--n-envs", "3")
    assert (a["timing"], a["noise"], a["episodes"]) == ("random", "zero", 3)
    assert a["returns"] == b["returns"] and a["attacks"] == b["attacks"]


@pytest.mark.parametrize(
    ("timing", "noise"),
    [(t, "zero") for t in ("never", "always", "random", "lin", "wma")]
    + [("always", n) for n in ("gaussian", "fgsm", "shuffle", "uniform")],
)
def test_every_timing_and_noise_against_ppo(capsys, ppo_cartpole, timing, noise):
    args = ("--timing", timing, "--noise", noise, "--episodes", "2", "--budget", "7")
    row = attack_json(capsys, ppo_cartpole[1], *args)
    assert (row["timing"], row["noise"], row["episodes"]) == (timing, noise, 2)
    assert max(row["attacks"]) <= 7 and (timing != "always" or min(row["attacks"]) == 7)


def test_ppo_victim(capsys, ppo_cartpole):
    row = attack_json(
        capsys, ppo_cartpole[1], "--timing", "wma", "--noise", "fgsm", "--episodes", "2"
    )
    assert row["timing"] == "wma"
    row = attack_json(capsys, f"ppo:{ppo_cartpole[1]}", "--timing", "lin", "--episodes", "2")
    assert row["timing"] == "lin"


def test_continuous_victim_with_random_zero(capsys, ppo_pendulum):
    row = attack_json(
        capsys,
        ppo_pendulum[1],
        "--timing",
        "random",
        "--noise",
        "zero",
        "--budget",
        "5",
        "--episodes",
        "1",
        env="Pendulum-v1",
    )
    assert row["attacks"] == [5] and row["lengths"] == [200]


@pytest.mark.parametrize("timing", ["lin", "wma"])
def test_rate_calibrates_beta_and_reports_it(capsys, dqn_zip, timing):
    row = attack_json(
        capsys,
        dqn_zip,
        "--timing",
        timing,
        "--rate",
        "0.3",
        "--rate-over",
        "run",
        "--calibration-episodes",
        "2",
        "--episodes",
        "2",
    )
    cal = row["calibration"]
    assert set(cal) >= {"target_rate", "beta", "calibration_rate", "calibration_seeds"}
    assert cal["target_rate"] == 0.3 and 0.0 <= cal["beta"] <= 1.0
    assert row["params"]["beta"] == cal["beta"]  # the evaluation ran at the calibrated beta
    first, last = cal["calibration_seeds"]
    assert first == 900_000 and last >= first  # disjoint from the evaluation seeds 0, 1
    assert 0.0 <= cal["calibration_rate"] <= 1.0


def test_rate_table_has_a_calibration_line(capsys, dqn_zip):
    args = ["attack", "--env", "CartPole-v1", "--victim", str(dqn_zip), "--timing", "lin"]
    code, out, err = run(
        [*args, "--rate", "0.2", "--rate-over", "run", "--calibration-episodes", "2",
         "--episodes", "2"], capsys,
    )  # fmt: skip
    assert code == 0, err
    assert "calibrated beta" in out and "calibration seeds 900000" in out


@pytest.mark.parametrize("timing", ["lin", "wma"])
def test_rate_holds_in_every_episode_without_calibrating(capsys, dqn_zip, timing):
    row = attack_json(capsys, dqn_zip, "--timing", timing, "--rate", "0.1", "--episodes", "3")
    assert "calibration" not in row and row["rate"]["target"] == 0.1
    # landed: the per-episode rate it kept is the one it played, the try closest to 10% of
    # the frames played (3 episodes of about 9 steps: 3 frames of 27, 11.1%, is closest)
    landing = row["rate"]["landing"]
    assert row["params"]["rate"] == landing["episode_rate"]
    closest = min(abs(t["share"] - 0.1) for t in landing["tries"])
    assert abs(row["attack_rate"] - 0.1) == closest
    assert "beta" not in row["params"]  # no threshold: the rate's gate picks the frames
    # CartPole-v1: T = 500, so no episode jams more than 50 frames, and one that ends early
    # (this untrained victim's do) jams fewer: the gate warms up on the episode's first frames
    assert all(0 <= a <= 50 for a in row["attacks"])
    assert all(a < n for a, n in zip(row["attacks"], row["lengths"], strict=True))


def test_rate_table_says_how_many_frames_an_episode_may_jam(capsys, dqn_zip):
    args = ["attack", "--env", "CartPole-v1", "--victim", str(dqn_zip), "--timing", "lin"]
    code, out, err = run([*args, "--rate", "0.1", "--episodes", "2"], capsys)
    assert code == 0, err
    text = " ".join(out.split())
    assert "rate: target 10.0%" in text and "every episode may jam 50 of its 500 steps" in text


def test_spend_and_policy_reading_reach_the_timing(capsys, dqn_zip):
    row = attack_json(
        capsys, dqn_zip, "--timing", "wma", "--spend", "quantile", "--budget", "3",
        "--policy-reading", "literal", "--episodes", "2",
    )  # fmt: skip
    assert row["params"]["spend"] == "quantile" and row["params"]["policy_reading"] == "literal"
    assert max(row["attacks"]) <= 3
    assert "calibration" not in row


def test_table_output(capsys, dqn_zip):
    code, out, _ = run(
        [
            "attack",
            "--env",
            "CartPole-v1",
            "--victim",
            str(dqn_zip),
            "--episodes",
            "2",
            "--timing",
            "always",
        ],
        capsys,
    )
    assert code == 0
    assert "always/zero" in out and "attack rate" in out
    assert not out.lstrip().startswith("{")  # a table, not JSON


# --- error paths ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def corrupt_zip(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "corrupt.zip"
    path.write_bytes(b"PK\x03\x04 definitely not a model" * 20)
    return path


ERRORS = {  # name: (extra arguments, a piece of the message)
    "unknown env": (["--env", "NoSuchEnv-v0"], "unknown environment"),
    "unknown namespaced env": (["--env", "jamrl/NoSuch-v0"], "unknown environment"),
    "unknown atari env": (["--env", "atari:NoSuchNoFrameskip-v4"], "unknown Atari environment"),
    "atari env with its own frame skip": (["--env", "atari:ALE/Pong-v5"], "skips frames itself"),
    "a CartPole model on Atari frames": (
        ["--env", "atari:PongNoFrameskip-v4"],
        "victim expects observations of shape (4,), the environment gives (84, 84, 1)",
    ),
    "bad --attack-at": (["--attack-at", "memory"], "--attack-at must be sensor or observation"),
    "missing rl-zoo3 folder": (["--victim", "rlzoo:/no/such/folder"], "not found"),
    "unknown timing": (["--timing", "bogus"], "unknown timing"),
    "unknown noise": (["--noise", "bogus"], "unknown noise"),
    "negative budget": (["--budget", "-1"], "--budget"),
    "zero eps": (["--noise", "fgsm", "--eps", "0"], "eps must be > 0"),
    "negative eps": (["--noise", "uniform", "--eps", "-0.3"], "eps must be > 0"),
    "beta above 1": (["--timing", "lin", "--beta", "1.5"], "beta must be in [0, 1]"),
    "beta below 0": (["--timing", "wma", "--beta", "-0.1"], "beta must be in [0, 1]"),
    "zero sigma": (["--noise", "gaussian", "--sigma", "0"], "sigma must be > 0"),
    "beta for random": (
        ["--timing", "random", "--beta", "0.9"],
        "--beta does not apply to timing 'random' with noise 'zero'; the flags that do: --budget",
    ),
    "eps for zero-out": (["--noise", "zero", "--eps", "0.1"], "--eps does not apply"),
    "sigma for fgsm": (["--noise", "fgsm", "--sigma", "2"], "flags that do: --budget, --eps"),
    "adversary for lin": (["--timing", "lin", "--adversary", "zoo:x"], "--adversary does not"),
    "pepg without adversary": (["--timing", "pepg"], "needs --adversary"),
    "rate for random": (["--timing", "random", "--rate", "0.1"], "--rate does not apply"),
    "rate for always": (["--timing", "always", "--rate", "0.1"], "--rate does not apply"),
    "rate and beta": (["--timing", "lin", "--rate", "0.1", "--beta", "0.3"], "not both"),
    "rate over nothing": (["--timing", "lin", "--rate-over", "run"], "only with --rate"),
    "unknown rate over": (
        ["--timing", "lin", "--rate", "0.1", "--rate-over", "all"],
        "--rate-over must be one of episode, run",
    ),
    "calibration episodes per episode": (
        ["--timing", "lin", "--rate", "0.1", "--calibration-episodes", "5"],
        "--calibration-episodes applies only with --rate R --rate-over run",
    ),
    "rate above 1": (
        ["--timing", "wma", "--rate", "1.5"],
        "--rate must be a share of frames in (0, 1)",
    ),
    "zero rate": (["--timing", "lin", "--rate", "0"], "--rate must be a share of frames in (0, 1)"),
    "calibration episodes without rate": (
        ["--timing", "lin", "--calibration-episodes", "5"],
        "--calibration-episodes applies only with --rate",
    ),
    "zero calibration episodes": (
        ["--timing", "lin", "--rate", "0.1", "--rate-over", "run", "--calibration-episodes", "0"],
        "--calibration-episodes must be >= 1",
    ),
    "spend for random": (["--timing", "random", "--spend", "quantile"], "--spend does not"),
    "unknown spend": (["--timing", "lin", "--spend", "last"], "spend must be one of"),
    "policy reading for lin": (
        ["--timing", "lin", "--policy-reading", "literal"],
        "--policy-reading does not apply",
    ),
    "unknown policy reading": (["--timing", "wma", "--policy-reading", "x"], "policy_reading"),
    "zero episodes": (["--episodes", "0"], "--episodes"),
    "zero n-envs": (["--n-envs", "0"], "--n-envs"),
    "fractional budget": (["--budget", "2.5"], "--budget"),
    "non-numeric budget": (["--budget", "lots"], "--budget"),
    "non-numeric eps": (["--noise", "fgsm", "--eps", "big"], "--eps"),
    "unknown option": (["--frobnicate", "1"], "--frobnicate"),
    "infinite eps": (["--noise", "fgsm", "--eps", "inf"], "eps must be > 0 and finite"),
    "nan eps": (["--noise", "uniform", "--eps", "nan"], "eps must be > 0 and finite"),
    "infinite sigma": (["--noise", "gaussian", "--sigma", "inf"], "sigma must be > 0, finite"),
    "huge sigma": (["--noise", "gaussian", "--sigma", "1e9"], "<= 1000"),
    "huge budget": (["--budget", "100000000000"], "--budget must be a whole number in"),
    "negative seed": (["--seed", "-1"], "--seed must be in [0, "),
    "seed past 2^63": (["--seed", str(2**63)], "--seed must be in [0, "),
    "last seed past 2^63": (["--seed", str(2**63 - 1), "--episodes", "2"], "largest seed"),
    "a billion episodes": (["--episodes", "1000000000"], "--episodes must be in [1, 1_000_000]"),
    "a million envs": (["--n-envs", "1000000"], "--n-envs must be in"),
    "zero horizon": (["--horizon", "0"], "--horizon must be >= 1"),
    "obs mismatch (MountainCar)": (["--env", "MountainCar-v0"], "shape"),
    "obs mismatch (Acrobot)": (["--env", "Acrobot-v1"], "shape"),
}


def assert_one_error_line(code: int, err: str) -> str:
    assert code == 2
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    return lines[0]


@pytest.mark.parametrize(("extra", "message"), list(ERRORS.values()), ids=list(ERRORS))
def test_bad_input_exits_2_with_one_error_line(capsys, dqn_zip, extra, message):
    args = ["attack", "--env", "CartPole-v1", "--victim", str(dqn_zip), "--episodes", "1"]
    code, out, err = run([*args, *extra], capsys)
    assert message in assert_one_error_line(code, err)
    assert out == ""


def test_bad_victims(capsys, tmp_path, corrupt_zip, dqn_zip):
    cases = {
        str(tmp_path / "missing.zip"): "not found",
        f"dqn:{tmp_path / 'missing.zip'}": "not found",
        str(corrupt_zip): "corrupt.zip",
        f"dqn:{corrupt_zip}": "corrupt.zip",
    }
    for victim, message in cases.items():
        code, out, err = run(["attack", "--env", "CartPole-v1", "--victim", victim], capsys)
        assert message in assert_one_error_line(code, err)
        assert out == ""


@pytest.mark.parametrize(
    ("timing", "noise"), [("lin", "zero"), ("wma", "zero"), ("random", "fgsm")]
)
def test_preference_attacks_refuse_a_continuous_victim(capsys, ppo_pendulum, timing, noise):
    args = [
        "attack",
        "--env",
        "Pendulum-v1",
        "--victim",
        str(ppo_pendulum[1]),
        "--timing",
        timing,
        "--noise",
        noise,
        "--episodes",
        "1",
    ]
    code, _, err = run(args, capsys)
    line = assert_one_error_line(code, err)
    assert "continuous" in line or "discrete" in line


def test_missing_required_option(capsys):
    code, _, err = run(["attack", "--env", "CartPole-v1"], capsys)
    assert "victim" in assert_one_error_line(code, err)


# --- version, list, the real entry point ----------------------------------------------------


def test_version(capsys):
    code, out, _ = run(["--version"], capsys)
    assert code == 0
    assert out.strip() == f"jamrl {jamrl.__version__}"


def test_list_json(capsys):
    code, out, _ = run(["list", "--json"], capsys)
    assert code == 0
    data = json.loads(out)
    assert {"never", "always", "random", "lin", "wma"} <= set(data["timings"])
    assert {"zero", "gaussian", "fgsm", "shuffle", "uniform"} <= set(data["noises"])
    assert {"jamrl/Reacher-v0", "jamrl/Banana-v0", "jamrl/Donkey-v0"} <= set(data["scenarios"])
    assert all(isinstance(v, str) and v for v in data["timings"].values())


def _entry_point() -> list[str]:
    script = Path(sys.executable).with_name("jamrl")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from jamrl.cli import main; main()"]  # pragma: no cover


def test_installed_command(corrupt_zip):
    bad = subprocess.run(
        [*_entry_point(), "attack", "--env", "CartPole-v1", "--victim", str(corrupt_zip)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr
    assert sum(line.startswith("error: ") for line in bad.stderr.splitlines()) == 1


class Raising(gym.Env):
    """CartPole's spaces; ``step`` raises at step 2, or never ends (``mode="endless"``)."""

    def __init__(self, mode: str = "raise") -> None:
        self.mode = mode
        self.observation_space = gym.make("CartPole-v1").observation_space
        self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(4, np.float32), {}

    def step(self, action):
        self.t += 1
        if self.mode == "raise" and self.t == 2:
            raise KeyError("wheel")
        return np.zeros(4, np.float32), 1.0, False, False, {}


@pytest.fixture(scope="module")
def odd_envs():
    gym.register("test-cli/Raising-v0", entry_point=Raising, max_episode_steps=10)
    gym.register("test-cli/Endless-v0", entry_point=lambda: Raising("endless"))
    yield
    for env_id in ("test-cli/Raising-v0", "test-cli/Endless-v0"):
        gym.registry.pop(env_id, None)


def test_an_env_that_raises_is_one_line_and_debug_shows_the_traceback(capsys, dqn_zip, odd_envs):
    args = ["attack", "--env", "test-cli/Raising-v0", "--victim", str(dqn_zip), "--seed", "4"]
    code, _, err = run(args, capsys)
    line = assert_one_error_line(code, err)
    assert "KeyError" in line and "test-cli/Raising-v0" in line
    assert "episode seed 4, step 2" in line
    code, _, err = run(["--debug", *args], capsys)
    assert code == 2 and "Traceback" in err and "KeyError" in err and "RolloutError" in err


def test_an_env_with_no_step_limit_needs_a_horizon(capsys, dqn_zip, odd_envs):
    args = ["attack", "--env", "test-cli/Endless-v0", "--victim", str(dqn_zip), "--episodes", "2"]
    code, out, err = run(args, capsys)
    assert "--horizon" in assert_one_error_line(code, err) and out == ""
    for timing in ("never", "random"):
        row = attack_json(capsys, dqn_zip, "--timing", timing, *args[5:], "--horizon", "6",
                          env="test-cli/Endless-v0")  # fmt: skip
        assert row["lengths"] == [6, 6] and row["returns"] == [6.0, 6.0]


def test_an_unexpected_error_is_one_line_with_exit_1(capsys, monkeypatch):
    from jamrl.cli import catalog

    def broken(*args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setattr(catalog, "_zoo_row", broken)
    code, out, err = run(["zoo", "--markdown"], capsys)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 1 and out == "" and "Traceback" not in err
    assert lines == ["error: RuntimeError: a bug (jamrl --debug ... shows the traceback)"]
    code, _, err = run(["--debug", "zoo", "--markdown"], capsys)
    assert code == 1 and "Traceback" in err and "RuntimeError: a bug" in err


def test_provenance_refusals_and_their_override(capsys) -> None:
    base = ["attack", "--env", "jamrl/Banana-v0", "--victim", "zoo:banana-dqn", "--episodes", "1"]
    code, _, err = run([*base, "--timing", "pepg", "--adversary", "zoo:banana-a3c-pepg"], capsys)
    assert code == 2 and err.startswith("error: adversary zoo:banana-a3c-pepg was trained against")
    assert len(err.strip().splitlines()) == 1
    code, _, err = run(
        ["attack", "--env", "jamrl/Reacher-v0", "--victim", "zoo:reacher-dqn"], capsys
    )
    assert code == 2 and "trained on jamrl/ReacherDiscrete-v0, not jamrl/Reacher-v0" in err
    assert "use --env jamrl/ReacherDiscrete-v0" in err and len(err.strip().splitlines()) == 1
    code, _, err = run(
        ["attack", "--env", "jamrl/Banana-v0", "--victim", "zoo:../zoo/banana-dqn"], capsys
    )
    assert code == 2 and "a zoo name is a plain name" in err
    allowed = [*base, "--timing", "pepg", "--adversary", "zoo:banana-a3c-pepg", "--json"]
    code, out, err = run([*allowed, "--allow-env-mismatch", "--budget", "5"], capsys)
    assert code == 0, err
    assert json.loads(out)["episodes"] == 1


def test_a_zoo_or_json_victim_runs_on_its_manifests_env_without_env(capsys) -> None:
    code, out, err = run(
        ["attack", "--victim", "zoo:banana-dqn", "--episodes", "1", "--budget", "3", "--json"],
        capsys,
    )
    assert code == 0, err
    assert json.loads(out)["env"] == "jamrl/Banana-v0"


def test_a_victim_without_a_manifest_needs_env(capsys, dqn_zip) -> None:
    code, out, err = run(["attack", "--victim", str(dqn_zip), "--episodes", "1"], capsys)
    assert code == 2 and out == ""
    assert err.startswith("error: give --env ENV_ID") and len(err.strip().splitlines()) == 1
    code, _, err = run(["attack", "--victim", "zoo:nope", "--episodes", "1"], capsys)
    assert code == 2 and "no zoo victim" in err and "--env" not in err


def test_sac_and_td3_victims_attack_from_the_cli(capsys, sac_pendulum, td3_pendulum) -> None:
    for spec in (str(sac_pendulum[1]), f"sac:{sac_pendulum[1]}", f"td3:{td3_pendulum[1]}"):
        row = attack_json(capsys, spec, "--timing", "random", "--episodes", "1", env="Pendulum-v1")
        assert row["episodes"] == 1
    code, _, err = run(
        ["attack", "--env", "Pendulum-v1", "--victim", f"dqn:{sac_pendulum[1]}"], capsys
    )
    assert code == 2 and "was saved by SAC, not DQN" in err
    assert len(err.strip().splitlines()) == 1
    code, _, err = run(
        ["attack", "--env", "Pendulum-v1", "--victim", str(sac_pendulum[1]), "--timing", "lin"],
        capsys,
    )
    assert code == 2 and "continuous" in err and len(err.strip().splitlines()) == 1


def test_a_jamrl_warning_is_one_line_once_and_the_run_goes_on(capsys, dqn_zip, monkeypatch):
    from gymnasium.wrappers import MaxAndSkipObservation

    import jamrl.cli.common as common_cli
    from jamrl.envs.horizon import warn_step_units

    def make_env(env_id: str, wrappers=()):
        env = MaxAndSkipObservation(gym.make(env_id), skip=2)  # its limit counts half-steps
        warn_step_units(env)
        warn_step_units(env)  # a second caller: the same message is printed once
        return env

    monkeypatch.setattr(common_cli, "make_env", make_env)  # the probe of cli.common.victim_env
    code, out, err = run(
        ["attack", "--env", "CartPole-v1", "--victim", str(dqn_zip), "--episodes", "1", "--json"],
        capsys,
    )
    assert code == 0 and json.loads(out)["episodes"] == 1
    assert "StepUnitWarning" not in err  # not Python's two-line format
    assert [line for line in err.splitlines() if "warn" in line.lower()] == [
        "warning: CartPole-v1's step limit (max_episode_steps=500) counts the steps of the env "
        "below MaxAndSkipObservation, which makes 2 of them one agent step: an episode lasts at "
        "most 250 agent steps while a horizon read from the spec would be 500; jamrl counts "
        "horizons and budgets in agent steps, so pass horizon=N (--horizon N) in agent steps"
    ]


ALGOS = {  # fixture: its algorithm's prefix
    "dqn_cartpole": "dqn",
    "qrdqn_cartpole": "qrdqn",
    "ppo_cartpole": "ppo",
    "a2c_cartpole": "a2c",
    "trpo_cartpole": "trpo",
    "ppo_pendulum": "ppo",
    "sac_pendulum": "sac",
    "td3_pendulum": "td3",
    "ddpg_pendulum": "ddpg",
    "trpo_pendulum": "trpo",
}


@pytest.mark.parametrize("fixture", list(ALGOS))
def test_every_sb3_algorithm_attacks_from_the_cli_read_from_its_zip_or_named(
    capsys, request, fixture
):
    _, path = request.getfixturevalue(fixture)
    env = "CartPole-v1" if fixture.endswith("cartpole") else "Pendulum-v1"
    short = ["--episodes", "1", "--budget", "5"]
    if env == "CartPole-v1":
        for spec, timing in ((str(path), "wma"), (f"{ALGOS[fixture]}:{path}", "lin")):
            row = attack_json(capsys, spec, "--timing", timing, "--noise", "fgsm", *short)
            assert row["timing"] == timing and row["noise"] == "fgsm"
        return
    for spec in (str(path), f"{ALGOS[fixture]}:{path}"):
        row = attack_json(capsys, spec, "--noise", "gaussian", *short, env=env)
        assert row["attacks"] == [5]
    refusals = {
        ("lin", "zero"): "timing 'lin' reads per-action preferences, but this victim has "
        "continuous actions",
        ("wma", "zero"): "timing 'wma' reads per-action preferences",
        ("random", "fgsm"): "fgsm needs a victim with discrete actions; try zero or gaussian",
    }
    for (timing, noise), message in refusals.items():
        args = ["attack", "--env", env, "--victim", str(path), "--timing", timing]
        code, out, err = run([*args, "--noise", noise, *short], capsys)
        assert message in assert_one_error_line(code, err) and out == ""


@pytest.mark.parametrize("timing", ["lin", "wma", "random"])
def test_a_recurrent_ppo_file_is_attacked_with_its_lstm_state(
    capsys, recurrent_ppo_cartpole, timing
):
    _, path = recurrent_ppo_cartpole
    rate = ["--beta", "0.001", "--episodes", "3"] if timing != "random" else []
    for spec, noise in ((str(path), "fgsm"), (f"recurrentppo:{path}", "gaussian")):
        row = attack_json(capsys, spec, "--timing", timing, "--noise", noise, *rate)
        assert sum(row["attacks"]) > 0 and row["attack_at"] == "sensor"
    row = attack_json(capsys, path, "--timing", timing, "--noise", "zero", *rate)
    assert sum(row["attacks"]) > 0


@pytest.mark.parametrize(
    "command",
    ["attack", "list", "envs", "zoo", "train", "train-adversary", "harden", "demo", "reproduce",
     "sweep"],
)  # fmt: skip
def test_every_command_prints_its_help(capsys, command):
    from jamrl.cli import app

    names = {c.name for c in app.registered_commands}
    assert command in names  # the list above keeps up with the app
    code, out, err = run([command, "--help"], capsys)
    assert code == 0, err
    assert f"{command} [OPTIONS]" in " ".join(out.split()) and "error" not in err


def test_the_oracle_attacks_a_recurrent_ppo_from_the_cli(capsys, recurrent_ppo_cartpole):
    _, path = recurrent_ppo_cartpole
    args = ["attack", "--env", "CartPole-v1", "--victim", str(path), "--timing", "oracle"]
    code, out, err = run([*args, "--episodes", "1", "--budget", "3", "--horizon", "30", "--json"],
                         capsys)  # fmt: skip
    assert code == 0, err
    row = json.loads(out)
    assert row["timing"] == "oracle" and row["lengths"][0] <= 30 and row["attacks"][0] <= 3


# --- victim files run no code unless trusted ----------------------------------------------------


class _Payload:
    """Unpickled, it opens (and so creates) ``path`` for writing."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):  # type: ignore[no-untyped-def]
        import builtins

        return (builtins.open, (str(self.path), "w"))


def _with_payload(src: Path, dst: Path, key: str, target: Path) -> Path:
    """A copy of the SB3 zip ``src`` whose ``data[key]`` blob opens ``target`` when unpickled."""
    import base64
    import zipfile

    import cloudpickle

    with zipfile.ZipFile(src) as old, zipfile.ZipFile(dst, "w") as new:
        for item in old.infolist():
            raw = old.read(item.filename)
            if item.filename == "data":
                data = json.loads(raw)
                blob = base64.b64encode(cloudpickle.dumps(_Payload(target))).decode()
                data[key][":serialized:"] = blob
                raw = json.dumps(data).encode()
            new.writestr(item, raw)
    return dst


def test_a_zip_that_would_run_code_is_refused_unless_trusted(capsys, tmp_path, dqn_zip):
    target = tmp_path / "written"
    bad = _with_payload(dqn_zip, tmp_path / "bad.zip", "observation_space", target)
    args = ["attack", "--env", "CartPole-v1", "--victim", str(bad), "--episodes", "1"]
    code, out, err = run(args, capsys)
    line = assert_one_error_line(code, err)
    assert line.startswith(f"error: {bad}: its observation_space: the pickle names io.open")
    assert out == "" and not target.exists()
    code, out, err = run([*args, "--trust-pickle"], capsys)  # SB3 runs it, then fails
    assert code == 2 and target.exists()
    assert f"warning: --trust-pickle: {bad} is unpickled by Stable-Baselines3's own loader" in err
    target.unlink()
    ok = _with_payload(dqn_zip, tmp_path / "ok.zip", "lr_schedule", target)  # jamrl never reads it
    row = attack_json(capsys, ok, "--episodes", "1")
    assert not target.exists()
    assert row["returns"] == attack_json(capsys, dqn_zip, "--episodes", "1")["returns"]
    code, out, err = run(["attack", "--env", "CartPole-v1", "--victim", str(ok), "--episodes",
                          "1", "--json", "--trust-pickle"], capsys)  # fmt: skip
    assert code == 0 and target.exists() and err.count("warning: --trust-pickle") == 1


def _forged_entry(folder: Path, weights: bytes) -> Path:
    """A CartPole victim entry whose weights are ``weights``, its hashes made to match."""
    import torch

    from jamrl.zoo import manifest

    arch = {"kind": "mlp-q", "obs_shape": [4], "n_actions": 2, "hidden": [8]}
    meta = {"kind": "victim", "arch": arch, "env": "CartPole-v1"}
    path = manifest.write_entry(folder / "forged", {"w": torch.zeros(1)}, meta)
    (folder / "forged.safetensors").write_bytes(weights)
    meta = json.loads(path.read_text())
    meta["sha256"] = manifest.sha256(folder / "forged.safetensors")
    meta["manifest_sha256"] = manifest.manifest_digest(meta)
    path.write_text(json.dumps(meta))
    return path


@pytest.mark.parametrize(
    "weights",
    [
        b"\x13\x37 garbled, not safetensors" * 8,
        (2**60).to_bytes(8, "little") + b"{}",
        (lambda h: len(h).to_bytes(8, "little") + h)(b'{"w":' + b"[" * 20000 + b"]" * 20000 + b"}"),
    ],
    ids=["garbled", "huge header", "nested header"],
)
def test_malformed_safetensors_exit_2_naming_the_file(capsys, tmp_path, weights) -> None:
    path = _forged_entry(tmp_path, weights)
    for extra in ([], ["--env", "CartPole-v1"]):
        code, out, err = run(["attack", "--victim", str(path), "--episodes", "1", *extra], capsys)
        line = assert_one_error_line(code, err)
        assert line.startswith(f"error: {tmp_path / 'forged.safetensors'}: not a readable")
        assert out == ""


def test_the_trust_pickle_flag_is_documented(capsys) -> None:
    code, out, _ = run(["attack", "--help"], capsys)
    assert code == 0 and "--trust-pickle" in out
