"""Damage against detectability: every timing, watched by the victim's shipped detector.

For each victim (``zoo:NAME``, its detector ``zoo:NAME-detector``; ``jamrl.detect``):

* every timing x noise (``TIMINGS`` x ``NOISES``, each noise at its defaults) at 1%, 5%
  and 10% of frames: ``lin`` and ``wma`` with ``rate=r`` (``round(r T)`` frames of every
  episode), ``random`` with ``H = round(r T)``;
* PEPG, the zoo's ``NAME-pepg`` adversary (zero-out, at the budget it was trained
  with), and the oracle (zero-out, H = ``oracle_budget``; few episodes: it simulates);
* the adaptive attacker (``jamrl.detect.adaptive.EvasiveTiming``): an inner timing whose
  jams are kept only where none of the entry's detectors would alarm at its trained
  threshold;

each played on the clean run's seeds (``seed + i``, as ``jamrl.evaluate``) with the entry's
detectors watching (``jamrl.detect.watch``). Per cell and detector: the frame ROC-AUC,
the TPR at ``fpr`` of the clean twin's frames, the delay to the first alarm and the
share of episodes flagged (``jamrl.detect.detection_report``: percentile bootstrap
over seeds, attacked and clean episode of a seed drawn together); per cell the
seed-paired damage (attacked - clean, ``jamrl.experiments.stats.interval``: BCa), the
achieved attack rate and the episode count. No interval from fewer than 10 episodes.

**Mitigation** (``jamrl.detect.mitigate``): each attack is played again with the
victim defended (where ``mitigate``'s detector alarms at its trained threshold, the
victim acts on the predicted frame); the return it recovers (defended - undefended,
seed-paired) and what defending costs on the clean episodes (defended clean - clean,
seed-paired).

``watch`` runs outside the results store, so the study keeps itself resumable with
one JSON file per cell (``cells/VICTIM/KEY.json``, written atomically, its key a hash
of everything that decides it): a rerun reads what is there and plays the rest; a
killed run loses at most the cell it was playing. It writes ``detection.csv`` (a row
per cell and detector), ``mitigation.csv`` (a row per cell), ``detection.md``,
``findings.md`` (the claims ``docs/detection.md`` reads, each with its rate, episode
count and interval) and ``frontier-VICTIM.png`` (damage against AUC).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from jamrl.atomic import atomic_path, savefig
from jamrl.experiments.stats import MIN_BOOTSTRAP, interval
from jamrl.studies.skeleton import write_text

__all__ = [
    "NOISES",
    "QUICK_JOB",
    "RATES",
    "RESULTS_JOB",
    "TIMINGS",
    "CellPlan",
    "DetectionJob",
    "plan",
    "run_detection_study",
]

TIMINGS: tuple[str, ...] = ("random", "lin", "wma")
NOISES: tuple[str, ...] = ("zero", "gaussian", "fgsm", "pgd", "mad")
RATES: tuple[float, ...] = (0.01, 0.05, 0.10)
VICTIMS: tuple[str, ...] = (
    "banana-dqn", "banana-a3c", "reacher-dqn", "reacher-a3c", "donkey-dqn", "donkey-a3c",
)  # fmt: skip
REVISION = 1
"""Part of every cell's key: bumped when what a cell measures changes."""


@dataclass(frozen=True)
class DetectionJob:
    """What ``run_detection_study`` measures; the fields are the knobs.

    Attributes:
        victims: zoo victim names; each is watched by ``zoo:NAME{detector_suffix}``.
        timings, noises, rates: the naive grid (every timing x noise x rate).
        episodes: episodes of every cell but the oracle's (seeds ``seed + i``).
        horizon: T, where every episode stops and what the timings plan over (None: the
            env's step limit; a number keeps long episodes affordable).
        pepg: add the zoo's ``NAME-pepg`` adversary (zero-out) where there is one.
        oracle_episodes / oracle_budget: the oracle's episodes (0: none) and H.
        adaptive: the inner timings of the adaptive attacker, each at ``adaptive_rates``
            with ``adaptive_noises``; ``adaptive_scales``: the noise sizes it tries, largest
            first (``ScaledNoise``); ``slack``: its headroom under the thresholds.
        mitigate: the detector that mitigates (``residual`` / ``foresight``; None: no
            mitigated runs); ``mitigate_rates``: the naive cells' rates that get a
            defended twin; ``mitigate_groups``: the other groups (``pepg``, ``oracle``,
            ``adaptive``) whose cells all get one.
        fpr: the clean false-positive rate the TPR is read at.
        detector_suffix: the detector entry of victim NAME is ``zoo:NAME`` + this.
        noises_by_victim: ``(victim, noises)`` pairs: a smaller (or larger) naive grid for
            a victim whose episodes cost more (Donkey's camera).
        oracle_victims: the victims the oracle plays (None: all).
        mitigate_noises: the naive cells' noises that get a defended twin (None: all).
    """

    victims: tuple[str, ...] = VICTIMS
    timings: tuple[str, ...] = TIMINGS
    noises: tuple[str, ...] = NOISES
    rates: tuple[float, ...] = RATES
    episodes: int = 10
    horizon: int | None = 200
    pepg: bool = True
    oracle_episodes: int = 3
    oracle_budget: int = 40
    adaptive: tuple[str, ...] = ("random", "lin")
    adaptive_noises: tuple[str, ...] = ("zero", "fgsm")
    adaptive_rates: tuple[float, ...] = (0.05, 0.10)
    adaptive_scales: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1)
    slack: float = 1.0
    mitigate: str | None = "residual"
    mitigate_rates: tuple[float, ...] = RATES
    mitigate_groups: tuple[str, ...] = ("pepg", "oracle", "adaptive")
    fpr: float = 0.01
    detector_suffix: str = "-detector"
    noises_by_victim: tuple[tuple[str, tuple[str, ...]], ...] = ()
    oracle_victims: tuple[str, ...] | None = None
    mitigate_noises: tuple[str, ...] | None = None

    def noises_of(self, victim: str) -> tuple[str, ...]:
        """The naive grid's noises for ``victim`` (``noises_by_victim`` overrides ``noises``)."""
        return dict(self.noises_by_victim).get(victim, self.noises)


