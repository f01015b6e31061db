"""``jamrl timings``: every timing at one attack rate, side by side, for one victim."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from jamrl.cli.attack import FLAG_NAMES
from jamrl.cli.common import UsageError, check_out_folder, victim_env
from jamrl.cli.experiments import (
    BACKEND_HELP,
    WORKERS_HELP,
    check_options,
    exit_if_failed,
    grid_progress,
    resumable,
)
from jamrl.cli.options import Horizon, NEnvs, TrustPickle
from jamrl.cli.progress import progress_bar

DEFAULT_NOISES = ("zero", "gaussian", "fgsm")
TABLE_SUFFIXES = (".md", ".png", ".json")


def timings(
    victim: Annotated[str, typer.Option(help="The victim: zoo:NAME, PATH.zip, rlzoo:DIR...")],
    env: Annotated[
        str | None,
        typer.Option(
            help="Gymnasium id (atari:ID too); default: the env the victim's manifest names."
        ),
    ] = None,
    rate: Annotated[
        float, typer.Option(help="The share of frames every timing jams (0 < R < 1).")
    ] = 0.05,
    noise: Annotated[
        list[str] | None,
        typer.Option(help="A noise row (repeat for more; default zero, gaussian, fgsm)."),
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes a cell (seeds 0..N-1).")] = 10,
    oracle_episodes: Annotated[
        int,
        typer.Option(
            "--oracle-episodes",
            help="Episodes of the oracle column, the first of the seeds (it simulates ahead "
            "of every step); 0 leaves it out.",
        ),
    ] = 2,
    oracle_fgsm: Annotated[
        bool,
        typer.Option(
            "--oracle-fgsm", help="Run the oracle under FGSM too (a gradient per lookahead)."
        ),
    ] = False,
    n_envs: NEnvs = 4,
    horizon: Horizon = None,
    out: Annotated[
        Path, typer.Option(help="Experiment folder for the results store; a rerun resumes.")
    ] = Path("timings"),
    table: Annotated[
        Path | None,
        typer.Option(
            help="Where the table goes (.md; .png and .json beside it). Default: OUT/timings.md."
        ),
    ] = None,
    backend: Annotated[str, typer.Option(help=BACKEND_HELP)] = "local",
    workers: Annotated[int | None, typer.Option(help=WORKERS_HELP)] = None,
    trust_pickle: TrustPickle = False,
) -> None:
    """Every timing at one attack rate, side by side per noise, for one victim.

    Random (H = R x T), lin and wma (R of every episode), the oracle (H = R x the clean
    mean length) and always-attack, each paired by seed with the clean episodes (95%
    intervals); and Lin's damage at 5%, 10%, 25% as a share of always's (Lin et al. 2017).
    The oracle needs an env it can save and restore: on one it cannot, its cells say why
    and the rest runs. --horizon T makes every cell's env with max_episode_steps=T.
    """
    from jamrl.victims.load import trusted_pickles

    with trusted_pickles(trust_pickle):
        _timings(victim, env, rate, noise, episodes, oracle_episodes, oracle_fgsm, n_envs,
                 horizon, out, table, backend, workers)  # fmt: skip


def _timings(
    victim: str,
    env: str | None,
    rate: float,
    noise: list[str] | None,
    episodes: int,
    oracle_episodes: int,
    oracle_fgsm: bool,
    n_envs: int,
    horizon: int | None,
    out: Path,
    table: Path | None,
    backend: str,
    workers: int | None,
) -> None:
    from jamrl.evaluation import check_run
    from jamrl.noise import NOISES
    from jamrl.studies.timing_table import TableJob, run_table
    from jamrl.timing.lin import check_threshold
    from jamrl.victims.load import load_victim

    check_options(backend, workers, None)
    noises = tuple(dict.fromkeys(noise)) if noise else DEFAULT_NOISES  # each row once
    for name in noises:
        if name not in NOISES:
            raise UsageError(f"unknown noise {name!r}; choose one of: {', '.join(NOISES)}")
    check_threshold(rate=rate, names=FLAG_NAMES)  # the library's rule, in flag names
    check_run(episodes, 0, n_envs, what="--")
    if horizon is not None and horizon < 1:
        raise UsageError(f"--horizon must be >= 1 step, got {horizon}")
    if not 0 <= oracle_episodes <= episodes:
        raise UsageError(
            f"--oracle-episodes must be in [0, --episodes = {episodes}], got {oracle_episodes}"
        )
    env, space, _ = victim_env(victim, env, need_limit=False)  # an unknown env: said now
    load_victim(victim, observation_space=space)  # a victim that does not fit it: said now
    md = table if table is not None else out / "timings.md"
    if md.suffix != ".md":
        raise UsageError(f"--table {md}: give a .md path (the .png and .json go beside it)")
    check_out_folder(out, ["results.sqlite"])
    check_out_folder(md.parent, [md.with_suffix(s).name for s in TABLE_SUFFIXES], f"--table {md}")
    oracle_noises = (
        noises if oracle_fgsm else tuple(n for n in noises if not NOISES[n].needs_gradient)
    )
    job = TableJob(victim, env, episodes, oracle_episodes, rate, noises=noises,
                   oracle_noises=oracle_noises, n_envs=n_envs, horizon=horizon)  # fmt: skip
    command = f"jamrl timings --victim {victim} --env {env} --rate {rate:g} " + (
        f"--episodes {episodes} --oracle-episodes {oracle_episodes} --n-envs {n_envs} "
        + ("" if horizon is None else f"--horizon {horizon} ")
        + f"--out {out} --table {md}"
    )
    with resumable(out), progress_bar(f"timings {victim}", unit="steps") as update:
        result = run_table(job, out, md, workers, backend, grid_progress(update), command)
    from rich.console import Console

    console = Console(markup=False, emoji=False)
    for name, path in result.files.items():
        console.print(f"{name}: {path}")
    oracle = job.columns()[3]
    for why in dict.fromkeys(w for k, w in result.not_run.items() if k.endswith(f"|{oracle}")):
        if why.startswith("n/a: "):  # the env, not the options, left it out: say so
            console.print(f"oracle: n/a — {why.removeprefix('n/a: ')}", soft_wrap=True)
    exit_if_failed(result.failures)
