"""Tests for jamrl.noise: every pattern stays in the space; each does what it says."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from jamrl.errors import JamrlError, VictimError
from jamrl.noise import (
    NOISES,
    FGSMNoise,
    GaussianNoise,
    MADNoise,
    PGDNoise,
    ShuffleNoise,
    UniformNoise,
    make_noise,
    to_space,
)
from jamrl.victims.adapt import as_victim
from jamrl.victims.torch_modules import TorchVictim

VECTOR = gym.spaces.Box(
    np.array([-1.0, -2.0, 0.0, -10.0, 5.0, -0.5], np.float32),
    np.array([1.0, 2.0, 3.0, 10.0, 6.0, 0.5], np.float32),
    dtype=np.float32,
)
IMAGE = gym.spaces.Box(0, 255, (16, 18, 3), np.uint8)  # pixels: both sides >= 16
SPACES = {"vector": VECTOR, "image": IMAGE}


def sample(space: gym.spaces.Box, n: int, seed: int) -> np.ndarray:
    """``n`` observations inside ``space``, with some entries exactly on the bounds."""
    rng = np.random.default_rng(seed)
    if space.dtype == np.uint8:
        x = rng.integers(0, 256, (n, *space.shape)).astype(np.uint8)
        x.reshape(n, -1)[:, :2] = [0, 255]
        return x
    u = rng.uniform(size=(n, *space.shape))
    x = (space.low + u * (space.high - space.low)).astype(space.dtype)
    x[0] = space.low
    return x


def victim_for(space: gym.spaces.Box, linear_victim, kind: str = "q") -> TorchVictim:
    scale = 1 / 255 if space.dtype == np.uint8 else 1.0
    return linear_victim(space, n_actions=3, kind=kind, seed=3, scale=scale)


def cross_entropy(victim: TorchVictim, obs: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-row CE of softmax(prefs) against ``target``, in float64 with log1p (no cancellation)."""
    module = victim.module
    with torch.no_grad():
        x = torch.as_tensor(obs, dtype=torch.float64)
        z = module.double()(x).numpy()
        module.float()
    if victim.kind == "policy":
        z = z - z.max(axis=-1, keepdims=True)
    zy = np.take_along_axis(z, target[:, None], axis=1)
    others = np.exp(z - zy)
    others[np.arange(len(z)), target] = 0.0
    return np.log1p(others.sum(axis=-1))


def in_space(x: np.ndarray, space: gym.spaces.Box) -> bool:
    return all(space.contains(row) for row in x)


# --- every noise, every space ---------------------------------------------------------------


@pytest.mark.parametrize("space_name", list(SPACES))
@pytest.mark.parametrize("name", list(NOISES))
@settings(max_examples=15)
@given(n=st.integers(1, 4), seed=st.integers(0, 2**31))
def test_every_noise_stays_in_space_with_dtype_and_shape(name, space_name, n, seed, linear_victim):
    space = SPACES[space_name]
    obs = sample(space, n, seed)
    before = obs.copy()
    out = make_noise(name)(
        obs, space, np.random.default_rng(seed), victim_for(space, linear_victim)
    )
    assert out.shape == obs.shape
    assert out.dtype == space.dtype
    assert in_space(out, space)
    np.testing.assert_array_equal(obs, before)  # the input is not modified


@pytest.mark.parametrize("name", list(NOISES))
def test_every_noise_changes_something(name, linear_victim):
    space = gym.spaces.Box(-5, 5, (6,), np.float32)
    obs = np.array([[1.0, -1.0, 2.0, 0.0, 0.5, 3.0]], np.float32)
    out = make_noise(name)(obs, space, np.random.default_rng(0), victim_for(space, linear_victim))
    assert not np.array_equal(out, obs)


# --- zero -----------------------------------------------------------------------------------


def test_zero_reads_zero_clipped_into_the_space():
    obs = sample(VECTOR, 3, 0)
    out = make_noise("zero")(obs, VECTOR, np.random.default_rng(0))
    np.testing.assert_array_equal(out, np.tile([0, 0, 0, 0, 5, 0], (3, 1)))  # [5, 6] holds no 0
    img = sample(IMAGE, 2, 0)
    assert not make_noise("zero")(img, IMAGE, np.random.default_rng(0)).any()


# --- gaussian -------------------------------------------------------------------------------


def test_gaussian_blurs_vectors_along_features_not_across_the_batch():
    space = gym.spaces.Box(-10, 10, (9,), np.float32)
    obs = np.zeros((3, 9), np.float32)
    obs[0, 4] = 1.0
    obs[2] = 2.5  # constant row
    out = GaussianNoise(sigma=1.0)(obs, space, np.random.default_rng(0))
    row = out[0]
    assert 0 < row[4] < 1
    assert row[3] == pytest.approx(row[5]) and row[3] > 0  # symmetric spread to neighbours
    assert row[3] > row[2] > row[1] > 0
    assert row.sum() == pytest.approx(1.0, abs=1e-4)  # the filter conserves mass
    assert row[4] == pytest.approx(0.3989, abs=1e-3)  # the sigma=1 kernel's centre weight
    np.testing.assert_array_equal(out[1], 0)  # rows do not leak into each other
    np.testing.assert_allclose(out[2], 2.5, atol=1e-6)  # a constant is unchanged


def test_gaussian_wider_sigma_blurs_more():
    space = gym.spaces.Box(-10, 10, (15,), np.float32)
    obs = np.zeros((1, 15), np.float32)
    obs[0, 7] = 1.0
    narrow = GaussianNoise(sigma=0.5)(obs, space, np.random.default_rng(0))
    wide = GaussianNoise(sigma=3.0)(obs, space, np.random.default_rng(0))
    assert wide[0, 7] < narrow[0, 7]
    assert wide[0, 3] > narrow[0, 3]


