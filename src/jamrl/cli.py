"""The ``jamrl`` command: attack a victim, list what jamrl offers, run the demo."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

import jamrl
from jamrl.noise import NOISES
from jamrl.timing import TIMINGS

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="How fragile is a trained RL agent when its sensors are jammed at the worst moments?",
)
console = Console()
err = Console(stderr=True)


class CLIError(Exception):
    """Bad input: reported as one ``error: ...`` line and exit code 2."""


def _first_line(doc: str | None) -> str:
    return (doc or "").strip().splitlines()[0] if doc else ""


def _version(value: bool) -> None:
    if value:
        console.print(f"jamrl {jamrl.__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """jamrl: strategically-timed sensor-jamming attacks against deep-RL agents."""


@contextmanager
def progress_bar(
    label: str, delay: float = 0.5, unit: str = "ep"
) -> Iterator[Callable[[int, int], None]]:
    """A progress callback that shows a bar on stderr once the work outlasts ``delay``."""
    start = time.perf_counter()
    columns = (
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
    )
    bar = Progress(*columns, console=err, transient=True)
    task: list[Any] = []
    logged = [0.0]

    def update(done: int, total: int) -> None:
        elapsed = time.perf_counter() - start
        if not err.is_terminal:  # a log file: one plain line every 30 s
            if elapsed - logged[0] >= 30 or done == total:
                logged[0] = elapsed
                print(f"{label}: {done}/{total} after {elapsed:.0f} s", file=sys.stderr, flush=True)
            return
        if not task and elapsed < delay:
            return
        if not task:
            bar.start()
            task.append(bar.add_task(label, total=total, rate=""))
        bar.update(task[0], completed=done, rate=f"{done / max(elapsed, 1e-9):.1f} {unit}/s")

    try:
        yield update
    finally:
        if task:
            bar.stop()


def _check_ranges(
    budget: int | None,
    beta: float | None,
    eps: float | None,
    sigma: float | None,
    episodes: int,
    n_envs: int,
) -> None:
    if budget is not None and budget < 0:
        raise CLIError(f"--budget must be >= 0 attacked frames per episode, got {budget}")
    if beta is not None and not 0.0 <= beta <= 1.0:
        raise CLIError(f"--beta must be in [0, 1] (the paper uses 0.3), got {beta}")
    if eps is not None and not eps > 0:
        raise CLIError(f"--eps must be > 0 (the paper uses 0.3), got {eps}")
    if sigma is not None and not sigma > 0:
        raise CLIError(f"--sigma must be > 0, got {sigma}")
    if episodes < 1:
        raise CLIError(f"--episodes must be >= 1, got {episodes}")
    if n_envs < 1:
        raise CLIError(f"--n-envs must be >= 1, got {n_envs}")


def _check_names(timing: str, noise: str) -> None:
    if timing not in TIMINGS:
        raise CLIError(f"unknown timing {timing!r}; choose one of: {', '.join(TIMINGS)}")
    if noise not in NOISES:
        raise CLIError(f"unknown noise {noise!r}; choose one of: {', '.join(NOISES)}")


def _make_env(env_id: str) -> Any:
    import gymnasium as gym

    try:
        return gym.make(env_id)
    except gym.error.Error as exc:
        raise CLIError(
            f"unknown environment {env_id!r} ({exc}); `jamrl list` shows jamrl's"
        ) from exc


def _result_table(rows: list[dict[str, Any]], title: str) -> Table:
    table = Table(title=title)
    for col in (
        "timing",
        "noise",
        "budget",
        "return (mean ± std)",
        "attacks/ep",
        "attack rate",
        "episodes",
    ):
        table.add_column(col, justify="right" if col not in ("timing", "noise") else "left")
    for r in rows:
        table.add_row(
            r["timing"],
            r["noise"],
            "-" if r["budget"] is None else str(r["budget"]),
            f"{r['mean_return']:.2f} ± {r['std_return']:.2f}",
            f"{r['mean_attacks']:.1f}",
            f"{100 * r['attack_rate']:.1f}%",
            str(r["episodes"]),
        )
    return table


@app.command()
def attack(
    env: Annotated[str, typer.Option(help="Gymnasium id, e.g. CartPole-v1 or jamrl/Banana-v0.")],
    victim: Annotated[str, typer.Option(help="Victim spec: PATH.zip (SB3) or dqn:/ppo:/a2c:PATH.")],
    timing: Annotated[str, typer.Option(help="When to strike: " + ", ".join(TIMINGS))] = "random",
    noise: Annotated[str, typer.Option(help="What to inject: " + ", ".join(NOISES))] = "zero",
    budget: Annotated[
        int | None, typer.Option(help="Max attacked frames per episode (random: H, default 40).")
    ] = None,
    beta: Annotated[
        float | None, typer.Option(help="Threshold of lin / wma (default 0.3).")
    ] = None,
    eps: Annotated[
        float | None, typer.Option(help="l-inf size of fgsm / uniform (default 0.3).")
    ] = None,
    sigma: Annotated[
        float | None, typer.Option(help="Width of the gaussian filter (default 1).")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes to run.")] = 10,
    seed: Annotated[int, typer.Option(help="Base seed; episode i uses seed + i.")] = 0,
    n_envs: Annotated[int, typer.Option("--n-envs", help="Environments stepped together.")] = 1,
    adversary: Annotated[
        str | None, typer.Option(help="pepg's trained adversary: PATH or zoo:NAME.")
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """Run a victim under a timed attack and report damage with its attack rate."""
    from jamrl.attack import AttackSpec
    from jamrl.evaluate import evaluate
    from jamrl.victims import load_victim

    _check_names(timing, noise)
    _check_ranges(budget, beta, eps, sigma, episodes, n_envs)
    probe = _make_env(env)
    agent = load_victim(victim)
    if timing == "pepg" and adversary is None:
        raise CLIError("--timing pepg needs --adversary PATH or zoo:NAME (see `jamrl zoo`)")
    options = (("beta", beta), ("eps", eps), ("sigma", sigma), ("adversary", adversary))
    params = tuple((k, v) for k, v in options if v is not None)
    spec = AttackSpec(timing, noise, budget, params)
    spec.build(agent, probe)  # validates fit before any episode runs
    probe.close()
    with progress_bar(f"{timing}/{noise}") as update:
        result = evaluate(
            agent, env, spec, episodes=episodes, seed=seed, n_envs=n_envs, progress=update
        )
    row = {"env": env, "victim": victim, **result.to_dict()}
    if as_json:
        sys.stdout.write(json.dumps(row) + "\n")
    else:
        console.print(_result_table([row], f"{env} · {victim}"))


@app.command("list")
def list_(
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """List the timings, noise patterns and registered scenarios."""
    from jamrl.envs import SCENARIOS

    data = {
        "timings": {k: _first_line(v.__doc__) for k, v in TIMINGS.items()},
        "noises": {k: _first_line(v.__doc__) for k, v in NOISES.items()},
        "scenarios": {k: s.description for k, s in SCENARIOS.items()},
    }
    if as_json:
        sys.stdout.write(json.dumps(data) + "\n")
        return
    for section, items in data.items():
        table = Table(title=section, show_header=False)
        table.add_column("name", style="bold")
        table.add_column("what")
        for k, v in items.items():
            table.add_row(k, v)
        console.print(table)


@app.command()
def envs(
    images: Annotated[
        Path | None, typer.Option(help="Also write one PNG per scenario into this folder.")
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """List jamrl's scenarios with their spaces; optionally render a frame of each."""
    from jamrl.envs import SCENARIOS, scenario_frame, spaces_of

    rows = {k: {"description": s.description, **spaces_of(k)} for k, s in SCENARIOS.items()}
    if images is not None:
        import matplotlib.pyplot as plt

        images.mkdir(parents=True, exist_ok=True)
        for env_id in SCENARIOS:
            for view, frame in scenario_frame(env_id).items():
                path = images / f"{env_id.split('/')[1].lower()}-{view}.png"
                plt.imsave(path, frame)
                rows[env_id][f"{view}_png"] = str(path)
    if as_json:
        sys.stdout.write(json.dumps(rows) + "\n")
        return
    table = Table(title="jamrl scenarios")
    for col in ("id", "observation", "action", "steps", "what"):
        table.add_column(col)
    for env_id, r in rows.items():
        table.add_row(
            env_id, r["observation"], r["action"], str(r["max_episode_steps"]), r["description"]
        )
    console.print(table)