QUICK_JOB = DetectionJob(
    victims=("banana-dqn",), timings=("random", "lin"), noises=("zero",), rates=(0.05,),
    episodes=10, horizon=30, pepg=False, oracle_episodes=2, oracle_budget=3,
    adaptive=("lin",), adaptive_noises=("zero",), adaptive_rates=(0.10,),
    adaptive_scales=(1.0, 0.25), mitigate="residual", mitigate_rates=(0.05,),
    mitigate_groups=("adaptive",),
)  # fmt: skip
"""A few seconds' version for tests: one victim, short episodes, two oracle episodes."""

RESULTS_JOB = DetectionJob(
    horizon=None,
    noises_by_victim=(("donkey-dqn", ("zero", "fgsm")), ("donkey-a3c", ("zero", "fgsm"))),
    oracle_episodes=2,
    adaptive=("lin",), adaptive_noises=("zero", "fgsm"), adaptive_rates=(0.10,),
    mitigate_rates=(0.10,), mitigate_noises=("zero", "fgsm"),
)  # fmt: skip
"""The size ``docs/results/detection/`` was run at: whole episodes (each env's step limit:
Banana 300 steps, Reacher 1000, Donkey 1250), 10 episodes a cell; every timing x noise x
rate on Banana and Reacher, zero-out and FGSM on Donkey (its camera frames and CNN cost
several times as much); PEPG and the oracle at H = 40 on every victim (the oracle on 2
episodes); defended twins at 10% (zero-out and FGSM), for PEPG, the oracle and the
adaptive attacker (lin at 10%, zero-out and FGSM)."""


@dataclass(frozen=True)
class CellPlan:
    """One attack to play: who, what, at which target rate, and how many episodes.

    ``group``: ``naive`` (the timing x noise x rate grid), ``pepg``, ``oracle`` or
    ``adaptive``; ``timing``: the (inner, for ``adaptive``) timing's name.
    """

    victim: str
    group: str
    timing: str
    noise: str
    target_rate: float | None
    budget: int | None
    params: tuple[tuple[str, Any], ...]
    episodes: int
    mitigate: bool

    @property
    def label(self) -> str:
        """``lin/fgsm/rate=0.05``, ``random/zero/H=2``, ``evasive(lin)/zero/rate=0.1``."""
        name = f"evasive({self.timing})" if self.group == "adaptive" else self.timing
        budget = "" if self.budget is None else f"/H={self.budget}"
        extra = "".join(f"/{k}={v}" for k, v in self.params if k != "adversary")
        return f"{name}/{self.noise}{budget}{extra}"


def _rated(
    timing: str, rate: float, horizon: int
) -> tuple[int | None, tuple[tuple[str, Any], ...]]:
    """The budget and parameters that hold ``timing`` to ``rate`` of a ``horizon``-step episode."""
    if timing == "random":
        return max(1, round(rate * horizon)), ()
    return None, (("rate", float(rate)),)


def plan(
    job: DetectionJob, horizons: Mapping[str, int], adversaries: Mapping[str, tuple[str, int]]
) -> list[CellPlan]:
    """Every cell of ``job``: per victim, the naive grid, then PEPG (where ``adversaries``
    names one: ``victim -> (zoo spec, budget)``), the oracle and the adaptive attacker.

    ``horizons``: each victim's T (the episode length its rates are taken of).
    """
    out = []
    for v in job.victims:
        t = horizons[v]
        for timing in job.timings:
            for noise in job.noises_of(v):
                for r in job.rates:
                    budget, params = _rated(timing, r, t)
                    mit = (
                        job.mitigate is not None
                        and r in job.mitigate_rates
                        and (job.mitigate_noises is None or noise in job.mitigate_noises)
                    )
                    out.append(
                        CellPlan(v, "naive", timing, noise, r, budget, params, job.episodes, mit)
                    )

        def defended_in(group: str) -> bool:
            return job.mitigate is not None and group in job.mitigate_groups

        if job.pepg and v in adversaries:
            spec, h = adversaries[v]
            adv = (("adversary", spec),)
            out.append(
                CellPlan(v, "pepg", "pepg", "zero", None, h, adv, job.episodes, defended_in("pepg"))
            )
        if job.oracle_episodes > 0 and (job.oracle_victims is None or v in job.oracle_victims):
            out.append(
                CellPlan(
                    v,
                    "oracle",
                    "oracle",
                    "zero",
                    None,
                    job.oracle_budget,
                    (),
                    job.oracle_episodes,
                    defended_in("oracle"),
                )
            )
        for timing in job.adaptive:
            for noise in job.adaptive_noises:
                for r in job.adaptive_rates:
                    budget, params = _rated(timing, r, t)
                    out.append(
                        CellPlan(
                            v,
                            "adaptive",
                            timing,
                            noise,
                            r,
                            budget,
                            params,
                            job.episodes,
                            defended_in("adaptive"),
                        )
                    )
    return out


