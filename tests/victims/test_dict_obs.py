"""Dict observations: flattened per row, jammed key by key, never across keys."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

from jamrl.attack import AttackSpec, TimedAttack, build_attacker
from jamrl.errors import JamrlError
from jamrl.evaluation import evaluate
from jamrl.victims.adapt import as_victim
from jamrl.victims.dict_obs import DictLayout, flatten_env, layout_of

ENV_ID = "jamrl-test/TwoKeys-v0"


class TwoKeys(gym.Env):
    """A position (3,) and a camera (8, 8, 1); reward 1 when the action matches the sign
    of position[0] + the camera's mean - 0.5."""

    metadata = {"render_modes": ["rgb_array"]}  # noqa: RUF012 - as gymnasium.Env declares it

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Dict(
            {
                "position": gym.spaces.Box(-1, 1, (3,), np.float32),
                "camera": gym.spaces.Box(0, 1, (8, 8, 1), np.float32),
            }
        )
        self.action_space = gym.spaces.Discrete(2)
        self._obs: dict = {}

    def _draw(self) -> dict:
        self._obs = self.observation_space.sample()
        return self._obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.observation_space.seed(int(self.np_random.integers(2**31)))
        return self._draw(), {}

    def step(self, action):
        o = self._obs
        good = int(o["position"][0] + o["camera"].mean() - 0.5 > 0)
        return self._draw(), float(action == good), False, False, {}


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=TwoKeys, max_episode_steps=20)


@pytest.fixture(scope="module")
def ppo_dict(tmp_path_factory):
    """(model, saved .zip) of a PPO MultiInputPolicy trained 256 steps on TwoKeys."""
    from stable_baselines3 import PPO

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PPO("MultiInputPolicy", ENV_ID, n_steps=64, batch_size=64, n_epochs=2, seed=0,
                    device="cpu", policy_kwargs={"net_arch": [32]})  # fmt: skip
        model.learn(256)
    path = tmp_path_factory.mktemp("dict") / "ppo-dict.zip"
    model.save(path)
    return model, path


def _readings(n: int = 4, seed: int = 0) -> np.ndarray:
    env = flatten_env(gym.make(ENV_ID))
    return np.stack([env.reset(seed=seed + i)[0] for i in range(n)])


def _attacker(model, noise: str, obs_key: str | None = None, **kw):
    env = flatten_env(gym.make(ENV_ID))
    victim = as_victim(model, observation_space=env.env.observation_space)
    a = build_attacker(victim, env, "always", noise, obs_key=obs_key, **kw)
    a.reset(0, 0)
    return a, DictLayout(env.env.observation_space)


def test_clean_runs_equal_evaluate_policy(ppo_dict):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    model, _ = ppo_dict
    want = []
    for s in range(4):
        venv = make_vec_env(ENV_ID, n_envs=1, seed=s)
        r, _ = evaluate_policy(model, venv, 1, deterministic=True, return_episode_rewards=True)
        want.append(float(r[0]))
    assert len(set(want)) > 1  # the episodes differ: the parity is not trivial
    for n in (1, 2):
        assert evaluate(model, ENV_ID, episodes=4, n_envs=n).returns.tolist() == want


@pytest.mark.parametrize("noise", ["zero", "gaussian", "fgsm"])
@pytest.mark.parametrize(("key", "other"), [("position", "camera"), ("camera", "position")])
def test_attacking_one_key_leaves_the_other_bit_identical(ppo_dict, noise, key, other):
    a, layout = _attacker(ppo_dict[0], noise, key)
    keys = {k.name: k for k in layout.keys}
    x = _readings(1)
    d = a(x, np.zeros(1, int), np.zeros(1, int))
    assert d.reading is not None
    np.testing.assert_array_equal(keys[other].take(d.reading), keys[other].take(x))
    assert (keys[key].take(d.reading) != keys[key].take(x)).any()


