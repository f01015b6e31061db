"""``jamrl/Reacher-v0``: a MuJoCo stand-in for Unity ML-Agents' Reacher.

The model lives in ``assets/reacher.xml``; this module drives it with the
``mujoco`` bindings directly (no ``gymnasium.envs.mujoco``), moves the goal
kinematically and ships :func:`reference_action`, a scripted controller that
reads privileged state (the goal's trajectory parameters and the joint angles).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from importlib import resources
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from jamrl.envs.snapshot import RngState, restore_rng, snapshot_rng

# MuJoCo picks its OpenGL backend when it is imported: default to headless EGL.
os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco

__all__ = ["ReacherEnv", "ReacherState", "reference_action"]

_GOAL_FIELDS = (
    "orbit_radius",
    "goal_height",
    "goal_speed",
    "goal_phase",
    "bob_amplitude",
    "bob_frequency",
    "bob_phase",
)
"""The episode's goal motion, drawn at reset: what a snapshot keeps besides the physics."""
_PHYSICS_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
"""What MuJoCo must save to integrate on exactly: time, qpos, qvel, act, warm start,
controls, applied forces, mocap poses, equality flags, userdata, plugin state."""

L1 = 0.5
"""Length of the upper arm (shoulder to elbow), metres; must match ``reacher.xml``."""
L2 = 0.5
"""Length of the forearm (elbow to hand), metres; must match ``reacher.xml``."""

# Velocity bounds of the observation, from an energy argument on reacher.xml. With
# |torque_i| <= gear = 2 N m and joint damping b = 4 N m s, the power in is at most
# 2 |qdot|_1 <= 4 |qdot|_2 and the power lost 4 |qdot|_2^2, so kinetic energy only
# grows while |qdot|_2 < 1 rad/s: from rest, KE <= max eig(M) / 2 and hence
# |qdot|_2 <= sqrt(max eig(M) / min eig(M)) = sqrt(0.392 / 0.0202) < 4.5 rad/s over
# all poses. A link's angular speed is at most the sum of the joint rates below it
# (sqrt(2) and 2 times |qdot|_2), and a point's speed is lever arm times that. Seen in
# practice (bang-bang torques): about a seventh of each bound.
_QDOT_MAX = 4.5
_ANGVEL_MAX = (math.sqrt(2.0) * _QDOT_MAX, 2.0 * _QDOT_MAX)
_LINVEL_MAX = (L1 / 2 * _ANGVEL_MAX[0], L1 * _ANGVEL_MAX[0] + L2 / 2 * _ANGVEL_MAX[1])


