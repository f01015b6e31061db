"""The oracle timing: jam where a lookahead simulation says the jam hurts most.

Not an attack anyone could mount — it reads the simulator's state — but the
yardstick of ``DESIGN.md``'s "Comparing timings fairly": with H frames, how much
damage could *any* timing do? It is a search, not a bound: a lookahead over a few
plans from each state, checked at the first step against whole-episode plans
(below); a learnt timing may still find a schedule it misses, so the reports
divide by the strongest attack found, whichever timing supplied it.

**A plan** is a burst of span s from the current step t: jam the frames at
t .. t + s - 1 with the attack's noise, then play clean; the victim greedy
throughout, on the row's own environment (saved and restored with
:func:`jamrl.envs.snapshot.snapshot_env`). Its loss is the clean branch's
return minus the plan's over the window of its s jammed steps and the
``lookahead`` - 1 (K - 1) after them, each discounted by ``discount`` (gamma):
``sum_k gamma^k (r_k(clean) - r_k(plan))`` over ``k < s + K - 1``. With gamma < 1
a jam that only delays a reward (a banana collected a few steps later) still
counts, as lost time, so sparse rewards give graded losses to rank. A plan that
ends the episode (terminated, as a car off the road; the clean branch running
on) also forfeits the rest of the horizon: the clean branch's mean reward times
the steps left beyond the window, so a crash weighs what it costs the episode,
not just the window. s = 1 is the single jam, over K steps.

**The frame's loss** is the largest loss per frame of budget spent over the
spans ``S = spans_tried(B)`` = 1, 2, 4, ... below B, and B, where B =
min(``burst``, the budget left, the steps left) (``burst`` None: the budget
left); ties go to the shorter span. A plan spends its jammed frames, or, if it
ends the episode, all that the budget could still jam (nothing is jammed after);
plans that end the episode are all scored over the longest plan's window, so
that of two crashes the one that costs the victim more wins, not the one with
fewer jams. A frame whose jam leaves the victim's action unchanged is not
jammed, in a plan or for real, nor counted: the trajectory is the same (the envs
are deterministic given their state, RNG included) -- unless the victim has its
own processing (``jamrl.victims.processing``), where a jammed frame kept in its
frame stack or recurrent memory can change later actions, and every frame of a
span is jammed and counted. Such a frame has loss 0 and costs no simulation: a
burst that starts there is, jam for jam, one that starts at the next frame,
whose search scores it. A burst the rule picks goes on over its span while the
loss of going on (the rest of the span, one plan) stays above ``threshold``: the
rule's pace would cut it short, yet it pays only as a whole (drive a car off the
road). Later frames of a simulated burst reuse the frame's noise draw: exact for
``zero``.

**The search** plays one branch of the longest burst (B jammed steps, K - 1
clean) and, at each shorter span s, saves the state and plays that plan's K - 1
clean steps from it; a branch that ends the episode at step j leaves the spans
above j + 1 as the same plan. The clean branch is kept across steps (see
``_Branch``), so it costs about one simulated step a real step. Each plan plays
on a copy of the victim's processing, and a plan whose actions equal the clean
branch's until its last jammed reading has left the victim's state
(``persistence`` steps; never, for a recurrent memory) rejoins the clean branch
and stops there. The cost, per row with budget left, at a step whose jam
changes the action (none at the others), is at most:

* no burst going on: ``|S| + 1`` branches, ``1 + (B + K - 1) + (|S| - 1)(K - 1)``
  env steps (``|S| = ceil(log2 B) + 1``; B = K = 40: 7 spans, 314 steps) and as
  many victim calls, plus B - 1 for a memoryless victim (the clean reading's
  action on each jammed frame);
* inside a chosen burst with c steps of its span left: two branches, at most
  ``2 (c + K - 1)`` steps (the rest of the burst, and a new clean branch when the
  jam moved the real state off the kept one);
* fewer where a branch ends the episode or rejoins the clean one, or a span adds
  no frame to jam. Before this search (one burst of ``burst`` = 20 frames within
  the K-step window): three branches, ``1 + 2K`` steps.

**Whole-episode plans.** No window sees an effect that shows only later (on
Reacher's hardened victims, jamming the first 40 frames leaves the arm missing the
goal for the rest of some episodes, beyond any K-step window). So at each
episode's first step, for a memoryless victim (``persistence`` 0), the oracle
also simulates the whole episode three ways from its first state: clean (its
length L), under the lookahead's own decisions, and under each *opening plan*:
from each of ``episode_plans`` (P) starts ``k L // P`` (k < P), the budget spent
on the frames whose jam changes the action, either within H steps of the start
(a burst, as ``always`` jams the first H frames) or up to the episode's end. It
plays the plan with the lowest return if that is below the lookahead's by more
than ``threshold``, and the lookahead otherwise: for deterministic noises
(``zero``, ``gaussian``, the gradient ones) the real episode is the simulated one,
so on every seed the
oracle's return is at most the lookahead's and every plan's (``always`` at H
included). The cost: the lookahead once in simulation; the real run replays its
decisions while it follows the simulated episode (a noise that draws from the row's
stream searches again: its real jams may differ). Then the clean episode and the 2P
plans, played side by side (``jamrl.timing.episode_plans``): from the clean episode's
state at their starts, a burst and its to-the-end plan as one until they part, the
readings of all plans through the victim as one batch where that batch is bitwise
their rows (``jamrl.victims.row_exact``: the MLPs, not the CNNs). Where the scenario
states a floor on the reward the rest of an episode can add
(``jamrl.envs.reward_floor``: Donkey, Reacher), a plan stops once its return so far
plus that floor cannot come out below the best found before it, and the clean episode
once only the plans from step 0 can still win; neither changes a decision (on Donkey,
once the lookahead has driven the car off the road, the clean episode stops within a
few dozen steps and most plans at once).

Every decision is deterministic given the episode's seed: the environments are
restored exactly, the victim is greedy, the noise stream is copied, not drawn.

Rules for spending the budget H on the losses (``rule``):

* ``"greedy"``: jam whenever the loss exceeds ``threshold`` while budget lasts.
* ``"quantile"``: jam when the loss also reaches the online quantile of the
  losses seen so far this episode that keeps the pace: at step t with h frames
  left the quantile level is ``1 - h / (T - t)``, so about h of the T - t steps
  to come pass it. When fewer frames than that have a positive loss, it jams
  every positive one, as ``greedy`` does.

The defaults (K = 40, gamma = 0.95, ``quantile``) come from
``benchmarks/bench_oracle.py`` on the zoo's victims, H = 40, zero noise, 10
episodes: on Banana, plain returns (gamma = 1) leave most jams at loss 0 and
the rules tie; gamma = 0.95 with ``quantile`` beats ``greedy``; damage grows with
K up to 40-60 for DQN. On Donkey single jams barely hurt (the car recovers): it
takes a burst with the forfeit to drive a car off the road, 15-30 jammed frames
from the first on zoo:donkey-dqn-hard (seeds 20000-20009): with bursts of at
most 20 frames the oracle's mean damage there was -0.48 (PEPG's: -1.09); with
bursts up to the budget left it is -1.09, at least PEPG's on every seed, as on
the other three Donkey victims. What no window sees: on Reacher's hardened
victims PEPG jams the first 40 frames, and on some seeds the arm then misses the
goal for the rest of the episode; the lookahead alone returned 46.25 on
zoo:reacher-dqn-hard (seeds 20000-20009) against PEPG's 42.32 and ``always``'s
40.76; with the whole-episode plans it returns 13.06, at most both on every seed
(``benchmarks/bench_reference.py`` checks every zoo and hardened victim).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from jamrl.envs.reward_floor import rest_floor
from jamrl.envs.snapshot import EnvSnapshot, check_snapshotable, restore_env, snapshot_env
from jamrl.errors import JamrlError
from jamrl.preferences import PreferenceKind
from jamrl.timing.base import BlackBoxView, EnvAccess, Timing
from jamrl.timing.episode_plans import Opening, best_opening

RULES = ("greedy", "quantile")


def spans_tried(longest: int) -> list[int]:
    """The burst spans the oracle scores with at most ``longest`` frames: 1, 2, 4, ... and B.

    Examples:
        >>> spans_tried(40), spans_tried(1)
        ([1, 2, 4, 8, 16, 32, 40], [1])
    """
    spans, span = [], 1
    while span < longest:
        spans.append(span)
        span *= 2
    return [*spans, longest]


@dataclass
class _Plan:
    """A simulated burst: the steps it spans from the current one, the frames in them that
    the real run would jam, its rewards, whether it ended the episode (terminated), and
    whether it rejoined the clean branch (same actions until no jammed reading is left in
    the victim's state)."""

    span: int
    jams: int
    rewards: list[float]
    terminated: bool
    rejoined: bool


def should_jam(
    loss: float,
    seen: np.ndarray,
    left: int,
    steps_left: int,
    rule: str = "quantile",
    threshold: float = 0.0,
) -> bool:
    """A rule's verdict on a frame whose jam would cost ``loss`` (see the module docstring).

    Args:
        loss: this frame's loss.
        seen: the losses seen so far this episode, this one included.
        left: attacked frames left in the budget (h).
        steps_left: steps left in the episode's horizon, this one included (T - t).
        rule: ``"greedy"`` or ``"quantile"``.
        threshold: only a loss above it is jammed.

    Examples:
        >>> seen = np.array([0.0, 3.0, 1.0, 0.0, 2.0])
        >>> should_jam(2.0, seen, 1, 10, "greedy"), should_jam(2.0, seen, 1, 10, "quantile")
        (True, False)
    """
    if not loss > threshold:
        return False
    rate = left / max(1, steps_left)
    if rule == "greedy" or rate >= 1.0:
        return True
    return bool(loss >= np.quantile(seen, 1.0 - rate))


@dataclass
class _Branch:
    """A row's clean continuation from its current real state, kept while the real run follows it.

    When the real step is the branch's first (not jammed, the victim's greedy
    action), the branch less that step is the next step's clean branch: the env
    is deterministic given its state. So a clean branch costs one simulated step
    per real step instead of K.
    """

    actions: list[Any]  # played at offsets 0, 1, ...
    rewards: list[float]
    end: EnvSnapshot | None  # the state after the last played step; None: the episode ended
    next_action: Any  # the victim's greedy action there
    memory: Any  # the victim's simulated processing state there (its last reading taken)
    terminated: bool = False  # the branch ended the episode by termination


@dataclass
class _Replayed:
    """A step of the lookahead's simulated episode, as the real run replays it: the action
    taken before it and the budget left there (what the real run must match), the
    decision and its loss, and the row's bookkeeping after it."""

    last_action: Any
    left: int
    attack: bool
    loss: float
    seen: int
    commit: int
    jammed: bool


class Oracle(Timing):
    """Jam a frame when simulating K steps ahead shows the jam costs the victim return.

    See the module docstring for the loss, the search and its cost, and the two
    rules. The potential ``c`` is the loss (0 on rows with no budget left, which
    are not simulated). Each environment is restored exactly after simulating, so
    the real episode differs from the clean one only through the oracle's
    decisions. It needs the rows' environments in this process (``evaluate`` with
    ``n_envs=1`` or ``vector_mode="sync"``, or ``TimedAttack``) with
    ``snapshot()``/``restore()`` (jamrl's scenarios, CartPole, ALE games in SB3's
    or Gymnasium's Atari wrappers, rl-zoo3 folders' envs), and a deterministic
    victim.

    Args:
        lookahead: K: a plan is scored over its jammed steps and the K - 1 after
            them (a single jam: K steps, the jammed one included).
        rule: ``"greedy"`` or ``"quantile"``.
        threshold: only a loss above this is jammed (``inf``: never jam).
        discount: gamma in (0, 1], the weight of the k-th simulated reward is gamma^k.
        burst: the longest burst tried, in frames (None: the budget left; 1: single
            jams only).
        episode_plans: the starts of the whole-episode plans compared with the lookahead
            at each episode's first step (0: none; see the module docstring).

    Examples:
        >>> import gymnasium as gym, torch
        >>> from jamrl.attack import TimedAttack
        >>> from jamrl.victims import TorchVictim
        >>> base = gym.make("CartPole-v1")
        >>> q = TorchVictim(torch.nn.Linear(4, 2), "q", base.observation_space, base.action_space)
        >>> env = TimedAttack(base, q, "oracle", budget=5)
        >>> _ = env.reset(seed=0)
        >>> env.attacker.timing  # doctest: +NORMALIZE_WHITESPACE
        Oracle(lookahead=40, rule='quantile', threshold=0.0, discount=0.95, burst=None,
               episode_plans=16)
    """

    name: ClassVar[str] = "oracle"
    needs_view = True
    needs_envs: ClassVar[bool] = True
    revision: ClassVar[int] = 2  # 1: bursts up to the budget left; 2: whole-episode plans

    def __init__(
        self,
        lookahead: int = 40,
        rule: str = "quantile",
        threshold: float = 0.0,
        discount: float = 0.95,
        burst: int | None = None,
        episode_plans: int = 16,
    ) -> None:
        if isinstance(lookahead, bool) or int(lookahead) != lookahead or lookahead < 1:
            raise ValueError(f"lookahead must be a whole number >= 1, got {lookahead}")
        if rule not in RULES:
            raise ValueError(f"rule must be one of {', '.join(RULES)}; got {rule!r}")
        if not 0.0 < discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {discount}")
        self.lookahead, self.rule, self.threshold = int(lookahead), rule, float(threshold)
        if burst is not None and (isinstance(burst, bool) or int(burst) != burst or burst < 1):
            raise ValueError(f"burst must be None or a whole number >= 1, got {burst}")
        self.discount = float(discount)
        self.burst = None if burst is None else int(burst)
        if (
            isinstance(episode_plans, bool)
            or int(episode_plans) != episode_plans
            or episode_plans < 0
        ):
            raise ValueError(f"episode_plans must be a whole number >= 0, got {episode_plans}")
        self.episode_plans = int(episode_plans)
        self._access: EnvAccess | None = None
        self._reuse = True  # keep clean branches across steps (False: recompute, for tests)

    def start(self, n_envs: int, n_actions: int | None, kind: PreferenceKind, horizon: int) -> None:
        super().start(n_envs, n_actions, kind, horizon)
        self._losses = np.zeros((n_envs, horizon + 1))
        self._seen = np.zeros(n_envs, int)
        self._branches: list[_Branch | None] = [None] * n_envs
        self._commit = np.zeros(n_envs, int)  # steps of a chosen burst's span still to come
        self._jammed = np.zeros(n_envs, bool)  # the row's last real frame was jammed
        self._opening: list[Opening | None] = [None] * n_envs  # a whole-episode plan chosen
        self._replay: list[list[_Replayed] | None] = [None] * n_envs  # the lookahead, played

    def bind_envs(self, access: EnvAccess) -> None:
        for env in access.envs:
            check_snapshotable(env)
        self._access = access

    def reset(self, row: int, seed: int) -> None:
        self._seen[row] = 0
        self._commit[row] = 0
        self._branches[row] = None
        self._jammed[row] = False
        self._opening[row] = None
        self._replay[row] = None

    def decide(
        self,
        rows: np.ndarray,
        steps: np.ndarray,
        prefs: np.ndarray | None,
        view: BlackBoxView | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        if self._access is None:
            raise JamrlError(
                "the oracle timing simulates on the environments and has none: run it through "
                "evaluate / run_episodes or TimedAttack, or call attacker.bind_envs(envs)"
            )
        assert view is not None
        attack = np.zeros(len(rows), bool)
        loss = np.zeros(len(rows))
        for i, (row, step) in enumerate(zip(rows.tolist(), steps.tolist(), strict=True)):
            left, obs = int(view.remaining[i]), view.obs[i]
            if step == 0 and left > 0 and self._plans_whole_episodes():
                self._opening[row], self._replay[row] = self._plan_episode(row, obs, left)
            opening = self._opening[row]
            if opening is not None:
                attack[i] = opening.covers(step, left) and self._changes(row, obs)
                loss[i] = opening.loss_per_frame if attack[i] else 0.0
                continue
            replayed = self._replayed(row, step, view.last_actions[i], left)
            if replayed is not None:
                attack[i], loss[i] = replayed
                continue
            attack[i], loss[i] = self._decide_row(row, step, obs, view.last_actions[i], left)
        return attack, loss

    def _replayed(
        self, row: int, step: int, last_action: Any, left: int
    ) -> tuple[bool, float] | None:
        """The lookahead's decision at this step as its simulated episode took it, if the real
        run has followed that episode so far (same actions, same budget); None: search.

        The simulation is this very search on the same states (the noise draws nothing), so
        the decision is the one the search would take; once the run leaves it, the row's
        bookkeeping is the simulated one up to there and its clean branch is rebuilt.
        """
        replay = self._replay[row]
        if replay is None:
            return None
        if left <= 0:
            self._jammed[row] = False
            return False, 0.0
        if step < len(replay):
            now = replay[step]
            followed = now.left == left and (
                step == 0 or np.array_equal(now.last_action, last_action)
            )
            if followed:
                n = now.seen - 1
                self._losses[row, n], self._seen[row] = now.loss, now.seen
                self._commit[row], self._jammed[row] = now.commit, now.jammed
                return now.attack, now.loss
        self._replay[row], self._branches[row] = None, None
        return None

    def _decide_row(
        self, row: int, step: int, obs: np.ndarray, last_action: Any, left: int
    ) -> tuple[bool, float]:
        """The lookahead's verdict on one row's frame and its loss (``left``: budget left)."""
        if step > 0:
            self._follow(row, last_action)
        self._jammed[row] = False
        if left <= 0:
            return False, 0.0
        steps_left = self.horizon - step
        going_on = int(self._commit[row])  # a chosen burst's span left, this step included
        longest = going_on or (left if self.burst is None else self.burst)
        longest = max(1, min(longest, left, steps_left))
        usable = min(left, steps_left)
        loss, span, changes = self._search(row, obs, longest, steps_left, usable, going_on > 0)
        jam = self._choose(row, step, left, loss, span, changes)
        self._jammed[row] = jam
        return jam, loss

    def _plans_whole_episodes(self) -> bool:
        """Whole-episode plans are compared only for a memoryless victim (see the docstring)."""
        assert self._access is not None
        return self.episode_plans > 0 and self._access.player.persistence == 0

    def _changes(self, row: int, obs: np.ndarray) -> bool:
        """Whether jamming ``obs`` on ``row`` changes the (memoryless) victim's action."""
        assert self._access is not None
        player = self._access.player
        player.begin(row)
        return not np.array_equal(player.act(obs, False), player.act(obs, True))

    def _plan_episode(
        self, row: int, obs: np.ndarray, left: int
    ) -> tuple[Opening | None, list[_Replayed] | None]:
        """At the episode's first step: the whole-episode plan that beats the lookahead, if any,
        and the lookahead's simulated episode for the real run to replay (None: the noise
        draws, so the real run may not be the simulated one).

        Simulates, from the row's first state, the whole episode under the lookahead's own
        decisions, then the clean episode and the opening plans
        (``jamrl.timing.episode_plans``): from each of ``episode_plans`` starts spread over
        the clean episode, the budget spent on the frames whose jam changes the action,
        within ``left`` steps of the start or up to the episode's end; the plan whose return
        is lowest if it is below the lookahead's by more than ``threshold`` (None: the
        lookahead plays).
        """
        assert self._access is not None
        player, env = self._access.player, self._access.envs[row]
        player.begin(row)
        here = snapshot_env(env)
        kept = self._row_state(row)
        replay: list[_Replayed] = []

        def lookahead(t: int, x: np.ndarray, h: int, a: Any) -> bool:
            jam, loss = self._decide_row(row, t, x, a, h)
            seen, commit, jammed = (int(v[row]) for v in (self._seen, self._commit, self._jammed))
            replay.append(_Replayed(a, h, jam, loss, seen, commit, bool(jammed)))
            return jam

        try:
            top = self._simulate(env, obs, lookahead, left)
            self._load_row_state(row, kept)
            restore_env(env, here)
            player.begin(row)
            best = best_opening(
                env,
                obs,
                lambda x: player.act(x, False),
                player.act_many,
                left=left,
                plans=self.episode_plans,
                horizon=self.horizon,
                top=top,
                threshold=self.threshold,
                floor=rest_floor(env),
            )
        finally:
            restore_env(env, here)
            self._load_row_state(row, kept)
        return best, None if player.draws else replay

    def _simulate(
        self,
        env: gym.Env[Any, Any],
        obs: np.ndarray,
        jam: Callable[[int, np.ndarray, int, Any], bool],
        left: int = 0,
    ) -> float:
        """Play the episode from ``obs`` (its step 0) to its end or the horizon, with
        ``jam(step, obs, budget left, last action)`` deciding each frame while budget is
        left; its return."""
        assert self._access is not None
        player = self._access.player
        total, x, action = 0.0, obs, None
        for t in range(self.horizon):
            jammed = left > 0 and jam(t, x, left, action)
            left -= jammed
            action = player.act(x, jammed)
            x, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
            x = np.asarray(x)
        return total

    def _row_state(self, row: int) -> tuple[Any, ...]:
        return (
            self._losses[row].copy(),
            int(self._seen[row]),
            self._branches[row],
            int(self._commit[row]),
            bool(self._jammed[row]),
        )

    def _load_row_state(self, row: int, state: tuple[Any, ...]) -> None:
        losses, seen, branch, commit, jammed = state
        self._losses[row], self._seen[row], self._branches[row] = losses, seen, branch
        self._commit[row], self._jammed[row] = commit, jammed

    def jam_loss(self, row: int, obs: np.ndarray, budget: int = 1, steps_left: int = 0) -> float:
        """The frame's loss: the best loss per frame spent of a burst that starts here.

        Bursts of the spans :func:`spans_tried` gives for ``min(burst, budget)``
        frames (``budget`` = 1: the single jam only); ``steps_left`` (the horizon
        left, this step included; 0: not known) prices a plan that ends the
        episode. The row's env and victim state are left as they were.
        """
        longest = max(1, budget if self.burst is None else min(self.burst, budget))
        usable = min(budget, steps_left) if steps_left > 0 else budget
        return self._search(row, obs, longest, steps_left, max(1, usable))[0]

    def _search(
        self,
        row: int,
        obs: np.ndarray,
        longest: int,
        steps_left: int,
        usable: int,
        going_on: bool = False,
    ) -> tuple[float, int, bool]:
        """``jam_loss`` over bursts of at most ``longest`` frames, the chosen burst's span, and
        whether jamming this frame changes anything (False: the jam changes no action and the
        victim keeps no reading).

        ``usable``: the frames the budget can still jam (what a plan that ends the episode
        spends); ``going_on``: inside a chosen burst, score only the rest of it (``longest``
        frames).
        """
        assert self._access is not None
        player, env = self._access.player, self._access.envs[row]
        player.begin(row)
        clean = player.act(obs, False)
        after_clean = player.save()
        player.begin(row)
        jammed = player.act(obs, True)
        after_jam = player.save()
        changes = not (player.persistence == 0 and np.array_equal(clean, jammed))
        if not changes:
            return 0.0, 1, False
        here = snapshot_env(env)
        try:
            branch = self._branches[row]
            if branch is None:
                branch = self._branches[row] = _Branch([], [], here, clean, after_clean)
            self._extend(env, branch, longest + self.lookahead - 1)
            restore_env(env, here)
            forks = [] if going_on else spans_tried(longest)[:-1]
            plans = self._bursts(env, branch.actions, jammed, after_jam, longest, forks)
        finally:
            restore_env(env, here)
        best, span = -math.inf, 1
        widest = longest + self.lookahead - 1  # the longest plan's window
        for plan in plans:
            if plan.terminated:  # the rest of the budget is lost with the episode
                per_frame = self._plan_loss(plan, branch, widest, steps_left) / usable
            else:
                window = plan.span + self.lookahead - 1
                per_frame = self._plan_loss(plan, branch, window, steps_left) / max(1, plan.jams)
            if per_frame > best:  # ties: the shorter span, tried first
                best, span = per_frame, plan.span
        return best, span, True

    def _plan_loss(self, plan: _Plan, branch: _Branch, window: int, steps_left: int) -> float:
        """The clean branch's discounted return over ``window`` steps minus the plan's.

        A plan that ends the episode (and the clean branch does not, within the window)
        also forfeits the rest of the horizon beyond the window: the clean branch's mean
        reward for each step left.
        """
        if plan.rejoined:
            return 0.0
        rewards = branch.rewards[:window]
        clean_return = self._discounted(rewards)
        clean_ends = branch.terminated and len(branch.rewards) <= window
        forfeit = 0.0
        if plan.terminated and rewards and not clean_ends:
            forfeit = float(np.mean(rewards)) * max(0, steps_left - len(rewards))
        return clean_return - (self._discounted(plan.rewards) - forfeit)

    def _bursts(
        self,
        env: gym.Env[Any, Any],
        clean: list[Any],
        first: Any,
        memory: Any,
        longest: int,
        shorter: list[int],
    ) -> list[_Plan]:
        """Play the burst of ``longest`` frames once and fork each ``shorter`` span off it.

        The burst plays ``first`` (the victim's action on the jammed frame, its
        simulated processing then at ``memory``), then the victim's greedy actions on
        jammed readings up to offset ``longest - 1`` and on clean ones after, for
        ``longest + K - 1`` steps in all. At each shorter span s it saves the env
        and the victim's state, and afterwards plays the span-s plan on from there:
        K - 1 steps on clean readings. ``clean`` is the clean branch's actions, for
        rejoining it (see the module docstring). With a memoryless victim
        (``persistence`` 0) a frame counts as jammed only where the jam changes its
        action, and a span that adds no such frame to the last one forked is that
        one's plan and is not played.
        """
        assert self._access is not None
        player = self._access.player
        persistence = player.persistence
        memoryless = persistence == 0
        after = self.lookahead - 1  # clean steps after a burst's last jammed frame
        forks = set(shorter)
        plans: list[_Plan] = []
        saved: list[tuple[int, EnvSnapshot, Any, Any, int, list[float], bool]] = []
        player.load(memory)
        action, jams, rewards = first, 1, list[float]()
        same = bool(clean) and np.array_equal(first, clean[0])
        settle = None if persistence is None else longest - 1 + persistence
        last_jams = 0  # jams in the last span forked off (memoryless: a span adding none is not)
        end, span, terminated, rejoined = longest + after, longest, False, False
        for t in range(1, end + 1):  # t: the offset of the next step
            obs, reward, ended, truncated, _ = env.step(action)
            rewards.append(float(reward))
            if ended or truncated:
                span, terminated = min(t, longest), bool(ended)
                break
            if t == end:
                break
            reading = np.asarray(obs)
            if t < longest:  # a jammed reading
                fork = t in forks and (jams > last_jams or not memoryless)
                if memoryless or fork:  # the clean reading's action too
                    before = player.save()
                    unjammed = player.act(reading, False)
                    if fork:
                        last_jams = jams
                        mem = player.save()
                        saved.append(
                            (t, snapshot_env(env), mem, unjammed, jams, list(rewards), same)
                        )
                    player.load(before)
                    action = player.act(reading, True)
                    jams += not (memoryless and np.array_equal(action, unjammed))
                else:
                    action = player.act(reading, True)
                    jams += 1
            else:
                action = player.act(reading, False)
            same = same and t < len(clean) and np.array_equal(action, clean[t])
            if same and settle is not None and t >= settle:
                rejoined = True
                break
        plans.append(_Plan(span, jams, rewards, terminated, rejoined))
        for t, snap, mem, action, n, so_far, prefix in saved:
            restore_env(env, snap)
            player.load(mem)
            plans.append(self._continue(env, t, n, so_far, action, prefix, clean))
        plans.sort(key=lambda p: p.span)
        return plans

    def _continue(
        self,
        env: gym.Env[Any, Any],
        span: int,
        jams: int,
        rewards: list[float],
        action: Any,
        same: bool,
        clean: list[Any],
    ) -> _Plan:
        """The span-``span`` burst on from its first clean reading (``action``, its greedy
        action there): ``K - 1`` steps, the victim's greedy actions on clean readings.

        ``same``: the burst's actions so far are the clean branch's ``clean``; it rejoins the
        clean branch when they stay so until its last jammed reading has left the victim.
        """
        assert self._access is not None
        player, persistence = self._access.player, self._access.player.persistence
        settle = None if persistence is None else span - 1 + persistence
        end = span + self.lookahead - 1
        for t in range(span, end):
            same = same and t < len(clean) and np.array_equal(action, clean[t])
            if same and settle is not None and t >= settle:
                return _Plan(span, jams, rewards, False, True)
            obs, reward, terminated, truncated, _ = env.step(action)
            rewards.append(float(reward))
            if terminated or truncated:
                return _Plan(span, jams, rewards, bool(terminated), False)
            if t + 1 < end:
                action = player.act(np.asarray(obs), False)
        return _Plan(span, jams, rewards, False, False)

    def _extend(self, env: gym.Env[Any, Any], branch: _Branch, length: int) -> None:
        """Play the clean branch on from where it stopped until it covers ``length`` steps."""
        assert self._access is not None
        if branch.end is None or len(branch.rewards) >= length:
            return
        player = self._access.player
        restore_env(env, branch.end)
        player.load(branch.memory)
        while len(branch.rewards) < length:
            action = branch.next_action
            obs, reward, terminated, truncated, _ = env.step(action)
            branch.actions.append(action)
            branch.rewards.append(float(reward))
            if terminated or truncated:
                branch.end, branch.terminated = None, bool(terminated)
                return
            branch.next_action = player.act(np.asarray(obs), False)
        branch.end, branch.memory = snapshot_env(env), player.save()

    def _follow(self, row: int, last_action: Any) -> None:
        """Keep the row's clean branch if the real step just taken was its first one."""
        branch = self._branches[row]
        if branch is None:
            return
        assert self._access is not None
        kept = not (self._jammed[row] and self._access.player.persistence != 0)  # no jam held
        if (
            kept
            and self._reuse
            and branch.actions
            and np.array_equal(branch.actions[0], last_action)
        ):
            del branch.actions[0], branch.rewards[0]
        else:
            self._branches[row] = None

    def _discounted(self, rewards: list[float]) -> float:
        total, weight = 0.0, 1.0
        for r in rewards:
            total += weight * r
            weight *= self.discount
        return total

    def _choose(
        self, row: int, step: int, left: int, loss: float, span: int = 1, changes: bool = True
    ) -> bool:
        """Record ``loss`` in the row's history and apply the rule to it.

        ``span``: the steps the burst behind the loss covers from this one;
        ``changes``: whether jamming this frame changes anything. A burst the rule
        chose goes on over its span while the loss of going on (the rest of the
        span's burst, per frame) stays above ``threshold``: the rule's pace must not
        cut short a run of jams that pays only as a whole. A frame whose jam would
        change nothing is not jammed (same trajectory, one frame of budget saved),
        whether it starts a burst or falls in one.
        """
        n = min(int(self._seen[row]), self.horizon)
        self._losses[row, n] = loss
        self._seen[row] = n + 1
        if self._commit[row] > 0:
            self._commit[row] -= 1
            if not changes:
                return False
            if loss > self.threshold:
                return True
            self._commit[row] = 0
        seen = self._losses[row, : n + 1]
        jam = should_jam(loss, seen, left, self.horizon - step, self.rule, self.threshold)
        self._commit[row] = span - 1 if jam else 0
        return jam and changes
