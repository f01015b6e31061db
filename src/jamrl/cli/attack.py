"""``jamrl attack``: run a victim under a timed attack and report damage with its attack rate."""

from __future__ import annotations

import json
import sys
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

from jamrl.cli.common import (
    UsageError,
    console,
    env_source,
    one_torch_thread,
    parse_wrappers,
    result_table,
    victim_env,
)
from jamrl.cli.names import CALIBRATED_TIMINGS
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
    NEnvs,
    Noise,
    PolicyReading,
    Sigma,
    Spend,
    Temperature,
    Timing,
    TrustPickle,
    Victim,
    VictimEnv,
    Wrappers,
)
from jamrl.cli.progress import progress_bar

if TYPE_CHECKING:
    from jamrl.evaluation import EvalResult
    from jamrl.experiments.stats import Interval

RATE_OVER = ("episode", "run")
"""How ``--rate`` holds its rate: in every episode (lin / wma's ``rate``) or on the mean over
the run (one beta, calibrated on seeds 900000+i)."""

FLAGS = {
    "--beta": "beta",
    "--temperature": "temperature",
    "--spend": "spend",
    "--policy-reading": "policy_reading",
    "--eps": "eps",
    "--sigma": "sigma",
    "--grad-steps": "steps",
    "--alpha": "alpha",
    "--init": "init",
}
"""Attack flags and the timing or noise parameter each one sets."""

RATE_FLAGS = ("--rate", "--rate-over", "--calibration-episodes")
"""Flags of a rate-matched threshold (``jamrl.timing.calibrate``): lin and wma only."""


def applicable_flags(timing: str, noise: str) -> list[str]:
    """The attack flags that the timing or the noise takes (``--budget`` always applies)."""
    from jamrl.noise import NOISES
    from jamrl.timing import TIMINGS

    takes = {*TIMINGS[timing].parameter_names(), *NOISES[noise].parameter_names()}
    flags = ["--budget", *(f for f, p in FLAGS.items() if p in takes)]
    if timing in CALIBRATED_TIMINGS:
        flags += RATE_FLAGS
    return [*flags, "--adversary"] if timing == "pepg" else flags


def check_flags(timing: str, noise: str, given: dict[str, object]) -> None:
    """``UsageError`` naming a flag that neither the timing nor the noise takes."""
    from jamrl.noise import NOISES
    from jamrl.timing import TIMINGS

    if timing not in TIMINGS:
        raise UsageError(f"unknown timing {timing!r}; choose one of: {', '.join(TIMINGS)}")
    if noise not in NOISES:
        raise UsageError(f"unknown noise {noise!r}; choose one of: {', '.join(NOISES)}")
    ok = applicable_flags(timing, noise)
    for flag, value in given.items():
        if value is not None and flag not in ok:
            raise UsageError(
                f"{flag} does not apply to timing {timing!r} with noise {noise!r}; "
                f"the flags that do: {', '.join(ok)}"
            )


FLAG_NAMES = {"rate": "--rate", "beta": "--beta", "log_gap": "--log-gap"}
"""The threshold parameters as ``jamrl attack`` spells them."""


