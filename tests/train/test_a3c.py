"""Tests for jamrl.train.a3c: asynchronous advantage actor-critic with worker processes."""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control import CartPoleEnv

from jamrl.errors import VictimError
from jamrl.nets import ActorCritic
from jamrl.train.a3c import (
    A3CConfig,
    A3CCurve,
    SharedAdam,
    SharedRMSprop,
    a3c_loss,
    a3c_victim,
    train_a3c,
)
from jamrl.victims.torch_modules import TorchVictim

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


def greedy_returns(model: ActorCritic, episodes: int, seed: int = 10_000) -> list[float]:
    """Undiscounted CartPole-v1 returns of the greedy policy (argmax of the logits)."""
    env = gym.make("CartPole-v1")
    victim = a3c_victim(model, env.observation_space, env.action_space)
    out = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            obs, reward, term, trunc, _ = env.step(int(victim.act(obs[None])[0]))
            total += float(reward)
            done = term or trunc
        out.append(total)
    env.close()
    return out


# ------------------------------------------------------------------------------ the loss


def leaves(n: int = 4, n_actions: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Random logits and values as independent leaves (so each gets its own gradient)."""
    gen = torch.Generator().manual_seed(seed)
    logits = torch.randn(n, n_actions, generator=gen).requires_grad_()
    values = torch.randn(n, generator=gen).requires_grad_()
    return logits, values


def sgd_step(loss: torch.Tensor, *tensors: torch.Tensor, lr: float = 1e-2) -> list[torch.Tensor]:
    """The tensors after one plain gradient-descent step on ``loss``."""
    grads = torch.autograd.grad(loss, tensors, allow_unused=True)
    return [
        t.detach() - lr * (g if g is not None else torch.zeros_like(t))
        for t, g in zip(tensors, grads, strict=True)
    ]


def log_pi(logits: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    return torch.log_softmax(logits, -1).gather(1, actions.unsqueeze(1)).squeeze(1)


def entropy_of(logits: torch.Tensor) -> torch.Tensor:
    logp = torch.log_softmax(logits, -1)
    return -(logp.exp() * logp).sum(-1)


def test_the_loss_is_the_worker_formula_on_known_numbers() -> None:
    # Uniform logits over 2 actions, V = 0.5, R = (1.5, -0.5): advantages (1, -1).
    logits = torch.zeros(2, 2)
    values = torch.tensor([0.5, 0.5])
    out = a3c_loss(logits, values, torch.tensor([0, 1]), torch.tensor([1.5, -0.5]), 0.01, 0.5)
    log_half = math.log(0.5)
    assert float(out.policy_loss) == pytest.approx(-(log_half * 1 + log_half * -1) / 2)
    assert float(out.value_loss) == pytest.approx(1.0)
    assert float(out.entropy) == pytest.approx(math.log(2))
    assert float(out.total) == pytest.approx(
        float(out.policy_loss) + 0.5 * 1.0 - 0.01 * math.log(2)
    )
    total, policy, value, entropy = out  # unpacks as documented
    assert policy is out.policy_loss and value is out.value_loss
    assert total is out.total and entropy is out.entropy


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_step_on_the_loss_moves_log_pi_with_the_advantage_sign(sign: float) -> None:
    logits, values = leaves()
    actions = torch.tensor([0, 2, 1, 2])
    returns = values.detach() + sign * torch.tensor([1.0, 2.0, 0.5, 3.0])  # advantage's sign
    loss = a3c_loss(logits, values, actions, returns, entropy_coef=0.0, value_coef=0.5).total
    (new_logits,) = sgd_step(loss, logits)
    change = log_pi(new_logits, actions) - log_pi(logits.detach(), actions)
    assert torch.all(sign * change > 0), change  # each taken action, its own advantage


def test_a_mixed_batch_raises_the_good_action_and_lowers_the_bad_one() -> None:
    logits = torch.zeros(2, 2, requires_grad=True)  # the same state twice
    values = torch.zeros(2)
    actions, returns = torch.tensor([0, 1]), torch.tensor([2.0, -2.0])
    loss = a3c_loss(logits, values, actions, returns, entropy_coef=0.0, value_coef=0.0).total
    (new_logits,) = sgd_step(loss, logits)
    probs = torch.softmax(new_logits, -1)
    assert float(probs[0, 0]) > 0.5 and float(probs[1, 1]) < 0.5


def test_the_value_loss_pulls_v_toward_the_return() -> None:
    logits, values = leaves()
    returns = torch.tensor([3.0, -2.0, 0.5, 10.0])
    loss = a3c_loss(logits, values, torch.tensor([0, 1, 2, 0]), returns, 0.01, 0.5).total
    _, new_values = sgd_step(loss, logits, values)
    before = returns - values.detach()
    after = returns - new_values
    assert torch.all(after.abs() < before.abs())
    assert torch.all(torch.sign(after) == torch.sign(before))  # a small step: no overshoot
    # and only the value term reaches V: the policy term's advantage is held constant
    (grad,) = torch.autograd.grad(
        a3c_loss(logits, values, torch.tensor([0, 1, 2, 0]), returns, 0.01, 0.5).total, values
    )
    torch.testing.assert_close(grad, 2 * 0.5 * (values.detach() - returns) / 4)


def test_the_entropy_bonus_raises_the_entropy() -> None:
    logits, values = leaves(seed=3)
    logits = (logits.detach() * 3).requires_grad_()  # peaked: far from uniform
    returns = values.detach()  # zero advantage: the policy term pushes nowhere
    actions = torch.tensor([0, 1, 2, 0])
    loss = a3c_loss(logits, values, actions, returns, entropy_coef=0.5, value_coef=0.5).total
    (new_logits,) = sgd_step(loss, logits)
    assert torch.all(entropy_of(new_logits) > entropy_of(logits.detach()))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_an_optimiser_step_through_the_network_follows_the_advantage(sign: float) -> None:
    torch.manual_seed(0)
    net = ActorCritic((4,), 3, hidden=(16,))
    obs = torch.randn(1, 4)
    action = torch.tensor([1])
    with torch.no_grad():
        before = log_pi(net.logits(obs), action)
        value = net(obs)[1]
    opt = torch.optim.SGD(net.parameters(), lr=0.05)
    logits, values = net(obs)
    a3c_loss(
        logits, values, action, value + sign, entropy_coef=0.0, value_coef=0.5
    ).total.backward()
    opt.step()
    with torch.no_grad():
        after = log_pi(net.logits(obs), action)
    assert float(sign * (after - before)) > 0


# -------------------------------------------------------------------------- training


def test_config_refuses_empty_budgets() -> None:
    for bad in ({"n_steps": 0}, {"n_workers": 0}, {"total_steps": 0}):
        with pytest.raises(ValueError, match="at least 1"):
            A3CConfig(**bad)  # type: ignore[arg-type]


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
        a3c_victim(model, gym.spaces.Box(-5.0, 5.0, (5,), np.float32), gym.spaces.Discrete(3))


def test_the_trained_victim_plays_cartpole_greedily(trained: Trained) -> None:
    model, _, _ = trained
    env = gym.make("CartPole-v1")
    victim = a3c_victim(model, env.observation_space, env.action_space)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        steps, total, done, term = 0, 0.0, False, False
        actions = set()
        while not done:
            action = int(victim.act(obs[None])[0])
            with torch.no_grad():
                logits = model(torch.as_tensor(obs[None]))[0][0]
            assert action == int(logits.argmax())  # the policy head, not the value head
            actions.add(action)
            obs, reward, term, trunc, _ = env.step(action)
            steps, total, done = steps + 1, total + float(reward), term or trunc
        assert total == steps >= 8  # CartPole pays 1 a step; it cannot fall sooner
        assert term or steps == 500
    env.close()


def test_the_trained_critic_predicts_the_returns_it_saw(trained: Trained) -> None:
    # SMOKE's 3000 steps do not make a good policy, but the critic learns V at the
    # start states: the discounted return of the (nearly random) episodes it saw,
    # sum_{k<L} gamma^k, about 18 for CartPole's ~20-step episodes. Untrained, V ~ 0.
    model, curve, _ = trained
    env = gym.make("CartPole-v1")
    starts = torch.as_tensor(np.stack([env.reset(seed=s)[0] for s in range(50)]))
    env.close()
    gamma = SMOKE.gamma
    lengths = np.array([e.length for e in curve], dtype=np.float64)
    monte_carlo = float(np.mean((1 - gamma**lengths) / (1 - gamma)))
    with torch.no_grad():
        v_trained = float(model(starts)[1].mean())
        v_initial = float(initial_model(SMOKE)(starts)[1].mean())
    assert abs(v_initial) < 1.0
    assert v_trained == pytest.approx(monte_carlo, rel=0.4), (v_trained, monte_carlo)


SLOW = os.environ.get("JAMRL_SLOW") == "1"


@pytest.mark.slow
@pytest.mark.skipif(not SLOW, reason="trains for about a minute; set JAMRL_SLOW=1")
def test_a3c_learns_cartpole() -> None:
    """A3C solves CartPole-v1: a greedy mean of at least 195 over 20 episodes.

    The defaults (Adam, lr 1e-3 annealed to 0, t_max = 5, two 64-unit tanh layers,
    beta = 0.01, value_coef = 0.5) with 2 workers and T_max = 100_000 steps.
    Measured on 2 cores: 40-45 s of training when the machine is otherwise idle,
    about 60 s under load; the whole test 45-95 s. In 12 runs (seeds 0-6, seed 0
    six times, training being asynchronous) every greedy mean was 500.0, the cap.
    """
    config = A3CConfig("CartPole-v1", total_steps=100_000, n_workers=2, seed=0)
    start = time.perf_counter()
    model, curve = train_a3c(config)
    returns = greedy_returns(model, 20)
    assert np.mean(returns) >= 195, (np.mean(returns), time.perf_counter() - start)
    assert sum(w.steps for w in curve.workers) == config.total_steps


JAMRL = Path(sys.executable).parent / "jamrl"


@pytest.mark.skipif(not JAMRL.is_file(), reason=f"no console script at {JAMRL}")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["sigkill", "sigterm"])
def test_a_killed_a3c_training_leaves_no_process(
    tmp_path: Path, sig: int, kill_leaves_nothing: Callable[..., set[int]]
) -> None:
    """``jamrl train --algo a3c`` killed while its two workers step: by PID, none survives."""
    args = [str(JAMRL), "train", "--env", "CartPole-v1", "--algo", "a3c"]
    args += ["--steps", "50000000", "--out", str(tmp_path / "v")]
    log = tmp_path / "log.txt"

    def workers_stepping(children: set[int]) -> bool:
        return len(children) >= 2 and "train a3c:" in log.read_text()

    left = kill_leaves_nothing(args, workers_stepping, sig, log)
    assert left == set()


@pytest.mark.skipif(not JAMRL.is_file(), reason=f"no console script at {JAMRL}")
@pytest.mark.parametrize("after", [0.0, 6.0], ids=["workers-starting", "workers-stepping"])
def test_ctrl_c_stops_an_a3c_training_with_one_line_and_no_worker_traceback(
    tmp_path: Path, after: float
) -> None:
    """SIGINT to the whole process group, as Ctrl-C in a terminal sends it, while the two
    workers import torch or step: exit 130, one ``aborted`` line, no traceback, no process
    left."""
    import subprocess

    from jamrl.lifetime import alive, descendants

    args = [str(JAMRL), "train", "--env", "CartPole-v1", "--algo", "a3c"]
    args += ["--steps", "50000000", "--out", str(tmp_path / "v")]
    proc = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        while len(children := descendants(proc.pid)) < 3:  # two workers and the reaper
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[0]
            time.sleep(0.05)
        time.sleep(after)
        os.killpg(proc.pid, signal.SIGINT)
        output = proc.communicate(timeout=60)[0]
        gone = time.monotonic() + 10
        while any(alive(p) for p in children) and time.monotonic() < gone:
            time.sleep(0.1)
        assert not [p for p in children if alive(p)]
    finally:
        if proc.poll() is None:
            proc.kill()
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, output
    assert "Traceback" not in output and "KeyboardInterrupt" not in output, output
    assert [line for line in output.splitlines() if "abort" in line] == ["aborted"], output


def test_ctrl_c_while_a_worker_is_spawned_lets_it_start_then_stops_it_quietly(
    monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    """The ``workers-starting`` case above at its narrowest: the SIGINT lands between
    spawning worker 1 and writing its pickled start-up data, and another thread of this
    process (as OpenBLAS's and torch's are) takes it. ``sigint_held`` holds the handler
    till every worker has its data: none reads EOF from its pipe (``EOFError: Ran out of
    input``), and ``train_a3c`` raises ``KeyboardInterrupt`` after, stopping them all."""
    import threading
    from multiprocessing import util

    from jamrl.lifetime import alive

    spawned: list[int] = []
    spawn = util.spawnv_passfds

    def spawn_then_ctrl_c(path: Any, args: Any, passfds: Any) -> int:
        pid = spawn(path, args, passfds)
        if "spawn_main" in str(args):  # a worker, not the resource tracker
            spawned.append(pid)
            if len(spawned) == 2:
                os.kill(os.getpid(), signal.SIGINT)  # process-directed, as killpg sends it
                time.sleep(0.2)  # the handler runs in the main thread at its next check
        return pid

    monkeypatch.setattr(util, "spawnv_passfds", spawn_then_ctrl_c)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    idle = threading.Event()
    other = threading.Thread(target=idle.wait, daemon=True)  # SIGINT unblocked there
    other.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            train_a3c(A3CConfig("CartPole-v1", total_steps=10**9, n_workers=2))
    finally:
        idle.set()
        other.join()
        signal.signal(signal.SIGINT, previous)
    gone = time.monotonic() + 30
    while any(alive(p) for p in spawned) and time.monotonic() < gone:
        time.sleep(0.1)
    assert len(spawned) == 2 and not [p for p in spawned if alive(p)]
    err = capfd.readouterr().err
    assert "Traceback" not in err and "EOFError" not in err, err