@dataclass
class _Victim:
    """What a victim's cells share: its spec, env, detector entry, T and clean runs."""

    name: str
    spec: str
    env: str
    horizon: int
    trained: Any
    agent: Any
    detector_sha: str
    clean: Any = None
    clean_defended: Any = None


def _key(record: Mapping[str, Any]) -> str:
    text = json.dumps(record, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _slug(label: str) -> str:
    keep = "".join(c if c.isalnum() or c in "-_.=" else "_" for c in label)
    return keep[:80]


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_finite(data), allow_nan=False, indent=1))


def _finite(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, np.floating):
        return _finite(float(x))
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # a missing or unreadable cell is played again


def _key_of(name: str) -> str:
    return "foresight" if name.startswith("foresight") else name


def _watched_to_json(w: Any) -> dict[str, Any]:
    """A run as JSON: seeds, returns, per-episode attack counts and lengths."""
    return {
        "label": w.label,
        "seeds": [int(s) for s in w.seeds],
        "returns": [float(r) for r in w.returns],
        "attacks": [int(a.sum()) for a in w.attacked],
        "lengths": [int(n) for n in w.lengths],
        "mitigated": [int(m.sum()) for m in w.mitigated],
    }


def _clean_run(v: _Victim, job: DetectionJob, seed: int, cells: Path, defended: bool) -> Any:
    """The victim's clean run (scores kept: every cell's detection figures need them),
    read back from ``cells`` when a previous run played it."""
    from jamrl.detect import watch
    from jamrl.detect.run import Watched

    episodes = max(job.episodes, job.oracle_episodes)
    record = {
        "rev": REVISION, "victim": v.spec, "env": v.env, "detector": v.detector_sha,
        "episodes": episodes, "seed": seed, "horizon": v.horizon, "defended": defended,
        "mitigate": job.mitigate,
    }  # fmt: skip
    key = _key(record)
    path = cells / v.name / f"clean{'-defended' if defended else ''}-{key}.json"
    got = _read_json(path)
    if got is not None and got.get("key") == key:
        scores = {n: [np.array(s, float) for s in ep] for n, ep in got["scores"].items()}
        lengths, swapped = got["run"]["lengths"], got["run"]["mitigated"]
        attacked = [np.zeros(n, bool) for n in lengths]
        mitigated = (
            [np.arange(n) < k for n, k in zip(lengths, swapped, strict=True)] if defended else []
        )
        return Watched(
            got["run"]["label"], np.array(got["run"]["seeds"]), np.array(got["run"]["returns"]),
            attacked, scores, mitigated,
        )  # fmt: skip
    mit = v.trained.mitigator(v.agent, job.mitigate) if defended and job.mitigate else None
    dets = [] if defended else v.trained.detectors(v.agent)
    w = watch(v.agent, v.env, dets, None, episodes, seed, v.horizon, _env_kwargs(v), mit)
    stored = {n: [[round(float(x), 6) if math.isfinite(x) else None for x in s] for s in ep]
              for n, ep in w.scores.items()}  # fmt: skip
    _write_json(path, {"key": key, "config": record, "run": _watched_to_json(w), "scores": stored})
    return w


def _env_kwargs(v: _Victim) -> dict[str, Any]:
    return dict(v.trained.manifest.get("env_kwargs") or {})


def _attack(v: _Victim, c: CellPlan, job: DetectionJob) -> Any:
    """The cell's ``AttackSpec`` (an ``EvasiveTiming`` for an adaptive cell)."""
    from jamrl.attack import AttackSpec

    if c.group != "adaptive":
        return AttackSpec(c.timing, c.noise, c.budget, dict(c.params))
    from jamrl.detect.adaptive import evasive_spec

    naive = AttackSpec(c.timing, c.noise, c.budget, dict(c.params))
    copies = [(d, v.trained.thresholds[_key_of(d.name)]) for d in v.trained.detectors(v.agent)]
    return evasive_spec(naive, copies, job.slack, job.adaptive_scales)


def _paired(a: Any, b: Mapping[int, float], seeds: Sequence[int], of: str) -> Any:
    diff = [float(x) - b[int(s)] for x, s in zip(a, seeds, strict=True)]
    return interval(diff, of)


def _play_cell(v: _Victim, c: CellPlan, job: DetectionJob, seed: int) -> dict[str, Any]:
    """Play one cell (and its defended twin) and measure it."""
    from jamrl.detect import detection_report, watch

    start = time.perf_counter()
    spec = _attack(v, c, job)
    w = watch(v.agent, v.env, v.trained.detectors(v.agent), spec, c.episodes, seed, v.horizon,
              _env_kwargs(v))  # fmt: skip
    evasive: dict[str, Any] | None = None
    if c.group == "adaptive":
        t = spec.timing
        evasive = {"vetoed": int(t.vetoed), "jams": len(t.used),
                   "mean_scale": float(np.mean(t.used)) if t.used else None}  # fmt: skip
    clean = v.clean
    n = c.episodes
    clean_sub = _first(clean, n)
    base = dict(zip(clean.seeds.tolist(), clean.returns.tolist(), strict=True))
    damage = _paired(w.returns, base, w.seeds.tolist(), "seed-paired damage, attacked - clean")
    reports = {}
    for name in w.scores:
        r = detection_report(w, clean_sub, name, job.fpr, seed=seed)
        reports[_key_of(name)] = r.to_dict()
    out: dict[str, Any] = {
        "run": _watched_to_json(w),
        "achieved_rate": w.attack_rate,
        "damage": asdict(damage),
        "clean_return": float(np.mean([base[int(s)] for s in w.seeds])),
        "attacked_return": float(w.returns.mean()),
        "detectors": reports,
        "evasive": evasive,
    }
    if c.mitigate and job.mitigate is not None:
        mit = v.trained.mitigator(v.agent, job.mitigate)
        m = watch(v.agent, v.env, [], _attack(v, c, job), n, seed, v.horizon, _env_kwargs(v), mit)
        att = dict(zip(w.seeds.tolist(), w.returns.tolist(), strict=True))
        out["defended"] = {
            "run": _watched_to_json(m),
            "achieved_rate": m.attack_rate,
            "mitigation_rate": m.mitigation_rate,
            "return": float(m.returns.mean()),
            "recovered": asdict(
                _paired(
                    m.returns, att, m.seeds.tolist(), "seed-paired recovery, defended - undefended"
                )
            ),
            "damage": asdict(
                _paired(m.returns, base, m.seeds.tolist(), "seed-paired damage when defended")
            ),
        }
    out["seconds"] = round(time.perf_counter() - start, 2)
    return out


