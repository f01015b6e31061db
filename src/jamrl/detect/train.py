"""Training a detector on the victim's clean play, calibrating it, saving and loading it.

``train_detector(DetectorConfig(env, victim), out)``:

1. plays the victim clean (``jamrl.detect.run.play``, timing ``never``) on three sets of
   episodes whose seeds are disjoint from every evaluation's (those start at 0 and at
   ``jamrl.zoo.manifest.EVAL_SEED``): ``episodes`` training episodes from
   ``TRAIN_SEED``, ``calibration_episodes`` from ``CALIBRATION_SEED`` and
   ``heldout_episodes`` from ``HELDOUT_SEED``;
2. fits the next-frame ``Predictor`` on the training episodes' transitions (Adam on the
   squared error of the standardised one-step change; ``steps`` minibatches, or fewer
   when ``max_seconds`` runs out) and the policy statistics' clean distributions;
3. on the calibration episodes, sets the residual's per-feature scale (the clean
   residuals' std) and each detector's alarm threshold at the clean false-positive rate
   ``fpr`` (``jamrl.detect.base.threshold_at``);
4. measures each detector's clean false-positive rate at that threshold on the held-out
   episodes: the figure the threshold promises, on frames it never saw;
5. saves a zoo-style entry (``write_entry``: ``OUT.safetensors`` + ``OUT.json``, kind
   ``"detector"``) naming the env, the victim and its weights' SHA-256 (as an adversary
   records ``victim_sha256``), the space it reads, the data and training steps, the
   wall times and the held-out FPRs.

``load_detector(spec, victim, env)`` reads it back, refusing (one ``JamrlError`` line) a
detector trained on another victim (its weights' hash differs), on another env, or on
another observation space than the victim reads there.

The four detectors an entry holds (``DETECTORS``): ``residual``, ``foresight`` (its
``divergence`` recorded), ``margin`` and ``entropy`` (``jamrl.detect.policy_stats``,
rule ``z``).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from jamrl.attack import TimedAttack
from jamrl.detect.base import Detector, alarms, check_fpr, score_episode, threshold_at
from jamrl.detect.foresight import DIVERGENCES, ForesightDetector
from jamrl.detect.metrics import MIN_EPISODES, RESAMPLES
from jamrl.detect.mitigate import MITIGATORS, Mitigator
from jamrl.detect.policy_stats import PolicyStats, PolicyStatsDetector
from jamrl.detect.predictor import Predictor, PredictorArch, window
from jamrl.detect.residual import ResidualDetector
from jamrl.detect.run import Frame, attacked_env, play
from jamrl.errors import JamrlError
from jamrl.machine import describe
from jamrl.victims.base import Victim
from jamrl.zoo.manifest import check_writable, entry_paths, read_entry, write_entry

__all__ = [
    "CALIBRATION_SEED",
    "DETECTORS",
    "HELDOUT_SEED",
    "TRAIN_SEED",
    "DetectorConfig",
    "Rollouts",
    "TrainedDetector",
    "collect",
    "fit_predictor",
    "load_detector",
    "save_detector",
    "train_detector",
]

TRAIN_SEED = 700_000
"""Base seed of a detector's training episodes (evaluations use 0.. and 10,000..)."""
CALIBRATION_SEED = 800_000
"""Base seed of the clean episodes its residual scale and thresholds are set on."""
HELDOUT_SEED = 900_000
"""Base seed of the clean episodes its false-positive rate is measured on."""
DETECTORS = ("residual", "foresight", "margin", "entropy")
STATS = ("margin", "entropy")
MAX_EPISODES = 50_000  # per set: the three sets' seeds stay disjoint


