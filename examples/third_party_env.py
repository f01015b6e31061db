"""A third-party env and its wrappers from the command line: MiniGrid, an SB3 victim, one attack."""

import tempfile
from pathlib import Path

import gymnasium as gym
from minigrid.wrappers import ImgObsWrapper  # importing minigrid registers MiniGrid-* ids
from stable_baselines3 import DQN

import jamrl
from jamrl.cli import main
from jamrl.envs.wrappers import env_factory

ENV = "minigrid:MiniGrid-Empty-5x5-v0"  # MODULE:ENV_ID: imports minigrid, which registers it
WRAPPERS = [
    "minigrid.wrappers:ImgObsWrapper",  # first, innermost: the Dict's 7x7x3 image alone
    'gymnasium.wrappers:TimeLimit:{"max_episode_steps": 50}',  # last, outermost
]

with tempfile.TemporaryDirectory() as folder:
    # the victim: yours was trained on the same wrapped env (an untrained one stands in here)
    model = DQN("MlpPolicy", ImgObsWrapper(gym.make(ENV)), seed=0, device="cpu")
    model.save(Path(folder) / "dqn.zip")

    # in Python: the wrapped env as a factory, its wrappers named as on the command line
    spec = jamrl.AttackSpec("random", "zero", budget=10)
    print(jamrl.evaluate(model, env_factory(ENV, WRAPPERS), spec, episodes=3, seed=0))

    # the command line: main(ARGS) is `jamrl ARGS` in a shell (and exits when done)
    args = ["attack", "--env", ENV, "--victim", f"dqn:{Path(folder) / 'dqn.zip'}"]
    for wrapper in WRAPPERS:
        args += ["--wrapper", wrapper]
    main([*args, "--timing", "random", "--budget", "10", "--episodes", "3", "--seed", "0"])