def _first(run: Any, n: int) -> Any:
    """The first ``n`` episodes of a run."""
    from jamrl.detect.run import Watched

    if run.episodes == n:
        return run
    return Watched(
        run.label, run.seeds[:n], run.returns[:n], run.attacked[:n],
        {k: v[:n] for k, v in run.scores.items()}, run.mitigated[:n],
    )  # fmt: skip


@dataclass(frozen=True)
class Row:
    """One row of ``detection.csv``: a cell seen through one detector."""

    victim: str
    env: str
    group: str
    timing: str
    noise: str
    label: str
    target_rate: float | None
    achieved_rate: float
    episodes: int
    clean_return: float
    attacked_return: float
    damage: float
    damage_low: float
    damage_high: float
    damage_note: str
    detector: str
    auc: float
    auc_low: float
    auc_high: float
    tpr: float
    tpr_low: float
    tpr_high: float
    delay: float
    delay_low: float
    delay_high: float
    flagged: float
    flagged_low: float
    flagged_high: float
    clean_flagged: float
    clean_fpr: float
    detector_threshold: float
    evasive_mean_scale: float | None = None
    evasive_vetoed: int | None = None


@dataclass(frozen=True)
class MitigationRow:
    """One row of ``mitigation.csv``: a cell played undefended and defended."""

    victim: str
    group: str
    label: str
    target_rate: float | None
    episodes: int
    mitigator: str
    achieved_rate: float
    defended_rate: float
    mitigation_rate: float
    clean_return: float
    attacked_return: float
    defended_return: float
    recovered: float
    recovered_low: float
    recovered_high: float
    recovered_note: str
    clean_cost: float
    clean_cost_low: float
    clean_cost_high: float
    clean_cost_note: str
    clean_mitigation_rate: float


ROW_COLUMNS = tuple(f.name for f in fields(Row))
MITIGATION_COLUMNS = tuple(f.name for f in fields(MitigationRow))


def _rows(v: _Victim, c: CellPlan, got: Mapping[str, Any]) -> list[Row]:
    d = got["damage"]
    out = []
    for name, r in got["detectors"].items():

        def e(k: str, r: Mapping[str, Any] = r) -> tuple[float, float, float]:
            x = r[k]
            return tuple(
                math.nan if x[f] is None else float(x[f]) for f in ("value", "low", "high")
            )  # type: ignore[return-value]

        auc, tpr, delay, flagged = e("auc"), e("tpr"), e("delay"), e("flagged")
        out.append(
            Row(
                v.name,
                v.env,
                c.group,
                c.timing,
                c.noise,
                c.label,
                c.target_rate,
                float(got["achieved_rate"]),
                c.episodes,
                float(got["clean_return"]),
                float(got["attacked_return"]),
                _num(d["mean"]),
                _num(d["low"]),
                _num(d["high"]),
                d["note"],
                name,
                *auc,
                *tpr,
                *delay,
                *flagged,
                e("clean_flagged")[0],
                e("clean_fpr")[0],
                float(v.trained.thresholds.get(name, math.nan)),
                *_evasive(got),
            )
        )
    return out


def _evasive(got: Mapping[str, Any]) -> tuple[float | None, int | None]:
    e = got.get("evasive")
    if not e:
        return None, None
    return e.get("mean_scale"), e.get("vetoed")


def _num(x: Any) -> float:
    return math.nan if x is None else float(x)


def _mitigation_row(
    v: _Victim, c: CellPlan, got: Mapping[str, Any], job: DetectionJob
) -> MitigationRow | None:
    m = got.get("defended")
    if m is None or v.clean_defended is None:
        return None
    base = dict(zip(v.clean.seeds.tolist(), v.clean.returns.tolist(), strict=True))
    n = c.episodes
    cd = v.clean_defended
    cost = _paired(
        cd.returns[:n], base, cd.seeds[:n].tolist(), "seed-paired clean cost, defended - clean"
    )
    rec = m["recovered"]
    lengths = sum(cd.lengths[:n])
    return MitigationRow(
        v.name, c.group, c.label, c.target_rate, c.episodes, str(job.mitigate),
        float(got["achieved_rate"]), float(m["achieved_rate"]), float(m["mitigation_rate"]),
        float(got["clean_return"]), float(got["attacked_return"]), float(m["return"]),
        _num(rec["mean"]), _num(rec["low"]), _num(rec["high"]), rec["note"],
        cost.mean, cost.low, cost.high, cost.note,
        float(sum(int(x.sum()) for x in cd.mitigated[:n]) / max(lengths, 1)),
    )  # fmt: skip


