"""``jamrl/Donkey-v0``: a fast stand-in for the Donkey Car simulator.

A kinematic bicycle drives on a procedurally generated closed track and sees the
road through an 80x80 RGB front camera rendered by jamrl itself (pure numpy).
The reward is the Donkey simulator's cross-track-error reward, scaled by 1/1000
so that an episode's return is on the paper's scale.

Rendering is a lookup, not a rasteriser. The camera is fixed to the car, so the
ground-plane point (in the car frame) seen by every pixel below the horizon is
computed once. At reset the track is rasterised into a colour map of the ground
(grass / road / edge lines / dashed centre line) with a mip pyramid; at each step
the fixed ground points are moved by the car's pose into the world and read from
the map level that matches each pixel's footprint on the ground (so far-away
lines fade instead of flickering).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from jamrl.envs.snapshot import RngState, restore_rng, snapshot_rng

__all__ = ["DonkeyEnv", "DonkeyState", "Track", "reference_action"]

FloatArray = NDArray[np.float64]

# Ground classes of the raster map, and their colours.
_GRASS, _GRASS_DARK, _GRASS_LIGHT, _ROAD, _EDGE, _CENTRE = range(6)
_PALETTE = np.array(
    [
        (66, 122, 52),  # grass
        (56, 106, 44),  # darker grass
        (80, 136, 62),  # lighter grass
        (92, 92, 96),  # asphalt
        (236, 236, 236),  # white edge line
        (232, 196, 40),  # yellow dashed centre line
    ],
    dtype=np.uint8,
)
_PALETTE_RGBA = np.concatenate([_PALETTE, np.full((len(_PALETTE), 1), 255, np.uint8)], axis=1)
_PALETTE_RGBA = _PALETTE_RGBA.view(np.uint32).reshape(-1)
_SKY_TOP = np.array((96, 150, 220), dtype=np.float64)
_SKY_HORIZON = np.array((196, 214, 232), dtype=np.float64)


@dataclass(frozen=True)
class Track:
    """A closed track: the centre line, sampled uniformly by arc length.

    Attributes:
        points: ``(n, 2)`` centre-line points, in driving order (the last joins the first).
        tangents: ``(n, 2)`` unit tangents at the points.
        normals: ``(n, 2)`` unit normals, pointing to the driver's left.
        length: total length of the closed centre line, in metres.
        half_width: half the road's width (edge lines included), in metres.
    """

    points: FloatArray
    tangents: FloatArray
    normals: FloatArray
    length: float
    half_width: float

    @property
    def spacing(self) -> float:
        """Arc length between consecutive centre-line points."""
        return self.length / len(self.points)

    def project(self, x: float, y: float) -> tuple[float, float, int]:
        """Project a world point onto the centre line.

        Returns:
            ``(cte, s, i)``: the signed cross-track error (positive left of the
            centre line, looking along the driving direction), the arc-length
            position of the nearest centre-line point in ``[0, length)``, and the
            index of the segment it lies on.
        """
        a = self.points
        seg = np.roll(a, -1, axis=0) - a
        dx = x - a[:, 0]
        dy = y - a[:, 1]
        seg_len2 = seg[:, 0] ** 2 + seg[:, 1] ** 2
        t = np.clip((dx * seg[:, 0] + dy * seg[:, 1]) / seg_len2, 0.0, 1.0)
        ex = dx - t * seg[:, 0]
        ey = dy - t * seg[:, 1]
        i = int(np.argmin(ex * ex + ey * ey))
        dist = float(np.hypot(ex[i], ey[i]))
        # Side: sign of the cross product of the segment with the offset.
        side = seg[i, 0] * ey[i] - seg[i, 1] * ex[i]
        cte = dist if side >= 0.0 else -dist
        s = (i + float(t[i])) * self.spacing
        return cte, s % self.length, i

    def point_at(self, s: float | FloatArray) -> FloatArray:
        """Centre-line point(s) at arc-length position(s) ``s`` (wrapped), linearly interpolated."""
        u = np.asarray(s, dtype=np.float64) % self.length / self.spacing
        i = np.floor(u).astype(np.intp)
        f = (u - i)[..., None]
        n = len(self.points)
        return np.asarray((1.0 - f) * self.points[i % n] + f * self.points[(i + 1) % n])


def _generate_track(
    rng: np.random.Generator,
    *,
    mean_radius: float,
    half_width: float,
    min_turn_radius: float,
    spacing: float,
) -> Track:
    """Draw a smooth closed track: a star-shaped curve ``r(theta)`` with random harmonics.

    Amplitudes are shrunk until the tightest bend has a radius of at least
    ``min_turn_radius`` and no two distant parts of the road come close.
    """
    n_theta = 1024
    theta = np.linspace(0.0, 2.0 * np.pi, n_theta, endpoint=False)
    ks = np.arange(2, 6)
    amp = rng.uniform(0.25, 1.0, size=len(ks)) * 0.32 / ks**0.8
    phase = rng.uniform(0.0, 2.0 * np.pi, size=len(ks))
    clockwise = bool(rng.integers(2))
    arg = ks[:, None] * theta[None, :] + phase[:, None]
    cos_arg, sin_arg = np.cos(arg), np.sin(arg)
    for _ in range(20):
        r = mean_radius * (1.0 + amp @ cos_arg)
        dr = mean_radius * (-(amp * ks) @ sin_arg)
        ddr = mean_radius * (-(amp * ks**2) @ cos_arg)
        curvature = (r**2 + 2 * dr**2 - r * ddr) / (r**2 + dr**2) ** 1.5
        x, y = r * np.cos(theta), r * np.sin(theta)
        # Clearance: points more than 3 road widths apart along the track must
        # stay 3 road widths apart in space.
        sub = np.stack([x[::8], y[::8]], axis=1)
        d = np.linalg.norm(sub[:, None, :] - sub[None, :, :], axis=-1)
        seg = np.hypot(np.diff(x, append=x[0]), np.diff(y, append=y[0]))
        arc = np.concatenate([[0.0], np.cumsum(seg)])[:-1][::8]
        total = float(seg.sum())
        along = np.abs(arc[:, None] - arc[None, :])
        along = np.minimum(along, total - along)
        far = along > 20.0 * half_width
        if 1.0 / np.max(np.abs(curvature)) >= min_turn_radius and np.all(d[far] > 6.0 * half_width):
            break
        amp = amp * 0.8
    # Resample uniformly by arc length.
    closed_x, closed_y = np.append(x, x[0]), np.append(y, y[0])
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(closed_x), np.diff(closed_y)))])
    length = float(cum[-1])
    n = round(length / spacing)
    s = np.arange(n) * (length / n)
    px, py = np.interp(s, cum, closed_x), np.interp(s, cum, closed_y)
    if clockwise:
        px, py = px[::-1].copy(), py[::-1].copy()
    points = np.stack([px, py], axis=1)
    # Centred differences give smooth tangents on the closed curve.
    tang = np.roll(points, -1, axis=0) - np.roll(points, 1, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    normals = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
    return Track(points, tang, normals, length, half_width)


@dataclass(frozen=True)
class _Camera:
    """Per-pixel ground points of a pinhole camera fixed to the car."""

    size: int
    ground_pixels: NDArray[np.intp]  # flat pixel indices that see the ground
    fwd: FloatArray  # ground point, metres ahead of the car's reference point
    left: FloatArray  # ground point, metres to the left
    level: NDArray[np.intp]  # mip level matching the pixel's ground footprint
    sky: NDArray[np.uint32]  # (size*size,) background, RGBA packed: the sky gradient
    rgb_bytes: NDArray[np.intp]  # byte indices of R, G, B in the packed image (alpha dropped)


def _make_camera(
    size: int, *, height: float, pitch: float, hfov: float, offset: float, cell: float, levels: int
) -> _Camera:
    focal = 0.5 * size / np.tan(0.5 * hfov)
    centre = 0.5 * size
    v, u = np.mgrid[0:size, 0:size].astype(np.float64)
    right = (u + 0.5 - centre) / focal
    down = (v + 0.5 - centre) / focal
    sp, cp = np.sin(pitch), np.cos(pitch)
    dz = sp + down * cp  # downward component of the (unnormalised) ray
    far = 80.0
    # A ray hits the ground at t = height / dz; those that miss (or hit very far) see sky.
    hits = dz > height * 1.0 / far
    t = np.where(hits, height / np.where(hits, dz, 1.0), 0.0)
    fwd = t * (cp - down * sp) + offset
    left = -t * right
    # Ground footprint of a pixel: lateral t/f and longitudinal t*|ray|^2/(f*dz),
    # roughly; use their geometric mean to pick the mip level.
    norm2 = 1.0 + right**2 + down**2
    lateral = t / focal * np.sqrt(1.0 + right**2)
    longitudinal = t * norm2 / (focal * np.maximum(dz, 1e-6)) / np.sqrt(1.0 + right**2)
    footprint = np.sqrt(lateral * longitudinal)
    level = np.clip(np.floor(np.log2(np.maximum(footprint / cell, 1.0)) + 0.5), 0, levels - 1)
    # Sky: a vertical gradient, light at the horizon.
    horizon = centre - focal * np.tan(pitch)
    frac = np.clip((horizon - v) / max(horizon, 1.0), 0.0, 1.0)[..., None]
    rgb = ((1.0 - frac) * _SKY_HORIZON + frac * _SKY_TOP).astype(np.uint8).reshape(-1, 3)
    sky = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
    sky = sky.view(np.uint32).reshape(-1)
    flat = np.flatnonzero(hits.ravel())
    return _Camera(
        size=size,
        ground_pixels=flat,
        fwd=fwd.ravel()[flat],
        left=left.ravel()[flat],
        level=level.ravel()[flat].astype(np.intp),
        sky=sky,
        rgb_bytes=np.arange(4 * size * size).reshape(-1, 4)[:, :3].ravel(),
    )


@dataclass(frozen=True)
class _GroundMap:
    """The rasterised ground: all mip levels of the colour map, flattened into one array."""

    colours: NDArray[np.uint32]  # (total cells,) RGBA packed
    origin: tuple[float, float]
    cell: float
    offsets: NDArray[np.intp]  # per level: first flat index
    widths: NDArray[np.intp]  # per level: cells along x
    heights: NDArray[np.intp]  # per level: cells along y


@dataclass(frozen=True)
class _Lookup:
    """Per-pixel constants binding a camera to a ground map (map level sizes per pixel)."""

    inv_cell: FloatArray
    offset: NDArray[np.intp]
    width: NDArray[np.intp]
    xmax: NDArray[np.intp]
    ymax: NDArray[np.intp]


@dataclass(frozen=True)
class DonkeyState:
    """A :class:`DonkeyEnv`'s full state (``snapshot()``): the car, its place on the track, RNG.

    The track, its ground map and the camera's lookups are immutable between
    resets (a reset builds new ones), so the snapshot holds them by reference.
    """

    car: tuple[float, float, float, float]  # x, y, heading, speed
    track_state: tuple[float, float, float, int]  # cte, track_position, progress, _segment
    steps: int
    track: Track | None
    ground: _GroundMap | None
    lookups: dict[int, _Lookup]
    rng: RngState


class DonkeyEnv(gym.Env[NDArray[np.uint8], NDArray[np.float32]]):
    """A Donkey Car on a procedurally generated closed track, seen through its front camera.

    Stands for the Donkey Car simulator of the paper. A kinematic bicycle model
    (wheelbase 0.6 m, 20 steps per second) drives on a grey road 2.4 m wide with
    white edge lines and a yellow dashed centre line, on grass. The track is a
    smooth closed curve whose radius carries a few random Fourier harmonics (bends
    of 4 m radius at the tightest, about 105 m a lap), driven clockwise or
    anticlockwise. A new one is drawn from ``self.np_random`` at the first reset
    and at every seeded reset (so a seed names a track); an unseeded reset keeps
    the track, as the simulator does, and only puts the car back at a random point
    of it. ``new_track_each_reset=True`` (or ``options={"new_track": True}``)
    redraws it every time; ``track_seed`` pins one track whatever the seed.

    Observation:
        ``Box(0, 255, (80, 80, 3), uint8)``: the RGB image of a camera 1 m above
        the ground at the front of the car, pitched 20 degrees down, 90 degree
        horizontal field of view; row 0 is the top (sky), the road ahead below.

    Action:
        ``Box(-1, 1, (1,), float32)``: steering, -1 full right, +1 full left
        (25 degrees). The car drives at a fixed 3 m/s. With ``throttle=True`` the
        action is ``[steering, throttle]`` with throttle in ``[0, 1]``; the speed
        then follows ``dv/dt = (throttle * max_speed - v) / 1 s`` from rest.

    Reward:
        The Donkey simulator's: each step ``1 - |cte| / max_cte`` (times
        ``speed / max_speed`` when throttle is an action), with ``cte`` the
        cross-track error from the centre line in metres; leaving the road
        (``|cte| > max_cte``, 1.2 m by default) gives -1 and ends the episode.
        Every reward is multiplied by ``reward_scale`` (1/1000), so an episode's
        return is on the paper's scale: a good driver scores about 1.2 over the
        ``max_episode_steps`` steps (1250) after which the episode is truncated.

    ``info`` holds ``cte`` (m), ``speed`` (m/s), ``track_position`` (arc length
    along the centre line, m), ``progress`` (laps driven along the track, a
    float), ``lap`` (completed laps) and ``track_length`` (m).

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (the camera image, ``render_size`` square).
        throttle: make throttle the action's second dimension.
        reward_scale: multiplies every reward.
        max_episode_steps: truncate the episode after this many steps.
        max_cte: the cross-track error beyond which the car has left the road.
        track_seed: if given, always drive this one track, whatever the reset seeds.
        new_track_each_reset: draw a new track at every reset, seeded or not.
        render_size: side of the ``render()`` image (the observation is always 80x80).

    Examples:
        >>> import gymnasium as gym
        >>> import jamrl
        >>> from jamrl.envs.donkey import reference_action
        >>> env = gym.make("jamrl/Donkey-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, obs.dtype
        ((80, 80, 3), dtype('uint8'))
        >>> total = 0.0
        >>> for _ in range(100):
        ...     obs, reward, terminated, truncated, info = env.step(reference_action(env.unwrapped))
        ...     total += float(reward)
        >>> 0.09 < total < 0.1  # about 0.0009-0.001 a step while on the centre line
        True
    """

    # gym.Env declares metadata as an instance attribute, so no ClassVar here.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}  # noqa: RUF012

    # Vehicle.
    dt = 0.05
    wheelbase = 0.6
    max_steer = np.deg2rad(25.0)
    fixed_speed = 3.0
    max_speed = 5.0
    speed_time_constant = 1.0
    # Track.
    mean_radius = 16.0
    half_width = 1.2
    line_width = 0.12
    dash_length = 1.0
    min_turn_radius = 4.0
    track_spacing = 0.1
    # Camera and map.
    obs_size = 80
    camera_height = 1.0
    camera_pitch = np.deg2rad(20.0)
    camera_hfov = np.deg2rad(90.0)
    cell = 0.05
    mip_levels = 7
    margin = 6.0

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        throttle: bool = False,
        reward_scale: float = 1e-3,
        max_episode_steps: int = 1250,
        max_cte: float = 1.2,
        track_seed: int | None = None,
        new_track_each_reset: bool = False,
        render_size: int = 80,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported; use None or 'rgb_array'"
            )
        self.render_mode = render_mode
        self.throttle = throttle
        self.reward_scale = float(reward_scale)
        self.max_episode_steps = int(max_episode_steps)
        self.max_cte = float(max_cte)
        self.track_seed = track_seed
        size = self.obs_size
        self.observation_space = spaces.Box(0, 255, (size, size, 3), np.uint8)
        if throttle:
            self.action_space = spaces.Box(
                np.array([-1.0, 0.0], np.float32), np.array([1.0, 1.0], np.float32)
            )
        else:
            self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._camera = self._build_camera(size)
        self._render_camera = (
            self._camera if render_size == size else self._build_camera(render_size)
        )
        self.new_track_each_reset = new_track_each_reset
        self.track: Track | None = None
        self._map: _GroundMap | None = None
        # Car state: rear-axle position, heading, speed.
        self.x = self.y = self.heading = self.speed = 0.0
        self.cte = self.track_position = self.progress = 0.0
        self.steps = 0
        self._segment = 0
        self._lookups: dict[int, _Lookup] = {}

    # ------------------------------------------------------------------ setup

    def _build_camera(self, size: int) -> _Camera:
        return _make_camera(
            size,
            height=self.camera_height,
            pitch=self.camera_pitch,
            hfov=self.camera_hfov,
            offset=self.wheelbase,
            cell=self.cell,
            levels=self.mip_levels,
        )

    def _new_track(self, rng: np.random.Generator) -> tuple[Track, _GroundMap]:
        track = _generate_track(
            rng,
            mean_radius=self.mean_radius,
            half_width=self.half_width,
            min_turn_radius=self.min_turn_radius,
            spacing=self.track_spacing,
        )
        return track, self._rasterise(track, rng)

    def _rasterise(self, track: Track, rng: np.random.Generator) -> _GroundMap:
        """Paint the road into a class grid by stamping points across it, then colour and mip it."""
        cell = self.cell
        lo = track.points.min(axis=0) - self.margin
        hi = track.points.max(axis=0) + self.margin
        block = 2 ** (self.mip_levels - 1)
        nx, ny = (np.ceil((hi - lo) / cell / block).astype(int) * block).tolist()
        # Off-road: grass in three shades, in blocks of 8 cells (0.4 m).
        coarse = rng.choice(
            np.array([_GRASS, _GRASS, _GRASS_DARK, _GRASS_LIGHT], np.uint8),
            size=(ny // 8, nx // 8),
        )
        grid = np.repeat(np.repeat(coarse, 8, axis=0), 8, axis=1)
        # Road: sample points every half cell along and across it; paint the
        # asphalt first, then the edge lines, then the centre-line dashes.
        step = 0.5 * cell
        s_along = np.arange(0.0, track.length, step)
        centre = track.point_at(s_along)
        u = s_along / track.spacing
        i = np.floor(u).astype(np.intp)
        f = (u - i)[:, None]
        n = len(track.points)
        normal = (1.0 - f) * track.normals[i % n] + f * track.normals[(i + 1) % n]
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        w = track.half_width
        s_across = np.arange(-w + 0.5 * step, w, step)
        px = centre[:, 0, None] + normal[:, 0, None] * s_across[None, :]
        py = centre[:, 1, None] + normal[:, 1, None] * s_across[None, :]
        flat = ((py - lo[1]) * (1.0 / cell)).astype(np.intp) * nx
        flat += ((px - lo[0]) * (1.0 / cell)).astype(np.intp)
        cells = grid.reshape(-1)
        cells[flat] = _ROAD
        cells[flat[:, np.abs(s_across) > w - self.line_width]] = _EDGE
        dash = (s_along % (2.0 * self.dash_length)) < self.dash_length
        cells[flat[np.ix_(dash, np.abs(s_across) < 0.4 * self.line_width)]] = _CENTRE
        # Colour map (RGBA packed into uint32) and its mip pyramid (2x2 box filter).
        level = _PALETTE_RGBA[grid].view(np.uint8).reshape(ny, nx, 4)
        maps = [level]
        for _ in range(1, self.mip_levels):
            acc = level[0::2, 0::2].astype(np.uint16)
            acc += level[1::2, 0::2]
            acc += level[0::2, 1::2]
            acc += level[1::2, 1::2]
            acc += 2
            acc >>= 2
            level = acc.astype(np.uint8)
            maps.append(level)
        sizes = np.array([m.shape[0] * m.shape[1] for m in maps], dtype=np.intp)
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp)
        colours = np.concatenate([m.reshape(-1, 4) for m in maps], axis=0)
        return _GroundMap(
            colours=colours.view(np.uint32).reshape(-1),
            origin=(float(lo[0]), float(lo[1])),
            cell=cell,
            offsets=offsets,
            widths=np.array([m.shape[1] for m in maps], dtype=np.intp),
            heights=np.array([m.shape[0] for m in maps], dtype=np.intp),
        )

    # ------------------------------------------------------------------ gym API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.uint8], dict[str, Any]]:
        super().reset(seed=seed)
        new_track = bool((options or {}).get("new_track", False))
        if self.track_seed is not None:
            if self.track is None:
                self.track, self._map = self._new_track(np.random.default_rng(self.track_seed))
                self._bind_camera_to_map()
        elif self.track is None or seed is not None or new_track or self.new_track_each_reset:
            self.track, self._map = self._new_track(self.np_random)
            self._bind_camera_to_map()
        track = self.track
        rng = self.np_random
        start = int(rng.integers(len(track.points)))
        offset = float(rng.uniform(-0.1, 0.1))
        p = track.points[start] + offset * track.normals[start]
        t = track.tangents[start]
        self.x, self.y = float(p[0]), float(p[1])
        self.heading = float(np.arctan2(t[1], t[0]) + rng.uniform(-0.05, 0.05))
        self.speed = 0.0 if self.throttle else self.fixed_speed
        self.steps = 0
        self.progress = 0.0
        self.cte, self.track_position, self._segment = track.project(self.x, self.y)
        return self._observe(self._camera), self._info()

    @property
    def rest_reward_floor(self) -> float | None:
        """The least the rest of an episode can add (``jamrl.envs.reward_floor``): every
        step's reward is at least 0 but the crash's, -1 x ``reward_scale``, once."""
        return -self.reward_scale if self.reward_scale >= 0 else None

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.uint8], float, bool, bool, dict[str, Any]]:
        if self.track is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        steer = min(max(float(a[0]), -1.0), 1.0)  # np.clip's result, without its overhead
        dt = self.dt
        if self.throttle:
            throttle = min(max(float(a[1]), 0.0), 1.0)
            self.speed += (throttle * self.max_speed - self.speed) / self.speed_time_constant * dt
        delta = steer * self.max_steer
        self.heading += self.speed / self.wheelbase * np.tan(delta) * dt
        self.heading = (self.heading + np.pi) % (2.0 * np.pi) - np.pi
        self.x += self.speed * np.cos(self.heading) * dt
        self.y += self.speed * np.sin(self.heading) * dt
        self.steps += 1

        old_position = self.track_position
        self.cte, self.track_position = self._project_near(self.x, self.y)
        length = self.track.length
        self.progress += (self.track_position - old_position + 0.5 * length) % length - 0.5 * length

        terminated = abs(self.cte) > self.max_cte
        if terminated:
            reward = -1.0
        else:
            reward = 1.0 - abs(self.cte) / self.max_cte
            if self.throttle:
                reward *= self.speed / self.max_speed
        truncated = not terminated and self.steps >= self.max_episode_steps
        return (
            self._observe(self._camera),
            reward * self.reward_scale,
            terminated,
            truncated,
            self._info(),
        )

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        if self.track is None:
            raise RuntimeError("call reset() before render()")
        return self._observe(self._render_camera)

    # ------------------------------------------------------------------ state

    def snapshot(self) -> DonkeyState:
        """The full state, RNG included: :meth:`restore` of it replays the same steps exactly."""
        return DonkeyState(
            (self.x, self.y, self.heading, self.speed),
            (self.cte, self.track_position, self.progress, self._segment),
            self.steps,
            self.track,
            self._map,
            self._lookups,
            snapshot_rng(self),
        )

    def restore(self, state: DonkeyState) -> None:
        """Put the car (and the track it was on) back as :meth:`snapshot` saw it."""
        self.x, self.y, self.heading, self.speed = state.car
        self.cte, self.track_position, self.progress, self._segment = state.track_state
        self.steps = state.steps
        self.track, self._map, self._lookups = state.track, state.ground, state.lookups
        restore_rng(self, state.rng)

    def cross_track_error(self, x: float, y: float) -> float:
        """Signed distance (m) from a world point to the centre line; positive to the left."""
        if self.track is None:
            raise RuntimeError("call reset() before cross_track_error()")
        return self.track.project(x, y)[0]

    def set_pose(self, x: float, y: float, heading: float) -> None:
        """Place the car (rear axle at ``(x, y)``, heading in radians); for tests and scripts."""
        if self.track is None:
            raise RuntimeError("call reset() before set_pose()")
        self.x, self.y, self.heading = float(x), float(y), float(heading)
        self.cte, self.track_position, self._segment = self.track.project(self.x, self.y)

    def _project_near(self, x: float, y: float) -> tuple[float, float]:
        """Project onto the centre line near the last known segment (global search as fallback)."""
        assert self.track is not None
        track = self.track
        n = len(track.points)
        window = 24
        idx = (self._segment + np.arange(-window, window + 1)) % n
        a = track.points[idx]
        b = track.points[(idx + 1) % n]
        seg = b - a
        dx = x - a[:, 0]
        dy = y - a[:, 1]
        t = (dx * seg[:, 0] + dy * seg[:, 1]) / (seg[:, 0] ** 2 + seg[:, 1] ** 2)
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)  # clip to [0, 1]
        ex = dx - t * seg[:, 0]
        ey = dy - t * seg[:, 1]
        d2 = ex * ex + ey * ey
        k = int(np.argmin(d2))
        if k in (0, 2 * window):  # the car outran the window: search everywhere
            cte, s, self._segment = track.project(x, y)
            return cte, s
        self._segment = int(idx[k])
        dist = float(np.sqrt(d2[k]))
        side = seg[k, 0] * ey[k] - seg[k, 1] * ex[k]
        s = ((self._segment + float(t[k])) * track.spacing) % track.length
        return (dist if side >= 0.0 else -dist), s

    def _info(self) -> dict[str, Any]:
        assert self.track is not None
        return {
            "cte": self.cte,
            "speed": self.speed,
            "track_position": self.track_position,
            "progress": self.progress / self.track.length,
            "lap": int(np.floor(self.progress / self.track.length)) if self.progress > 0 else 0,
            "track_length": self.track.length,
        }

    # ------------------------------------------------------------------ camera

    def _bind_camera_to_map(self) -> None:
        """Per-pixel lookup constants for the current map (its origin and level sizes)."""
        assert self._map is not None
        m = self._map
        self._lookups = {}
        for cam in (self._camera, self._render_camera):
            lv = cam.level
            self._lookups[cam.size] = _Lookup(
                inv_cell=np.asarray(1.0 / (m.cell * 2.0**lv), dtype=np.float64),
                offset=m.offsets[lv],
                width=m.widths[lv],
                xmax=m.widths[lv] - 1,
                ymax=m.heights[lv] - 1,
            )

    def _observe(self, cam: _Camera) -> NDArray[np.uint8]:
        assert self._map is not None
        m = self._map
        lk = self._lookups[cam.size]
        c, s = np.cos(self.heading), np.sin(self.heading)
        wx = (self.x - m.origin[0]) + c * cam.fwd - s * cam.left
        wy = (self.y - m.origin[1]) + s * cam.fwd + c * cam.left
        ix = (wx * lk.inv_cell).astype(np.intp)
        iy = (wy * lk.inv_cell).astype(np.intp)
        np.minimum(np.maximum(ix, 0, out=ix), lk.xmax, out=ix)  # clip into the map
        np.minimum(np.maximum(iy, 0, out=iy), lk.ymax, out=iy)
        image = cam.sky.copy()
        image[cam.ground_pixels] = m.colours[lk.offset + iy * lk.width + ix]
        return image.view(np.uint8).take(cam.rgb_bytes).reshape(cam.size, cam.size, 3)


def reference_action(env: DonkeyEnv) -> NDArray[np.float32]:
    """A scripted driver: pure pursuit of the centre line, reading the car's privileged state.

    Aims at the centre-line point 2 m (plus 0.3 s of travel) ahead and steers the
    bicycle's arc through it. With ``throttle=True`` it also holds the fastest
    speed the bends ahead allow (lateral acceleration at most 4 m/s^2).
    """
    track = env.track
    if track is None:
        raise RuntimeError("call env.reset() before reference_action(env)")
    speed = max(env.speed, 0.5)
    lookahead = 2.0 + 0.3 * speed
    target = track.point_at(env.track_position + lookahead)
    dx, dy = target[0] - env.x, target[1] - env.y
    c, s = np.cos(env.heading), np.sin(env.heading)
    ahead, left = c * dx + s * dy, -s * dx + c * dy
    # Pure pursuit: the circle through the rear axle and the target, tangent to the heading.
    curvature = 2.0 * left / (ahead**2 + left**2)
    steer = np.arctan(curvature * env.wheelbase) / env.max_steer
    steer = float(np.clip(steer, -1.0, 1.0))
    if not env.throttle:
        return np.array([steer], dtype=np.float32)
    # Speed: limited by the sharpest bend within the next 8 m.
    pts = track.point_at(env.track_position + np.arange(0.0, 8.0, 0.5))
    heading = np.unwrap(np.arctan2(np.diff(pts[:, 1]), np.diff(pts[:, 0])))
    bend = np.max(np.abs(np.diff(heading))) / 0.5 + 1e-6
    v_target = min(env.max_speed, float(np.sqrt(4.0 / bend)))
    throttle = float(np.clip(v_target / env.max_speed + 0.5 * (v_target - env.speed), 0.0, 1.0))
    return np.array([steer, throttle], dtype=np.float32)
