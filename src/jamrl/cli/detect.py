"""``jamrl train-detector`` and ``jamrl detect``: can the victim tell it is being jammed?

``train-detector`` fits and calibrates the detectors of ``jamrl.detect`` on a victim's
clean play and writes an entry (``PREFIX.json`` + ``PREFIX.safetensors``). ``detect``
runs an attack and its clean twin (the same seeds) with an entry's detectors watching
(``jamrl.detect.watch``) and reports, per detector, the figures of
``jamrl.detect.detection_report``, each with its 95% episode-bootstrap interval.
"""

from __future__ import annotations

import json
import math
import shlex
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from jamrl.cli.attack import FLAG_NAMES, FLAGS, check_flags
from jamrl.cli.common import UsageError, check_out_prefix, one_torch_thread, victim_env
from jamrl.cli.names import DETECTORS
from jamrl.cli.options import (
    Adversary,
    AllowEnvMismatch,
    Alpha,
    AsJson,
    AttackBudget,
    Beta,
    Eps,
    GradSteps,
    Horizon,
    Init,
    Noise,
    PolicyReading,
    Rate,
    Sigma,
    Spend,
    Temperature,
    Timing,
    Victim,
    VictimEnv,
)
from jamrl.cli.train import Overwrite, previous_entry, remove_leftovers

MITIGATORS = ("residual", "foresight")
"""``jamrl.detect.mitigate.MITIGATORS``, spelled out: the command line imports no torch."""

DETECTOR_FILES = (".json", ".safetensors")
"""What ``train-detector --out PREFIX`` writes: PREFIX + each suffix."""
FIGURES = (
    ("auc", "frame ROC-AUC", ".3f"),
    ("tpr", "TPR at {fpr} FPR", ".1%"),
    ("delay", "delay (frames)", ".1f"),
    ("detected", "episodes detected", ".1%"),
    ("flagged", "episodes flagged", ".1%"),
    ("clean_flagged", "clean episodes flagged", ".1%"),
    ("clean_fpr", "clean frames alarming", ".2%"),
)
"""The figures ``jamrl detect`` prints per detector: key, label, format."""


def _say(message: str) -> None:
    """A progress line on stderr."""
    print(message, file=sys.stderr, flush=True)


def _at_least(flag: str, value: float | None, least: float, strict: bool = False) -> None:
    if value is not None and not (value > least if strict else value >= least):
        bound = f"> {least:g}" if strict else f">= {least:g}"
        raise UsageError(f"{flag} must be {bound}, got {value:g}")


def _check_fpr(fpr: float | None) -> None:
    if fpr is not None and not 0.0 <= fpr < 1.0:
        raise UsageError(f"--fpr must be a share of clean frames in [0, 1), got {fpr:g}")


def _names(flag: str, text: str, known: tuple[str, ...] | None = None) -> tuple[str, ...]:
    """A comma-separated list (``a,b``), each item once; checked against ``known``."""
    items = tuple(dict.fromkeys(t.strip() for t in text.split(",") if t.strip()))
    if not items:
        raise UsageError(f"{flag}: give at least one, comma-separated")
    if known is not None:
        bad = [t for t in items if t not in known]
        if bad:
            raise UsageError(f"{flag}: unknown {', '.join(bad)}; choose among: {', '.join(known)}")
    return items


def _hidden(text: str) -> tuple[int, ...]:
    try:
        widths = tuple(int(t) for t in text.split(","))
    except ValueError:
        widths = ()
    if not widths or any(w < 1 for w in widths):
        raise UsageError(
            f"--hidden: give positive layer widths, comma-separated (128,128), not {text!r}"
        )
    return widths


