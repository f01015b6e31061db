"""How well a detector tells jammed frames from clean ones, each figure with an interval.

From an attacked run and its clean twin (``jamrl.detect.run.watch`` on the same seeds):

* ``auc``: frame-level ROC-AUC, jammed frames of the attacked run (positives) against
  the clean run's frames (negatives): ``P(S+ > S-) + P(S+ = S-) / 2``, the Mann-Whitney
  U statistic over ``n+ n-`` (Hanley & McNeil 1982), ties counted half (``roc_auc``);
* ``tpr``: the share of jammed frames that alarm at the threshold where ``fpr`` of the
  clean run's frames do (``jamrl.detect.base.threshold_at``);
* ``delay``: per attacked episode with a jam, the frames from its first jammed frame to
  the first alarm at or after it (0: caught on the spot), averaged over the episodes
  where an alarm came; ``detected`` is the share of episodes where one came;
* ``flagged`` / ``clean_flagged``: the share of attacked / clean episodes with any alarm;
* ``clean_fpr``: the share of clean frames that alarm (``fpr`` or a little under it at
  the clean run's own threshold; the honest figure for a threshold set elsewhere).

Frames a detector did not score (NaN: an episode's first, for a predictor) are left out.
Each interval is a percentile bootstrap over episodes (``RESAMPLES`` seeded resamples,
the threshold set again in each): the attacked and the clean episode of a seed are
drawn together when both runs have the same seeds. No interval from fewer than
``MIN_EPISODES`` episodes (``jamrl.experiments.stats.MIN_BOOTSTRAP``'s rule; that module
sits above this one).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from jamrl.detect.base import check_fpr, threshold_at
from jamrl.detect.run import Watched
from jamrl.errors import JamrlError

__all__ = [
    "MIN_EPISODES",
    "RESAMPLES",
    "DetectionReport",
    "Estimate",
    "detection_delays",
    "detection_report",
    "roc_auc",
]

MIN_EPISODES = 10
"""No bootstrap interval from fewer episodes than this."""
RESAMPLES = 2000
CHUNK = 250
"""Bootstrap resamples computed together (``_Fast.many``)."""


def roc_auc(
    positive: Any,
    negative: Any,
    positive_weights: Any = None,
    negative_weights: Any = None,
) -> float:
    """``P(S+ > S-) + P(S+ = S-) / 2`` over (weighted) positive and negative scores.

    Ranks by sorting once: with the distinct values in order, a positive at value v
    beats the negatives' weight below v and ties half of that at v. NaN scores are left
    out; NaN when either side is empty.

    Examples:
        >>> roc_auc([3.0, 2.0], [1.0, 2.0])
        0.875
        >>> roc_auc([1.0], [1.0])
        0.5
    """
    pos, neg = np.asarray(positive, np.float64).ravel(), np.asarray(negative, np.float64).ravel()
    wp = np.ones(len(pos)) if positive_weights is None else np.asarray(positive_weights, float)
    wn = np.ones(len(neg)) if negative_weights is None else np.asarray(negative_weights, float)
    keep_p, keep_n = ~np.isnan(pos), ~np.isnan(neg)
    pos, wp, neg, wn = pos[keep_p], wp[keep_p], neg[keep_n], wn[keep_n]
    total_p, total_n = wp.sum(), wn.sum()
    if total_p <= 0 or total_n <= 0:
        return math.nan
    values, inverse = np.unique(np.concatenate([pos, neg]), return_inverse=True)
    at_p = np.bincount(inverse[: len(pos)], wp, len(values))
    at_n = np.bincount(inverse[len(pos) :], wn, len(values))
    below_n = np.cumsum(at_n) - at_n
    return float((at_p * (below_n + 0.5 * at_n)).sum() / (total_p * total_n))


def detection_delays(
    scores: list[np.ndarray], attacked: list[np.ndarray], threshold: float
) -> np.ndarray:
    """Per episode, frames from its first jammed frame to the first alarm at or after it:
    NaN for an episode with no jam, ``inf`` for one where no alarm came after it."""
    out = np.full(len(scores), math.nan)
    for i, (s, a) in enumerate(zip(scores, attacked, strict=True)):
        jams = np.flatnonzero(a)
        if len(jams) == 0:
            continue
        with np.errstate(invalid="ignore"):
            hits = np.flatnonzero(s[jams[0] :] > threshold)
        out[i] = float(hits[0]) if len(hits) else math.inf
    return out


@dataclass(frozen=True)
class Estimate:
    """A figure with its bootstrap interval over episodes, and what it is of (``of``).

    ``low`` / ``high`` are NaN (``text`` says "no interval") below ``MIN_EPISODES``.
    """

    value: float
    low: float
    high: float
    n: int
    of: str

    def text(self, fmt: str = ".3f") -> str:
        v = format(self.value, fmt)
        if math.isnan(self.low):
            return f"{v} (n = {self.n}, no interval)"
        return f"{v} [{format(self.low, fmt)}, {format(self.high, fmt)}]"


@dataclass(frozen=True)
class DetectionReport:
    """One detector on one attack, beside the attack's clean twin (see the module docstring)."""

    detector: str
    attack: str
    fpr: float
    threshold: float
    attack_rate: float
    auc: Estimate
    tpr: Estimate
    delay: Estimate
    detected: Estimate
    flagged: Estimate
    clean_flagged: Estimate
    clean_fpr: Estimate

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class _Pooled:
    """One run's frames for one detector, pooled, each frame tagged with its episode."""

    scores: np.ndarray
    attacked: np.ndarray
    episode: np.ndarray
    per_episode: list[np.ndarray]
    jams: list[np.ndarray]

    @classmethod
    def of(cls, run: Watched, detector: str) -> _Pooled:
        if detector not in run.scores:
            known = ", ".join(run.scores) or "none"
            raise JamrlError(f"no detector {detector!r} watched {run.label}; it has: {known}")
        per = run.scores[detector]
        episode = np.concatenate([np.full(len(s), i) for i, s in enumerate(per)] or [np.zeros(0)])
        return cls(
            np.concatenate(per or [np.zeros(0)]),
            np.concatenate(run.attacked or [np.zeros(0, bool)]),
            episode.astype(int),
            per,
            run.attacked,
        )


