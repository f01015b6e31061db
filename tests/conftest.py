"""Shared fixtures for jamrl's core tests: tiny SB3 victims, cheap fake envs, linear victims.

The SB3 models are trained once per session for a few hundred steps (seconds on
two cores) and saved under ``tmp_path_factory``; they are weak agents, which is
all the attack machinery needs.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, settings

from jamrl.victims.torch_modules import TorchVictim

torch.set_num_threads(1)

settings.register_profile(
    "jamrl",
    deadline=None,
    derandomize=True,  # fixed examples: the suite is reproducible run to run
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("jamrl")

POLICY_KWARGS: dict[str, Any] = {"net_arch": [32, 32]}


def _quiet(model: Any) -> None:
    """Give SB3 a logger that writes nowhere (its default leaves an SB3-* folder in /tmp)."""
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(None, []))


class FixedLengthEnv(gym.Env[np.ndarray, np.int64]):
    """A cheap seeded env: Box(4,) observations drawn from ``np_random``, 2 actions.

    Each episode lasts a length drawn uniformly from ``[min_len, max_len]`` at
    reset (from the reset seed), unless the agent's action is 1 on a step where
    ``die_on_one`` is set. The reward is 1 per step plus the action, so returns
    depend on what the victim does.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, min_len: int = 10, max_len: int = 10, low: float = -1.0, high: float = 1.0):
        self.min_len, self.max_len = min_len, max_len
        self.observation_space = gym.spaces.Box(low, high, (4,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self._t = 0
        self._len = max_len

    def _obs(self) -> np.ndarray:
        return self.np_random.uniform(-1.0, 1.0, 4).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):  # type: ignore[override]
        super().reset(seed=seed)
        self._t = 0
        self._len = int(self.np_random.integers(self.min_len, self.max_len + 1))
        return self._obs(), {}

    def step(self, action):  # type: ignore[no-untyped-def]
        self._t += 1
        reward = 1.0 + float(action)
        return self._obs(), reward, self._t >= self._len, False, {}


class ImageEnv(gym.Env[np.ndarray, np.int64]):
    """A channel-last uint8 camera (36x36xC, the smallest NatureCNN takes; C = 3 unless
    given), 3 actions."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, length: int = 20, channels: int = 3) -> None:
        self.observation_space = gym.spaces.Box(0, 255, (36, 36, channels), np.uint8)
        self.action_space = gym.spaces.Discrete(3)
        self.length, self._t = length, 0

    def _obs(self) -> np.ndarray:
        return self.np_random.integers(0, 256, self.observation_space.shape, dtype=np.uint8)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):  # type: ignore[override]
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):  # type: ignore[no-untyped-def]
        self._t += 1
        return self._obs(), float(action == 0), self._t >= self.length, False, {}


class Scale(torch.nn.Module):
    """Multiply by a constant (e.g. 1/255 for pixels), like SB3's preprocessing."""

    def __init__(self, factor: float) -> None:
        super().__init__()
        self.factor = factor

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.factor


def make_linear_victim(
    observation_space: gym.spaces.Box,
    n_actions: int = 3,
    kind: str = "q",
    seed: int = 0,
    scale: float = 1.0,
) -> TorchVictim:
    """A victim ``prefs = W (scale * flatten(x)) + b`` with fixed random weights."""
    gen = torch.Generator().manual_seed(seed)
    dim = int(np.prod(observation_space.shape))
    linear = torch.nn.Linear(dim, n_actions)
    with torch.no_grad():
        linear.weight.copy_(torch.randn(n_actions, dim, generator=gen) / np.sqrt(dim) * 2.0)
        linear.bias.copy_(torch.randn(n_actions, generator=gen) * 0.1)
    module = torch.nn.Sequential(Scale(scale), torch.nn.Flatten(), linear)
    return TorchVictim(module, kind, observation_space, gym.spaces.Discrete(n_actions))  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def fixed_length_env() -> type[FixedLengthEnv]:
    return FixedLengthEnv


@pytest.fixture(scope="session")
def image_env() -> type[ImageEnv]:
    return ImageEnv


@pytest.fixture(scope="session")
def linear_victim() -> Callable[..., TorchVictim]:
    """A factory: ``linear_victim(space, n_actions=3, kind="q", seed=0, scale=1.0)``."""
    return make_linear_victim


@pytest.fixture(scope="session")
def cartpole_linear_victim() -> TorchVictim:
    """A fixed linear Q-victim for CartPole-v1 (no training)."""
    env = gym.make("CartPole-v1")
    return make_linear_victim(env.observation_space, n_actions=2, seed=1)  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def sb3_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("sb3")


@pytest.fixture(scope="session")
def dqn_cartpole(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of a DQN trained 300 steps on CartPole-v1."""
    from stable_baselines3 import DQN

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = DQN(
            "MlpPolicy",
            "CartPole-v1",
            learning_starts=100,
            buffer_size=1000,
            seed=0,
            device="cpu",
            policy_kwargs=POLICY_KWARGS,
        )
        _quiet(model)
        model.learn(300)
    path = sb3_dir / "dqn-cartpole.zip"
    model.save(path)
    return model, path


def _actor_critic(algo: str, env_id: str, sb3_dir: Path) -> tuple[Any, Path]:
    import stable_baselines3 as sb3

    kwargs: dict[str, Any] = {"n_steps": 64, "batch_size": 64, "n_epochs": 1}
    if algo == "a2c":
        kwargs = {"n_steps": 8}
    cls = {"ppo": sb3.PPO, "a2c": sb3.A2C}[algo]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = cls(
            "MlpPolicy", env_id, seed=0, device="cpu", policy_kwargs=POLICY_KWARGS, **kwargs
        )
        _quiet(model)
        model.learn(64)
    path = sb3_dir / f"{algo}-{env_id}.zip"
    model.save(path)
    return model, path


@pytest.fixture(scope="session")
def ppo_cartpole(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of a PPO trained 64 steps on CartPole-v1."""
    return _actor_critic("ppo", "CartPole-v1", sb3_dir)


@pytest.fixture(scope="session")
def a2c_cartpole(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of an A2C trained 64 steps on CartPole-v1."""
    return _actor_critic("a2c", "CartPole-v1", sb3_dir)


@pytest.fixture(scope="session")
def ppo_pendulum(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of a continuous-action PPO trained 64 steps on Pendulum-v1."""
    return _actor_critic("ppo", "Pendulum-v1", sb3_dir)


def _off_policy(algo: str, sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of a tiny continuous off-policy model trained 32 steps on Pendulum."""
    import stable_baselines3 as sb3

    cls = {"sac": sb3.SAC, "td3": sb3.TD3, "ddpg": sb3.DDPG}[algo]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = cls(
            "MlpPolicy",
            "Pendulum-v1",
            learning_starts=0,
            batch_size=16,
            buffer_size=100,
            seed=0,
            device="cpu",
            policy_kwargs={"net_arch": [8]},
        )
        _quiet(model)
        model.learn(32)
    path = sb3_dir / f"{algo}-pendulum.zip"
    model.save(path)
    return model, path


@pytest.fixture(scope="session")
def sac_pendulum(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of a SAC trained 32 steps on Pendulum-v1."""
    return _off_policy("sac", sb3_dir)


@pytest.fixture(scope="session")
def td3_pendulum(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of a TD3 trained 32 steps on Pendulum-v1."""
    return _off_policy("td3", sb3_dir)


@pytest.fixture(scope="session")
def ddpg_pendulum(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of a DDPG trained 32 steps on Pendulum-v1."""
    return _off_policy("ddpg", sb3_dir)


@pytest.fixture(scope="session")
def image_dqn() -> Any:
    """An untrained SB3 CnnPolicy DQN on the channel-last ``ImageEnv`` (SB3 transposes it)."""
    from stable_baselines3 import DQN

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return DQN("CnnPolicy", ImageEnv(), buffer_size=100, seed=0, device="cpu")


def _cartpole_states(n: int = 64, seed: int = 0) -> np.ndarray:
    """Real CartPole states from random play (several episodes)."""
    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    while len(out) < n:
        out.append(obs)
        obs, _, term, trunc, _ = env.step(int(rng.integers(2)))
        if term or trunc:
            obs, _ = env.reset()
    return np.asarray(out, np.float32)


@pytest.fixture
def cartpole_states() -> Callable[..., np.ndarray]:
    """``cartpole_states(n=64, seed=0)``: real CartPole states from random play."""
    return _cartpole_states


def _contrib(algo: str, env_id: str, sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of a tiny sb3-contrib model trained a few hundred steps."""
    sb3_contrib = pytest.importorskip("sb3_contrib")
    on_policy: dict[str, Any] = {"n_steps": 64, "batch_size": 64}
    cls, policy, kwargs = {
        "qrdqn": (
            sb3_contrib.QRDQN,
            "MlpPolicy",
            {"learning_starts": 100, "buffer_size": 1000, "policy_kwargs": {"n_quantiles": 5}},
        ),
        "trpo": (sb3_contrib.TRPO, "MlpPolicy", on_policy),
        "recurrentppo": (
            sb3_contrib.RecurrentPPO,
            "MlpLstmPolicy",
            {**on_policy, "n_epochs": 1, "policy_kwargs": {"lstm_hidden_size": 8}},
        ),
    }[algo]
    kwargs.setdefault("policy_kwargs", {})
    kwargs["policy_kwargs"] = {**POLICY_KWARGS, **kwargs["policy_kwargs"]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = cls(policy, env_id, seed=0, device="cpu", **kwargs)
        _quiet(model)
        model.learn(300 if algo == "qrdqn" else 128)
    path = sb3_dir / f"{algo}-{env_id}.zip"
    model.save(path)
    return model, path


@pytest.fixture(scope="session")
def qrdqn_cartpole(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of an sb3-contrib QR-DQN trained 300 steps on CartPole-v1."""
    return _contrib("qrdqn", "CartPole-v1", sb3_dir)


@pytest.fixture(scope="session")
def trpo_cartpole(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of an sb3-contrib TRPO trained 128 steps on CartPole-v1."""
    return _contrib("trpo", "CartPole-v1", sb3_dir)


@pytest.fixture(scope="session")
def trpo_pendulum(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of a continuous-action TRPO trained 128 steps on Pendulum-v1."""
    return _contrib("trpo", "Pendulum-v1", sb3_dir)


@pytest.fixture(scope="session")
def recurrent_ppo_cartpole(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of an sb3-contrib RecurrentPPO trained 128 steps on CartPole-v1."""
    return _contrib("recurrentppo", "CartPole-v1", sb3_dir)


@pytest.fixture(scope="session")
def recurrent_ppo_pendulum(sb3_dir: Path) -> tuple[Any, Path]:
    """(model, saved .zip) of a continuous-action RecurrentPPO trained 128 steps on Pendulum-v1."""
    return _contrib("recurrentppo", "Pendulum-v1", sb3_dir)


XDIST_GROUPS: dict[str, str] = {
    # every test that starts a local Ray cluster: one at a time (each asks for both cores)
    "experiments/test_backends.py": "ray",
    "experiments/test_engine.py": "ray",
    "experiments/test_kill.py": "ray",
    # module-scoped fixtures that train or run something for seconds: built once
    "cli/test_attack.py": "cli-attack",
    "cli/test_detect.py": "cli-detect",
    "detect/test_train.py": "detect-train",
    "envs/test_atari.py": "envs-atari",
    "envs/test_rlzoo.py": "envs-rlzoo",
    "evaluation/test_rollout.py": "rollout",
    "experiments/test_detectors.py": "detectors",
    "studies/test_detection.py": "study-detection",
    "studies/test_reproduce.py": "study-reproduce",
    "studies/test_timing_table.py": "study-timing-table",
    "train/test_a3c.py": "a3c",
    "train/test_harden.py": "harden",
    "victims/test_dict_obs.py": "dict-obs",
    "victims/test_onnx.py": "onnx",
    # the longest tests (tens of seconds each): handed out first, so no worker ends on one
    "test_examples.py": "examples",
    "timing/test_oracle.py": "oracle",
    "studies/test_seeds.py": "study-seeds",
    "cli/test_experiments.py": "cli-experiments",
    "cli/test_harden.py": "cli-harden",
    "train/test_run.py": "train-run",
}
"""pytest-xdist groups (``-n 2 --dist loadgroup`` in pyproject.toml) by test file, relative
to ``tests/``: a group's tests run in one worker, one after another, and the scheduler hands
out the largest groups first; every other test is scheduled on its own."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    root = Path(__file__).parent
    for item in items:
        try:
            rel = item.path.relative_to(root).as_posix()
        except ValueError:
            continue
        group = XDIST_GROUPS.get(rel)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))


KILLED_GONE_WITHIN = 8.0
"""Seconds a killed run's processes may take to end (workers poll their parent every 0.5 s)."""


def _kill_leaves_nothing(
    args: list[str], ready: Callable[[set[int]], bool], sig: int, log: Path
) -> set[int]:
    """Start ``args`` in its own session, wait until ``ready(its descendants)``, send ``sig``
    to it alone, and return the descendants still alive ``KILLED_GONE_WITHIN`` s later."""
    import signal
    import subprocess
    import time

    from jamrl.lifetime import alive, descendants

    with log.open("ab") as f:
        proc = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not ready(children := descendants(proc.pid)):
            assert proc.poll() is None, log.read_text()[-2000:]
            assert time.monotonic() < deadline, "never ready: " + log.read_text()[-2000:]
            time.sleep(0.1)
        os.kill(proc.pid, sig)
        proc.wait(timeout=30)
        deadline = time.monotonic() + KILLED_GONE_WITHIN
        while any(alive(p) for p in children) and time.monotonic() < deadline:
            time.sleep(0.1)
        return {p for p in children if alive(p)}
    finally:
        if proc.poll() is None:
            proc.kill()
        import contextlib

        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # the test's own cleanup, after the checks


@pytest.fixture
def kill_leaves_nothing() -> Callable[..., set[int]]:
    """``kill_leaves_nothing(args, ready, sig, log)``: the processes a killed command left."""
    return _kill_leaves_nothing