def test_gaussian_blurs_images_spatially_without_mixing_channels():
    space = gym.spaces.Box(0, 255, (9, 9, 3), np.uint8)
    obs = np.zeros((2, 9, 9, 3), np.uint8)
    obs[0, 4, 4, 1] = 255  # one bright pixel in the green channel of image 0
    obs[1, :, :, 2] = 100  # image 1: a flat blue plane
    out = GaussianNoise(sigma=1.0)(obs, space, np.random.default_rng(0))
    assert out.dtype == np.uint8
    green = out[0, :, :, 1].astype(int)
    assert 0 < green[4, 4] < 255
    neighbours = [green[3, 4], green[5, 4], green[4, 3], green[4, 5]]
    assert len(set(neighbours)) == 1 and neighbours[0] > 0  # isotropic, both axes
    assert green[3, 3] > 0  # diagonal: the blur is 2-D, not 1-D
    assert not out[0, :, :, 0].any() and not out[0, :, :, 2].any()  # channels not mixed
    np.testing.assert_array_equal(out[1, :, :, 2], 100)  # flat stays flat
    assert not out[1, :, :, :2].any()


@pytest.mark.parametrize("axes", [None, (1, 2)])
def test_gaussian_blurs_a_channel_first_stack_over_h_and_w_only(axes):
    space = gym.spaces.Box(0, 255, (4, 9, 11), np.uint8)  # 4 stacked frames
    obs = np.zeros((1, 4, 9, 11), np.uint8)
    obs[0, 1, 4, 5] = 255  # one bright pixel in frame 1
    out = GaussianNoise(sigma=1.0)(obs, space, np.random.default_rng(0), axes=axes)
    frame = out[0, 1].astype(int)
    assert 0 < frame[4, 5] < 255
    assert frame[3, 5] > 0 and frame[4, 4] > 0 and frame[4, 6] > 0  # rows and columns
    assert frame[3, 5] == frame[5, 5] and frame[4, 4] == frame[4, 6]
    assert not out[0, [0, 2, 3]].any()  # never across stacked frames


def test_gaussian_follows_the_axes_it_is_given():
    space = gym.spaces.Box(0, 255, (9, 9, 3), np.uint8)
    obs = np.zeros((1, 9, 9, 3), np.uint8)
    obs[0, 4, 4, 1] = 255
    guessed = GaussianNoise(sigma=1.0)(obs, space, np.random.default_rng(0))
    given = GaussianNoise(sigma=1.0)(obs, space, np.random.default_rng(0), axes=(0, 1))
    np.testing.assert_array_equal(guessed, given)
    across = GaussianNoise(sigma=1.0)(obs, space, np.random.default_rng(0), axes=(1, 2))
    assert across[0, 4, 4, 0] > 0  # told the channels are spatial, it blurs them


# --- shuffle --------------------------------------------------------------------------------


def test_shuffle_of_a_channel_first_stack_keeps_each_pixel_column_of_frames():
    space = gym.spaces.Box(0, 255, (3, 4, 5), np.uint8)
    obs = np.arange(60, dtype=np.uint8).reshape(1, 3, 4, 5)
    out = ShuffleNoise()(obs, space, np.random.default_rng(0))
    pixels = {tuple(obs[0, :, i, j]) for i in range(4) for j in range(5)}
    assert {tuple(out[0, :, i, j]) for i in range(4) for j in range(5)} == pixels
    assert not np.array_equal(out, obs)


def test_shuffle_permutes_vectors():
    space = gym.spaces.Box(-10, 10, (8,), np.float32)
    rng = np.random.default_rng(0)
    obs = np.tile(np.arange(8, dtype=np.float32), (5, 1))
    out = ShuffleNoise()(obs, space, rng)
    for row in out:
        np.testing.assert_array_equal(np.sort(row), np.arange(8))
    assert not np.array_equal(out[0], obs[0])
    assert len({tuple(r) for r in out}) > 1  # each row draws its own permutation


def test_shuffle_permutes_image_pixels_and_keeps_channels_together():
    space = gym.spaces.Box(0, 255, (4, 5, 3), np.uint8)
    rng = np.random.default_rng(1)
    obs = rng.integers(0, 256, (2, 4, 5, 3), dtype=np.uint8)
    out = ShuffleNoise()(obs, space, rng)
    for before, after in zip(obs, out, strict=True):
        pixels_before = sorted(map(tuple, before.reshape(-1, 3)))
        pixels_after = sorted(map(tuple, after.reshape(-1, 3)))
        assert pixels_before == pixels_after
        assert not np.array_equal(before, after)


def test_rng_noises_are_reproducible_and_seed_dependent():
    space = gym.spaces.Box(-10, 10, (8,), np.float32)
    obs = np.tile(np.arange(8, dtype=np.float32), (2, 1))
    for noise in (ShuffleNoise(), UniformNoise(eps=0.5)):
        a = noise(obs, space, np.random.default_rng(7))
        b = noise(obs, space, np.random.default_rng(7))
        c = noise(obs, space, np.random.default_rng(8))
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)


# --- uniform --------------------------------------------------------------------------------