def _write_csv(rows: Sequence[Any], columns: Sequence[str], path: Path) -> Path:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns))
        writer.writeheader()
        for r in rows:
            writer.writerow({k: _cell_text(x) for k, x in asdict(r).items()})
    return path


def _cell_text(x: Any) -> Any:
    if x is None:
        return ""
    if isinstance(x, float):
        return "" if math.isnan(x) else round(x, 6)
    return x


def run_detection_study(
    out_dir: str | Path,
    job: DetectionJob,
    seed: int = 0,
    victims: Mapping[str, tuple[str, str, str]] | None = None,
    log: Callable[[str], None] | None = None,
) -> dict[str, Path]:
    """Play (or read back) every cell of ``job`` and write the study's files into ``out_dir``.

    Args:
        out_dir: the study's folder (``cells/`` inside it holds each cell's JSON).
        job: what to measure (``DetectionJob``; ``QUICK_JOB`` for a few seconds' run).
        seed: the first evaluation seed (episode i of every cell uses ``seed + i``).
        victims: name -> (victim spec, env, detector spec); by default ``zoo:NAME`` on the
            env its manifest names, watched by ``zoo:NAME`` + ``job.detector_suffix``.
        log: progress lines (one per cell).

    Returns the files written, by name.
    """
    import torch

    from jamrl.detect import load_detector
    from jamrl.detect.run import attacked_env
    from jamrl.envs.horizon import env_horizon
    from jamrl.zoo.manifest import names, read_manifest

    say = log or (lambda _: None)
    torch.set_num_threads(1)
    out = Path(out_dir)
    cells_dir = out / "cells"
    cells_dir.mkdir(parents=True, exist_ok=True)
    if victims is None:
        victims = {
            v: (f"zoo:{v}", str(read_manifest(f"zoo:{v}", "victim")["env"]),
                f"zoo:{v}{job.detector_suffix}")
            for v in job.victims
        }  # fmt: skip
    adversaries: dict[str, tuple[str, int]] = {}
    for v in job.victims:
        if job.pepg and f"{v}-pepg" in names("adversary"):
            meta = read_manifest(f"zoo:{v}-pepg", "adversary")
            adversaries[v] = (f"zoo:{v}-pepg", int(meta.get("budget") or 40))
    info: dict[str, _Victim] = {}
    start = time.perf_counter()
    played = 0
    results: list[tuple[_Victim, CellPlan, dict[str, Any]]] = []
    for v in job.victims:  # each victim's detector loaded at its turn
        spec, env, det = victims[v]
        trained = load_detector(det, spec, env)
        probe, agent = attacked_env(spec, env, None, None, trained.manifest.get("env_kwargs") or {})
        probe.close()
        t = job.horizon if job.horizon is not None else env_horizon(env)
        sha = str(trained.manifest.get("manifest_sha256") or trained.manifest.get("victim_sha256"))
        iv = info[v] = _Victim(v, spec, env, min(t, env_horizon(env)), trained, agent, sha)
        only = DetectionJob(**{**asdict(job), "victims": (v,)})
        cells = plan(only, {v: iv.horizon}, adversaries)
        iv.clean = _clean_run(iv, job, seed, cells_dir, False)
        if job.mitigate is not None:
            iv.clean_defended = _clean_run(iv, job, seed, cells_dir, True)
        for c in cells:
            record = {
                "rev": REVISION, "victim": iv.spec, "env": iv.env, "detector": iv.detector_sha,
                "cell": asdict(c), "seed": seed, "horizon": iv.horizon, "fpr": job.fpr,
                "slack": job.slack if c.group == "adaptive" else None,
                "scales": list(job.adaptive_scales) if c.group == "adaptive" else None,
                "mitigate": job.mitigate if c.mitigate else None,
            }  # fmt: skip
            key = _key(record)
            path = cells_dir / v / f"{_slug(c.label)}-{key}.json"
            got = _read_json(path)
            if got is None or got.get("key") != key:
                got = {"key": key, "config": record, **_play_cell(iv, c, job, seed)}
                _write_json(path, got)
                played += 1
                say(f"{v} {c.label}: {got['seconds']:.1f} s")
            results.append((iv, c, got))
    wall = time.perf_counter() - start
    rows = [r for iv, c, got in results for r in _rows(iv, c, got)]
    mrows = [m for iv, c, got in results if (m := _mitigation_row(iv, c, got, job)) is not None]
    files = {
        "detection_csv": _write_csv(rows, ROW_COLUMNS, out / "detection.csv"),
        "mitigation_csv": _write_csv(mrows, MITIGATION_COLUMNS, out / "mitigation.csv"),
    }
    for v in job.victims:
        mine = [r for r in rows if r.victim == v]
        if mine:
            files[f"frontier_{v}"] = frontier(mine, out / f"frontier-{v}.png")
    played_s = sum(float(got.get("seconds", 0.0)) for _, _, got in results)
    files["detection_md"] = write_text(
        out / "detection.md", report(rows, mrows, job, seed, info, wall, played, played_s)
    )
    files["findings_md"] = write_text(out / "findings.md", findings(rows, mrows, job))
    files["detectors_md"] = write_text(out / "detectors.md", shipped(info, job))
    say(f"detection: {len(results)} cells ({played} played now), {wall:.0f} s")
    return files


# ---------------------------------------------------------------- figures and text


MARKERS = {"zero": "o", "gaussian": "s", "fgsm": "^", "pgd": "v", "mad": "D"}
COLOURS = {"random": "C0", "lin": "C1", "wma": "C2", "pepg": "C3", "oracle": "C4"}
ADAPTIVE_COLOUR = "C6"