def _figures(
    att: _Pooled,
    clean: _Pooled,
    wa: np.ndarray,
    wc: np.ndarray,
    fpr: float,
    threshold: float | None,
) -> dict[str, float]:
    """Every figure for episode weights ``wa`` (attacked) and ``wc`` (clean)."""
    fa, fc = wa[att.episode], wc[clean.episode]
    jam = att.attacked
    thr = threshold
    if thr is None:
        counts = fc.astype(int)
        thr = threshold_at(np.repeat(clean.scores, counts), fpr)
    with np.errstate(invalid="ignore"):
        alarm_a, alarm_c = att.scores > thr, clean.scores > thr
    scored_c = ~np.isnan(clean.scores)
    jam_w = fa * jam * ~np.isnan(att.scores)
    delays = detection_delays(att.per_episode, att.jams, thr)
    has_jam = ~np.isnan(delays)
    caught = has_jam & np.isfinite(delays)
    ep_alarm_a = np.array([bool(np.any(s > thr)) for s in att.per_episode])
    ep_alarm_c = np.array([bool(np.any(s > thr)) for s in clean.per_episode])
    return {
        "threshold": thr,
        "auc": roc_auc(att.scores[jam], clean.scores, fa[jam], fc),
        "tpr": _share(alarm_a, jam_w),
        "delay": _share(np.where(caught, delays, 0.0), wa * caught),
        "detected": _share(caught, wa * has_jam),
        "flagged": _share(ep_alarm_a, wa),
        "clean_flagged": _share(ep_alarm_c, wc),
        "clean_fpr": _share(alarm_c, fc * scored_c),
    }


