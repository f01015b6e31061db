"""The ``detectors`` key of a grid: its cells played with detectors watching, and scored.

A grid's ``detectors`` (``jamrl.experiments.detector_specs``: the specs read, verified
and matched to the grid's victims, below the grid) watch each cell of the victims they
were trained on. A watched cell has its entries in its key (``Cell.detectors``, their
manifests' hashes in its ``fingerprint``); a grid without the key makes the cells, and
keys, it always did.

A watched cell's episodes play through ``jamrl.detect.run.watch`` (one env, the cell's
seeds, the victim as ``evaluate`` loads it): the same episodes the cell without
detectors plays -- returns, attacks and steps -- since detectors only watch. Per episode
and detector the store keeps every acted frame's score and whether it was jammed (its
``watched`` table), committed in the transaction that stores the episode, so a killed
sweep resumes with nothing lost; ``engine.plan`` counts a watched cell's episode done
only with its frames stored.

Why frames and not a summary: the threshold at 1% clean FPR is set on the pooled clean
frames of the episodes a bootstrap resample draws, so no per-episode summary short of the
scores gives the TPR, delay and flagged share in each resample; the frames are small
(8 bytes a frame and detector).

``detection_rows`` scores each attacked watched cell against its clean twin (the same env,
victim, wrappers, seeds and detectors, no attack; ``engine.with_baselines`` adds it), on
the seeds both have, with ``jamrl.detect.detection_report`` at ``FPR`` of the twin's
frames: frame ROC-AUC, TPR, delay to the first alarm, the shares of episodes detected and
flagged, each with its 95% seed-bootstrap interval (attacked and clean episode of a seed
drawn together; none below 10 episodes: ``n = N, no interval``). ``write_csv`` writes
them as ``detectors.csv``, a row per attacked cell and detector, beside ``results.csv``
(whose rows are episodes, not cells).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from jamrl.errors import JamrlError

if TYPE_CHECKING:
    from jamrl.attack import AttackSpec
    from jamrl.detect.base import Detector
    from jamrl.detect.metrics import DetectionReport
    from jamrl.experiments.grid import Cell
    from jamrl.experiments.store import Store, WatchedRow

__all__ = [
    "COLUMNS",
    "FPR",
    "check_watchers",
    "detection_markdown",
    "detection_rows",
    "play_watched",
    "write_csv",
]

FPR = 0.01
"""The clean false-positive rate the TPR is read at, and the alarm threshold set at (on the
clean twin's frames, again in each bootstrap resample)."""
FIGURES = ("auc", "tpr", "delay", "detected", "flagged", "clean_flagged", "clean_fpr")
"""``jamrl.detect.DetectionReport``'s figures, each a column with ``_low`` / ``_high``."""
COLUMNS = (
    "cell", "clean_cell", "env", "victim", "attack", "timing", "noise", "budget", "params",
    "entry", "detector", "episodes", "attack_rate", "fpr", "threshold",
    *(f"{f}{s}" for f in FIGURES for s in ("", "_low", "_high")),
    "interval", "status",
)  # fmt: skip
"""``detectors.csv``: a row per attacked watched cell and detector."""


# --- running: in the worker ----------------------------------------------------------------

_TRAINED: dict[tuple[str, str, str], Any] = {}
"""Per process: detector entries loaded, by (spec, victim spec, env)."""


def _trained(spec: str, victim: str, env: str) -> Any:
    from jamrl.detect.train import load_detector

    ident = (spec, victim, env)
    if ident not in _TRAINED:
        _TRAINED[ident] = load_detector(spec, victim, env)
    return _TRAINED[ident]


class _Named:
    """A detector under another name (two entries' detectors share names: ``residual``)."""

    def __init__(self, inner: Detector, name: str) -> None:
        self.inner, self.name = inner, name
        self.batchable = bool(getattr(inner, "batchable", False))

    def reset(self, row: int) -> None:
        self.inner.reset(row)

    def score(self, row: int, reading: np.ndarray, action: Any, preferences: np.ndarray) -> float:
        return self.inner.score(row, reading, action, preferences)

    def score_episode(
        self, readings: np.ndarray, actions: np.ndarray, preferences: np.ndarray
    ) -> np.ndarray:
        return np.asarray(self.inner.score_episode(readings, actions, preferences))  # type: ignore[attr-defined]


def _source(cell: Cell) -> tuple[Any, dict[str, Any] | None]:
    source = cell.env_source()
    return source, (dict(cell.env_kwargs) if isinstance(source, str) else None)


def _watchers(cell: Cell, victim: Any) -> tuple[list[Any], dict[str, tuple[str, str]]]:
    """Every entry's detectors of ``cell``, renamed apart, and each name's (entry, detector)."""
    from jamrl.detect.run import attacked_env

    source, env_kwargs = _source(cell)
    probe, agent = attacked_env(victim, source, None, None, env_kwargs)  # the victim as it plays
    probe.close()
    detectors: list[Any] = []
    names: dict[str, tuple[str, str]] = {}
    for spec in cell.detectors:
        for d in _trained(spec, cell.victim, cell.env).detectors(agent):
            name = f"{len(names)}:{d.name}"
            names[name] = (spec, d.name)
            detectors.append(_Named(d, name))
    return detectors, names


@dataclass(frozen=True)
class Played:
    """A watched task's episodes: what the store's ``episodes`` rows and its ``watched``
    rows hold."""

    returns: list[float]
    attacks: list[int]
    lengths: list[int]
    watched: list[WatchedRow]


def play_watched(
    cell: Cell, victim: Any, attack: AttackSpec | None, seed: int, episodes: int
) -> Played:
    """Episodes ``seed ..`` of ``cell`` under ``attack`` with its detectors watching
    (``jamrl.detect.run.watch``; the victim as ``experiments.backends.run_task`` loads it)."""
    from jamrl.detect.run import watch

    detectors, names = _watchers(cell, victim)
    source, env_kwargs = _source(cell)
    w = watch(victim, source, detectors, attack, episodes, seed, None, env_kwargs)
    rows: list[WatchedRow] = []
    for i, s in enumerate(w.seeds.tolist()):
        for name, (spec, detector) in names.items():
            rows.append((int(s), spec, detector, w.scores[name][i], w.attacked[i]))
    return Played(
        [float(r) for r in w.returns],
        [int(a.sum()) for a in w.attacked],
        [int(n) for n in w.lengths],
        rows,
    )


def check_watchers(cell: Cell, victim: Any) -> None:
    """``JamrlError`` unless each of ``cell``'s detector entries can watch it: trained on
    its victim and env (``load_detector``), on its ``env_kwargs``, on the observations the
    victim reads there (its wrappers' too); each builds (``foresight`` runs the victim)."""
    from jamrl.detect.run import attacked_env

    source, env_kwargs = _source(cell)
    probe, agent = attacked_env(victim, source, None, None, env_kwargs)
    space = probe.observation_space
    probe.close()
    for spec in cell.detectors:
        trained = _trained(spec, cell.victim, cell.env)
        meta = trained.manifest
        if dict(meta.get("env_kwargs") or {}) != dict(cell.env_kwargs):
            raise JamrlError(
                f"detector {spec} was trained with env_kwargs {meta.get('env_kwargs') or {}}, "
                f"the cell runs with {dict(cell.env_kwargs)}"
            )
        seen = {"shape": list(space.shape or ()), "dtype": str(space.dtype)}
        if meta.get("observation") != seen:
            raise JamrlError(
                f"detector {spec} was trained on observations {meta.get('observation')}, "
                f"but {cell.victim} reads {seen} in the cell's env"
            )
        trained.detectors(agent)


# --- scoring: from the store -----------------------------------------------------------------


def _run(store: Store, cell: Cell, seeds: list[int], label: str) -> Any:
    """``cell``'s stored frames on ``seeds`` as a ``Watched`` (scores by ``entry\\0name``)."""
    from jamrl.detect.run import Watched

    got, eps = store.watched(cell), store.by_seed(cell)
    names = sorted(got[seeds[0]]) if seeds else []
    scores = {f"{e}\0{d}": [got[s][e, d][0] for s in seeds] for e, d in names}
    attacked = [got[s][names[0]][1] for s in seeds] if names else []
    returns = np.array([eps[s].ret for s in seeds], float)
    return Watched(label, np.array(seeds, np.int64), returns, attacked, scores)


def _base(cell: Cell, clean: Cell) -> dict[str, Any]:
    from jamrl.experiments.report import in_force

    beta = cell.param("beta")
    params = {**({} if beta is None else {"beta": beta}), **in_force(cell)}
    return {
        "cell": cell.key,
        "clean_cell": clean.key,
        "env": cell.env,
        "victim": cell.victim,
        "attack": cell.label,
        "timing": cell.timing,
        "noise": cell.noise,
        "budget": "" if cell.budget is None else cell.budget,
        "params": json.dumps(params, sort_keys=True, default=str) if params else "",
        "episodes": 0,
    }


def detection_rows(store: Store, cells: Sequence[Cell], fpr: float = FPR) -> list[dict[str, Any]]:
    """A row per attacked watched cell of ``cells`` and detector (``COLUMNS``), its
    figures against the clean twin on the seeds both have stored (see the module
    docstring). A cell that cannot run, or has no episode paired with its twin's, gets
    one row saying so."""
    from jamrl.detect.metrics import MIN_EPISODES, detection_report
    from jamrl.experiments.grid import clean_twin

    out: list[dict[str, Any]] = []
    for cell in cells:
        if not cell.detectors or not cell.attacked:
            continue
        clean = clean_twin(cell)
        base = _base(cell, clean)
        if cell.missing is not None or clean.missing is not None:
            out.append({**base, "status": f"n/a ({cell.missing or clean.missing})"})
            continue
        att, cl = store.watched(cell), store.watched(clean)
        seeds = sorted(set(att) & set(cl) & set(store.by_seed(cell)) & set(store.by_seed(clean)))
        if not seeds:
            out.append({**base, "status": "not run"})
            continue
        a_run = _run(store, cell, seeds, cell.label)
        c_run = _run(store, clean, seeds, "never")
        status = "ok" if len(seeds) == cell.episodes else f"ok ({len(seeds)}/{cell.episodes} ep.)"
        n = len(seeds)
        note = f"95% seed bootstrap, n = {n}" if n >= MIN_EPISODES else f"n = {n}, no interval"
        for name in a_run.scores:
            entry, detector = name.split("\0")
            report = detection_report(a_run, c_run, name, fpr, seed=cell.seed)
            row = {**base, "entry": entry, "detector": detector, "episodes": n}
            row.update(_figures(report))
            out.append({**row, "interval": note, "status": status})
    return out


def _figures(report: DetectionReport) -> dict[str, Any]:
    row: dict[str, Any] = {
        "attack_rate": report.attack_rate,
        "fpr": report.fpr,
        "threshold": report.threshold,
    }
    for f in FIGURES:
        est = getattr(report, f)
        row.update({f: est.value, f"{f}_low": est.low, f"{f}_high": est.high})
    return row


def _cell(value: Any) -> Any:
    """A CSV field: NaN (no figure, no interval) as empty; infinities as written."""
    if isinstance(value, float) and math.isnan(value):
        return ""
    return value


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """``detectors.csv`` (``COLUMNS``), written atomically."""
    from jamrl.atomic import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(v) for k, v in row.items()})
    return path