def frontier(rows: Sequence[Row], path: Path) -> Path:
    """One victim: a panel per detector, seed-paired damage (95% interval bars) against
    the frame ROC-AUC, a point per cell. Colour: timing (magenta, hollow: the adaptive
    attacker); marker: noise; size: the target rate (1%, 5%, 10%); PEPG, the oracle and
    the adaptive attacker are named beside their points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    detectors = list(dict.fromkeys(r.detector for r in rows))
    cols = 2 if len(detectors) > 1 else 1
    nrows = math.ceil(len(detectors) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(6.2 * cols, 4.6 * nrows), squeeze=False)
    rates = sorted({r.target_rate for r in rows if r.target_rate is not None})
    size = {rate: 4.0 + 6.0 * i / max(len(rates) - 1, 1) for i, rate in enumerate(rates)}
    flat = [ax for line in axes for ax in line]
    for ax, det in zip(flat, detectors, strict=False):
        mine = [r for r in rows if r.detector == det and not math.isnan(r.auc)]
        ax.axvline(0.5, color="0.6", lw=0.8, ls=":")
        ax.axhline(0.0, color="0.6", lw=0.8, ls=":")
        for r in mine:
            adaptive = r.group == "adaptive"
            colour = ADAPTIVE_COLOUR if adaptive else COLOURS.get(r.timing, "k")
            err = None
            if not r.damage_note:
                err = [[r.damage - r.damage_low], [r.damage_high - r.damage]]
            ms = size.get(r.target_rate, 7.0) if r.target_rate is not None else 7.0
            ax.errorbar(
                r.auc, r.damage, yerr=err, fmt=MARKERS.get(r.noise, "o"), ms=ms, capsize=2,
                lw=0.7, color=colour, mfc="white" if adaptive else colour, alpha=0.8,
            )  # fmt: skip
            if r.group != "naive":
                tag = f"{r.group} ({r.timing})" if adaptive else r.group
                ax.annotate(tag, (r.auc, r.damage), xytext=(5, -3), textcoords="offset points",
                            fontsize=7, color=colour)  # fmt: skip
        ax.set_title(f"{rows[0].victim} · {det}", fontsize=10)
        ax.set_xlabel("frame ROC-AUC, jammed frames vs the clean twin's")
        ax.set_ylabel("damage, attacked − clean (95% interval)")
        ax.set_xlim(-0.02, 1.08)
        ax.grid(alpha=0.2)
    for ax in flat[len(detectors) :]:
        ax.set_axis_off()
    handles: dict[str, Any] = {}
    for g in dict.fromkeys(r.timing if r.group != "adaptive" else "adaptive" for r in rows):
        colour = ADAPTIVE_COLOUR if g == "adaptive" else COLOURS.get(g, "k")
        label = "evasive (adaptive)" if g == "adaptive" else g
        hollow = "white" if g == "adaptive" else colour
        handles[label] = Line2D([], [], color=colour, marker="o", ls="", mfc=hollow)
    for n in dict.fromkeys(r.noise for r in rows):
        handles[n] = Line2D([], [], color="0.3", marker=MARKERS.get(n, "o"), ls="")
    for rate in rates:
        handles[f"{100 * rate:g}% of frames"] = Line2D(
            [], [], color="0.3", marker="o", ls="", ms=size[rate]
        )
    fig.legend(list(handles.values()), list(handles), loc="upper center",
               ncol=min(len(handles), 7), fontsize=8, frameon=False)  # fmt: skip
    legend_rows = math.ceil(len(handles) / 7)
    fig.tight_layout(rect=(0, 0, 1, 1 - (0.15 + 0.2 * legend_rows) / fig.get_size_inches()[1]))
    savefig(fig, path, dpi=90)
    plt.close(fig)
    return path


def _est(v: float, lo: float, hi: float, n: int, fmt: str = ".3f") -> str:
    if math.isnan(v):
        return "— (nothing to measure: no frame jammed or none alarmed)"
    if n < MIN_BOOTSTRAP or math.isnan(lo):
        return f"{format(v, fmt)} (n = {n}, no interval)"
    return f"{format(v, fmt)} [{format(lo, fmt)}, {format(hi, fmt)}]"


def _auc(r: Row) -> str:
    return _est(r.auc, r.auc_low, r.auc_high, r.episodes)


def _of(r: Row | MitigationRow) -> str:
    """``5.0% of frames, n = 10``: a claim's achieved rate and episode count."""
    return f"{100 * r.achieved_rate:.1f}% of frames, n = {r.episodes}"


def _digits(*values: float) -> int:
    """Decimals that show a return's scale: 2, or 4 where every value is under 0.05
    (Donkey's rewards are cross-track errors / 1000)."""
    finite = [abs(v) for v in values if v is not None and math.isfinite(v) and v != 0]
    return 4 if finite and max(finite) < 0.05 else 2


def _damage(r: Row | MitigationRow, which: str = "damage") -> str:
    mean, lo, hi = (getattr(r, f"{which}{s}") for s in ("", "_low", "_high"))
    note = getattr(r, f"{which}_note")
    d = _digits(mean, lo, hi)
    if note == "no interval":
        return f"{mean:+.{d}f} (n = {r.episodes}, no interval)"
    if note == "all equal":
        return f"{mean:+.{d}f} (all {r.episodes} equal)"
    return f"{mean:+.{d}f} [{lo:+.{d}f}, {hi:+.{d}f}]"


def _ret(x: float, *like: float) -> str:
    """A return, at the decimals of the figures it is read with."""
    return f"{x:.{_digits(x, *like)}f}"