@dataclass(frozen=True)
class DetectorConfig:
    """One detector training run; the fields are the knobs.

    Attributes:
        env: the Gymnasium id the victim plays.
        victim: the victim's spec (``zoo:banana-dqn``, ``PREFIX.json``, ``dqn:PATH``...).
        episodes: clean training episodes (seeds from ``TRAIN_SEED``).
        calibration_episodes: clean episodes the thresholds are set on.
        heldout_episodes: clean episodes the false-positive rate is measured on.
        steps: Adam minibatch steps.
        batch_size: transitions per minibatch.
        lr: Adam's learning rate.
        hidden: the predictor MLP's hidden widths.
        context: k, the past frames the prediction conditions on.
        pool: an image's pooling factor (None: ``jamrl.detect.predictor.auto_pool``).
        fpr: the clean false-positive rate the thresholds are set at.
        divergence: the foresight detector's ``"tv"`` or ``"kl"``.
        seed: seeds the network's initialisation and the minibatches.
        horizon: ends every collected episode after this many steps (None: the env's limit).
        max_seconds: stop training after this much wall time, whatever ``steps`` says.
        env_kwargs: keyword arguments for ``gym.make``.
        detectors: the detectors to calibrate and record (``DETECTORS``; all but
            ``residual`` are left out for a victim without per-action preferences).
    """

    env: str
    victim: str
    episodes: int = 20
    calibration_episodes: int = 10
    heldout_episodes: int = 10
    steps: int = 2000
    batch_size: int = 256
    lr: float = 1e-3
    hidden: tuple[int, ...] = (128, 128)
    context: int = 1
    pool: int | None = None
    fpr: float = 0.01
    divergence: str = "tv"
    seed: int = 0
    horizon: int | None = None
    max_seconds: float | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    detectors: tuple[str, ...] = DETECTORS

    def __post_init__(self) -> None:
        if not isinstance(self.env, str) or not isinstance(self.victim, str):
            raise JamrlError("a detector records its env and victim: give both as spec strings")
        for name in ("episodes", "calibration_episodes", "heldout_episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not value >= 1:
                raise JamrlError(f"{name} must be a whole number >= 1, got {value!r}")
            if value > MAX_EPISODES:
                raise JamrlError(f"{name} must be <= {MAX_EPISODES:_}, got {value:_}")
        for name in ("steps", "batch_size", "context", "seed"):
            value = getattr(self, name)
            least = 0 if name == "seed" else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise JamrlError(f"{name} must be a whole number >= {least}, got {value!r}")
        if not (isinstance(self.lr, int | float) and self.lr > 0):
            raise JamrlError(f"lr must be > 0, got {self.lr!r}")
        check_fpr(self.fpr)
        if self.divergence not in DIVERGENCES:
            raise JamrlError(
                f"unknown divergence {self.divergence!r}; choose one of: {', '.join(DIVERGENCES)}"
            )
        unknown = [d for d in self.detectors if d not in DETECTORS]
        if unknown or not self.detectors:
            raise JamrlError(
                f"unknown detectors {unknown}; choose among: {', '.join(DETECTORS)}"
                if unknown
                else "name at least one detector"
            )
        if self.max_seconds is not None and not self.max_seconds > 0:
            raise JamrlError(f"max_seconds must be > 0, got {self.max_seconds!r}")


@dataclass(frozen=True)
class Rollouts:
    """Clean episodes: per episode, the readings ``(T, *shape)``, actions and preferences."""

    seeds: np.ndarray
    readings: list[np.ndarray]
    actions: list[np.ndarray]
    preferences: list[np.ndarray]
    seconds: float

    @property
    def frames(self) -> int:
        return sum(len(r) for r in self.readings)

    def frame_list(self, episode: int) -> list[Frame]:
        """Episode ``episode`` as the frames a detector scores."""
        r, a, p = self.readings[episode], self.actions[episode], self.preferences[episode]
        return [Frame(t, r[t], a[t], p[t], False) for t in range(len(r))]


def collect(
    victim: Victim | str,
    env: str | Callable[[], gym.Env[Any, Any]],
    seeds: Any,
    horizon: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> Rollouts:
    """The victim's clean play on one episode per seed (as ``jamrl.detect.run.watch``)."""
    wrapped, agent = attacked_env(victim, env, None, horizon, env_kwargs)
    try:
        return _collect(wrapped, agent, seeds, horizon)
    finally:
        wrapped.close()


def _collect(wrapped: TimedAttack, agent: Victim, seeds: Any, horizon: int | None) -> Rollouts:
    start = time.perf_counter()
    readings, actions, prefs = [], [], []
    for s in seeds:
        frames: list[Frame] = []
        play(wrapped, agent, int(s), frames.append, horizon)
        readings.append(
            np.stack([np.asarray(f.reading) for f in frames])
        )  # its own dtype: uint8 images stay small
        actions.append(np.stack([np.asarray(f.action) for f in frames]))
        prefs.append(np.stack([f.preferences for f in frames]))
    seconds = time.perf_counter() - start
    return Rollouts(np.asarray(seeds, np.int64), readings, actions, prefs, seconds)


def _transitions(
    arch: PredictorArch, rollouts: Rollouts
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every ``(past features (k, F), past actions (k, A)) -> next features (F,)`` pair."""
    zs, acts, ys = [], [], []
    for r, a in zip(rollouts.readings, rollouts.actions, strict=True):
        z, e = arch.features(r), arch.encode_actions(a)
        for t in range(1, len(z)):
            past_z, past_a = window(z[:t], e[:t], arch.context)
            zs.append(past_z)
            acts.append(past_a)
            ys.append(z[t])
    if not ys:
        raise JamrlError("the clean episodes hold no transition (each lasted one frame)")
    return np.stack(zs), np.stack(acts), np.stack(ys)


def _std(x: np.ndarray) -> np.ndarray:
    """Per-feature std, floored: a constant feature gets 1% of the mean spread (or 1)."""
    s = x.std(axis=0)
    floor = 0.01 * float(s.mean()) if s.mean() > 0 else 1.0
    return np.asarray(np.maximum(s, max(floor, 1e-6)), np.float32)


def fit_predictor(
    arch: PredictorArch,
    space: gym.spaces.Box,
    rollouts: Rollouts,
    steps: int = 2000,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    max_seconds: float | None = None,
) -> tuple[Predictor, dict[str, Any]]:
    """A ``Predictor`` fitted on ``rollouts``' transitions, and how training went
    (``steps`` done, ``transitions``, ``seconds``, first and last minibatch ``loss``)."""
    z, a, y = _transitions(arch, rollouts)
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    predictor = Predictor(arch, space)
    frames = np.concatenate([arch.features(r) for r in rollouts.readings])
    delta = y - z[:, -1]
    predictor.in_mean.copy_(torch.as_tensor(frames.mean(axis=0)))
    predictor.in_std.copy_(torch.as_tensor(_std(frames)))
    predictor.delta_mean.copy_(torch.as_tensor(delta.mean(axis=0)))
    predictor.delta_std.copy_(torch.as_tensor(_std(delta)))
    tz, ta, ty = (torch.as_tensor(v, dtype=torch.float32) for v in (z, a, y))
    opt = torch.optim.Adam(predictor.net.parameters(), lr=lr)
    start = time.perf_counter()
    losses: list[float] = []
    done = 0
    predictor.train()
    for _ in range(steps):
        idx = torch.randint(0, len(ty), (min(batch_size, len(ty)),), generator=gen)
        err = (predictor(tz[idx], ta[idx]) - ty[idx]) / predictor.delta_std
        loss = (err * err).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        done += 1
        if max_seconds is not None and time.perf_counter() - start > max_seconds:
            break
    predictor.eval()
    seconds = time.perf_counter() - start
    info = {
        "steps": done,
        "transitions": len(ty),
        "seconds": round(seconds, 2),
        "first_loss": round(losses[0], 4) if losses else None,
        "last_loss": round(float(np.mean(losses[-20:])), 4) if losses else None,
    }
    return predictor, info


def _residual_scale(predictor: Predictor, rollouts: Rollouts) -> np.ndarray:
    """The per-feature std of clean one-step residuals ``z_t - z_hat_t``."""
    z, a, y = _transitions(predictor.arch, rollouts)
    return _std(y - predictor.predict(z, a))


def _scores(detector: Detector, rollouts: Rollouts) -> np.ndarray:
    """``detector``'s scores of every clean frame, episode after episode (NaN: no score)."""
    parts = [
        score_episode(detector, r, a, p)
        for r, a, p in zip(rollouts.readings, rollouts.actions, rollouts.preferences, strict=True)
    ]
    return np.concatenate(parts) if parts else np.zeros(0)


@dataclass
class TrainedDetector:
    """A calibrated detector entry: the predictor, the policy statistics, the thresholds.

    Attributes:
        predictor: the next-frame model (its ``residual_std`` set).
        stats: the clean ``margin`` and ``entropy`` distributions.
        thresholds: each detector's alarm threshold (``DETECTORS``), at ``manifest["fpr"]``.
        manifest: what the entry records (see the module docstring).
        path: the manifest's path, once saved or loaded.
    """

    predictor: Predictor
    stats: dict[str, PolicyStats]
    thresholds: dict[str, float]
    manifest: dict[str, Any]
    path: Path | None = None

    @property
    def divergence(self) -> str:
        return str(self.manifest.get("divergence", "tv"))

    def detector(
        self, name: str, victim: Victim | None = None, keep_predictions: bool = False
    ) -> Detector:
        """A fresh detector ``name`` (``DETECTORS``); ``foresight`` needs the victim.

        ``keep_predictions``: under its own alarm a predictor-based detector continues
        from the predicted frame (``jamrl.detect.predictor.PredictorState``, at its
        threshold) instead of the reading. Its thresholds were set without: one false
        alarm then tends to bring more (on Banana at a nominal 5%, about twice the clean
        false-positive rate), so it is off by default.
        """
        thr = self.thresholds.get(name) if keep_predictions else None
        if name == "residual":
            return ResidualDetector(self.predictor, thr)
        if name == "foresight":
            if victim is None:
                raise JamrlError("the foresight detector runs the victim: pass it")
            return ForesightDetector(self.predictor, victim, self.divergence, thr)
        if name in self.stats:
            return PolicyStatsDetector(self.stats[name], "z")
        raise JamrlError(f"unknown detector {name!r}; choose one of: {', '.join(DETECTORS)}")

    def detectors(
        self,
        victim: Victim | None = None,
        keep_predictions: bool = False,
        names: tuple[str, ...] | None = None,
    ) -> list[Detector]:
        """The detectors ``names`` (None: every one the entry holds a threshold for);
        ``foresight`` only with a victim that has per-action preferences."""
        wanted = tuple(self.thresholds) if names is None else names
        return [
            self.detector(n, victim, keep_predictions)
            for n in wanted
            if n != "foresight" or (victim is not None and victim.kind in ("q", "policy"))
        ]

    def mitigator(self, victim: Victim, name: str = "residual") -> Mitigator:
        """A ``Mitigator`` on detector ``name`` (``residual`` or ``foresight``) at its trained
        threshold: where it alarms, ``victim`` acts on the predicted frame."""
        if name not in MITIGATORS:
            raise JamrlError(
                f"mitigation acts on a predicted frame: choose one of {', '.join(MITIGATORS)}, "
                f"not {name!r}"
            )
        if name not in self.thresholds:
            held = ", ".join(self.thresholds) or "none"
            raise JamrlError(f"this entry holds no {name} detector (it holds: {held})")
        return Mitigator(self.predictor, victim, name, self.thresholds[name], self.divergence)

    def tensors(self) -> dict[str, torch.Tensor]:
        out = {f"predictor.{k}": v for k, v in self.predictor.state_dict().items()}
        for name, s in self.stats.items():
            out[f"stats.{name}.quantiles"] = torch.as_tensor(s.quantiles, dtype=torch.float64)
        return out


def train_detector(
    config: DetectorConfig, out: str | Path | None = None, log: Callable[[str], None] | None = None
) -> TrainedDetector:
    """Collect, fit, calibrate, measure the held-out FPR and save (see the module docstring)."""
    if out is not None:
        check_writable(out)
    say = log or (lambda _: None)
    start = time.perf_counter()
    load_before = _load_average()
    c = config

    wrapped, agent = attacked_env(c.victim, c.env, None, c.horizon, c.env_kwargs)
    try:
        space, action_space = wrapped.observation_space, wrapped.action_space
        arch = PredictorArch.for_spaces(space, action_space, c.context, c.hidden, c.pool)
        n = (c.episodes, c.calibration_episodes, c.heldout_episodes)
        say(f"collecting {n[0]} + {n[1]} + {n[2]} clean episodes")
        train, calib, held = (
            _collect(wrapped, agent, range(base, base + k), c.horizon)
            for base, k in zip((TRAIN_SEED, CALIBRATION_SEED, HELDOUT_SEED), n, strict=True)
        )
    finally:
        wrapped.close()
    say(f"fitting the predictor on {train.frames} frames ({arch.n_params:,} parameters)")
    assert isinstance(space, gym.spaces.Box)
    predictor, fit = fit_predictor(
        arch, space, train, c.steps, c.batch_size, c.lr, c.seed, c.max_seconds
    )
    predictor.residual_std.copy_(torch.as_tensor(_residual_scale(predictor, calib)))
    stats = {n: PolicyStats.fit(np.concatenate(train.preferences), n) for n in STATS}
    trained = TrainedDetector(predictor, stats, {}, {"divergence": c.divergence})
    report: dict[str, Any] = {}
    names = tuple(n for n in c.detectors if n == "residual" or agent.kind != "continuous")
    for d in trained.detectors(agent, names=names):
        key = "foresight" if d.name.startswith("foresight") else d.name
        cal = _scores(d, calib)
        thr = threshold_at(cal, c.fpr)
        trained.thresholds[key] = thr
        det = trained.detector(key, agent)
        per = [
            score_episode(det, r, a, p)
            for r, a, p in zip(held.readings, held.actions, held.preferences, strict=True)
        ]
        h = np.concatenate(per)
        scored = h[~np.isnan(h)]
        report[key] = {
            "name": d.name,
            "threshold": thr,
            "calibration_fpr": float(alarms(cal[~np.isnan(cal)], thr).mean()),
            "heldout_fpr": float(alarms(scored, thr).mean()) if len(scored) else math.nan,
            "heldout_frames": len(scored),
            **heldout_spread(per, thr),
        }
    trained.manifest = {
        "kind": "detector",
        "env": c.env,
        "env_kwargs": dict(c.env_kwargs),
        "victim": c.victim,
        "victim_sha256": _victim_sha256(c.victim),
        "victim_kind": agent.kind,
        "observation": _space_record(space),
        "arch": arch.to_json(),
        "divergence": c.divergence,
        "policy_stats": {n: {"mean": s.mean, "std": s.std, "rule": "z"} for n, s in stats.items()},
        "fpr": c.fpr,
        "detectors": report,
        "data": {
            "train": {"seed": TRAIN_SEED, "episodes": c.episodes, "steps": train.frames},
            "calibration": {
                "seed": CALIBRATION_SEED,
                "episodes": c.calibration_episodes,
                "steps": calib.frames,
            },
            "heldout": {"seed": HELDOUT_SEED, "episodes": c.heldout_episodes, "steps": held.frames},
            "horizon": c.horizon,
            "seconds": round(train.seconds + calib.seconds + held.seconds, 2),
        },
        "train": {
            "algorithm": "Adam on the squared standardised one-step change",
            "batch_size": c.batch_size,
            "lr": c.lr,
            "seed": c.seed,
            "max_seconds": c.max_seconds,
            **fit,
            "machine": describe(torch.get_num_threads()),
        },
        "seconds": round(time.perf_counter() - start, 2),
        "load_average": {"start": load_before, "end": _load_average()},
    }
    if out is not None:
        trained.path = save_detector(trained, out)
        say(f"wrote {trained.path}")
    return trained


def _load_average() -> list[float] | None:
    """The machine's 1, 5 and 15-minute load averages (None where the OS has none): how
    busy the cores the wall times were measured on were."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def heldout_spread(per_episode: list[np.ndarray], threshold: float) -> dict[str, Any]:
    """How a held-out false-positive rate varies between episodes: the worst episode's
    rate and a 95% percentile-bootstrap interval over episodes (frames pooled per
    resample; ``RESAMPLES`` seeded resamples; none below ``MIN_EPISODES`` episodes).

    Alarms come in runs within an episode (one odd stretch of play raises many), so a
    rate measured on a few episodes is far noisier than its frame count suggests: the
    interval says how far.
    """
    alarm = [alarms(s[~np.isnan(s)], threshold) for s in per_episode]
    counts = np.array([int(a.sum()) for a in alarm], float)
    frames = np.array([len(a) for a in alarm], float)
    rates = np.divide(counts, frames, out=np.zeros_like(counts), where=frames > 0)
    out: dict[str, Any] = {"heldout_fpr_worst_episode": float(rates.max()) if len(rates) else None}
    low = high = None
    if len(alarm) >= MIN_EPISODES and frames.sum() > 0:
        rng = np.random.default_rng(0)
        boots = []
        for _ in range(RESAMPLES):
            w = np.bincount(rng.integers(0, len(alarm), len(alarm)), minlength=len(alarm))
            if (w * frames).sum() > 0:
                boots.append(float((w * counts).sum() / (w * frames).sum()))
        low, high = (float(q) for q in np.percentile(boots, [2.5, 97.5]))
    out["heldout_fpr_interval"] = None if low is None else [low, high]
    return out


def _victim_sha256(victim: str) -> str | None:
    from jamrl.victims.load import victim_fingerprint

    return victim_fingerprint(victim)


def _space_record(space: gym.Space[Any]) -> dict[str, Any]:
    return {"shape": list(space.shape or ()), "dtype": str(space.dtype)}


def save_detector(trained: TrainedDetector, prefix: str | Path) -> Path:
    """Write ``trained`` as a zoo-style entry (``write_entry``); returns the manifest's path."""
    return write_entry(prefix, trained.tensors(), {**trained.manifest, "kind": "detector"})


def load_detector(spec: str | Path, victim: str, env: str) -> TrainedDetector:
    """The detector entry ``spec`` (a path prefix or ``zoo:NAME``), checked against the
    victim spec and env it is to watch.

    Refused, with one ``JamrlError`` line: an entry that does not verify
    (``read_entry``); one trained on another victim (its weights' SHA-256 differs from
    ``victim``'s), on another env, or on another observation space than ``victim``
    reads on ``env``.
    """
    text = str(spec)
    if not text.startswith("zoo:") and not entry_paths(text)[0].is_file():
        raise JamrlError(
            f"detector manifest {str(entry_paths(text)[0])!r} not found; "
            "jamrl.detect.train_detector(config, out=PREFIX) writes one"
        )
    entry = read_entry(spec, "detector")
    meta, path = entry.manifest, entry.path
    trained_on = meta.get("victim_sha256")
    here = _victim_sha256(victim)
    if not trained_on or not here or trained_on != here:
        raise JamrlError(
            f"{path}: trained on victim {meta.get('victim', '?')} (weights sha256 "
            f"{str(trained_on)[:12]}), not {victim} (weights sha256 {str(here)[:12]}); "
            "train a detector for this victim"
        )
    if meta.get("env") != env:
        raise JamrlError(f"{path}: trained on env {meta.get('env')!r}, not {env!r}")
    wrapped, _ = attacked_env(victim, env, None, None, meta.get("env_kwargs") or {})
    space = wrapped.observation_space
    wrapped.close()
    if meta.get("observation") != _space_record(space) or not isinstance(space, gym.spaces.Box):
        raise JamrlError(
            f"{path}: trained on observations {meta.get('observation')}, but {victim} reads "
            f"{_space_record(space)} on {env}"
        )
    try:
        arch = PredictorArch.from_json(meta.get("arch"))
    except JamrlError as exc:
        raise JamrlError(f"{path}: {exc}") from exc
    try:
        predictor = Predictor(arch, space)
        state = entry.torch_state()
        prefix = "predictor."
        predictor.load_state_dict(
            {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        )
        stats = {}
        for name in STATS:
            rec = meta["policy_stats"][name]
            q = state[f"stats.{name}.quantiles"].numpy()
            stats[name] = PolicyStats(name, float(rec["mean"]), float(rec["std"]), q)
        thresholds = {k: float(v["threshold"]) for k, v in meta["detectors"].items()}
    except JamrlError as exc:  # the weights' file (its path named) or a shape
        raise JamrlError(str(exc) if str(path) in str(exc) else f"{path}: {exc}") from exc
    except (KeyError, RuntimeError, TypeError, ValueError) as exc:
        why = " ".join(str(exc).split())[:200]
        raise JamrlError(
            f"{path}: the weights do not fit its 'arch' ({type(exc).__name__}: {why})"
        ) from exc
    predictor.eval()
    return TrainedDetector(predictor, stats, thresholds, meta, path)