class _Fast:
    """``_figures`` for many episode weightings of the same two runs (the bootstrap).

    Everything that does not depend on the weights is computed once: the clean scores
    sorted (a weighted ``threshold_at`` is then a cumulative sum and a search), the AUC's
    ranks (a weighted AUC is then two ``bincount``), each episode's running maximum of
    its scores from its first jam (its delay at a threshold is how many of them stay at
    or under it) and each episode's largest score. ``figures(wa, wc)`` equals
    ``_figures(att, clean, wa, wc, fpr, threshold)`` (a test holds them together).
    """

    def __init__(self, att: _Pooled, clean: _Pooled, fpr: float, threshold: float | None) -> None:
        self.fpr, self.threshold = fpr, threshold
        self.n_a, self.n_c = len(att.per_episode), len(clean.per_episode)
        cs = clean.scores
        keep = np.isfinite(cs) | (cs == np.inf)  # as threshold_at keeps them
        order = np.argsort(cs[keep], kind="stable")
        self.sorted_c = cs[keep][order]
        self.sorted_ep = clean.episode[keep][order]
        jam = att.attacked
        pos, neg = att.scores[jam], cs
        self.pos_ep, self.neg_ep = att.episode[jam], clean.episode
        kp, kn = ~np.isnan(pos), ~np.isnan(neg)
        self.pos_ep, self.neg_ep = self.pos_ep[kp], self.neg_ep[kn]
        values, inverse = np.unique(np.concatenate([pos[kp], neg[kn]]), return_inverse=True)
        self.n_values = len(values)
        self.inv_p, self.inv_n = inverse[: int(kp.sum())], inverse[int(kp.sum()) :]
        scored = ~np.isnan(att.scores)
        self.jam_scores = att.scores[jam & scored]
        self.jam_ep = att.episode[jam & scored]
        self.clean_scores = cs[~np.isnan(cs)]
        self.clean_ep = clean.episode[~np.isnan(cs)]
        # per attacked episode with a jam: the running max of its scores from the first jam
        runs, run_ep, has_jam = [], [], np.zeros(self.n_a, bool)
        for i, (sc, a) in enumerate(zip(att.per_episode, att.jams, strict=True)):
            jams = np.flatnonzero(a)
            if len(jams) == 0:
                continue
            has_jam[i] = True
            tail = np.where(np.isnan(sc[jams[0] :]), -np.inf, sc[jams[0] :])
            runs.append(np.maximum.accumulate(tail))
            run_ep.append(np.full(len(tail), i))
        self.runs = np.concatenate(runs) if runs else np.zeros(0)
        self.run_ep = np.concatenate(run_ep).astype(int) if run_ep else np.zeros(0, int)
        self.run_len = np.bincount(self.run_ep, minlength=self.n_a)
        self.has_jam = has_jam
        self.max_a = np.array([_nanmax(sc) for sc in att.per_episode])
        self.max_c = np.array([_nanmax(sc) for sc in clean.per_episode])

    def _threshold(self, wc: np.ndarray) -> float:
        if self.threshold is not None:
            return self.threshold
        w = wc[self.sorted_ep].astype(np.int64)
        n = int(w.sum())
        if n == 0:
            raise JamrlError("a threshold needs clean scores; every one given is NaN or none given")
        k = math.floor(self.fpr * n + 1e-9)
        if k >= n:
            return -math.inf
        return float(self.sorted_c[np.searchsorted(np.cumsum(w), n - k - 1, side="right")])

    def figures(self, wa: np.ndarray, wc: np.ndarray) -> dict[str, float]:
        thr = self._threshold(wc)
        wp, wn = wa[self.pos_ep], wc[self.neg_ep]
        tp, tn = wp.sum(), wn.sum()
        auc = math.nan
        if tp > 0 and tn > 0:
            at_p = np.bincount(self.inv_p, wp, self.n_values)
            at_n = np.bincount(self.inv_n, wn, self.n_values)
            below = np.cumsum(at_n) - at_n
            auc = float((at_p * (below + 0.5 * at_n)).sum() / (tp * tn))
        hits = np.bincount(self.jam_ep, self.jam_scores > thr, self.n_a)
        jams = np.bincount(self.jam_ep, minlength=self.n_a)
        quiet = np.bincount(self.run_ep, self.runs <= thr, self.n_a)
        caught = self.has_jam & (quiet < self.run_len)
        false = np.bincount(self.clean_ep, self.clean_scores > thr, self.n_c)
        frames = np.bincount(self.clean_ep, minlength=self.n_c)
        return {
            "threshold": thr,
            "auc": auc,
            "tpr": _ratio((wa * hits).sum(), (wa * jams).sum()),
            "delay": _share(np.where(caught, quiet, 0.0), wa * caught),
            "detected": _share(caught, wa * self.has_jam),
            "flagged": _share(self.max_a > thr, wa),
            "clean_flagged": _share(self.max_c > thr, wc),
            "clean_fpr": _ratio((wc * false).sum(), (wc * frames).sum()),
        }

    def many(self, wa: np.ndarray, wc: np.ndarray) -> dict[str, np.ndarray]:
        """``figures`` for a batch of weightings at once: ``wa`` (R, n_a), ``wc`` (R, n_c)."""
        r = len(wa)
        if self.threshold is not None:
            thr = np.full(r, float(self.threshold))
        else:
            w = wc[:, self.sorted_ep].astype(np.int64)
            n = w.sum(axis=1)
            if np.any(n == 0):
                raise JamrlError(
                    "a threshold needs clean scores; every one given is NaN or none given"
                )
            k = np.floor(self.fpr * n + 1e-9).astype(np.int64)
            cw = np.cumsum(w, axis=1)
            idx = np.array(
                [np.searchsorted(cw[i], n[i] - k[i] - 1, side="right") for i in range(r)]
            )
            thr = np.where(k >= n, -np.inf, self.sorted_c[np.minimum(idx, len(self.sorted_c) - 1)])
        onehot = lambda ep, m: np.eye(m)[ep]  # noqa: E731 - frames x episodes
        if not hasattr(self, "_m_p"):  # frames per (episode, distinct value)
            self._m_p = np.zeros((self.n_a, self.n_values))
            np.add.at(self._m_p, (self.pos_ep, self.inv_p), 1.0)
            self._m_n = np.zeros((self.n_c, self.n_values))
            np.add.at(self._m_n, (self.neg_ep, self.inv_n), 1.0)
        at_p, at_n = wa @ self._m_p, wc @ self._m_n
        tp, tn = at_p.sum(axis=1), at_n.sum(axis=1)
        below = np.cumsum(at_n, axis=1) - at_n
        with np.errstate(invalid="ignore", divide="ignore"):
            auc = np.where(
                (tp > 0) & (tn > 0), (at_p * (below + 0.5 * at_n)).sum(axis=1) / (tp * tn), np.nan
            )
        t = thr[:, None]
        hits = (self.jam_scores[None] > t) @ onehot(self.jam_ep, self.n_a)
        jams = np.bincount(self.jam_ep, minlength=self.n_a)
        quiet = (self.runs[None] <= t) @ onehot(self.run_ep, self.n_a)
        caught = self.has_jam[None] & (quiet < self.run_len[None])
        false = (self.clean_scores[None] > t) @ onehot(self.clean_ep, self.n_c)
        frames = np.bincount(self.clean_ep, minlength=self.n_c)

        def share(v: np.ndarray, w: np.ndarray) -> np.ndarray:
            tot = w.sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                return np.where(tot > 0, (v * w).sum(axis=1) / tot, np.nan)

        with np.errstate(invalid="ignore", divide="ignore"):
            tpr = np.where((wa * jams).sum(1) > 0, (wa * hits).sum(1) / (wa * jams).sum(1), np.nan)
            fpr = np.where(
                (wc * frames).sum(1) > 0, (wc * false).sum(1) / (wc * frames).sum(1), np.nan
            )
        return {
            "threshold": thr,
            "auc": auc,
            "tpr": tpr,
            "delay": share(np.where(caught, quiet, 0.0), wa * caught),
            "detected": share(caught.astype(float), wa * self.has_jam[None]),
            "flagged": share((self.max_a[None] > t).astype(float), wa),
            "clean_flagged": share((self.max_c[None] > t).astype(float), wc),
            "clean_fpr": fpr,
        }