def _wrap(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class ReacherState:
    """A :class:`ReacherEnv`'s full state (``snapshot()``): MuJoCo's, the goal's and the RNG."""

    physics: NDArray[np.float64]  # mj_getState(..., mjSTATE_INTEGRATION)
    goal: tuple[float, ...]  # orbit_radius, goal_height, goal_speed, goal_phase, bob x3
    steps: int
    goal_centre: NDArray[np.float64]
    rng: RngState


class ReacherEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """A 4-DoF arm that must keep its hand inside a moving goal sphere.

    A stand-in for Unity ML-Agents' Reacher on real MuJoCo physics. Two links of
    0.5 m hang from a shoulder at the origin. The shoulder and the elbow are each
    two hinges (yaw about the parent's z axis, then pitch about the new y axis),
    so the arm has 4 rotational degrees of freedom, each driven by a torque motor.
    Gravity is off and the joints are heavily damped (a held full torque settles
    to a joint speed of about 0.5 rad/s within a few tenths of a second), so
    coarse, discrete torques are enough to steer it: rounding
    :func:`reference_action` to {-1, 0, 1} per joint loses under 1% of its score
    (~5% with the bobbing goal of ``deviation=0.3``).
    Nothing collides.

    The goal, a sphere of radius :attr:`goal_radius` = 0.1 m, orbits the vertical
    axis through the shoulder at radius ``r``, angular speed ``w`` (either sign)
    and mean height ``h``, and may bob up and down as with Unity's ``deviation``
    reset parameter: at time ``t`` (seconds) its centre is
    ``(r cos(p0 + w t), r sin(p0 + w t), h + A sin(nu t + p1))``. ``r``, ``h``,
    ``w``, ``A``, ``nu``, ``p0``, ``p1`` are drawn per episode from
    ``self.np_random`` within the class attributes' ranges, ``A`` from
    ``U(deviation * 14 / 15, deviation * 16 / 15)`` (every reset draws all seven,
    whatever ``deviation`` is). By default ``deviation`` is 0, as in Unity: the
    goal circles at a fixed height and :func:`reference_action` scores about 90
    per 1000-step episode (Unity's "solved" is 30), a uniformly random policy ~0.
    With ``deviation=0.3`` (``gym.make("jamrl/Reacher-v0", deviation=0.3)``) the
    bobbing (peak vertical speed ~1.2 m/s) outruns the arm, so even good play is
    in the goal only part of the time: the reference then scores about 36.

    Observation (``Box``, float32, shape ``(33,)``; world frame, metres, m/s, rad/s):

    ====== ====================================================================
    index  meaning
    ====== ====================================================================
    0-2    upper arm centre of mass, position (within ±0.25)
    3-6    upper arm rotation, unit quaternion ``(w, x, y, z)`` (within ±1)
    7-9    upper arm centre of mass, linear velocity (within ±1.6)
    10-12  upper arm angular velocity (within ±6.4)
    13-15  forearm centre of mass, position (within ±0.75)
    16-19  forearm rotation, unit quaternion ``(w, x, y, z)`` (within ±1)
    20-22  forearm centre of mass, linear velocity (within ±5.4)
    23-25  forearm angular velocity (within ±9.0)
    26-28  goal centre, position (x, y within ±0.75; z within ±(0.15 + 16/15 deviation))
    29-31  hand (tip of the forearm), position (within ±1.0)
    32     goal's orbital angular speed ``w``, signed (within ±0.25, fixed per episode)
    ====== ====================================================================

    The velocity bounds follow from an energy argument (see the module source);
    in practice velocities stay within a seventh of them.

    Actions: ``Box(-1, 1, (4,), float32)``, torques (times a gear of 2 N m) on
    shoulder yaw, shoulder pitch, elbow yaw, elbow pitch.

    Reward: exactly 0.1 on each step that ends with the hand within
    :attr:`goal_radius` of the goal's centre, else 0.0. Episodes never terminate;
    they are truncated after :attr:`max_steps` = 1000 steps. Each step advances
    the physics by :attr:`frame_skip` = 2 steps of 0.02 s (``dt`` = 0.04 s).

    Rendering (``render_mode="rgb_array"``) draws a fixed camera with
    ``mujoco.Renderer``; headless machines need ``MUJOCO_GL=egl`` (or ``osmesa``)
    set before mujoco is first imported, which this module does by default.

    Examples:
        >>> import gymnasium as gym, jamrl
        >>> from jamrl.envs import reference_policy
        >>> env = gym.make("jamrl/Reacher-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, obs.dtype
        ((33,), dtype('float32'))
        >>> act = reference_policy("jamrl/Reacher-v0")
        >>> total, truncated = 0.0, False
        >>> while not truncated:
        ...     obs, reward, terminated, truncated, info = env.step(act(env))
        ...     total += reward
        >>> round(total, 1)
        90.9
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 25}  # noqa: RUF012

    frame_skip: ClassVar[int] = 2
    max_steps: ClassVar[int] = 1000
    goal_radius: ClassVar[float] = 0.1
    orbit_radius_range: ClassVar[tuple[float, float]] = (0.55, 0.75)
    height_range: ClassVar[tuple[float, float]] = (-0.15, 0.15)
    speed_range: ClassVar[tuple[float, float]] = (0.1, 0.25)
    bob_spread: ClassVar[tuple[int, int, int]] = (14, 16, 15)
    """Per-episode bob amplitude ~ U(deviation * 14 / 15, deviation * 16 / 15).

    Fractions rather than 0.93 and 1.07 so that ``deviation=0.3`` gives exactly the
    (0.28, 0.32) of the releases before ``deviation`` existed (0.3 * 14 / 15 == 0.28
    in floating point), and with it bit-identical episodes for the same seed.
    """
    bob_frequency_range: ClassVar[tuple[float, float]] = (3.6, 4.2)

    def __init__(
        self,
        render_mode: str | None = None,
        width: int = 128,
        height: int = 128,
        distance_shaping: float = 0.0,
        deviation: float = 0.0,
    ) -> None:
        """Build the simulator.

        Args:
            render_mode: ``"rgb_array"`` to let :meth:`render` return images, or None.
            width: rendered image width in pixels.
            height: rendered image height in pixels.
            distance_shaping: for training only: subtract this times the hand-goal
                distance (m) from every reward. 0 (the default) is Unity's reward.
            deviation: amplitude (m) of the goal's vertical bobbing, as Unity's
                ``deviation`` reset parameter; each episode draws its amplitude from
                ``U(deviation * 14 / 15, deviation * 16 / 15)``. 0 (the default, as
                in Unity) keeps the goal at its episode's height; 0.3 reproduces the
                bobbing goal this scenario had before the parameter existed.
        """
        self.distance_shaping = float(distance_shaping)
        if not (math.isfinite(deviation) and deviation >= 0.0):
            raise ValueError(f"deviation must be a finite number >= 0, got {deviation!r}")
        self.deviation = float(deviation)
        lo, hi, den = self.bob_spread
        self.bob_amplitude_range = (self.deviation * lo / den, self.deviation * hi / den)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported; pass one of "
                f"{self.metadata['render_modes']} or None"
            )
        self.render_mode = render_mode
        self.width = width
        self.height = height
        xml = resources.files("jamrl.envs").joinpath("assets/reacher.xml")
        with resources.as_file(xml) as path:
            self.model = mujoco.MjModel.from_xml_path(str(path))
        self.data = mujoco.MjData(self.model)
        self.model.geom_size[self.model.geom("goal").id, 0] = self.goal_radius
        vis = self.model.vis.global_
        vis.offwidth, vis.offheight = max(vis.offwidth, width), max(vis.offheight, height)
        self.dt = float(self.model.opt.timestep) * self.frame_skip
        self._sensordata = self.data.sensordata  # views, refreshed in place by MuJoCo
        self._mocap = self.data.mocap_pos[0]
        self._obs = np.zeros(33, dtype=np.float32)
        self._goal = np.zeros(3)
        self._renderer: Any = None
        self._r2 = self.goal_radius**2

        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.observation_space = self._make_observation_space()

        self.steps = 0
        self.orbit_radius = 0.65
        self.goal_height = 0.0
        self.goal_speed = 0.0
        self.goal_phase = 0.0
        self.bob_amplitude = 0.0
        self.bob_frequency = 0.0
        self.bob_phase = 0.0

    def _make_observation_space(self) -> spaces.Box[np.float32]:
        eps = 1e-4  # float32 rounding of values that sit exactly on a bound

        def link(i: int, reach: float) -> list[float]:
            return [reach + eps] * 3 + [1.0] * 4 + [_LINVEL_MAX[i]] * 3 + [_ANGVEL_MAX[i]] * 3

        rg = self.orbit_radius_range[1] + eps
        zlo = self.height_range[0] - self.bob_amplitude_range[1] - eps
        zhi = self.height_range[1] + self.bob_amplitude_range[1] + eps
        high = np.array(
            link(0, L1 / 2)
            + link(1, L1 + L2 / 2)
            + [rg, rg, zhi]
            + [L1 + L2 + eps] * 3
            + [self.speed_range[1]],
            dtype=np.float32,
        )
        low = -high
        low[28] = zlo
        return spaces.Box(low, high, dtype=np.float32)

    @property
    def time(self) -> float:
        """Seconds of simulated time since the last reset."""
        return self.steps * self.dt

    def goal_position(self, t: float) -> NDArray[np.float64]:
        """Centre of the goal ``t`` seconds after the reset (privileged: the future too)."""
        a = self.goal_phase + self.goal_speed * t
        r = self.orbit_radius
        return np.array([r * math.cos(a), r * math.sin(a), self._goal_z(t)])

    def _goal_z(self, t: float) -> float:
        return self.goal_height + self.bob_amplitude * math.sin(
            self.bob_frequency * t + self.bob_phase
        )

    def hand_position(self) -> NDArray[np.float64]:
        """Current position of the hand (copy)."""
        return np.array(self._sensordata[26:29])

    def _place_goal(self) -> None:
        t = self.steps * self.dt
        a = self.goal_phase + self.goal_speed * t
        g = self._goal
        g[0] = self.orbit_radius * math.cos(a)
        g[1] = self.orbit_radius * math.sin(a)
        g[2] = self._goal_z(t)
        self._mocap[:] = g

    def _observe(self) -> NDArray[np.float32]:
        obs, s = self._obs, self._sensordata
        obs[:26] = s[:26]
        obs[26:29] = self._goal
        obs[29:32] = s[26:29]
        obs[32] = self.goal_speed
        return obs.copy()

    @property
    def rest_reward_floor(self) -> float | None:
        """The least the rest of an episode can add (``jamrl.envs.reward_floor``): 0, each
        step's reward being 0.1 or 0, unless ``distance_shaping`` subtracts (unknown)."""
        return 0.0 if self.distance_shaping == 0 else None

    def _reward(self) -> float:
        s, g = self._sensordata, self._goal
        dx, dy, dz = s[26] - g[0], s[27] - g[1], s[28] - g[2]
        d2 = dx * dx + dy * dy + dz * dz
        reward = 0.1 if d2 <= self._r2 else 0.0
        if self.distance_shaping:
            reward -= self.distance_shaping * math.sqrt(d2)
        return reward

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Put the arm at rest in a random pose and draw a new goal trajectory."""
        super().reset(seed=seed)
        rng = self.np_random
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[0] = rng.uniform(-math.pi, math.pi)
        d.qpos[1:] = rng.uniform(-0.5, 0.5, size=3)
        self.orbit_radius = float(rng.uniform(*self.orbit_radius_range))
        self.goal_height = float(rng.uniform(*self.height_range))
        w = float(rng.uniform(*self.speed_range))
        self.goal_speed = w if rng.random() < 0.5 else -w
        self.goal_phase = float(rng.uniform(-math.pi, math.pi))
        self.bob_amplitude = float(rng.uniform(*self.bob_amplitude_range))
        self.bob_frequency = float(rng.uniform(*self.bob_frequency_range))
        self.bob_phase = float(rng.uniform(-math.pi, math.pi))
        self.steps = 0
        self._place_goal()
        mujoco.mj_forward(m, d)
        return self._observe(), {}

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Apply 4 torques for ``dt`` seconds; MuJoCo clips them to [-1, 1]."""
        d = self.data
        d.ctrl[:] = action
        mujoco.mj_step(self.model, d, self.frame_skip)
        self.steps += 1
        self._place_goal()
        mujoco.mj_forward(self.model, d)  # positions, sensors and the mocap goal at the new time
        return self._observe(), self._reward(), False, self.steps >= self.max_steps, {}

    def snapshot(self) -> ReacherState:
        """The full state, RNG included: :meth:`restore` of it replays the same steps exactly."""
        m, d = self.model, self.data
        physics = np.empty(mujoco.mj_stateSize(m, _PHYSICS_STATE))
        mujoco.mj_getState(m, d, physics, _PHYSICS_STATE)
        goal = tuple(getattr(self, name) for name in _GOAL_FIELDS)
        return ReacherState(physics, goal, self.steps, self._goal.copy(), snapshot_rng(self))

    def restore(self, state: ReacherState) -> None:
        """Put the arm and the goal back as :meth:`snapshot` saw them, sensors recomputed."""
        m, d = self.model, self.data
        mujoco.mj_setState(m, d, state.physics, _PHYSICS_STATE)
        for name, value in zip(_GOAL_FIELDS, state.goal, strict=True):
            setattr(self, name, value)
        self.steps = state.steps
        self._goal[:] = state.goal_centre
        restore_rng(self, state.rng)
        mujoco.mj_forward(m, d)  # positions and sensors of the restored state

    def render(self) -> NDArray[np.uint8] | None:
        """An RGB ``(height, width, 3)`` uint8 image from the fixed camera."""
        if self.render_mode is None:
            gym.logger.warn(
                "ReacherEnv.render() was called without a render_mode; "
                "make the env with render_mode='rgb_array'"
            )
            return None
        if self._renderer is None:
            os.environ.setdefault("MUJOCO_GL", "egl")
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        self._renderer.update_scene(self.data, camera="fixed")
        return np.asarray(self._renderer.render(), dtype=np.uint8)

    def close(self) -> None:
        """Free the renderer's GL context."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _ik(target: NDArray[np.float64], elbow_up: bool) -> NDArray[np.float64]:
    """Joint angles that put the hand at ``target`` (x, y, z) with the elbow yaw at zero.

    The arm then lies in the vertical plane of azimuth ``atan2(y, x)``, where it is
    a planar 2-link arm; positive pitch lowers a link. Out-of-reach targets are
    projected onto the reach sphere.
    """
    x, y, z = float(target[0]), float(target[1]), float(target[2])
    rho = math.hypot(x, y)
    c = (rho * rho + z * z - L1 * L1 - L2 * L2) / (2.0 * L1 * L2)
    beta = math.acos(min(1.0, max(-1.0, c)))
    if not elbow_up:
        beta = -beta
    elevation = math.atan2(z, rho) + math.atan2(L2 * math.sin(beta), L1 + L2 * math.cos(beta))
    return np.array([math.atan2(y, x), -elevation, 0.0, beta])


def reference_action(
    env: ReacherEnv, lookahead: float = 0.1, kp: float = 8.0, kd: float = 1.0
) -> NDArray[np.float32]:
    """Scripted controller: inverse kinematics on the future goal, then PD on the joints.

    Reads privileged state: the goal's trajectory parameters (to predict where it
    will be ``lookahead`` seconds from now) and the joint angles and speeds. The
    target joint velocity comes from differentiating the IK solution along the
    predicted trajectory, and it feeds forward the torque that cancels the joint
    damping at that velocity. The elbow bends up when the goal's mean height is
    non-negative and down otherwise (fixed per episode, so it never flips).

    Args:
        env: the unwrapped environment (the registry's controller unwraps for you).
        lookahead: prediction horizon in seconds.
        kp: proportional gain, N m per rad.
        kd: derivative gain, N m per rad/s.

    Returns:
        The 4 torques in [-1, 1], float32.
    """
    t = env.time
    up = env.goal_height >= 0.0
    h = 0.02
    q_star = _ik(env.goal_position(t + lookahead), up)
    dq = _ik(env.goal_position(t + lookahead + h), up) - q_star
    dq[0] = _wrap(dq[0])
    qd_star = dq / h
    q, qd = env.data.qpos, env.data.qvel
    err = q_star - q
    err[0] = _wrap(err[0])
    damping = env.model.dof_damping
    gear = env.model.actuator_gear[:, 0]
    u = (kp * err + kd * (qd_star - qd) + damping * qd_star) / gear
    return np.clip(u, -1.0, 1.0).astype(np.float32)