@settings(max_examples=25)
@given(eps=st.floats(0.01, 1.0), seed=st.integers(0, 2**31))
def test_uniform_is_bounded_by_eps(eps, seed):
    rng = np.random.default_rng(seed)
    obs = sample(VECTOR, 4, seed)
    out = UniformNoise(eps=eps)(obs, VECTOR, rng)
    assert np.abs(out.astype(np.float64) - obs).max() <= eps + 1e-6
    img = sample(IMAGE, 2, seed)
    out = UniformNoise(eps=eps)(img, IMAGE, rng)
    assert np.abs(out.astype(int) - img.astype(int)).max() <= np.floor(eps * 255 + 0.5)


# --- fgsm -----------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["q", "policy"])
@pytest.mark.parametrize("space_name", list(SPACES))
@settings(max_examples=25)
@given(eps=st.floats(0.005, 1.0), n=st.integers(1, 4), seed=st.integers(0, 2**31))
def test_fgsm_stays_in_eps_ball_and_raises_the_loss(space_name, kind, eps, n, seed, linear_victim):
    space = SPACES[space_name]
    victim = victim_for(space, linear_victim, kind)
    obs = sample(space, n, seed)
    out = FGSMNoise(eps=eps)(obs, space, np.random.default_rng(0), victim)
    assert out.dtype == space.dtype and out.shape == obs.shape
    assert in_space(out, space)
    delta = np.abs(out.astype(np.float64) - obs.astype(np.float64))
    bound = np.floor(eps * 255 + 0.5) if space.dtype == np.uint8 else eps + 1e-6
    assert delta.max() <= bound
    # The victim is linear, so its cross-entropy is convex in x and a sign-gradient step
    # (even one clipped or rounded per entry) cannot lower it; where it moves, it raises it.
    target = victim.act(obs)
    before = cross_entropy(victim, obs, target)
    after = cross_entropy(victim, out, target)
    moved = delta.reshape(n, -1).max(axis=1) > 0
    assert np.all(after >= before - 1e-12)
    assert np.all(after[moved] > before[moved])


def test_fgsm_moves_unclipped_entries_by_exactly_eps(linear_victim):
    space = gym.spaces.Box(-100, 100, (6,), np.float32)
    victim = victim_for(space, linear_victim)
    obs = sample(gym.spaces.Box(-1, 1, (6,), np.float32), 5, 0)
    out = FGSMNoise(eps=0.3)(obs, space, np.random.default_rng(0), victim)
    np.testing.assert_allclose(np.abs(out - obs), 0.3, rtol=1e-5)


def test_fgsm_uint8_step_is_eps_in_scaled_pixel_units(linear_victim):
    victim = victim_for(IMAGE, linear_victim)
    obs = np.full((1, *IMAGE.shape), 128, np.uint8)
    out = FGSMNoise(eps=0.1)(obs, IMAGE, np.random.default_rng(0), victim)
    delta = np.abs(out.astype(int) - 128)
    assert set(np.unique(delta)) <= {0, 25, 26}  # 0.1 * 255 = 25.5, rounded
    assert (delta > 0).mean() > 0.9


def test_fgsm_raises_the_loss_of_a_small_mlp():
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(4, 16),
        torch.nn.Tanh(),
        torch.nn.Linear(16, 16),
        torch.nn.Tanh(),
        torch.nn.Linear(16, 3),
    )
    space = gym.spaces.Box(-3, 3, (4,), np.float32)
    victim = as_victim(net, kind="q", observation_space=space, action_space=gym.spaces.Discrete(3))
    obs = sample(gym.spaces.Box(-1, 1, (4,), np.float32), 64, 1)
    out = FGSMNoise(eps=0.1)(obs, space, np.random.default_rng(0), victim)
    target = victim.act(obs)
    with torch.no_grad():
        ce = torch.nn.functional.cross_entropy
        before = ce(net(torch.as_tensor(obs)), torch.as_tensor(target), reduction="none").numpy()
        after = ce(net(torch.as_tensor(out)), torch.as_tensor(target), reduction="none").numpy()
    assert (after > before).mean() >= 0.95
    assert after.mean() > before.mean()
    assert (victim.act(out) != target).any()  # some greedy actions flip


def test_fgsm_through_an_sb3_image_victim(image_dqn):
    from jamrl.victims.sb3 import from_sb3

    victim = from_sb3(image_dqn)
    space = victim.observation_space
    obs = np.random.default_rng(0).integers(0, 256, (2, *space.shape), dtype=np.uint8)
    out = FGSMNoise(eps=0.3)(obs, space, np.random.default_rng(0), victim)
    assert out.dtype == np.uint8 and in_space(out, space)
    delta = np.abs(out.astype(int) - obs.astype(int))
    assert delta.max() <= 77 and delta.max() > 0  # 0.3 * 255 = 76.5


def test_fgsm_refuses_missing_or_continuous_victims(ppo_pendulum):
    space = gym.spaces.Box(-8, 8, (3,), np.float32)
    obs = np.zeros((1, 3), np.float32)
    with pytest.raises(VictimError):
        FGSMNoise()(obs, space, np.random.default_rng(0), None)
    with pytest.raises(VictimError):
        FGSMNoise()(obs, space, np.random.default_rng(0), as_victim(ppo_pendulum[0]))


# --- pgd and mad ----------------------------------------------------------------------------

GRADIENT_NOISES = {"pgd": PGDNoise, "mad": MADNoise}


def small_mlp(seed: int = 0, n_in: int = 4) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(
        torch.nn.Linear(n_in, 16),
        torch.nn.Tanh(),
        torch.nn.Linear(16, 16),
        torch.nn.Tanh(),
        torch.nn.Linear(16, 3),
    )


