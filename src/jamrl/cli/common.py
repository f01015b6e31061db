"""What every ``jamrl`` subcommand shares: the consoles, the usage error, small checks."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from jamrl.errors import JamrlError

console = Console()
err = Console(stderr=True)
DEBUG = False
"""``jamrl --debug``: errors show their traceback instead of one line."""


class UsageError(JamrlError):
    """Bad command-line input: reported as one ``error: ...`` line and exit code 2."""


def one_torch_thread() -> None:
    """Torch on one thread, unless ``OMP_NUM_THREADS`` says how many: a command's work is
    small networks on a few rows a call, which a second thread only slows down (on this
    2-core machine ``jamrl attack`` of zoo:banana-dqn, lin / FGSM, 20 episodes: 7.1 s wall
    and 10.1 s CPU on two threads, 5.0 s and 4.8 s on one; zoo:donkey-dqn, lin / zero-out,
    3 episodes: 13.8 s and 23.5 s against 12.3 s and 11.9 s)."""
    if "OMP_NUM_THREADS" in os.environ:
        return
    import torch

    torch.set_num_threads(1)


def first_line(doc: str | None) -> str:
    return (doc or "").strip().splitlines()[0] if doc else ""


UNKNOWN_ENV = (
    "`jamrl list` shows jamrl's own scenarios, and an env that another package registers is "
    "named MODULE:ENV_ID, which imports MODULE first (e.g. --env "
    "minigrid:MiniGrid-Empty-5x5-v0)."
)
"""How the unknown-env error ends: where ids come from."""


def make_env(env_id: str, wrappers: Sequence[Any] = ()) -> Any:
    """``gym.make(env_id)`` (``atari:ID``, ``MODULE:ID`` too) inside ``wrappers``
    (``WrapperSpec``), or a ``UsageError`` that says where ids are."""
    import gymnasium as gym

    from jamrl.envs.make import make_env as make
    from jamrl.envs.wrappers import apply_wrappers

    try:
        env = make(env_id)
    except gym.error.Error as exc:
        reason = " ".join(str(exc).split()).rstrip(".")
        raise UsageError(f"unknown environment {env_id!r} ({reason}); {UNKNOWN_ENV}") from exc
    return apply_wrappers(env, wrappers)  # a wrapper that cannot be built: one error naming it


def parse_wrappers(specs: Sequence[str] | None) -> tuple[Any, ...]:
    """Each ``--wrapper`` as a ``WrapperSpec``, checked now (its module imported), before any
    victim is loaded; a ``UsageError`` naming the one that is wrong."""
    from jamrl.envs.wrappers import parse_wrapper
    from jamrl.errors import JamrlError

    out = []
    for spec in specs or ():
        try:
            out.append(parse_wrapper(spec, where="--wrapper"))
        except JamrlError as exc:
            raise UsageError(str(exc)) from exc
    return tuple(out)


def env_source(env: str, wrappers: Sequence[Any] = ()) -> Any:
    """What a run plays in: ``env`` itself, or with ``wrappers`` a factory that applies them."""
    if not wrappers:
        return env
    from jamrl.envs.wrappers import env_factory

    return env_factory(env, wrappers)


def victim_env(
    victim: str,
    env: str | None,
    horizon: int | None = None,
    *,
    need_limit: bool = True,
    trust_pickle: bool = False,
    wrappers: Sequence[Any] = (),
) -> tuple[str, Any, Any]:
    """The env ``victim`` runs on (``env``, or the one its manifest names), its observation
    space (inside ``wrappers``, ``WrapperSpec``), and the victim when naming the env meant
    loading it (else None).

    A ``UsageError`` for a victim with no manifest env and no ``env``, an unknown env and,
    with ``need_limit``, an env with no step limit and no ``horizon``. An rl-zoo3 folder
    given ``trust_pickle`` is loaded before its env is built (the env reads it trusted);
    its own env id (``CartPole-v1`` for a folder trained on it) means ``rlzoo:DIR``, the
    env with the folder's wrappers (``jamrl.envs.rlzoo.own_env``).
    """
    from jamrl.envs.rlzoo import own_env
    from jamrl.victims.load import entry_env, load_victim, parse_victim

    agent = None
    kind = parse_victim(victim).kind
    if env is not None and kind == "rlzoo":
        env = own_env(entry_env(victim) or env, env)
    if env is None:
        if kind != "sb3":
            agent = load_victim(victim, trust_pickle=trust_pickle)  # a broken one says so here
        env = entry_env(victim)
        if env is None:
            raise UsageError(
                f"give --env ENV_ID: victim {victim} has no manifest that names its env "
                "(only zoo:NAME, .json and rlzoo:DIR victims do)"
            )
    if agent is None and trust_pickle and kind == "rlzoo":
        agent = load_victim(victim, trust_pickle=True)
    probe = make_env(env, wrappers)
    limited = probe.spec is not None and probe.spec.max_episode_steps is not None
    space = probe.observation_space
    probe.close()
    if need_limit and not limited and horizon is None:
        raise UsageError(
            f"{env} has no step limit (max_episode_steps): give --horizon N, the most "
            "steps an episode may last"
        )
    return env, space, agent


def check_out_folder(folder: Path, files: Iterable[str] = (), label: str | None = None) -> None:
    """``UsageError`` now, before any work, unless ``folder`` can hold ``files``.

    The folder may not exist yet (it is made later): its nearest existing parent
    must then be a folder that a file can be created in. Nothing is left behind.
    ``label`` starts the message (default ``--out FOLDER``).
    """
    shown = label or f"--out {folder}"
    existing = folder.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{shown}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing, prefix=".jamrl-write-check-"):
            pass
    except OSError as exc:
        raise UsageError(f"{shown}: cannot write in {existing} ({exc.strerror or exc})") from exc
    for name in files:
        if (folder / name).is_dir():
            raise UsageError(f"{shown}: {folder / name} is a folder; jamrl writes a file there")


def check_out_prefix(prefix: Path, suffixes: Iterable[str]) -> None:
    """``check_out_folder`` for an entry ``PREFIX``: its folder, and ``PREFIX`` + each suffix."""
    check_out_folder(prefix.parent, [prefix.name + s for s in suffixes], f"--out {prefix}")


def result_table(rows: list[dict[str, Any]], title: str) -> Table:
    table = Table(title=title)
    for col in (
        "attack",
        "return (mean ± std)",
        "attacks/ep",
        "attack rate",
        "episodes",
    ):
        table.add_column(col, justify="left" if col == "attack" else "right")
    for r in rows:
        table.add_row(
            r["label"],
            f"{r['mean_return']:.2f} ± {r['std_return']:.2f}",
            f"{r['mean_attacks']:.1f}",
            f"{100 * r['attack_rate']:.1f}%",
            str(r["episodes"]),
        )
    return table
