"""The options several subcommands share, declared once (type, flag and help together).

Light on purpose: ``jamrl --help`` reads every one, so the names it lists come from
``jamrl.cli.names``, never from the registries (which import torch).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from jamrl.cli.names import NOISE_NAMES, TIMING_NAMES

__all__ = [
    "Adversary",
    "Algo",
    "AllowEnvMismatch",
    "Alpha",
    "AsJson",
    "AttackBudget",
    "Beta",
    "Budget",
    "Eps",
    "GradSteps",
    "Horizon",
    "Init",
    "NEnvs",
    "Noise",
    "PolicyReading",
    "Rate",
    "Sigma",
    "Spend",
    "Steps",
    "Temperature",
    "Timing",
    "TrainEnv",
    "TrainOut",
    "TrainSeed",
    "TrustPickle",
    "Victim",
    "VictimEnv",
    "Wrappers",
]

TrainEnv = Annotated[str, typer.Option(help="Gymnasium id, e.g. jamrl/Banana-v0.")]
TrainOut = Annotated[
    Path, typer.Option(help="Path prefix: writes OUT.safetensors, .json, .curve.csv/.png.")
]
Algo = Annotated[str, typer.Option(help="dqn (Stable-Baselines3) or a3c (jamrl's own).")]
Steps = Annotated[int | None, typer.Option(help="Environment steps (default: the recipe's).")]
TrainSeed = Annotated[int, typer.Option(help="Training seed.")]

Timing = Annotated[str, typer.Option(help="When to strike: " + ", ".join(TIMING_NAMES))]
Noise = Annotated[str, typer.Option(help="What to inject: " + ", ".join(NOISE_NAMES))]
Budget = Annotated[
    int | None, typer.Option(help="H: at most this many attacked frames per episode.")
]
AttackBudget = Annotated[
    int | None, typer.Option(help="Max attacked frames per episode (random: H, default 40).")
]
Beta = Annotated[float | None, typer.Option(help="lin / wma threshold (default 0.3).")]
Rate = Annotated[
    float | None,
    typer.Option(
        help="lin / wma: an attack rate in (0, 1) instead of --beta: every episode jams "
        "round(R*T) frames, where the potential ranks highest so far."
    ),
]
Temperature = Annotated[float | None, typer.Option(help="lin's softmax temperature (default 1).")]
Spend = Annotated[
    str | None, typer.Option(help="lin / wma with --budget: first (default) or quantile.")
]
PolicyReading = Annotated[
    str | None,
    typer.Option(
        "--policy-reading", help="wma on a policy victim: normalised (default) or literal."
    ),
]
Eps = Annotated[
    float | None, typer.Option(help="l-inf size of fgsm / pgd / mad / uniform (default 0.3).")
]
GradSteps = Annotated[
    int | None,
    typer.Option("--grad-steps", help="pgd / mad: projected gradient steps (default 10)."),
]
Alpha = Annotated[
    float | None, typer.Option(help="pgd / mad: step size, in eps's units (default 2.5 eps/steps).")
]
Init = Annotated[
    float | None,
    typer.Option(help="mad: its random start's size, a fraction of eps in (0, 1] (default 0.1)."),
]
Sigma = Annotated[float | None, typer.Option(help="Width of the gaussian filter (default 1).")]
Adversary = Annotated[str | None, typer.Option(help="pepg's trained adversary: PATH or zoo:NAME.")]
NEnvs = Annotated[int, typer.Option("--n-envs", help="Environments stepped together.")]
AsJson = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
TrustPickle = Annotated[
    bool,
    typer.Option(
        "--trust-pickle",
        help="Load an SB3 .zip or rlzoo:DIR victim with SB3's and rl_zoo3's own loaders, "
        "which unpickle it (a pickle can run any code): only for files you trust. Without "
        "it jamrl reads them as data and refuses what it cannot read so.",
    ),
]
Victim = Annotated[
    str,
    typer.Option(
        help="Victim spec: zoo:NAME, PREFIX.json, PATH.zip (SB3, its algorithm read from "
        "the file), ALGO:PATH (dqn, ppo, a2c, sac, td3, ddpg...) or rlzoo:DIR (an "
        "rl-zoo3 experiment folder, with its env)."
    ),
]
MODULE_HELP = (
    "MODULE:ID for an env another package registers (Gymnasium's form: MODULE is imported "
    "first, which runs its code, e.g. minigrid:MiniGrid-Empty-5x5-v0)"
)
VictimEnv = Annotated[
    str | None,
    typer.Option(
        help="Gymnasium id, e.g. CartPole-v1 or jamrl/Banana-v0; " + MODULE_HELP + "; "
        "atari:ID for an ALE game inside SB3's AtariWrapper (e.g. "
        "atari:PongNoFrameskip-v4), atari-preprocessing:ID inside Gymnasium's "
        "AtariPreprocessing; optional for a zoo:NAME, .json or rlzoo:DIR victim, which runs "
        "on its own env (an rlzoo:DIR victim's own env id, e.g. CartPole-v1, means that env "
        "too, with the folder's wrappers)."
    ),
]
Wrappers = Annotated[
    list[str] | None,
    typer.Option(
        "--wrapper",
        metavar="MODULE:CLASS",
        help="A Gymnasium wrapper around the env, MODULE:CLASS or MODULE:CLASS:JSON-KWARGS, "
        "e.g. minigrid.wrappers:ImgObsWrapper or "
        '\'gymnasium.wrappers:FilterObservation:{"filter_keys": ["image"]}\'; repeatable, '
        "applied in the order given (the last outermost). Importing MODULE runs its code, "
        "as MODULE:ID in --env does: name only modules you trust.",
    ),
]
Horizon = Annotated[
    int | None,
    typer.Option(
        help="Episode length T in agent steps: every episode stops there and the "
        "timings plan over it. Needed for an env with no step limit; wins over the spec's."
    ),
]
AllowEnvMismatch = Annotated[
    bool,
    typer.Option(
        "--allow-env-mismatch",
        help="Run a zoo / .json victim on another env than its manifest's, or an "
        "adversary against another victim than it was trained against.",
    ),
]