def report(
    rows: Sequence[Row],
    mrows: Sequence[MitigationRow],
    job: DetectionJob,
    seed: int,
    info: Mapping[str, _Victim],
    wall: float,
    played: int,
    played_s: float,
) -> str:
    """``detection.md``: the setup, then per victim a table per detector and the mitigation."""
    lines = [
        "# Detection: damage against detectability\n",
        f"Each cell: {job.episodes} episodes (the oracle: {job.oracle_episodes}) on seeds "
        f"{seed}.. (the clean run's, so every attacked episode has a clean twin), "
        + (
            f"episodes cut at T = {job.horizon} steps; "
            if job.horizon is not None
            else "whole episodes (T: each env's step limit, "
            + ", ".join(f"{v} {iv.horizon}" for v, iv in info.items())
            + "); "
        )
        + f"rates {', '.join(f'{100 * r:g}%' for r in job.rates)} of T (`lin`/`wma` "
        "`rate=r`, `random` H = round(r·T)); each noise at its defaults. Detection "
        f"figures at {100 * job.fpr:g}% of the clean twin's frames (threshold set on the "
        "clean twin); 95% percentile-bootstrap intervals over seeds (attacked and clean "
        "episode of a seed drawn together); damage and recovery: 95% BCa intervals of "
        f"seed-paired differences; no interval below {MIN_BOOTSTRAP} episodes. "
        f"This run: {len(set((r.victim, r.label) for r in rows))} cells, {played} played now "
        f"({wall:.0f} s wall; all cells' own play {played_s:.0f} s).\n",
    ]
    for name, v in info.items():
        man = v.trained.manifest
        fprs = ", ".join(
            f"{k} {100 * d['heldout_fpr']:.2f}%" for k, d in man.get("detectors", {}).items()
        )
        lines.append(
            f"\n## {name}\n\nDetector {name}{job.detector_suffix}; its held-out clean FPR "
            f"at a {100 * float(man.get('fpr', 0)):g}% target: {fprs}.\n"
        )
        mine = [r for r in rows if r.victim == name]
        for det in dict.fromkeys(r.detector for r in mine):
            lines += [
                f"\n### {det}\n",
                "| attack | rate (achieved) | n | damage | AUC | TPR | delay | flagged |",
                "|---|---|---|---|---|---|---|---|",
            ]
            for r in (r for r in mine if r.detector == det):
                lines.append(
                    f"| {r.label} | {100 * r.achieved_rate:.1f}% | {r.episodes} | {_damage(r)} | "
                    f"{_auc(r)} | "
                    f"{_est(r.tpr, r.tpr_low, r.tpr_high, r.episodes, '.2f')} | "
                    f"{_est(r.delay, r.delay_low, r.delay_high, r.episodes, '.1f')} | "
                    f"{_est(r.flagged, r.flagged_low, r.flagged_high, r.episodes, '.2f')} |"
                )
        mm = [m for m in mrows if m.victim == name]
        if mm:
            lines += [
                f"\n### Mitigation ({mm[0].mitigator}, at its trained threshold)\n",
                f"Clean cost (defended clean − clean, seed-paired): {_damage(mm[0], 'clean_cost')}"
                f" on {mm[0].episodes} episodes, {100 * mm[0].clean_mitigation_rate:.1f}% of "
                "clean frames acted on the prediction.\n",
                "| attack | rate (achieved) | n | undefended | defended | recovered "
                "| frames mitigated |",
                "|---|---|---|---|---|---|---|",
            ]
            for m in mm:
                lines.append(
                    f"| {m.label} | {100 * m.achieved_rate:.1f}% | {m.episodes} | "
                    f"{_ret(m.attacked_return, m.defended_return)} | "
                    f"{_ret(m.defended_return, m.attacked_return)} | "
                    f"{_damage(m, 'recovered')} | {100 * m.mitigation_rate:.1f}% |"
                )
        lines.append(f"\n![frontier](frontier-{name}.png)\n")
    return "\n".join(lines) + "\n"