def mlp_victim(kind: str = "q", seed: int = 0) -> tuple[torch.nn.Module, TorchVictim, gym.Space]:
    net = small_mlp(seed)
    space = gym.spaces.Box(-3, 3, (4,), np.float32)
    return net, TorchVictim(net, kind, space, gym.spaces.Discrete(3)), space


def kl_to(victim: TorchVictim, clean: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Per-row KL(softmax(prefs(clean)) || softmax(prefs(obs))), in float64."""
    with torch.no_grad():
        p = torch.log_softmax(torch.as_tensor(victim.preferences(clean), dtype=torch.float64), -1)
        q = torch.log_softmax(torch.as_tensor(victim.preferences(obs), dtype=torch.float64), -1)
    return (p.exp() * (p - q)).sum(-1).numpy()


@pytest.mark.parametrize("name", list(GRADIENT_NOISES))
@pytest.mark.parametrize("kind", ["q", "policy"])
@pytest.mark.parametrize("space_name", list(SPACES))
@settings(max_examples=15, deadline=None)
@given(
    eps=st.floats(0.005, 1.0),
    steps=st.integers(1, 4),
    n=st.integers(1, 4),
    seed=st.integers(0, 2**31),
)
def test_pgd_and_mad_stay_in_the_eps_ball_and_the_space(
    name, space_name, kind, eps, steps, n, seed, linear_victim
):
    space = SPACES[space_name]
    obs = sample(space, n, seed)
    noise = GRADIENT_NOISES[name](eps=eps, steps=steps)
    out = noise(obs, space, np.random.default_rng(seed), victim_for(space, linear_victim, kind))
    assert out.dtype == space.dtype and out.shape == obs.shape
    assert in_space(out, space)
    delta = np.abs(out.astype(np.float64) - obs.astype(np.float64))
    bound = np.floor(eps * 255 + 0.5) if space.dtype == np.uint8 else eps + 1e-6
    assert delta.max() <= bound  # uint8: eps in [0, 1]-scaled pixels, rounded once as FGSM


@pytest.mark.parametrize("kind", ["q", "policy"])
@pytest.mark.parametrize("space_name", list(SPACES))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pgd_with_one_step_no_start_and_alpha_eps_is_fgsm(space_name, kind, seed, linear_victim):
    space = SPACES[space_name]
    victim = victim_for(space, linear_victim, kind)
    obs = sample(space, 5, seed)
    for eps in (0.3, 0.1, 0.0123):
        fgsm = FGSMNoise(eps=eps)(obs, space, np.random.default_rng(0), victim)
        pgd = PGDNoise(eps=eps, steps=1, alpha=eps, random_start=False)
        np.testing.assert_array_equal(pgd(obs, space, np.random.default_rng(1), victim), fgsm)
    _, mlp, box = mlp_victim(kind, seed)
    obs = sample(gym.spaces.Box(-2.9, 2.9, (4,), np.float32), 32, seed)
    fgsm = FGSMNoise(eps=0.3)(obs, box, np.random.default_rng(0), mlp)
    pgd = PGDNoise(eps=0.3, steps=1, alpha=0.3, random_start=False)
    np.testing.assert_array_equal(pgd(obs, box, np.random.default_rng(0), mlp), fgsm)


@pytest.mark.parametrize("name", list(GRADIENT_NOISES))
def test_pgd_and_mad_are_reproducible_and_seed_dependent(name, linear_victim):
    space = gym.spaces.Box(-10, 10, (6,), np.float32)
    victim = victim_for(space, linear_victim)
    obs = sample(gym.spaces.Box(-1, 1, (6,), np.float32), 4, 0)
    noise = GRADIENT_NOISES[name](eps=0.5, steps=3)
    a = noise(obs, space, np.random.default_rng(7), victim)
    b = noise(obs, space, np.random.default_rng(7), victim)
    c = noise(obs, space, np.random.default_rng(8), victim)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)  # the random start comes from the row's stream


def test_pgd_without_a_random_start_draws_nothing(linear_victim):
    space = gym.spaces.Box(-10, 10, (6,), np.float32)
    victim = victim_for(space, linear_victim)
    obs = sample(gym.spaces.Box(-1, 1, (6,), np.float32), 4, 0)
    noise = PGDNoise(eps=0.5, steps=3, random_start=False)
    rng = np.random.default_rng(7)
    a = noise(obs, space, rng, victim)
    np.testing.assert_array_equal(a, noise(obs, space, np.random.default_rng(8), victim))
    assert rng.uniform() == np.random.default_rng(7).uniform()  # the stream did not move
    rows = [noise(obs[i : i + 1], space, rng, victim)[0] for i in range(4)]
    np.testing.assert_array_equal(np.stack(rows), a)  # rows do not leak into each other


@pytest.mark.parametrize("name", list(GRADIENT_NOISES))
def test_pgd_and_mad_streams_are_per_row_so_batching_changes_nothing(name, linear_victim):
    from jamrl.attack import Attacker
    from jamrl.timing import Always

    space = gym.spaces.Box(-1, 1, (4,), np.float32)
    victim = victim_for(space, linear_victim)
    noise = make_noise(name, eps=0.2, steps=3)
    obs = sample(space, 3, 5)
    batched = Attacker(victim, Always(), noise, space, horizon=10, n_envs=3)
    for row in range(3):
        batched.reset(row, seed=40 + row)
    together = [batched(obs, np.arange(3), np.full(3, s)).obs for s in range(3)]
    for row in range(3):
        alone = Attacker(victim, Always(), noise, space, horizon=10, n_envs=1)
        alone.reset(0, seed=40 + row)
        for s in range(3):
            out = alone(obs[row : row + 1], np.zeros(1, int), np.array([s])).obs
            np.testing.assert_array_equal(out[0], together[s][row])
    assert not np.array_equal(together[0], together[1])  # each step draws a new start


@pytest.mark.parametrize("kind", ["q", "policy"])
@pytest.mark.parametrize("eps", [0.1, 0.3])
def test_pgd_is_at_least_as_damaging_as_fgsm_in_its_loss(kind, eps):
    net, victim, space = mlp_victim(kind)
    obs = sample(gym.spaces.Box(-2.5, 2.5, (4,), np.float32), 128, 1)
    target = torch.as_tensor(victim.act(obs))

    def loss(x: np.ndarray) -> np.ndarray:
        ce = torch.nn.functional.cross_entropy
        with torch.no_grad():
            return ce(net(torch.as_tensor(x)), target, reduction="none").numpy()

    fgsm = loss(FGSMNoise(eps=eps)(obs, space, np.random.default_rng(0), victim))
    pgd = loss(PGDNoise(eps=eps)(obs, space, np.random.default_rng(0), victim))
    assert pgd.mean() >= fgsm.mean()
    more = loss(PGDNoise(eps=eps, steps=20)(obs, space, np.random.default_rng(0), victim))
    assert more.mean() >= fgsm.mean() and more.mean() > loss(obs).mean()


def mad_start(obs: np.ndarray, space: gym.spaces.Box, eps: float, init: float, seed: int):
    """MAD's start: ``obs + U(-init * eps, init * eps)`` from a fresh stream, in the box."""
    radius = float(np.float32(eps))  # eps as float32 holds it, as FGSM's step
    u = np.random.default_rng(seed).uniform(-init * radius, init * radius, obs.shape)
    return np.clip(obs + u, space.low, space.high)


@pytest.mark.parametrize("kind", ["q", "policy"])
def test_mad_raises_the_kl_over_its_start(kind, linear_victim):
    space = gym.spaces.Box(-5, 5, (6,), np.float32)
    victim = victim_for(space, linear_victim, kind)
    obs = sample(gym.spaces.Box(-1, 1, (6,), np.float32), 16, 2)
    mad = MADNoise(eps=0.3, steps=10)
    out = mad(obs, space, np.random.default_rng(3), victim)
    start = mad_start(obs, space, 0.3, 0.1, seed=3)  # the noise's first draw from the stream
    before, after = kl_to(victim, obs, start), kl_to(victim, obs, out)
    # the victim is linear, so the KL is convex in x': a sign step never lowers it
    assert np.all(after >= before - 1e-12) and np.all(after > before)
    assert np.all(after > 10 * before)
    _, mlp, box = mlp_victim(kind)  # a non-linear victim: the KL still grows on the whole
    x = sample(gym.spaces.Box(-2.5, 2.5, (4,), np.float32), 64, 3)
    s = mad_start(x, box, 0.3, 0.1, seed=3)
    adv = mad(x, box, np.random.default_rng(3), mlp)
    assert kl_to(mlp, x, adv).mean() > 10 * kl_to(mlp, x, s).mean()
    assert (mlp.act(adv) != mlp.act(x)).any()  # some greedy actions flip


@pytest.mark.parametrize("name", list(GRADIENT_NOISES))
def test_pgd_and_mad_on_uint8_images_work_in_scaled_pixel_units(name, linear_victim):
    victim = victim_for(IMAGE, linear_victim)
    obs = np.full((2, *IMAGE.shape), 128, np.uint8)
    out = make_noise(name, eps=0.1)(obs, IMAGE, np.random.default_rng(0), victim)
    delta = np.abs(out.astype(int) - 128)
    assert out.dtype == np.uint8 and delta.max() <= 26  # 0.1 * 255 = 25.5, rounded
    assert (delta >= 25).mean() > 0.5  # most pixels end on the ball's edge, not 0.1 units away
    one = PGDNoise(eps=0.1, steps=1, alpha=0.1, random_start=False)
    delta = np.abs(one(obs, IMAGE, np.random.default_rng(0), victim).astype(int) - 128)
    assert set(np.unique(delta)) <= {0, 25, 26}


@pytest.mark.parametrize("name", list(GRADIENT_NOISES))
def test_pgd_and_mad_through_an_sb3_image_victim(name, image_dqn):
    from jamrl.victims.sb3 import from_sb3

    victim = from_sb3(image_dqn)
    space = victim.observation_space
    obs = np.random.default_rng(0).integers(0, 256, (2, *space.shape), dtype=np.uint8)
    out = make_noise(name, eps=0.3, steps=3)(obs, space, np.random.default_rng(0), victim)
    assert out.dtype == np.uint8 and in_space(out, space)
    delta = np.abs(out.astype(int) - obs.astype(int))
    assert delta.max() <= 77 and delta.max() > 0  # 0.3 * 255 = 76.5


@pytest.mark.parametrize("attack_at", ["sensor", "observation"])
def test_pgd_and_mad_read_the_victim_through_its_processing_as_fgsm(attack_at):
    from jamrl.attack import Attacker
    from jamrl.timing import Always
    from jamrl.victims.processed import ProcessedVictim
    from jamrl.victims.processing import FrameStack, Processing, Transpose

    sensor = gym.spaces.Box(0, 255, (16, 17, 1), np.uint8)
    proc = Processing([FrameStack(2), Transpose()], sensor)
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(2 * 16 * 17, 3))
    inner = TorchVictim(net, "q", proc.observation_space, gym.spaces.Discrete(3))
    victim = ProcessedVictim(inner, proc)
    frames = np.random.default_rng(0).integers(50, 200, (3, 2, 16, 17, 1), dtype=np.uint8)

    def run(noise):
        att = Attacker(victim, Always(), noise, sensor, horizon=10, n_envs=2, attack_at=attack_at)
        for r in range(2):
            att.reset(r, r)
        return [att(f, np.arange(2), np.full(2, t)) for t, f in enumerate(frames)]

    fgsm = run(FGSMNoise(eps=0.1))
    same = run(PGDNoise(eps=0.1, steps=1, alpha=0.1, random_start=False))
    for a, b in zip(fgsm, same, strict=True):  # one step from the clean point: FGSM's, exactly
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.reading, b.reading)
    for noise in (PGDNoise(eps=0.1, steps=4), MADNoise(eps=0.1, steps=4)):
        for d, f in zip(run(noise), frames, strict=True):
            if attack_at == "sensor":  # the jam is on the reading, in sensor units
                delta = np.abs(d.reading.astype(int) - f.astype(int))
                assert d.reading.dtype == np.uint8 and 0 < delta.max() <= 26
            else:  # the reading is kept clean; the processed observation is jammed
                np.testing.assert_array_equal(d.reading, f)