def _est(row: Mapping[str, Any], key: str, fmt: str) -> str:
    value, low, high = row[key], row[f"{key}_low"], row[f"{key}_high"]
    if isinstance(value, float) and math.isnan(value):
        return "—"
    text = format(value, fmt)
    if isinstance(low, float) and not math.isnan(low):
        text += f" [{format(low, fmt)}, {format(high, fmt)}]"
    return text


def detection_markdown(rows: Sequence[Mapping[str, Any]], fpr: float = FPR) -> str:
    """The rows as a ``report.md`` section: a table per cell and detector."""
    lines = [
        "## Detection",
        "",
        "Per attacked cell and detector, against the clean twin (same victim, env and seeds, "
        f"no attack): frame ROC-AUC (jammed frames vs the twin's), TPR at {fpr:g} of the "
        "twin's frames alarming, delay (frames from an episode's first jam to its first "
        "alarm, detected episodes), the share of attacked episodes flagged; [95% seed-"
        "bootstrap interval], none below 10 episodes. Every figure is in `detectors.csv`.",
        "",
        "| attack | victim | detector | episodes | attack rate | AUC | TPR | delay | flagged |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if not str(r.get("status", "")).startswith("ok"):
            lines.append(f"| {r['attack']} | {r['victim']} | — | — | — | {r['status']} | | | |")
            continue
        entry = str(r["entry"])
        short = entry if entry.startswith("zoo:") else Path(entry).name
        interval = "" if "bootstrap" in str(r["interval"]) else f" ({r['interval']})"
        lines.append(
            f"| {r['attack']} | {r['victim']} | {short} {r['detector']} | {r['episodes']}"
            f"{interval} | {100 * r['attack_rate']:.1f}% | {_est(r, 'auc', '.3f')} | "
            f"{_est(r, 'tpr', '.3f')} | {_est(r, 'delay', '.1f')} | {_est(r, 'flagged', '.2f')} |"
        )
    return "\n".join(lines) + "\n"