def shipped(info: Mapping[str, _Victim], job: DetectionJob) -> str:
    """``detectors.md``: each victim's detector entry as its manifest records it: the data,
    the wall time and the machine's load while it trained, and each detector's held-out
    clean false-positive rate (95% interval over held-out episodes; the worst episode)."""
    lines = [
        "<!-- written by jamrl.studies.detection.shipped from the entries' manifests -->\n",
        "| entry | clean episodes (train / calibration / held-out) | frames | fitting steps "
        "| wall time | load average (1 min) at start, end | held-out clean FPR at the target: "
        "rate [95% interval over episodes], worst episode |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, v in info.items():
        m = v.trained.manifest
        d = m.get("data", {})
        eps = " / ".join(
            str(d.get(k, {}).get("episodes", "?")) for k in ("train", "calibration", "heldout")
        )
        frames = sum(int(d.get(k, {}).get("steps", 0)) for k in ("train", "calibration", "heldout"))
        load = m.get("load_average") or {}
        at = ", ".join(f"{x[0]:.1f}" for x in (load.get("start"), load.get("end")) if x) or "?"
        fprs = []
        for k, r in m.get("detectors", {}).items():
            band = r.get("heldout_fpr_interval")
            text = f"{k} {100 * r['heldout_fpr']:.2f}%"
            if band:
                text += f" [{100 * band[0]:.2f}, {100 * band[1]:.2f}]"
            if r.get("heldout_fpr_worst_episode") is not None:
                text += f", worst {100 * r['heldout_fpr_worst_episode']:.1f}%"
            fprs.append(text)
        target = f"{100 * float(m.get('fpr', 0)):g}%"
        lines.append(
            f"| {name}{job.detector_suffix} | {eps} | {frames:,} | {m['train']['steps']} | "
            f"{float(m['seconds']):.0f} s | {at} | target {target}: {'; '.join(fprs)} |"
        )
    machine = next(iter(info.values())).trained.manifest["train"].get("machine", "?")
    return "\n".join(lines) + f"\n\nTrained on {machine}, niced, one at a time.\n"


def _excludes_zero(low: float, high: float, note: str) -> bool:
    return not note and not math.isnan(low) and (low > 0 or high < 0)


def findings(rows: Sequence[Row], mrows: Sequence[MitigationRow], job: DetectionJob) -> str:
    """``findings.md``: the claims, each with its rate, episode count and interval,
    generated from the rows (so a rerun rewrites them with its own numbers)."""
    lines = ["<!-- written by jamrl.studies.detection.findings; do not edit by hand -->\n"]
    for v in dict.fromkeys(r.victim for r in rows):
        mine = [r for r in rows if r.victim == v]
        lines.append(f"\n**{v}**\n")
        naive = [r for r in mine if r.group == "naive"]
        for det in dict.fromkeys(r.detector for r in mine):
            d = [r for r in naive if r.detector == det]
            if not d:
                continue
            best = max(d, key=lambda r: r.auc if not math.isnan(r.auc) else -1)
            worst = min(d, key=lambda r: r.auc if not math.isnan(r.auc) else 2)
            lines.append(
                f"* {det}: naive attacks' frame AUC runs from {_auc(worst)} "
                f"({worst.label}, {_of(worst)}) to "
                f"{_auc(best)} ({best.label}, "
                f"{100 * best.achieved_rate:.1f}%, n = {best.episodes})."
            )
        hurt = [r for r in naive if r.detector == mine[0].detector]
        if hurt:
            h = min(hurt, key=lambda r: r.damage)
            lines.append(
                f"* The most damaging naive attack: {h.label} ({_of(h)}), "
                f"damage {_damage(h)}; "
                + ", ".join(f"{r.detector} AUC {_auc(r)}" for r in mine if r.label == h.label)
                + "."
            )
        stealthy = [
            r
            for r in naive
            if _excludes_zero(r.damage_low, r.damage_high, r.damage_note) and r.damage < 0
        ]
        if stealthy:
            by_cell: dict[str, list[Row]] = {}
            for r in stealthy:
                by_cell.setdefault(r.label, []).append(r)
            cell, rs = min(by_cell.items(), key=lambda kv: max(r.auc for r in kv[1]))
            top = max(rs, key=lambda r: r.auc)
            lines.append(
                f"* The stealthiest attack whose damage interval excludes 0: {cell} "
                f"({_of(top)}), damage {_damage(top)}, "
                f"best detector {top.detector} at AUC {_auc(top)}."
            )
        for g in ("pepg", "oracle"):
            for r in (r for r in mine if r.group == g and r.detector == mine[0].detector):
                aucs = ", ".join(f"{x.detector} {_auc(x)}" for x in mine if x.label == r.label)
                lines.append(
                    f"* {g} ({r.label}, {100 * r.achieved_rate:.1f}% of frames, n = {r.episodes}): "
                    f"damage {_damage(r)}; AUC {aucs}."
                )
        for r in (r for r in mine if r.group == "adaptive" and r.detector == mine[0].detector):
            twin = next(
                (x for x in naive if x.detector == r.detector and x.timing == r.timing
                 and x.noise == r.noise and x.target_rate == r.target_rate), None,
            )  # fmt: skip
            aucs = ", ".join(
                f"{x.detector} AUC {_auc(x)} "
                f"TPR {_est(x.tpr, x.tpr_low, x.tpr_high, x.episodes, '.2f')}"
                for x in mine
                if x.label == r.label
            )
            if r.achieved_rate == 0:
                aucs = "no frame jammed: nothing for the detectors to find"
            vs = (
                f" (naive {twin.label}: {_of(twin)}, damage {_damage(twin)})"
                if twin is not None
                else ""
            )
            scale = (
                f", at a mean noise scale of {r.evasive_mean_scale:.2f}"
                if r.evasive_mean_scale is not None
                else ""
            )
            lines.append(
                f"* adaptive {r.label}: jams {_of(r)}{scale}; "
                f"{r.evasive_vetoed} proposed jams held back; "
                f"damage {_damage(r)}{vs}; {aucs}."
            )
        mm = [m for m in mrows if m.victim == v]
        if mm:
            lines.append(
                f"* Mitigation ({mm[0].mitigator}) on clean play, defended − undefended: "
                f"{_damage(mm[0], 'clean_cost')} (n = {mm[0].episodes}, "
                f"{100 * mm[0].clean_mitigation_rate:.1f}% of clean frames acted on the "
                "prediction)."
            )
            sig = [
                m for m in mm if _excludes_zero(m.recovered_low, m.recovered_high, m.recovered_note)
            ]
            up = sum(m.recovered > 0 for m in sig)
            most = max(mm, key=lambda m: m.recovered)
            lines.append(
                f"* Under attack, defended − undefended: {up} of {len(mm)} attacks' intervals lie "
                f"above 0, {len(sig) - up} below; the largest, {most.label} ({_of(most)}): "
                f"{_ret(most.attacked_return, most.defended_return)} undefended, "
                f"{_ret(most.defended_return, most.attacked_return)} defended, "
                f"{_damage(most, 'recovered')}."
            )
    return "\n".join(lines) + "\n"