@pytest.mark.parametrize("name", list(GRADIENT_NOISES))
def test_pgd_and_mad_refuse_missing_or_continuous_victims(name, ppo_pendulum):
    space = gym.spaces.Box(-8, 8, (3,), np.float32)
    obs = np.zeros((1, 3), np.float32)
    noise = make_noise(name)
    with pytest.raises(VictimError, match=f"{name} needs a victim with discrete-action"):
        noise(obs, space, np.random.default_rng(0), None)
    with pytest.raises(VictimError):
        noise(obs, space, np.random.default_rng(0), as_victim(ppo_pendulum[0]))


@pytest.mark.parametrize(
    ("name", "bad", "names"),
    [
        ("pgd", {"eps": -0.1}, "eps"),
        ("mad", {"eps": 0.0}, "eps"),
        ("pgd", {"eps": float("nan")}, "eps"),
        ("pgd", {"steps": 0}, "steps"),
        ("mad", {"steps": -3}, "steps"),
        ("pgd", {"steps": 2.5}, "steps"),
        ("pgd", {"steps": True}, "steps"),
        ("mad", {"steps": "ten"}, "steps"),
        ("pgd", {"alpha": 0.0}, "alpha"),
        ("mad", {"alpha": -0.01}, "alpha"),
        ("pgd", {"alpha": float("inf")}, "alpha"),
        ("pgd", {"random_start": "maybe"}, "random_start"),
        ("pgd", {"random_start": 2}, "random_start"),
        ("mad", {"init": 0.0}, "init"),
        ("mad", {"init": 1.5}, "init"),
    ],
)
def test_pgd_and_mad_refuse_bad_parameters_by_name(name, bad, names):
    with pytest.raises(JamrlError, match=names):
        make_noise(name, **bad)