def attack(
    victim: Victim,
    env: VictimEnv = None,
    wrapper: Wrappers = None,
    timing: Timing = "random",
    noise: Noise = "zero",
    budget: AttackBudget = None,
    beta: Beta = None,
    rate: Annotated[
        float | None,
        typer.Option(
            help="lin / wma: an attack rate in (0, 1) instead of --beta: every episode "
            "jams round(R*T) frames, where the potential ranks highest so far; a run more "
            "than a point off R over the frames played (episodes that end early) is played "
            "again on the same seeds at the per-episode rate that lands it (see "
            "--rate-over)."
        ),
    ] = None,
    rate_over: Annotated[
        str | None,
        typer.Option(
            "--rate-over",
            help="--rate: 'episode' (default) holds it in every episode; 'run' calibrates "
            "one beta on seeds 900000+i for a mean rate R over the episodes.",
        ),
    ] = None,
    calibration_episodes: Annotated[
        int | None,
        typer.Option(
            "--calibration-episodes",
            help="--rate-over run: calibration seeds 900000..900000+N-1 (default 60; the search "
            "runs on the first 20).",
        ),
    ] = None,
    temperature: Temperature = None,
    spend: Spend = None,
    policy_reading: PolicyReading = None,
    eps: Eps = None,
    sigma: Sigma = None,
    grad_steps: GradSteps = None,
    alpha: Alpha = None,
    init: Init = None,
    episodes: Annotated[int, typer.Option(help="Episodes to run (at most 1,000,000).")] = 10,
    seed: Annotated[int, typer.Option(help="Base seed (>= 0); episode i uses seed + i.")] = 0,
    n_envs: NEnvs = 1,
    horizon: Horizon = None,
    adversary: Adversary = None,
    attack_at: Annotated[
        str,
        typer.Option(
            "--attack-at",
            help="For a victim with its own frame stack / normalisation: jam the sensor "
            "reading (default; a jammed frame stays in the stack) or the processed "
            "observation the policy reads.",
        ),
    ] = "sensor",
    obs_key: Annotated[
        str | None,
        typer.Option(
            "--obs-key",
            help="For an env with a Dict observation space: jam this key only (default: "
            "every Box key; Discrete and MultiBinary keys are never jammed).",
        ),
    ] = None,
    no_clean: Annotated[
        bool,
        typer.Option(
            "--no-clean",
            help="Skip the clean twin: by default the victim also plays the same seeds "
            "unattacked, and the damage (attacked minus clean return, seed by seed) is "
            "reported with its 95% interval.",
        ),
    ] = False,
    as_json: AsJson = False,
    allow_env_mismatch: AllowEnvMismatch = False,
    trust_pickle: TrustPickle = False,
) -> None:
    """Run a victim under a timed attack and report damage with its attack rate.

    The damage is seed-paired: the clean twin plays the same seeds (``--no-clean`` skips it)
    and each episode's attacked return is set against the clean return of its seed.
    """
    from jamrl.attack import AttackSpec, check_budget
    from jamrl.evaluation import check_run, evaluate
    from jamrl.timing.lin import check_threshold
    from jamrl.victims.load import check_provenance, load_victim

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
    rate_given = {
        "--rate": rate,
        "--rate-over": rate_over,
        "--calibration-episodes": calibration_episodes,
    }
    check_flags(timing, noise, {**given, **rate_given, "--adversary": adversary})
    if attack_at not in ("sensor", "observation"):
        raise UsageError(f"--attack-at must be sensor or observation, got {attack_at!r}")
    check_threshold(beta, None, rate, FLAG_NAMES)  # the library's rules, in flag names
    if rate_over is not None and rate_over not in RATE_OVER:
        raise UsageError(f"--rate-over must be one of {', '.join(RATE_OVER)}, got {rate_over!r}")
    if rate is None and rate_over is not None:
        raise UsageError("--rate-over applies only with --rate")
    calibrate = rate is not None and rate_over == "run"
    if not calibrate and calibration_episodes is not None:
        raise UsageError("--calibration-episodes applies only with --rate R --rate-over run")
    if calibration_episodes is not None and calibration_episodes < 1:
        raise UsageError(f"--calibration-episodes must be >= 1, got {calibration_episodes}")
    if timing == "pepg" and adversary is None:
        raise UsageError("--timing pepg needs --adversary PATH or zoo:NAME (see `jamrl zoo`)")
    check_budget(budget, "--budget")
    check_run(episodes, seed, n_envs, what="--")
    if calibration_episodes is not None:
        check_run(calibration_episodes, what="--calibration-")
    if horizon is not None and horizon < 1:
        raise UsageError(f"--horizon must be >= 1 step, got {horizon}")
    wrappers = parse_wrappers(wrapper)  # each module imported and checked before any victim
    one_torch_thread()
    env, space, agent = victim_env(
        victim, env, horizon, trust_pickle=trust_pickle, wrappers=wrappers
    )
    source = env_source(env, wrappers)  # the env id, or a factory that applies the wrappers
    if agent is None:
        agent = load_victim(victim, space, trust_pickle=trust_pickle)  # an SB3 file fits the env
    check_provenance(env, victim, adversary, allow_env_mismatch)
    params: dict[str, object] = {FLAGS[f]: v for f, v in given.items() if v is not None}
    if adversary is not None:
        params["adversary"] = adversary
    AttackSpec(timing, noise, budget, params)  # a bad parameter fails before calibrating
    calibration = None
    if rate is not None and not calibrate:
        params["rate"] = rate  # lin / wma hold it in every episode
    if calibrate:
        assert rate is not None
        from jamrl.calibration import (
            CALIBRATION_EPISODES,
            CALIBRATION_REFINE_EPISODES,
            calibrate_beta,
        )

        n_cal = calibration_episodes or CALIBRATION_REFINE_EPISODES
        calibration = calibrate_beta(
            agent,
            source,
            timing,
            noise,
            rate,
            budget,
            episodes=min(CALIBRATION_EPISODES, n_cal),  # the search
            refine_episodes=n_cal,  # the refinement, and the seeds reported
            params=params,
            n_envs=n_envs,
            horizon=horizon,
            attack_at=attack_at,  # type: ignore[arg-type]
            obs_key=obs_key,
        )
        params.update(calibration.threshold)
    spec = AttackSpec(timing, noise, budget, params)
    # the attack first, so that one it cannot run fails before any other work; then its
    # clean twin on the same seeds, unattacked
    runs = [(spec.label, spec), *([("clean twin", None)] if not no_clean else [])]
    results = []
    landing = None
    for label, attack_spec in runs:

        def play(one: AttackSpec | None, label: str = label) -> EvalResult:
            with progress_bar(label, unit="episodes") as update:
                return evaluate(
                    agent,
                    source,
                    one,
                    episodes=episodes,
                    seed=seed,
                    n_envs=n_envs,
                    horizon=horizon,
                    progress=update,
                    attack_at=attack_at,  # type: ignore[arg-type]
                    obs_key=obs_key if one is not None else None,  # nothing to jam
                )

        if attack_spec is not None and rate is not None and not calibrate:
            from jamrl.evaluation.landing import evaluate_landed

            landed, landing = evaluate_landed(agent, source, attack_spec, play=play)
            results.append(landed)
        else:
            results.append(play(attack_spec))
    result, clean = results[0], (results[1] if len(results) > 1 else None)
    row = {"env": env, "victim": victim, **result.to_dict()}
    if wrappers:
        row["wrappers"] = [str(w) for w in wrappers]
    if rate is not None:
        row["rate"] = {
            "target": rate,
            "achieved": result.attack_rate,  # attacked frames / frames played
            "over": "run" if calibrate else "episode",
            **({"landing": landing.to_dict()} if landing is not None else {}),
        }
    if calibration is not None:
        row["calibration"] = calibration.to_dict()
    damage = None
    if clean is not None:
        damage = paired_damage(result.returns, clean.returns)
        row["clean"] = {
            "returns": clean.returns.tolist(),
            "mean_return": clean.mean_return,
            "std_return": clean.std_return,
            "lengths": clean.lengths.tolist(),
        }
        row["damage"] = damage_json(damage)
    if as_json:
        sys.stdout.write(json.dumps(row) + "\n")
        return
    shown = " + ".join([env, *(w.name for w in wrappers)])
    rows = [row] if clean is None else [{**clean.to_dict(), "label": "clean twin"}, row]
    console.print(result_table(rows, f"{shown} · {victim}"))
    if damage is not None:
        console.print(damage_text(damage), highlight=False)
    if rate is not None and calibration is None:
        from jamrl.timing.lin import rate_frames

        per_episode = rate if landing is None else landing.episode_rate
        frames = rate_frames(per_episode, int(result.extra["horizon"]))
        console.print(
            f"rate: target {100 * rate:.1f}%, achieved {100 * result.attack_rate:.1f}% of the "
            f"{result.steps:,} frames played on seeds {seed}-{seed + episodes - 1} (every "
            f"episode may jam {frames} of its {result.extra['horizon']} steps, where the "
            "potential ranks highest so far)",
            highlight=False,
        )
        if landing is not None and len(landing.tries) > 1:
            first_share = landing.tries[0].share
            console.print(
                f"landed: at a per-episode rate of {100 * rate:.1f}% the episodes jammed "
                f"{100 * first_share:.1f}% of the frames they played, so the attack was "
                f"played again on the same seeds at {len(landing.tries) - 1} other rate(s); "
                f"kept: {100 * landing.episode_rate:.2f}%"
                + (
                    ""
                    if landing.lead is None
                    else f", the gate at most {landing.lead:g} frame ahead of its pace"
                ),
                highlight=False,
            )
    if calibration is not None:
        first, last = calibration.seeds[0], calibration.seeds[-1]
        target, achieved = calibration.target_rate, calibration.achieved_rate
        console.print(
            f"calibrated {calibration.threshold_text} for a target rate of "
            f"{100 * target:.1f}%: {100 * achieved:.1f}% of frames on "
            f"calibration seeds {first}-{last}, {100 * result.attack_rate:.1f}% on the "
            f"evaluation seeds {seed}-{seed + episodes - 1}"
        )


