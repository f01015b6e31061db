"""Tests for jamrl.train.a3c: asynchronous advantage actor-critic with worker processes."""

from __future__ import annotations

import math
import multiprocessing
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control import CartPoleEnv

from jamrl.train.a3c import (
    A3CConfig,
    A3CCurve,
    ActorCritic,
    SharedAdam,
    SharedRMSprop,
    a3c_victim,
    load_a3c,
    save_a3c,
    train_a3c,
)
from jamrl.victims import TorchVictim, VictimError

SMOKE = A3CConfig("CartPole-v1", total_steps=3000, n_workers=2, n_steps=5, seed=7)


Trained = tuple[ActorCritic, A3CCurve, list[tuple[int, int]]]


@pytest.fixture(scope="module")
def trained() -> Trained:
    calls: list[tuple[int, int]] = []
    model, curve = train_a3c(SMOKE, progress=lambda done, total: calls.append((done, total)))
    return model, curve, calls


def initial_model(config: A3CConfig) -> ActorCritic:
    """The shared model as train_a3c initialises it (seeded with config.seed)."""
    torch.manual_seed(config.seed)
    return ActorCritic((4,), 2, config.hidden, config.torso)


def test_config_defaults() -> None:
    config = A3CConfig()
    assert config.n_workers == os.cpu_count()
    assert config.n_steps == 5
    assert config.start_method == "spawn"
    with pytest.raises(ValueError, match="at least 1"):
        A3CConfig(n_steps=0)


def test_training_runs_in_several_worker_processes(trained: Trained) -> None:
    _, curve, _ = trained
    pids = {w.pid for w in curve.workers}
    assert len(curve.workers) == 2 and len(pids) == 2
    assert os.getpid() not in pids
    assert {e.pid for e in curve} == pids  # both workers finished episodes
    assert {e.worker for e in curve} == {0, 1}


def test_steps_and_updates_add_up(trained: Trained) -> None:
    _, curve, _ = trained
    steps = [w.steps for w in curve.workers]
    assert sum(steps) == SMOKE.total_steps  # the shared counter stops exactly at T_max
    assert all(s > 0 for s in steps)
    for w in curve.workers:
        # one update per rollout of at most n_steps steps, and every step is in one
        assert math.ceil(w.steps / SMOKE.n_steps) <= w.updates <= w.steps
    total_updates = sum(w.updates for w in curve.workers)
    # The parent's optimiser sees the workers' steps: its state is shared. Lock-free
    # increments may collide, so allow a few lost ones.
    assert 0.95 * total_updates <= curve.optimizer_steps <= total_updates


def test_the_curve_is_sorted_and_consistent(trained: Trained) -> None:
    _, curve, _ = trained
    assert isinstance(curve, list) and len(curve) > 10
    global_steps = [row[0] for row in curve]
    assert global_steps == sorted(global_steps)
    assert global_steps[0] > 0 and global_steps[-1] <= SMOKE.total_steps
    assert sum(e.length for e in curve) <= SMOKE.total_steps
    for e in curve:  # CartPole pays +1 a step
        assert e.episode_return == pytest.approx(e.length)
    np.testing.assert_array_equal(curve.returns(), [row[1] for row in curve])
    assert curve.wall_time > 0


def test_workers_update_the_parents_model(trained: Trained) -> None:
    model, _, _ = trained
    before = initial_model(SMOKE)
    changed = [
        not torch.equal(a, b) for a, b in zip(before.parameters(), model.parameters(), strict=True)
    ]
    assert all(changed)


def test_progress_is_reported_up_to_the_total(trained: Trained) -> None:
    _, _, calls = trained
    assert calls and calls[-1] == (SMOKE.total_steps, SMOKE.total_steps)
    done = [d for d, _ in calls]
    assert done == sorted(done)


def test_one_worker_with_shared_rmsprop_counts_every_update() -> None:
    config = A3CConfig(
        "CartPole-v1", total_steps=400, n_workers=1, n_steps=8, optimizer="rmsprop", seed=1
    )
    model, curve = train_a3c(config)
    (worker,) = curve.workers
    assert worker.steps == 400
    assert curve.optimizer_steps == worker.updates  # no concurrent increments to lose
    assert not all(
        torch.equal(a, b)
        for a, b in zip(initial_model(config).parameters(), model.parameters(), strict=True)
    )


class CrashesInWorkers(CartPoleEnv):
    """CartPole that fails to reset anywhere but in the test process."""

    def reset(self, **kwargs: Any) -> Any:
        if multiprocessing.parent_process() is not None:
            raise RuntimeError("boom in a worker")
        return super().reset(**kwargs)


def test_ids_registered_at_run_time_reach_the_workers() -> None:
    # Registered in this process only, with a callable entry point: the workers get
    # the parent's EnvSpec rather than looking the id up in their own registry.
    if "test/ParentOnly-v0" not in gym.registry:
        gym.register(
            "test/ParentOnly-v0",
            entry_point=CartPoleEnv,  # type: ignore[arg-type]
            max_episode_steps=50,
        )
    _, curve = train_a3c(A3CConfig("test/ParentOnly-v0", total_steps=200, n_workers=1))
    assert sum(w.steps for w in curve.workers) == 200
    assert max(e.length for e in curve) <= 50