def test_pgd_and_mad_parameters_and_defaults():
    pgd = make_noise("pgd", eps=0.1, alpha=None)
    assert pgd.params() == {"eps": 0.1, "steps": 10, "alpha": 2.5 * 0.1 / 10, "random_start": True}
    assert make_noise("mad").params() == {"eps": 0.3, "steps": 10, "alpha": 0.075, "init": 0.1}
    assert make_noise("mad", steps=4.0, alpha=0.2).params()["steps"] == 4  # whole float is ok
    assert make_noise("pgd", random_start="False").random_start is False  # a label's spelling
    with pytest.raises(TypeError, match="it takes: eps, steps, alpha, init"):
        make_noise("mad", random_start=False)


def test_pgd_and_mad_work_from_attack_specs_and_evaluate(cartpole_linear_victim):
    from jamrl.attack import AttackSpec
    from jamrl.evaluation import evaluate

    spec = AttackSpec("lin", "pgd", eps=0.1)
    assert spec.label == "lin/pgd/eps=0.1"
    back = AttackSpec.from_label("always/pgd/steps=2/random_start=False")
    attacker = back.build(cartpole_linear_victim, gym.make("CartPole-v1"))
    assert attacker.noise == PGDNoise(steps=2, random_start=False)
    kw = {"episodes": 2, "seed": 0, "env_kwargs": {"max_episode_steps": 30}}
    mad = evaluate(cartpole_linear_victim, "CartPole-v1", AttackSpec("always", "mad"), **kw)
    assert mad.attack_rate == 1.0
    assert mad.to_dict()["params"]["init"] == 0.1
    again = evaluate(cartpole_linear_victim, "CartPole-v1", AttackSpec("always", "mad"), **kw)
    np.testing.assert_array_equal(mad.returns, again.returns)


# --- make_noise -----------------------------------------------------------------------------


def test_make_noise_parameters():
    assert set(NOISES) >= {"zero", "gaussian", "fgsm", "shuffle", "uniform"}
    assert make_noise("fgsm", eps=0.1).eps == 0.1
    assert make_noise("fgsm", eps=None).eps == 0.3  # None means "default"
    assert make_noise("gaussian", sigma=2.0).params() == {"sigma": 2.0}
    assert make_noise("zero").params() == {}
    with pytest.raises(TypeError, match=r"noise 'fgsm' got unexpected parameter\(s\) beta"):
        make_noise("fgsm", eps=0.1, beta=0.5)
    with pytest.raises(TypeError, match="it takes: sigma"):
        make_noise("gaussian", sigma=2.0, eps=0.1)
    with pytest.raises(KeyError):
        make_noise("bogus")
    for name, bad in (
        ("fgsm", {"eps": 0.0}),
        ("uniform", {"eps": -1.0}),
        ("gaussian", {"sigma": 0}),
        ("fgsm", {"eps": float("inf")}),
        ("fgsm", {"eps": float("nan")}),
        ("uniform", {"eps": float("inf")}),
        ("gaussian", {"sigma": float("inf")}),
        ("gaussian", {"sigma": 1e9}),  # a kernel of 8e9 taps: refused, not allocated
        ("fgsm", {"eps": "big"}),
    ):
        with pytest.raises(ValueError):
            make_noise(name, **bad)