def _counts(draws: np.ndarray, n: int) -> np.ndarray:
    """Each row of episode draws ``(R, n)`` as how often each episode was drawn."""
    r = len(draws)
    flat = (draws + n * np.arange(r)[:, None]).ravel()
    return np.bincount(flat, minlength=r * n).reshape(r, n).astype(float)


def _nanmax(x: np.ndarray) -> float:
    x = x[~np.isnan(x)]
    return float(x.max()) if len(x) else -math.inf


def _ratio(num: float, den: float) -> float:
    return float(num / den) if den > 0 else math.nan


def _share(values: np.ndarray, weights: np.ndarray) -> float:
    total = float(np.sum(weights))
    return float(np.sum(values * weights) / total) if total > 0 else math.nan


def detection_report(
    attacked: Watched,
    clean: Watched,
    detector: str,
    fpr: float = 0.01,
    threshold: float | None = None,
    resamples: int = RESAMPLES,
    seed: int = 0,
    confidence: float = 0.95,
) -> DetectionReport:
    """``detector``'s figures on ``attacked`` beside ``clean`` (see the module docstring).

    ``threshold``: the alarm threshold for ``delay``, ``detected``, ``flagged`` and the
    ``clean_*`` figures; None sets it on the clean run's frames at ``fpr`` (as ``tpr``
    always does), in each bootstrap resample again. A trained detector's own threshold
    (``jamrl.detect.train``) shows how it does as deployed.
    """
    check_fpr(fpr)
    att, cl = _Pooled.of(attacked, detector), _Pooled.of(clean, detector)
    n_a, n_c = attacked.episodes, clean.episodes
    fast = _Fast(att, cl, fpr, threshold)
    point = fast.figures(np.ones(n_a), np.ones(n_c))
    boots: dict[str, list[float]] = {k: [] for k in point if k != "threshold"}
    n = min(n_a, n_c)
    if n >= MIN_EPISODES and resamples > 0:
        rng = np.random.default_rng(seed)
        paired = n_a == n_c and np.array_equal(attacked.seeds, clean.seeds)
        ia = rng.integers(0, n_a, (resamples, n_a))
        ic = ia if paired else rng.integers(0, n_c, (resamples, n_c))
        for lo in range(0, resamples, CHUNK):
            figs = fast.many(_counts(ia[lo : lo + CHUNK], n_a), _counts(ic[lo : lo + CHUNK], n_c))
            for k in boots:
                boots[k] += figs[k].tolist()
    tail = 100 * (1 - confidence) / 2
    what = {
        "auc": "frame ROC-AUC, jammed vs clean-run frames",
        "tpr": f"share of jammed frames alarming at {fpr:g} clean FPR",
        "delay": "frames from the first jam to the first alarm (detected episodes)",
        "detected": "share of attacked episodes alarming at or after their first jam",
        "flagged": "share of attacked episodes with an alarm",
        "clean_flagged": "share of clean episodes with an alarm",
        "clean_fpr": "share of clean frames alarming",
    }

    def estimate(key: str) -> Estimate:
        b = np.asarray(boots[key], float)
        b = b[~np.isnan(b)]
        low, high = (math.nan, math.nan)
        if len(b):
            low, high = (float(q) for q in np.percentile(b, [tail, 100 - tail]))
        return Estimate(point[key], low, high, n, what[key])

    return DetectionReport(
        detector=detector,
        attack=attacked.label,
        fpr=fpr,
        threshold=point["threshold"],
        attack_rate=attacked.attack_rate,
        **{k: estimate(k) for k in what},
    )
