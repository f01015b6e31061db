"""The oracle timing on your own environment: snapshot() / restore(), or a verified deep copy."""

import gymnasium as gym
import numpy as np
import torch

import jamrl
from jamrl.envs.snapshot import SnapshotError, check_snapshotable, restore_rng, snapshot_rng


class Corridor(gym.Env):
    """Walk right along a corridor; two steps left from the start and you fall off its end."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)  # 0: left, 1: right

    def __init__(self):
        self.x = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)  # seeds self.np_random
        self.x = 0.0
        return self._obs(), {}

    def step(self, action):
        before = self.x
        self.x += (1.0 if action == 1 else -1.0) + self._noise()
        fell = self.x < -1.5
        return self._obs(), self.x - before, fell, False, {}

    def _noise(self):
        return self.np_random.normal(0.0, 0.1)

    def _obs(self):
        return np.array([self.x, 1.0], np.float32)


class SnapshotCorridor(Corridor):
    """The same corridor with the protocol: its whole state, its RNG included."""

    def snapshot(self):
        return self.x, snapshot_rng(self)

    def restore(self, state):
        self.x, rng = state
        restore_rng(self, rng)


class LeakyCorridor(Corridor):
    """A corridor whose noise comes from numpy's global RNG: no snapshot holds it."""

    def _noise(self):
        return np.random.normal(0.0, 0.1)  # the global generator, outside the env


for name, cls in [("Snapshot", SnapshotCorridor), ("Plain", Corridor), ("Leaky", LeakyCorridor)]:
    gym.register(f"example/{name}Corridor-v0", cls, max_episode_steps=30)

# Q-values: right is worth 2 on a true reading; on a zeroed one, left wins (0.5 > 0)
q = torch.nn.Linear(2, 2)
with torch.no_grad():
    q.weight.copy_(torch.tensor([[0.0, 0.0], [0.0, 2.0]]))
    q.bias.copy_(torch.tensor([0.5, 0.0]))
env = gym.make("example/SnapshotCorridor-v0")
victim = jamrl.as_victim(q, kind="q", observation_space=env.observation_space,
                         action_space=env.action_space)  # fmt: skip

for name in ("Snapshot", "Plain"):  # its own protocol; a deep copy, checked to replay first
    env_id = f"example/{name}Corridor-v0"
    check_snapshotable(gym.make(env_id))  # what the oracle checks before its first step
    for timing in (None, "random", "oracle"):  # clean, then 3 jammed frames an episode
        attack = None if timing is None else jamrl.AttackSpec(timing, "zero", budget=3)
        r = jamrl.evaluate(victim, env_id, attack, episodes=3, seed=0)
        print(f"{name}Corridor, {timing or 'clean'}: returns {np.round(r.returns, 2).tolist()}")

try:
    check_snapshotable(gym.make("example/LeakyCorridor-v0"))
except SnapshotError as exc:  # a jamrl.JamrlError: `jamrl attack` prints it as one line
    print(f"LeakyCorridor: {exc}")