def test_by_default_every_box_key_is_jammed_and_fgsm_stays_within_eps(ppo_dict):
    a, layout = _attacker(ppo_dict[0], "fgsm", eps=0.05)
    x = _readings(1)
    d = a(x, np.zeros(1, int), np.zeros(1, int))
    assert d.reading is not None
    for k in layout.keys:
        moved = np.abs(k.take(d.reading) - k.take(x))
        assert moved.max() <= 0.05 + 1e-6 and moved.max() > 0


def test_the_gaussian_filter_never_mixes_keys(ppo_dict):
    a, layout = _attacker(ppo_dict[0], "gaussian", sigma=3.0)
    x = np.zeros((1, layout.flat_space.shape[0]), np.float32)
    keys = {k.name: k for k in layout.keys}
    x[:, keys["position"].start : keys["position"].stop] = -1.0
    x[:, keys["camera"].start : keys["camera"].stop] = 1.0
    d = a(x, np.zeros(1, int), np.zeros(1, int))
    np.testing.assert_array_equal(d.reading, x)  # each key is constant: its own blur keeps it
    x[:, keys["camera"].start] = 0.0  # one camera pixel: its blur stays in the camera
    d = a(x, np.zeros(1, int), np.zeros(1, int))
    np.testing.assert_array_equal(keys["position"].take(d.reading), keys["position"].take(x))
    assert (keys["camera"].take(d.reading) != keys["camera"].take(x)).sum() > 1


def test_unknown_and_misplaced_obs_keys_are_refused(ppo_dict):
    model, _ = ppo_dict
    with pytest.raises(JamrlError, match="unknown obs key 'lidar'; the keys are: camera, position"):
        evaluate(model, ENV_ID, AttackSpec("always", "zero"), episodes=1, obs_key="lidar")
    with pytest.raises(JamrlError, match="applies to a Dict observation space"):
        env = gym.make("CartPole-v1")
        build_attacker(_linear_victim(env), env, "always", "zero", obs_key="x")


def _linear_victim(env):
    import torch

    from jamrl.victims.torch_modules import TorchVictim

    return TorchVictim(torch.nn.Linear(4, 2), "q", env.observation_space, env.action_space)


def test_discrete_keys_are_left_alone_by_default_and_refused_by_name():
    space = gym.spaces.Dict(
        {"mode": gym.spaces.Discrete(3), "camera": gym.spaces.Box(0, 1, (4, 4, 1))}
    )
    layout = DictLayout(space)
    assert [k.name for k in layout.targets(None)] == ["camera"]
    with pytest.raises(JamrlError, match=r"obs key 'mode' is Discrete\(3\): only Box keys"):
        layout.targets("mode")
    with pytest.raises(JamrlError, match=r"name one of the Box keys \(camera\), or leave"):
        layout.targets("mode")
    with pytest.raises(JamrlError, match="no Box key"):
        DictLayout(gym.spaces.Dict({"mode": gym.spaces.Discrete(3)})).targets(None)


def test_a_user_flatten_observation_is_read_as_its_dict():
    env = gym.wrappers.FlattenObservation(gym.make(ENV_ID))
    layout = layout_of(env)
    assert layout is not None and layout.names == ["camera", "position"]  # Gymnasium sorts the keys
    assert layout_of(gym.make("CartPole-v1")) is None


def test_evaluate_and_timed_attack_jam_one_key(ppo_dict):
    model, _ = ppo_dict
    spec = AttackSpec("random", "gaussian", budget=5)
    r = evaluate(model, ENV_ID, spec, episodes=2, n_envs=2, obs_key="camera")
    assert r.attacks.tolist() == [5, 5] and r.extra["obs_key"] == "camera"
    env = TimedAttack(gym.make(ENV_ID), model, "always", "zero", obs_key="position")
    obs, info = env.reset(seed=0)
    clean, _ = gym.make(ENV_ID).reset(seed=0)
    assert info["attacked"] and set(obs) == {"position", "camera"}
    assert not obs["position"].any()
    np.testing.assert_array_equal(obs["camera"], clean["camera"])