def train_detector(
    victim: Victim,
    out: Annotated[Path, typer.Option(help="Path prefix: writes OUT.json and OUT.safetensors.")],
    env: VictimEnv = None,
    episodes: Annotated[int, typer.Option(help="Clean training episodes (seeds 700000+i).")] = 20,
    calibration_episodes: Annotated[
        int,
        typer.Option(
            "--calibration-episodes",
            help="Clean episodes the thresholds are set on (seeds 800000+i).",
        ),
    ] = 10,
    heldout_episodes: Annotated[
        int,
        typer.Option(
            "--heldout-episodes",
            help="Clean episodes the false-positive rate is measured on (seeds 900000+i).",
        ),
    ] = 10,
    steps: Annotated[int, typer.Option(help="The predictor's Adam minibatch steps.")] = 2000,
    fpr: Annotated[
        float, typer.Option(help="The clean false-positive rate the thresholds are set at.")
    ] = 0.01,
    hidden: Annotated[
        str, typer.Option(help="The predictor MLP's hidden widths, comma-separated.")
    ] = "128,128",
    horizon: Annotated[
        int | None,
        typer.Option(
            help="End every clean episode after this many steps (default: the env's limit)."
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option(help="Seeds the predictor's initialisation and minibatches.")
    ] = 0,
    detectors: Annotated[
        str,
        typer.Option(
            help="The detectors to calibrate, comma-separated (all but residual need a victim "
            "with per-action preferences)."
        ),
    ] = ",".join(DETECTORS),
    max_seconds: Annotated[
        float | None,
        typer.Option("--max-seconds", help="Stop fitting after this much wall time."),
    ] = None,
    overwrite: Overwrite = False,
    allow_env_mismatch: AllowEnvMismatch = False,
) -> None:
    """Train and calibrate jamming detectors on a victim's clean play; write an entry."""
    from jamrl.detect.train import DetectorConfig, save_detector
    from jamrl.detect.train import train_detector as train
    from jamrl.victims.load import check_provenance

    for flag, value in (
        ("--episodes", episodes),
        ("--calibration-episodes", calibration_episodes),
        ("--heldout-episodes", heldout_episodes),
        ("--steps", steps),
        ("--horizon", horizon),
    ):
        _at_least(flag, value, 1)
    _at_least("--seed", seed, 0)
    _at_least("--max-seconds", max_seconds, 0, strict=True)
    _check_fpr(fpr)
    widths, names = _hidden(hidden), _names("--detectors", detectors, DETECTORS)
    check_out_prefix(out, DETECTOR_FILES)
    previous = previous_entry(out, overwrite, DETECTOR_FILES)
    env, _, _ = victim_env(victim, env, horizon)
    check_provenance(env, victim, None, allow_env_mismatch)
    config = DetectorConfig(
        env, victim, episodes, calibration_episodes, heldout_episodes, steps=steps,
        hidden=widths, fpr=fpr, seed=seed, horizon=horizon, max_seconds=max_seconds,
        detectors=names,
    )  # fmt: skip
    words = [
        "jamrl", "train-detector", "--victim", victim, "--env", env, "--out", str(out),
        "--episodes", str(episodes), "--calibration-episodes", str(calibration_episodes),
        "--heldout-episodes", str(heldout_episodes), "--steps", str(steps), "--fpr", f"{fpr:g}",
        "--hidden", ",".join(map(str, widths)), "--seed", str(seed),
        "--detectors", ",".join(names),
        *(["--horizon", str(horizon)] if horizon is not None else []),
        *(["--max-seconds", f"{max_seconds:g}"] if max_seconds is not None else []),
    ]  # fmt: skip
    one_torch_thread()
    try:
        trained = train(config, None, log=_say)
        trained.manifest["train"]["command"] = shlex.join(words)
        trained.path = save_detector(trained, out)
        _say(f"wrote {trained.path}")
    finally:
        for path in remove_leftovers(previous):
            _say(f"removed {path}: the previous run's, not rewritten by this one")
    m = trained.manifest
    lines = [
        f"{out.name}: {len(m['detectors'])} detectors on {m['data']['train']['steps']} clean "
        f"frames ({m['train']['steps']} fitting steps, {m['seconds']:.0f} s); held-out "
        f"false-positive rate at a {fpr:g} target:"
    ]
    for name, d in m["detectors"].items():
        band = d.get("heldout_fpr_interval")
        spread = (
            f" [{100 * band[0]:.2f}%, {100 * band[1]:.2f}%] over episodes"
            if band
            else " (no interval below 10 episodes)"
        )
        worst = d.get("heldout_fpr_worst_episode")
        lines.append(
            f"  {name}: {100 * d['heldout_fpr']:.2f}% of {d['heldout_frames']} frames{spread}"
            + (f", worst episode {100 * worst:.1f}%" if worst is not None else "")
            + f" (threshold {d['threshold']:.4g})"
        )
    sys.stdout.write("\n".join(lines) + "\n")


def detect(
    victim: Victim,
    detector: Annotated[
        str,
        typer.Option(
            help="The detector entry: the PREFIX of a `jamrl train-detector --out PREFIX` "
            "or zoo:NAME; trained for this victim and env."
        ),
    ],
    env: VictimEnv = None,
    timing: Timing = "random",
    noise: Noise = "zero",
    budget: AttackBudget = None,
    beta: Beta = None,
    rate: Rate = None,
    temperature: Temperature = None,
    spend: Spend = None,
    policy_reading: PolicyReading = None,
    eps: Eps = None,
    sigma: Sigma = None,
    grad_steps: GradSteps = None,
    alpha: Alpha = None,
    init: Init = None,
    adversary: Adversary = None,
    episodes: Annotated[
        int, typer.Option(help="Episodes of each run (no interval below 10).")
    ] = 10,
    seed: Annotated[
        int, typer.Option(help="Base seed (>= 0); episode i of both runs uses seed + i.")
    ] = 0,
    horizon: Horizon = None,
    fpr: Annotated[
        float | None,
        typer.Option(
            help="The clean false-positive rate of the TPR (and of the alarm threshold, set "
            "on the clean twin's frames); default: the one the detector was trained at."
        ),
    ] = None,
    deployed: Annotated[
        bool,
        typer.Option(
            "--deployed",
            help="Alarm at each detector's own trained threshold (delay, detected, flagged, "
            "the clean figures) instead of the clean twin's at --fpr.",
        ),
    ] = False,
    mitigate: Annotated[
        str | None,
        typer.Option(
            help="Also play the attack and its clean twin defended: where this detector "
            "(residual or foresight) alarms at its trained threshold, the victim acts on the "
            "predicted frame; prints the return it recovers and what it costs clean."
        ),
    ] = None,
    evade: Annotated[
        bool,
        typer.Option(
            "--evade",
            help="An adaptive attacker: jam only where none of the entry's detectors would "
            "alarm at its trained threshold (it knows them).",
        ),
    ] = False,
    evade_slack: Annotated[
        float,
        typer.Option(
            "--evade-slack",
            help="With --evade: jam only where each score stays under this share of its "
            "threshold, in (0, 1].",
        ),
    ] = 1.0,
    evade_scales: Annotated[
        str,
        typer.Option(
            "--evade-scales",
            help="With --evade: the noise sizes tried, largest first, each in (0, 1] "
            "(1,0.5,0.25: a quieter jam where the full one would alarm).",
        ),
    ] = "1",
    as_json: AsJson = False,
    allow_env_mismatch: AllowEnvMismatch = False,
) -> None:
    """Attack a victim with detectors watching: ROC-AUC, TPR, delay, episodes flagged."""
    from jamrl.attack import AttackSpec, check_budget
    from jamrl.detect import detection_report, load_detector, watch
    from jamrl.detect.run import attacked_env
    from jamrl.evaluation import check_run
    from jamrl.timing.lin import check_threshold
    from jamrl.victims.load import check_provenance
    from jamrl.zoo.manifest import entry_paths

    given = {
        "--beta": beta,
        "--temperature": temperature,
        "--spend": spend,
        "--policy-reading": policy_reading,
        "--eps": eps,
        "--sigma": sigma,
        "--grad-steps": grad_steps,
        "--alpha": alpha,
        "--init": init,
    }
    check_flags(timing, noise, {**given, "--rate": rate, "--adversary": adversary})
    check_threshold(beta, None, rate, FLAG_NAMES)  # the library's rules, in flag names
    if timing == "pepg" and adversary is None:
        raise UsageError("--timing pepg needs --adversary PATH or zoo:NAME (see `jamrl zoo`)")
    check_budget(budget, "--budget")
    check_run(episodes, seed, 1, what="--")
    _at_least("--horizon", horizon, 1)
    _check_fpr(fpr)
    if mitigate is not None and mitigate not in MITIGATORS:
        raise UsageError(
            f"--mitigate acts on a predicted frame: choose one of {', '.join(MITIGATORS)}, "
            f"not {mitigate!r}"
        )
    if not 0.0 < evade_slack <= 1.0:
        raise UsageError(f"--evade-slack must be in (0, 1], got {evade_slack:g}")
    scales = _scales(evade_scales)
    if not evade and (evade_slack != 1.0 or scales != (1.0,)):
        raise UsageError("--evade-slack and --evade-scales apply with --evade")
    manifest = entry_paths(detector)[0]
    if not detector.startswith("zoo:") and not manifest.is_file():
        raise UsageError(
            f"--detector {detector}: no detector manifest {manifest}; "
            f"`jamrl train-detector --victim {victim} --out {detector}` writes one"
        )
    env, _, _ = victim_env(victim, env, horizon)
    check_provenance(env, victim, adversary, allow_env_mismatch)
    trained = load_detector(detector, victim, env)
    one_torch_thread()
    at = float(trained.manifest["fpr"]) if fpr is None else fpr
    params: dict[str, object] = {FLAGS[f]: v for f, v in given.items() if v is not None}
    if rate is not None:
        params["rate"] = rate
    if adversary is not None:
        params["adversary"] = adversary
    spec = AttackSpec(timing, noise, budget, params)
    env_kwargs = dict(trained.manifest.get("env_kwargs") or {})
    probe, agent = attacked_env(victim, env, None, None, env_kwargs)  # the victim as it plays
    probe.close()
    names = ", ".join(d.name for d in trained.detectors(agent))
    if mitigate is not None:
        trained.mitigator(agent, mitigate)  # refused here, before any episode, if it cannot
    label = spec.label
    if evade:
        from jamrl.detect.adaptive import evasive_spec

        copies = [(d, trained.thresholds[_key(d.name)]) for d in trained.detectors(agent)]
        spec = evasive_spec(spec, copies, evade_slack, scales)
        label = f"evasive({label})"
    start = time.perf_counter()
    runs = []
    for what, attack in (("clean", None), (label, spec)):
        _say(f"watching {episodes} {what} episodes (seeds {seed}-{seed + episodes - 1}): {names}")
        runs.append(
            watch(
                victim, env, trained.detectors(agent), attack, episodes, seed, horizon, env_kwargs
            )
        )
    clean, attacked = runs
    defended: dict[str, Any] | None = None
    if mitigate is not None:
        defended = _defended(trained, agent, mitigate, victim, env, spec, episodes, seed,
                             horizon, env_kwargs, clean, attacked)  # fmt: skip
    reports = {}
    for d in trained.detectors(agent):
        key = _key(d.name)
        threshold = trained.thresholds[key] if deployed else None
        reports[d.name] = detection_report(attacked, clean, d.name, at, threshold, seed=seed)
    seconds = time.perf_counter() - start
    row: dict[str, Any] = {
        "env": env,
        "victim": victim,
        "detector": detector,
        "attack": label,
        "timing": timing,
        "evade": {"slack": evade_slack, "scales": list(scales)} if evade else None,
        "noise": noise,
        "budget": spec.budget,
        "params": {k: v if isinstance(v, int | float | str) else str(v) for k, v in params.items()},
        "episodes": episodes,
        "seed": seed,
        "horizon": horizon,
        "fpr": at,
        "threshold": "trained" if deployed else "clean",
        "attack_rate": attacked.attack_rate,
        "clean_return": float(clean.returns.mean()),
        "attacked_return": float(attacked.returns.mean()),
        "seconds": round(seconds, 2),
        "detectors": {name: r.to_dict() for name, r in reports.items()},
        "mitigation": defended,
    }
    if as_json:
        sys.stdout.write(json.dumps(_finite(row), allow_nan=False) + "\n")
        return
    _print_reports(row, reports, clean.returns.mean(), attacked.returns.mean())
    if defended is not None:
        _print_mitigation(defended)


def _print_reports(
    row: dict[str, Any], reports: dict[str, Any], clean: float, jammed: float
) -> None:
    """Per detector, each figure with its interval; the attack rate and episodes first."""
    from jamrl.detect.metrics import MIN_EPISODES

    seeds = f"seeds {row['seed']}-{row['seed'] + row['episodes'] - 1}"
    where = f"the clean twin's threshold at {row['fpr']:g} FPR"
    if row["threshold"] == "trained":
        where = "each detector's trained threshold"
    band = "[95% interval] over episodes, paired by seed"
    if row["episodes"] < MIN_EPISODES:
        band = f"no interval below {MIN_EPISODES} episodes"
    lines = [
        f"{row['attack']} on {row['victim']} ({row['env']}): attack rate "
        f"{100 * row['attack_rate']:.1f}% of frames, {row['episodes']} episodes ({seeds}), "
        f"return {jammed:.2f} against {clean:.2f} clean",
        f"alarms at {where}; {band}",
    ]
    fpr = f"{row['fpr']:g}"
    width = max(len(label.format(fpr=fpr)) for _, label, _ in FIGURES)
    for name, r in reports.items():
        lines.append(f"{name} (threshold {r.threshold:.4g})")
        for key, label, fmt in FIGURES:
            lines.append(f"  {label.format(fpr=fpr):<{width}}  {getattr(r, key).text(fmt)}")
    sys.stdout.write("\n".join(lines) + "\n")


def _key(name: str) -> str:
    """A watcher's name as the entry keys its threshold (``foresight-tv``: ``foresight``)."""
    return "foresight" if name.startswith("foresight") else name


def _scales(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(t) for t in text.split(","))
    except ValueError:
        values = ()
    if not values or any(not 0.0 < v <= 1.0 for v in values):
        raise UsageError(
            f"--evade-scales: give noise sizes in (0, 1], comma-separated (1,0.5,0.25), "
            f"not {text!r}"
        )
    return tuple(sorted(set(values), reverse=True))


def _defended(
    trained: Any, agent: Any, mitigate: str, victim: str, env: str, spec: Any, episodes: int,
    seed: int, horizon: int | None, env_kwargs: dict[str, Any], clean: Any, attacked: Any,
) -> dict[str, Any]:  # fmt: skip
    """The attack and its clean twin played again, defended by ``mitigate``: the return
    recovered and the clean cost, each seed-paired with its 95% interval."""
    from jamrl.detect import watch
    from jamrl.experiments.stats import interval

    out: dict[str, Any] = {"detector": mitigate, "threshold": trained.thresholds[mitigate]}
    for what, attack, base in (("clean", None, clean), ("attacked", spec, attacked)):
        _say(f"watching {episodes} {what} episodes defended by {mitigate}")
        m = watch(victim, env, [], attack, episodes, seed, horizon, env_kwargs,
                  trained.mitigator(agent, mitigate))  # fmt: skip
        diff = m.returns - base.returns
        of = "clean cost" if attack is None else "recovered"
        iv = interval(diff, f"seed-paired {of}, defended - undefended")
        out[what] = {
            "return": float(m.returns.mean()),
            "undefended_return": float(base.returns.mean()),
            "mitigated_frames": m.mitigation_rate,
            "attack_rate": m.attack_rate,
            "change": {"mean": iv.mean, "low": iv.low, "high": iv.high, "n": iv.n, "note": iv.note},
            "text": iv.text(),
        }
    return out


def _print_mitigation(d: dict[str, Any]) -> None:
    a, c = d["attacked"], d["clean"]
    lines = [
        f"mitigated by {d['detector']} at its trained threshold ({d['threshold']:.4g}): the "
        "victim acts on the predicted frame where it alarms",
        f"  attacked: return {a['undefended_return']:.2f} -> {a['return']:.2f} defended, "
        f"recovered {a['text']} (seed-paired); {100 * a['mitigated_frames']:.1f}% of frames "
        "mitigated",
        f"  clean:    return {c['undefended_return']:.2f} -> {c['return']:.2f} defended, cost "
        f"{c['text']} (seed-paired); {100 * c['mitigated_frames']:.1f}% of frames mitigated",
    ]
    sys.stdout.write("\n".join(lines) + "\n")


def _finite(x: Any) -> Any:
    """``x`` with every NaN or infinity as None: strict JSON."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x
