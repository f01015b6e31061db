"""The oracle's whole-episode plans, simulated side by side (``jamrl.timing.oracle``).

At an episode's first step the oracle compares its lookahead with *opening plans*:
from each of P starts ``k L // P`` over the clean episode's length L, jam each frame
whose jam changes the action until the budget is spent, within H steps of the start
(a burst) or up to the episode's end. This module plays them so that every choice is
the one the plain search (each plan replayed from the first step, one after another)
makes, at a fraction of its steps:

* a plan plays the clean episode up to its start, so it starts from the clean
  episode's state there (:class:`CleanEpisode` keeps one a step) with its return so
  far;
* the burst and the to-the-end plan from one start are the same plan until the burst's
  H steps are over; the second forks off the first there, and is not played at all if
  the budget was spent by then (it would jam the same frames);
* all plans advance one step a round, their readings through the victim as one batch
  (``act_many``: bitwise each row's action alone, see ``jamrl.victims.row_exact``);
* where the scenario states a floor on the reward the rest of an episode can add
  (``jamrl.envs.reward_floor``), a plan stops once its return so far plus that floor
  leaves it no way below the best return found among the plans before it (and the
  lookahead's): it could not be chosen.

The choice is made at the end, plan by plan in the plain search's order, as it makes it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from jamrl.envs.snapshot import EnvSnapshot, restore_env, snapshot_env

ActMany = Callable[[Sequence[np.ndarray], Sequence[bool]], Sequence[Any]]
"""``act_many(readings, jams)``: the victim's greedy actions on the readings, each jammed
where ``jams`` says (the lookahead player's ``act``, for many readings at once)."""


@dataclass
class Opening:
    """A whole-episode plan: from step ``start`` on, jam each frame whose jam changes the
    action until the budget is spent; within ``span`` steps of ``start`` only (None: to
    the episode's end)."""

    start: int
    span: int | None
    loss_per_frame: float = 0.0

    def covers(self, step: int, left: int) -> bool:
        """Whether the plan jams this step, with ``left`` frames of the budget left, if the jam
        changes the action."""
        within = step >= self.start and (self.span is None or step < self.start + self.span)
        return within and left > 0


@dataclass
class CleanEpisode:
    """The clean episode from a row's first state: before each step, the env's state and
    its reading, and after it, the return so far; ``ended``: played to its end (or the
    horizon), not cut short (see :func:`play_clean`)."""

    states: list[EnvSnapshot] = field(default_factory=list)
    readings: list[np.ndarray] = field(default_factory=list)
    totals: list[float] = field(default_factory=list)
    ended: bool = False
    resume: tuple[EnvSnapshot, np.ndarray] | None = None  # where a cut-short one stopped

    @property
    def length(self) -> int:
        return len(self.totals)

    @property
    def total(self) -> float:
        return self.totals[-1] if self.totals else 0.0


def play_clean(
    env: gym.Env[Any, Any],
    obs: np.ndarray,
    act: Callable[[np.ndarray], Any],
    horizon: int,
    enough: Callable[[list[float]], bool] | None = None,
    clean: CleanEpisode | None = None,
) -> CleanEpisode:
    """The clean episode from ``obs`` (``act``: the victim's action on a clean reading), to
    its end or ``horizon`` steps, or until ``enough(totals so far)``; ``clean``: a
    cut-short one to play on (from where it stopped). ``env`` is left where it stopped."""
    if clean is None:
        clean, total, x = CleanEpisode(), 0.0, obs
    else:
        assert clean.resume is not None
        restore_env(env, clean.resume[0])
        total, x = clean.total, clean.resume[1]
    clean.resume = None
    while clean.length < horizon:
        clean.states.append(snapshot_env(env))
        clean.readings.append(x)
        x, reward, terminated, truncated, _ = env.step(act(x))
        total += float(reward)
        clean.totals.append(total)
        if terminated or truncated:
            break
        x = np.asarray(x)
        if enough is not None and enough(clean.totals):
            clean.resume = (snapshot_env(env), x)
            return clean
    clean.ended = True
    return clean


@dataclass
class _Walk:
    """One plan being played: where it stands, its budget left, its return so far, and the
    highest return it had after a step that did not end the episode (for the floor)."""

    order: int
    plan: Opening
    state: EnvSnapshot
    reading: np.ndarray
    step: int
    left: int
    total: float
    peak: float


def _ruled_out(peak: float, floor: float, bar: float) -> bool:
    """Whether a return that reached ``peak`` and can lose at most ``floor`` more stays above
    ``bar`` (the test the plain search applies step by step)."""
    return peak + floor - bar > 1e-9 * (1.0 + abs(bar))


def best_opening(
    env: gym.Env[Any, Any],
    obs: np.ndarray,
    act: Callable[[np.ndarray], Any],
    act_many: ActMany,
    *,
    left: int,
    plans: int,
    horizon: int,
    top: float,
    threshold: float,
    floor: float | None,
) -> Opening | None:
    """The opening plan whose return is lowest if it is below ``top`` (the lookahead's) by
    more than ``threshold``, its ``loss_per_frame`` set (the clean return less its, per
    frame of the budget); None if no plan is.

    ``obs``: the reading at the env's first state; ``act``: the victim's action on a clean
    reading; ``left``: the budget; ``plans``: P; ``floor``: the least reward the rest of an
    episode can add (None: not known). The clean episode is played only as far as the
    plans need: with a floor, once its return so far rules out every plan that starts
    later than step c, and it has gone on for (c + 1) P steps, every start but the first
    is past c whatever its length. ``env`` is left wherever the last step left it.
    """
    if plans <= 0 or not threshold < math.inf:
        return None
    bar = top - threshold
    enough = None if floor is None else _enough(plans, floor, bar)
    clean = play_clean(env, obs, act, horizon, enough)
    length = clean.length
    if length == 0:
        return None
    starts = sorted({k * length // plans for k in range(plans)}) if clean.ended else [0]
    openings = [Opening(t0, span) for t0 in starts for span in (left, None)]
    fork = threshold >= 0  # a burst and its to-the-end plan tie: the burst, tried first, wins
    got: list[float | None] = [None] * len(openings)
    active: list[_Walk] = []
    for order, plan in enumerate(openings):
        if fork and plan.span is None:
            continue  # forked off its burst when they part, if they do
        t0 = plan.start
        peak = max(clean.totals[:t0], default=-math.inf)
        total = clean.totals[t0 - 1] if t0 else 0.0
        state, reading = clean.states[t0], clean.readings[t0]
        active.append(_Walk(order, plan, state, reading, t0, left, total, peak))
    while active:
        bars = _bars(got, top, threshold)
        if floor is not None:
            for walk in active:
                if _ruled_out(walk.peak, floor, bars[walk.order]):
                    got[walk.order] = math.inf
            active = [w for w in active if got[w.order] is None]
        covering = [w.plan.covers(w.step, w.left) for w in active]
        readings = [w.reading for w in active] + [
            w.reading for w, c in zip(active, covering, strict=True) if c
        ]
        jams = [False] * len(active) + [True] * sum(covering)
        actions = list(act_many(readings, jams))
        jammed_actions = iter(actions[len(active) :])
        going_on: list[_Walk] = []
        for walk, covers, action in zip(active, covering, actions[: len(active)], strict=True):
            if covers:
                jammed = next(jammed_actions)
                if not np.array_equal(jammed, action):
                    action, walk.left = jammed, walk.left - 1
            restore_env(env, walk.state)
            x, reward, terminated, truncated, _ = env.step(action)
            walk.total += float(reward)
            walk.step += 1
            if terminated or truncated or walk.step >= horizon:
                got[walk.order] = walk.total
                continue
            walk.peak = max(walk.peak, walk.total)
            walk.state, walk.reading = snapshot_env(env), np.asarray(x)
            going_on.append(walk)
            plan = walk.plan
            parts = plan.span is not None and walk.step == plan.start + plan.span
            if fork and parts and walk.left > 0:  # the to-the-end plan jams on from here
                partner = Opening(plan.start, None)
                going_on.append(
                    _Walk(walk.order + 1, partner, walk.state, walk.reading, walk.step,
                          walk.left, walk.total, walk.peak)
                )  # fmt: skip
        active = going_on
    best: Opening | None = None
    for plan, value in zip(openings, got, strict=True):
        if value is not None and top - value > threshold:
            best, top = plan, value
    if best is not None:
        if not clean.ended:
            clean = play_clean(env, obs, act, horizon, clean=clean)
        best.loss_per_frame = (clean.total - top) / left
    return best


def _enough(plans: int, floor: float, bar: float) -> Callable[[list[float]], bool]:
    """Whether the clean episode's return so far (``totals``, after steps that did not end
    it) rules out every plan that does not start at step 0, however long the episode."""
    cut: list[int] = []  # the first step after which the return so far rules plans out

    def enough(totals: list[float]) -> bool:
        if not cut and _ruled_out(totals[-1], floor, bar):
            cut.append(len(totals) - 1)
        return bool(cut) and len(totals) >= (cut[0] + 1) * plans

    return enough


def _bars(got: Sequence[float | None], top: float, threshold: float) -> list[float]:
    """For each plan, a return that it must come out below to be chosen: the plain search's
    ``top - threshold`` when its turn comes is at most this (``top`` falls to a plan's
    return, or stays within ``threshold`` of it, as each plan before it is tried)."""
    bars, bound = [], top
    for value in got:
        bars.append(bound - threshold)
        if value is not None and value < math.inf:
            bound = min(bound, value + threshold)
    return bars