def test_a_failing_worker_raises_with_its_traceback() -> None:
    if "test/CrashesInWorkers-v0" not in gym.registry:
        gym.register("test/CrashesInWorkers-v0", entry_point=CrashesInWorkers)  # type: ignore[arg-type]
    config = A3CConfig("test/CrashesInWorkers-v0", total_steps=100, n_workers=2)
    with pytest.raises(RuntimeError, match=r"(?s)worker.*boom in a worker"):
        train_a3c(config)


def test_continuous_actions_are_refused() -> None:
    with pytest.raises(ValueError, match="Discrete"):
        train_a3c(A3CConfig("Pendulum-v1", total_steps=10, n_workers=1))


def test_shared_optimisers_keep_their_state_in_shared_memory() -> None:
    model = ActorCritic((4,), 2)
    model.share_memory()
    for opt in (SharedAdam(model.parameters()), SharedRMSprop(model.parameters())):
        for state in opt.state.values():
            assert state and all(t.is_shared() for t in state.values())
        for p in model.parameters():
            p.grad = torch.ones_like(p)
        opt.step()
        assert all(float(s["step"]) == 1.0 for s in opt.state.values())


def test_mlp_and_cnn_shapes() -> None:
    mlp = ActorCritic((4,), 3, hidden=(16,))
    logits, value = mlp(torch.zeros(5, 4))
    assert logits.shape == (5, 3) and value.shape == (5,)
    cnn = ActorCritic((80, 80, 3), 9, hidden=(32,))
    assert cnn.torso_kind == "cnn"
    images = torch.randint(0, 256, (2, 80, 80, 3), dtype=torch.uint8)
    logits, value = cnn(images.float())
    assert logits.shape == (2, 9) and value.shape == (2,)
    # channel-last input in [0, 255] is scaled inside: same output for uint8 and float
    torch.testing.assert_close(cnn(images)[0], logits)
    with pytest.raises(ValueError, match="CNN"):
        ActorCritic((4,), 2, torso="cnn")


def test_save_load_round_trip_gives_identical_logits(tmp_path: Path) -> None:
    for model, obs in (
        (ActorCritic((4,), 2), torch.randn(8, 4)),
        (ActorCritic((36, 36, 3), 5, hidden=(16,)), torch.rand(3, 36, 36, 3) * 255),
    ):
        torch.nn.init.normal_(model.policy_head.weight)  # make the logits non-trivial
        path = tmp_path / "a3c.safetensors"
        arch = save_a3c(model, path)
        assert arch == model.arch
        for loaded in (load_a3c(path, arch), load_a3c(path)):  # arch from the metadata
            assert loaded.arch == arch
            with torch.no_grad():
                torch.testing.assert_close(loaded(obs)[0], model(obs)[0], rtol=0, atol=0)
                torch.testing.assert_close(loaded(obs)[1], model(obs)[1], rtol=0, atol=0)
    assert not path.read_bytes().startswith(b"PK")  # safetensors, not a pickle zip


def test_loading_into_the_wrong_architecture_fails(tmp_path: Path) -> None:
    path = tmp_path / "a3c.safetensors"
    save_a3c(ActorCritic((4,), 2), path)
    with pytest.raises(ValueError, match="does not fit"):
        load_a3c(path, {"obs_shape": [4], "n_actions": 3, "hidden": [64, 64], "torso": "mlp"})
    with pytest.raises(ValueError, match="lacks"):
        load_a3c(path, {"obs_shape": [4]})
    with pytest.raises(FileNotFoundError):
        load_a3c(tmp_path / "missing.safetensors")


def test_victim_acts_greedily_on_the_logits() -> None:
    torch.manual_seed(0)
    model = ActorCritic((4,), 3)
    torch.nn.init.normal_(model.policy_head.weight)
    obs_space = gym.spaces.Box(-5.0, 5.0, (4,), np.float32)
    victim = a3c_victim(model, obs_space, gym.spaces.Discrete(3))
    assert isinstance(victim, TorchVictim) and victim.kind == "policy"
    obs = np.random.default_rng(0).uniform(-5, 5, (64, 4)).astype(np.float32)
    with torch.no_grad():
        logits = model(torch.as_tensor(obs))[0].numpy()
    assert len(set(logits.argmax(1))) > 1
    np.testing.assert_array_equal(victim.act(obs), logits.argmax(1))
    np.testing.assert_allclose(
        victim.preferences(obs), torch.log_softmax(torch.as_tensor(logits), -1).numpy(), atol=1e-6
    )
    with pytest.raises(VictimError, match="actions"):
        a3c_victim(model, obs_space, gym.spaces.Discrete(2))
    with pytest.raises(VictimError, match="shape"):
        a3c_victim(model, gym.spaces.Box(-1, 1, (5,)), gym.spaces.Discrete(3))


def test_trained_model_as_victim_plays_cartpole(trained: Trained) -> None:
    model, _, _ = trained
    env = gym.make("CartPole-v1")
    victim = a3c_victim(model, env.observation_space, env.action_space)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, _, term, trunc, _ = env.step(int(victim.act(obs[None])[0]))
        if term or trunc:
            break