@app.command()
def train(
    env: Annotated[str, typer.Option(help="Gymnasium id, e.g. jamrl/Banana-v0.")],
    out: Annotated[
        Path, typer.Option(help="Path prefix: writes OUT.safetensors, .json, .curve.csv/.png.")
    ],
    algo: Annotated[
        str, typer.Option(help="dqn (Stable-Baselines3) or a3c (jamrl's own).")
    ] = "dqn",
    steps: Annotated[
        int | None, typer.Option(help="Environment steps (default: the recipe's).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Training seed.")] = 0,
) -> None:
    """Train a DQN or A3C victim, score it over 100 clean episodes, write a zoo entry."""
    from jamrl.train.run import ALGOS, train_victim

    if algo not in ALGOS:
        raise CLIError(f"unknown algorithm {algo!r}; choose one of: {', '.join(ALGOS)}")
    if steps is not None and steps < 1:
        raise CLIError(f"--steps must be >= 1, got {steps}")
    _make_env(env).close()
    with progress_bar(f"train {algo}", unit="steps") as update:
        meta = train_victim(env, algo, out, steps, seed, progress=update, log=err.print)
    c = meta["clean"]
    console.print(
        f"{out.name}: clean return {c['mean']:.2f} ± {c['std']:.2f} over {c['episodes']} "
        f"episodes ({meta['train']['seconds']:.0f} s of training)"
    )