def test_the_cli_takes_obs_key(ppo_dict, capsys):
    import json

    from jamrl.cli import main

    _, path = ppo_dict
    base = ["attack", "--env", ENV_ID, "--victim", str(path), "--episodes", "2"]
    with pytest.raises(SystemExit) as exc:
        main([*base, "--obs-key", "camera", "--noise", "fgsm", "--json"])
    out = capsys.readouterr()
    assert exc.value.code == 0, out.err
    row = json.loads(out.out)
    assert row["obs_key"] == "camera" and sum(row["attacks"]) > 0
    with pytest.raises(SystemExit) as exc:
        main([*base, "--obs-key", "lidar"])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert exc.value.code == 2 and err == [
        "error: unknown obs key 'lidar'; the keys are: camera, position"
    ]


def test_a_recurrent_multi_input_victim_scores_as_evaluate_policy():
    sb3_contrib = pytest.importorskip("sb3_contrib")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kw = {"lstm_hidden_size": 8, "net_arch": [16]}
        model = sb3_contrib.RecurrentPPO("MultiInputLstmPolicy", ENV_ID, n_steps=32,
                                         batch_size=32, n_epochs=1, seed=0, device="cpu",
                                         policy_kwargs=kw)  # fmt: skip
        model.learn(64)
    want = []
    for s in range(3):
        venv = make_vec_env(ENV_ID, n_envs=1, seed=s)
        r, _ = evaluate_policy(model, venv, 1, deterministic=True, return_episode_rewards=True)
        want.append(float(r[0]))
    assert evaluate(model, ENV_ID, episodes=3, n_envs=2).returns.tolist() == want
    spec = AttackSpec("random", "fgsm", budget=5)
    assert evaluate(model, ENV_ID, spec, episodes=1, obs_key="camera").attacks.tolist() == [5]


def test_a_text_key_is_one_error_naming_the_wrapper_that_drops_it():
    space = gym.spaces.Dict(
        {
            "pos": gym.spaces.Box(-1, 1, (2,)),
            "note": gym.spaces.Text(8),
            "mode": gym.spaces.Discrete(2),
        }
    )
    for make in (lambda: DictLayout(space), lambda: flatten_env(_Observes(space))):
        with pytest.raises(JamrlError) as info:  # not flatten_space's bare NotImplementedError
            make()
        message = str(info.value)
        assert message.startswith("Dict key 'note' is a Text space: jamrl flattens")
        assert 'FilterObservation(env, ["mode", "pos"])' in message
        flag = (
            """--wrapper 'gymnasium.wrappers:FilterObservation:{"filter_keys": ["mode", "pos"]}'"""
        )
        assert flag in message
    nested = gym.spaces.Dict({"inner": gym.spaces.Tuple([gym.spaces.Discrete(2)])})
    with pytest.raises(JamrlError, match="'inner' is a Tuple space, and so is every other key"):
        DictLayout(nested)


class _Observes(gym.Env):
    """An env observing ``space`` (its samples), 5 steps long."""

    action_space = gym.spaces.Discrete(2)

    def __init__(self, space):
        self.observation_space = space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def test_minigrids_mission_is_one_error_line_and_exit_2_from_the_command_line(tmp_path, capsys):
    pytest.importorskip("minigrid")
    from minigrid.wrappers import ImgObsWrapper
    from stable_baselines3 import DQN

    from jamrl.cli import main

    env_id = "minigrid:MiniGrid-Empty-5x5-v0"
    DQN("MlpPolicy", ImgObsWrapper(gym.make(env_id)), device="cpu").save(tmp_path / "dqn.zip")
    with pytest.raises(SystemExit) as exc:
        main(["attack", "--env", env_id, "--victim", f"dqn:{tmp_path / 'dqn.zip'}",
              "--horizon", "5", "--episodes", "1"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and len(err.splitlines()) == 1, err
    assert err.startswith("error: Dict key 'mission' is a MissionSpace: jamrl flattens")
    assert 'FilterObservation(env, ["direction", "image"])' in err
    assert "minigrid.wrappers.ImgObsWrapper keeps the image alone" in err