DAMAGE_OF = "attacked - clean return, seed-paired"
"""What ``jamrl attack``'s damage is: per seed, the attacked return less the clean twin's."""


def paired_damage(attacked: Any, clean: Any) -> Interval:
    """The seed-paired damage (attacked minus clean return, per seed) with its 95% interval
    (``jamrl.experiments.stats.interval``: none below ``MIN_BOOTSTRAP`` episodes)."""
    from jamrl.experiments.stats import interval

    diff = np.asarray(attacked, float) - np.asarray(clean, float)
    return interval(diff, DAMAGE_OF)


def damage_text(d: Interval) -> str:
    """``damage -12.30 [-15.10, -9.80] over 30 episodes (seed-paired)``; ``(n = 4, no
    interval)`` below ``MIN_BOOTSTRAP`` episodes, ``(all 12 equal)`` without spread."""
    if d.note == "no interval":
        return f"damage {d.mean:+.2f} over {d.n} episodes (seed-paired; n = {d.n}, no interval)"
    if d.note == "all equal":
        return f"damage {d.mean:+.2f} over {d.n} episodes (seed-paired; all equal)"
    return f"damage {d.text()} over {d.n} episodes (seed-paired)"


def damage_json(d: Interval) -> dict[str, Any]:
    """The damage for ``--json``: mean, 95% interval (null without one), n and note."""
    has = not d.note or d.note == "all equal"
    return {
        "of": d.of,
        "mean": d.mean,
        "low": d.low if has else None,
        "high": d.high if has else None,
        "confidence": 0.95,
        "episodes": d.n,
        "note": d.note or None,
    }