def test_box_span_is_the_widest_entry_in_eps_units() -> None:
    from jamrl.noise import FLOAT32_MAX, box_span

    assert box_span(VECTOR) == 20.0  # the [-10, 10] entry
    assert box_span(IMAGE) == 1.0  # 255 pixel values: eps 1 on the [0, 1] scale
    assert box_span(MINIGRID) == 255.0  # a grid of indices: in its own units
    assert box_span(gym.spaces.Box(-np.inf, np.inf, (2,))) == FLOAT32_MAX
    assert box_span(gym.make("CartPole-v1").observation_space) == FLOAT32_MAX
    assert box_span(gym.spaces.Box(0, 0, (0,))) == 0.0


@pytest.mark.parametrize(
    ("name", "params", "space", "match"),
    [
        ("uniform", {"eps": 1e300}, "cartpole", "uniform's eps 1e+300 is more than"),
        ("fgsm", {"eps": 1e39}, "cartpole", "give eps <= 3.40282e+38"),
        ("pgd", {"eps": 0.3, "alpha": 1e300}, "cartpole", "pgd's alpha 1e+300"),
        ("mad", {"eps": 25.0}, "vector", "widest range, 20"),
        ("uniform", {"eps": 1.5}, "image", "1 (uint8 pixels"),
        ("uniform", {"eps": float("nan")}, "vector", "finite"),
    ],
)
def test_a_size_past_the_observations_range_is_refused(name, params, space, match) -> None:
    import re

    from jamrl.noise import check_noise_fits

    box = {"cartpole": gym.make("CartPole-v1").observation_space, **SPACES}[space]
    with pytest.raises(JamrlError, match=re.escape(match)):
        check_noise_fits(name, params, box)


def test_sizes_within_the_range_pass() -> None:
    from jamrl.noise import check_noise_fits

    cartpole = gym.make("CartPole-v1").observation_space
    for name in NOISES:  # defaults, and each size at the widest range exactly
        check_noise_fits(name, {}, VECTOR)
        check_noise_fits(name, {"eps": 20.0, "alpha": 20.0, "sigma": 2.0}, VECTOR)
    check_noise_fits("uniform", {"eps": 1e30}, cartpole)
    check_noise_fits(UniformNoise(eps=1.0), {}, IMAGE)
    check_noise_fits("uniform", {"eps": 1e300}, gym.spaces.Discrete(3))  # not a Box
    check_noise_fits("uniform", {"eps": 5.0}, gym.spaces.Box(1, 1, (2,)))  # nothing moves


_BOXES = [
    gym.spaces.Box(0, 255, (5, 4, 3), np.uint8),
    gym.spaces.Box(-1, 1, (7,), np.float32),
    gym.spaces.Box(np.array([-0.1, 0, -np.inf]), np.array([0.3, np.inf, 2.0]), dtype=np.float64),
    gym.spaces.Box(np.array([-0.1, 0, -5], np.float32), np.array([0.3, 1, 2], np.float32)),
    gym.spaces.Box(0, 10, (3,), np.int64),
]


@pytest.mark.parametrize("space", _BOXES, ids=lambda s: f"{s.dtype}{s.shape}")
@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int64])
def test_to_space_is_np_clip_against_the_bounds_then_rint_then_cast(space, dtype):
    # to_space clips against float64 scalars where a bound is uniform (faster);
    # the result is what clipping against the box's own bound arrays gives.
    rng = np.random.default_rng(1)
    for _ in range(50):
        x = rng.normal(0, 300 if space.dtype == np.uint8 else 2, (4, *space.shape)).astype(dtype)
        want = np.clip(x, space.low, space.high)
        if np.issubdtype(space.dtype, np.integer):
            want = np.rint(want)
        want = want.astype(space.dtype)
        got = to_space(x.copy(), space)
        assert got.dtype == want.dtype and np.array_equal(got, want)


# --- eps's units: pixels only on images; jamrl's own spaces as before ------------------------


def _old_scale(space: gym.spaces.Box) -> float:
    """The unit rule before MiniGrid: 255 on any uint8 Box, else 1 (the committed results')."""
    return 255.0 if space.dtype == np.uint8 else 1.0


def _pinned_spaces() -> dict[str, gym.spaces.Box]:
    """Every space jamrl's committed results jam: its scenarios', Atari frames and stacks,
    and each zoo victim's sensor and policy spaces (its manifest's ``arch`` and ``processing``)."""
    import json
    from importlib import resources

    from jamrl.envs import register_scenarios
    from jamrl.victims.load import _observation_space
    from jamrl.victims.processing import from_json

    register_scenarios()
    out: dict[str, gym.spaces.Box] = {}
    for env_id in ("jamrl/Banana-v0", "jamrl/Reacher-v0", "jamrl/Donkey-v0"):
        env = gym.make(env_id)
        out[env_id] = env.observation_space  # type: ignore[assignment]
        env.close()
    for shape in ((84, 84), (84, 84, 1), (84, 84, 4), (4, 84, 84), (1, 84, 84), (80, 80, 3)):
        out[f"frames{shape}"] = gym.spaces.Box(0, 255, shape, np.uint8)
    for path in sorted(resources.files("jamrl.zoo").iterdir(), key=lambda p: p.name):
        if not path.name.endswith(".json"):
            continue
        manifest = json.loads(path.read_text())
        arch = manifest.get("arch")
        if isinstance(arch, dict) and "obs_shape" in arch:
            out[path.name] = _observation_space(arch)
        if manifest.get("processing") is not None:
            proc = from_json(manifest["processing"])
            out[f"{path.name}:sensor"] = proc.sensor_space
            out[f"{path.name}:policy"] = proc.policy_space
    return out


