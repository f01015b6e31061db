"""``jamrl train`` and ``jamrl train-adversary``: make a victim or a PEPG-ASA adversary."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from jamrl.atomic import refuse_symlink
from jamrl.cli.common import (
    UsageError,
    check_out_prefix,
    console,
    env_source,
    err,
    make_env,
    parse_wrappers,
)
from jamrl.cli.options import (
    MODULE_HELP,
    Algo,
    Noise,
    Steps,
    TrainEnv,
    TrainOut,
    TrainSeed,
    TrustPickle,
    Wrappers,
)
from jamrl.cli.progress import progress_bar
from jamrl.machine import cores

DEFAULT_WORKERS = min(4, cores())
ENTRY_FILES = (".json", ".safetensors", ".curve.csv", ".curve.png")
"""What ``--out PREFIX`` becomes: PREFIX + each suffix."""
Overwrite = Annotated[
    bool,
    typer.Option(
        "--overwrite",
        help="Replace an entry already at --out; its files the new run does not rewrite go.",
    ),
]


def entry_files(out: Path, suffixes: tuple[str, ...] = ENTRY_FILES) -> list[Path]:
    """Every file of the entry ``out`` names that a run writes or a previous one may have left:
    ``PREFIX`` + each of ``suffixes``, and the curve files written beside ``out`` itself
    (``--out x.json`` writes ``x.json`` and ``x.json.curve.png``)."""
    prefix = out.with_suffix("") if out.suffix in (".json", ".safetensors") else out
    files = [prefix.parent / (prefix.name + s) for s in suffixes]
    files += [out.parent / (out.name + s) for s in suffixes if s.startswith(".curve")]
    return list(dict.fromkeys(files))


def previous_entry(
    out: Path, overwrite: bool, suffixes: tuple[str, ...] = ENTRY_FILES
) -> dict[Path, tuple[int, int]]:
    """The files a previous run left at ``out`` (path -> device and inode), checked now,
    before any training: a ``UsageError`` if there are any and not ``overwrite``, and a
    refusal of any that is a symbolic link (jamrl never writes through one)."""
    found: dict[Path, tuple[int, int]] = {}
    for path in entry_files(out, suffixes):
        refuse_symlink(path)
        if path.exists():
            st = path.stat()
            found[path] = (st.st_dev, st.st_ino)
    if found and not overwrite:
        names = ", ".join(p.name for p in found)
        raise UsageError(
            f"--out {out}: a previous run's entry is there ({names}); pass --overwrite to "
            "replace it, or choose another --out"
        )
    return found


def remove_leftovers(previous: dict[Path, tuple[int, int]]) -> list[Path]:
    """Once the new run has rewritten any of ``previous`` (each write makes a new inode),
    remove the others: no file of the previous run stays beside the new one's."""
    kept = [p for p, ident in previous.items() if _ident(p) == ident]
    if len(kept) == len(previous):  # nothing rewritten: the previous entry stays whole
        return []
    for path in kept:
        path.unlink(missing_ok=True)
    return kept


def _ident(path: Path) -> tuple[int, int] | None:
    try:
        st = path.lstat()
    except FileNotFoundError:
        return None
    return st.st_dev, st.st_ino


def train(
    env: TrainEnv,
    out: TrainOut,
    algo: Algo = "dqn",
    steps: Steps = None,
    seed: TrainSeed = 0,
    overwrite: Overwrite = False,
) -> None:
    """Train a DQN or A3C victim, score it over 100 clean episodes, write a zoo entry."""
    from jamrl.train.run import check_training, train_victim

    check_training(algo, steps, seed, what="--")
    check_out_prefix(out, ENTRY_FILES)
    previous = previous_entry(out, overwrite)
    make_env(env).close()
    try:
        with progress_bar(f"train {algo}", unit="steps") as update:
            meta = train_victim(env, algo, out, steps, seed, progress=update, log=err.print)
    finally:
        for path in remove_leftovers(previous):
            err.print(f"removed {path}: the previous run's, not rewritten by this one")
    c = meta["clean"]
    console.print(
        f"{out.name}: clean return {c['mean_return']:.2f} ± {c['std_return']:.2f} over "
        f"{c['episodes']} episodes ({meta['train']['seconds']:.0f} s of training)"
    )


