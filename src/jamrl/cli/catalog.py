"""``jamrl list``, ``jamrl envs`` and ``jamrl zoo``: what jamrl offers."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from jamrl.cli import names
from jamrl.cli.common import console, err


def list_(
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """List the timings, noise patterns and registered scenarios."""
    from jamrl.envs import SCENARIOS

    data: dict[str, dict[str, str]] = {
        "timings": dict(names.TIMINGS),  # the registries' docstrings, copied: no torch
        "noises": dict(names.NOISES),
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


def _zoo_row(name: str, m: dict[str, Any]) -> tuple[str, str, str, str, str]:
    """One zoo entry as table cells: name, kind, env, score, training."""
    if "error" in m:
        return name, "DAMAGED", "", str(m["error"]), ""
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
    elif m.get("kind") == "detector":  # each detector's held-out clean false-positive rate
        rates = [f"{d}: {100 * v.get('heldout_fpr', float('nan')):.1f}%"
                 for d, v in m.get("detectors", {}).items()]  # fmt: skip
        held = m.get("data", {}).get("heldout", {}).get("episodes", "?")
        score = f"clean FPR (target {100 * m.get('fpr', float('nan')):.0f}%) " + ", ".join(rates)
        score += f", {held}"
        kind = "detector vs " + str(m.get("victim", "?")).removeprefix("zoo:")
        amount = f"{t.get('steps', '?')} steps"
        t = {"seconds": m.get("seconds", 0)}
    else:
        c = m.get("clean", {})
        mean, std = c.get("mean_return", float("nan")), c.get("std_return", float("nan"))
        score = f"{mean:.2f} ± {std:.2f}, "
        score += str(c.get("episodes", "?"))
        kind = str(m.get("algo", ""))
        amount = f"{t.get('steps', '?')} steps"
    return name, kind, env, score, f"{amount}, {t.get('seconds', 0) / 60:.0f} min"


def zoo(
    as_json: Annotated[bool, typer.Option("--json", help="Print the manifests as JSON.")] = False,
    markdown: Annotated[bool, typer.Option("--markdown", help="Print a Markdown table.")] = False,
) -> None:
    """List the shipped victims, adversaries and detectors (use them as --victim zoo:NAME).

    Every entry is verified (fields, ``manifest_sha256``, the weights' hash); a
    damaged one is listed as DAMAGED with its reason, named on stderr, and the
    command exits 1 after listing the good ones.
    """
    from jamrl.errors import JamrlError
    from jamrl.zoo.manifest import names as entry_names
    from jamrl.zoo.manifest import read_entry

    entries: dict[str, dict[str, Any]] = {}
    for kind in ("victim", "adversary", "detector"):
        for name in entry_names(kind):
            try:
                entries[name] = read_entry(f"zoo:{name}", kind).manifest
            except JamrlError as exc:  # one bad entry does not hide the others
                entries[name] = {"kind": kind, "error": str(exc)}
    entries = dict(sorted(entries.items()))
    damaged = [
        f"error: zoo entry {n} is damaged: {m['error']}" for n, m in entries.items() if "error" in m
    ]
    try:
        _print_zoo(entries, as_json, markdown)
    finally:
        if damaged:
            err.print("\n".join(damaged), highlight=False, soft_wrap=True)
    if damaged:
        raise typer.Exit(1)


def _print_zoo(entries: dict[str, dict[str, Any]], as_json: bool, markdown: bool) -> None:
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
