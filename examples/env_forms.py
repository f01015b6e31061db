"""The env as you already have it: an id, a factory, an env, a vector env or an SB3 VecEnv."""

import gymnasium as gym
import torch
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecFrameStack

import jamrl

ENV = "jamrl/Banana-v0"  # importing jamrl registers it with gym.make
victim = jamrl.load_victim("zoo:banana-dqn")
attack = jamrl.AttackSpec("lin", "zero", budget=20, beta=0.05)

forms = {
    "an env id": ENV,
    "a factory": lambda: gym.make(ENV),
    "an env": gym.make(ENV),  # one episode at a time, reset with each episode's seed
    "a wrapped env": gym.wrappers.RecordEpisodeStatistics(gym.make(ENV)),
    "a Gymnasium vector env": gym.make_vec(ENV, 2, vectorization_mode="sync"),  # 2 rows
    "an SB3 VecEnv": make_vec_env(ENV, 2),
}
for name, env in forms.items():  # the same seeds, the same episodes, whatever the form
    r = jamrl.evaluate(victim, env, attack, episodes=2, seed=0, horizon=60)
    print(f"{name:>22}: returns {r.returns.tolist()}, jammed {r.attacks.tolist()}")

# SB3's VecFrameStack (and VecNormalize, VecTransposeImage) is the victim's own
# processing: the noise lands on the newest frame, below the stack, and stays in it
stacked = VecFrameStack(make_vec_env("CartPole-v1", 2), 4)
space, actions = stacked.observation_space, stacked.action_space
q = jamrl.as_victim(torch.nn.Linear(16, 2), kind="q", observation_space=space, action_space=actions)
print(jamrl.evaluate(q, stacked, jamrl.AttackSpec("always", "zero", budget=5), episodes=2))

# TimedAttack takes the same forms (a vector env of one env)
env = jamrl.TimedAttack(make_vec_env(ENV, 1), victim, timing="lin", noise="zero", beta=0.05)
obs, info = env.reset(seed=0)
print(f"TimedAttack on an SB3 VecEnv: {obs.shape} observations, attacked: {info['attacked']}")