def _zoo_row(name: str, m: dict[str, Any]) -> tuple[str, str, str, str, str]:
    """One zoo entry as table cells: name, kind, env, score, training."""
    env = str(m.get("env", "")).removeprefix("jamrl/")
    t = m.get("train", {})
    if m.get("kind") == "adversary":
        ev = m.get("eval", {}).get("pepg", {})
        mean, std = ev.get("mean_return", float("nan")), ev.get("std_return", float("nan"))
        score = f"victim {mean:.2f} ± {std:.2f}, {ev.get('episodes', '?')}"
        score += f" ({100 * ev.get('attack_rate', float('nan')):.1f}% attacked)"
        victim = str(m.get("victim", "?")).removeprefix("zoo:")
        kind = f"pepg/{m.get('noise', '?')}/{m.get('reward', {}).get('name', '?')} vs {victim}"
        amount = f"{t.get('generations', '?')} gens x {t.get('population', '?')} pairs"
    else:
        c = m.get("clean", {})
        score = f"{c.get('mean', float('nan')):.2f} ± {c.get('std', float('nan')):.2f}, "
        score += str(c.get("episodes", "?"))
        kind = str(m.get("algo", ""))
        amount = f"{t.get('steps', '?')} steps"
    return name, kind, env, score, f"{amount}, {t.get('seconds', 0) / 60:.0f} min"


@app.command()
def zoo(
    as_json: Annotated[bool, typer.Option("--json", help="Print the manifests as JSON.")] = False,
    markdown: Annotated[bool, typer.Option("--markdown", help="Print a Markdown table.")] = False,
) -> None:
    """List the shipped victims and adversaries (use them as --victim zoo:NAME)."""
    from jamrl import zoo as z

    entries = {name: z.manifest(name) for name in z.names()}
    if as_json:
        sys.stdout.write(json.dumps(entries) + "\n")
        return
    rows = [_zoo_row(name, m) for name, m in entries.items()]
    header = ("name", "kind", "env", "score (mean ± std, episodes)", "trained")
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        sys.stdout.write("\n".join(lines) + "\n")
        return
    table = Table(title="jamrl zoo")
    table.add_column("name", no_wrap=True, style="bold")
    for col in header[1:]:
        table.add_column(col)
    for r in rows:
        table.add_row(*r)
    console.print(table)


@app.command()
def demo(
    episodes: Annotated[int, typer.Option(help="Episodes per cell.")] = 10,
    cache: Annotated[Path, typer.Option(help="Where the trained CartPole victim is kept.")] = Path(
        ".jamrl-cache"
    ),
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """Train (once, cached) a CartPole DQN and attack it with every timing x noise."""
    from jamrl.demo import run_demo

    if episodes < 1:
        raise CLIError(f"--episodes must be >= 1, got {episodes}")
    with progress_bar("demo cells") as update:
        rows = run_demo(cache, episodes, log=err.print, progress=update)
    if as_json:
        sys.stdout.write(json.dumps(rows) + "\n")
    else:
        console.print(_result_table(rows, f"CartPole-v1 · SB3 DQN · {episodes} episodes per cell"))


def _register_plugins() -> None:
    """Commands that live beside the code they drive."""
    from jamrl.adversary.command import train_adversary_cmd
    from jamrl.experiments.command import reproduce_cmd, sweep_cmd

    app.command("train-adversary")(train_adversary_cmd)
    app.command("reproduce")(reproduce_cmd)
    app.command("sweep")(sweep_cmd)


_register_plugins()


def main(argv: list[str] | None = None) -> None:
    """Entry point: bad input exits 2 with one ``error:`` line, never a traceback."""
    from jamrl.victims import VictimError

    try:
        code = app(args=argv, standalone_mode=False)
    except typer.Exit as exc:
        code = exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        print("aborted", file=sys.stderr)
        code = 130
    except (CLIError, VictimError, ValueError) as exc:
        print(f"error: {exc.args[0] if exc.args else exc}", file=sys.stderr)
        code = 2
    except Exception as exc:
        if not _is_usage_error(exc):
            raise
        if type(exc).__name__ == "NoArgsIsHelpError":  # bare `jamrl`: show the help
            print(exc.format_message())  # type: ignore[attr-defined]
            code = 0
        else:
            message = exc.format_message().splitlines()[0]  # type: ignore[attr-defined]
            print(f"error: {message} (see --help)", file=sys.stderr)
            code = 2
    raise SystemExit(code if isinstance(code, int) else 0)


def _is_usage_error(exc: Exception) -> bool:
    """Typer's (vendored) click usage errors: exit code 2 and a message."""
    return getattr(exc, "exit_code", None) == 2 and hasattr(exc, "format_message")