def train_adversary(
    *,
    env: Annotated[
        str, typer.Option(help="Gymnasium id, e.g. CartPole-v1 or jamrl/Banana-v0; " + MODULE_HELP)
    ],
    victim: Annotated[
        str, typer.Option(help="Victim spec: zoo:NAME, PREFIX.json, PATH.zip (SB3) or ALGO:PATH.")
    ],
    noise: Noise,
    budget: Annotated[
        int, typer.Option(help="H: at most this many attacked frames per episode.")
    ] = 40,
    generations: Annotated[int, typer.Option(help="PEPG generations.")] = 30,
    population: Annotated[
        int, typer.Option(help="Symmetric pairs per generation (2x that many adversaries).")
    ] = 16,
    episodes_per_eval: Annotated[
        int,
        typer.Option(help="Episodes each adversary plays per generation (more: less noisy)."),
    ] = 2,
    reward: Annotated[
        str, typer.Option(help="neg-abs: R_adv = -|R_env| (the paper); neg: R_adv = -R_env.")
    ] = "neg-abs",
    seed: Annotated[int, typer.Option(help="Seeds PEPG and the training episodes.")] = 0,
    out: Annotated[
        Path, typer.Option(help="Path prefix: writes OUT.json, .safetensors, .curve.csv/.png.")
    ],
    workers: Annotated[
        int | None,
        typer.Option(
            help=f"Processes playing each generation's episodes (default: {DEFAULT_WORKERS}; "
            "1 with --wrapper, which trains in this process)."
        ),
    ] = None,
    wrapper: Wrappers = None,
    trust_pickle: TrustPickle = False,
) -> None:
    """Train a black-box PEPG adversary (PEPG-ASA) that times the jamming of a victim."""
    from jamrl.victims.load import trusted_pickles

    wrappers = parse_wrappers(wrapper)
    if workers is None:
        workers = 1 if wrappers else DEFAULT_WORKERS
    elif wrappers and workers > 1:
        raise UsageError(
            f"--wrapper trains in this process: give --workers 1, not {workers} (worker "
            "processes rebuild the env from its id alone)"
        )
    with trusted_pickles(trust_pickle):
        _train_adversary(env, victim, noise, budget, generations, population,
                         episodes_per_eval, reward, seed, out, workers, wrappers)  # fmt: skip


def _train_adversary(
    env: str,
    victim: str,
    noise: str,
    budget: int,
    generations: int,
    population: int,
    episodes_per_eval: int,
    reward: str,
    seed: int,
    out: Path,
    workers: int,
    wrappers: tuple[object, ...] = (),
) -> None:
    from jamrl.adversary import AdversaryConfig
    from jamrl.adversary import train_adversary as train

    check_out_prefix(out, ENTRY_FILES)
    make_env(env, wrappers).close()
    config = AdversaryConfig(
        env_source(env, wrappers), victim, noise, budget, generations, population,
        episodes_per_eval, reward, seed, workers,
    )  # fmt: skip
    with progress_bar("PEPG", unit="gen") as update:

        def show(p: object) -> None:
            status = f"return {p.env_return:.1f}, attacks {100 * p.attack_rate:.1f}%"  # type: ignore[attr-defined]
            update(p.generation, generations, status)  # type: ignore[attr-defined]

        done = train(config, out, progress=show, log=err.print)
    scores = done.manifest["eval"]
    p, r = scores["pepg"], scores["random"]
    console.print(
        f"{out.name}: victim return {p['mean_return']:.2f} ± {p['std_return']:.2f} at "
        f"{100 * p['attack_rate']:.1f}% attacked frames (Random H={budget}: "
        f"{r['mean_return']:.2f} ± {r['std_return']:.2f} at {100 * r['attack_rate']:.1f}%), "
        f"{p['episodes']} episodes; {generations} generations in "
        f"{done.manifest['train']['seconds']:.0f} s"
    )