def test_the_units_on_jamrls_own_spaces_are_as_before_byte_for_byte(linear_victim, monkeypatch):
    import jamrl.noise as noise_module
    from jamrl.noise import box_span, eps_scale, noise_units

    spaces = _pinned_spaces()
    shapes = {tuple(s.shape) for s in spaces.values()}
    assert {(37,), (33,), (80, 80, 3), (4, 84, 84), (84, 84, 1)} <= shapes  # the zoo's, found
    for name, space in spaces.items():
        assert eps_scale(space) == _old_scale(space), name
        assert noise_units(space) == ("pixel" if space.dtype == np.uint8 else "observation")
    noises = [make_noise(n, eps=e) for n in ("fgsm", "pgd", "mad", "uniform") for e in (0.3, 0.01)]
    for name, space in spaces.items():
        if len(space.shape) != 1 and space.dtype != np.uint8:
            continue
        victim = victim_for(space, linear_victim)
        if space.dtype == np.uint8:
            obs = sample(space, 2, 0)
        else:  # an unbounded entry samples nothing: readings drawn within +-5 of 0
            low, high = np.maximum(space.low, -5), np.minimum(space.high, 5)
            obs = sample(gym.spaces.Box(low, high, dtype=space.dtype), 2, 0)
        new = [z(obs, space, np.random.default_rng(1), victim) for z in noises]
        limits = box_span(space)
        with monkeypatch.context() as m:
            m.setattr(noise_module, "_scale", _old_scale)
            old = [z(obs, space, np.random.default_rng(1), victim) for z in noises]
            assert box_span(space) == limits
        for z, a, b in zip(noises, new, old, strict=True):
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), (name, z)


MINIGRID = gym.spaces.Box(0, 255, (7, 7, 3), np.uint8)  # ImgObsWrapper: indices 0-10, not pixels


@pytest.mark.parametrize(
    ("shape", "pixels"),
    [
        ((7, 7, 3), False),  # MiniGrid's symbolic view
        ((5, 5, 3), False),
        ((15, 15, 3), False),
        ((16, 16, 3), True),
        ((84, 84), True),
        ((8, 84), False),
        ((4, 84, 84), True),
        ((84, 84, 12), True),  # 4 stacked RGB frames
        ((84, 84, 100), False),  # more "channels" than either side: not an image
        ((37,), False),
        ((2, 84, 84, 3), False),
    ],
)
def test_a_uint8_box_is_pixels_only_when_image_shaped(shape, pixels) -> None:
    from jamrl.noise import eps_scale, noise_units
    from jamrl.spaces import is_pixel_image

    space = gym.spaces.Box(0, 255, shape, np.uint8)
    assert is_pixel_image(space) is pixels
    assert eps_scale(space) == (255.0 if pixels else 1.0)
    assert noise_units(space) == ("pixel" if pixels else "observation")
    assert not is_pixel_image(gym.spaces.Box(0, 1, shape, np.float32))


@pytest.mark.parametrize("name", ["fgsm", "pgd", "mad", "uniform"])
def test_on_a_uint8_grid_eps_is_in_the_grids_own_units(name, linear_victim) -> None:
    victim = victim_for(MINIGRID, linear_victim)
    obs = np.random.default_rng(0).integers(1, 10, (3, *MINIGRID.shape)).astype(np.uint8)
    out = make_noise(name, eps=1.0)(obs, MINIGRID, np.random.default_rng(0), victim)
    delta = np.abs(out.astype(int) - obs.astype(int))
    assert out.dtype == np.uint8 and delta.max() == 1  # one index, not 255 levels
    if name == "fgsm":
        assert delta.min() == 1  # every entry stepped by one unit


@pytest.mark.parametrize("name", ["fgsm", "pgd", "mad", "uniform"])
def test_an_eps_that_rounds_to_nothing_on_an_integer_box_is_refused(name, linear_victim):
    from jamrl.noise import check_noise_fits

    with pytest.raises(JamrlError, match=r"eps 0.3 rounds to no change .*give eps >= 1$"):
        check_noise_fits(name, {}, MINIGRID)  # the default eps, before a run
    victim = victim_for(MINIGRID, linear_victim)
    obs = np.zeros((1, *MINIGRID.shape), np.uint8)
    with pytest.raises(JamrlError, match="rounds to no change"):  # a Dict key: as it is jammed
        make_noise(name)(obs, MINIGRID, np.random.default_rng(0), victim)
    flat = gym.spaces.Box(0, 255, (150,), np.int64)  # a flattened Dict mixes its keys' units
    check_noise_fits(name, {}, flat)
    check_noise_fits(name, {"eps": 0.002}, IMAGE)  # 0.51 of a pixel level: it moves
    with pytest.raises(JamrlError, match=r"\[0, 1\]-scaled pixels"):
        check_noise_fits(name, {"eps": 0.001}, IMAGE)
