"""Tests for GRID.toml parsing, validation and cell keys."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from jamrl.experiments.grid import (
    NO_ATTACK,
    NO_NOISE,
    Cell,
    Grid,
    GridError,
    load_grid,
    make_cell,
    parse_grid,
)

EXAMPLES = Path(__file__).parents[2] / "examples"


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "grid.toml"
    path.write_text(text)
    return path


@pytest.fixture()
def victim_zip(tmp_path: Path) -> Path:
    path = tmp_path / "victim.zip"
    path.write_bytes(b"not really a model, but it has a hash")
    return path


GOOD = """
envs = ["CartPole-v1"]
victims = ["victim.zip"]
timings = ["never", "random", "lin"]
noises = ["zero", "fgsm"]
budgets = ["none", 5]
betas = [0.3, 0.5]
seeds = [0, 100]
episodes = 3
"""


def test_a_good_grid_is_the_product_of_its_axes(tmp_path: Path, victim_zip: Path) -> None:
    grid = load_grid(write(tmp_path, GOOD))
    assert grid.name == "grid"
    # per seed: 1 baseline + random 2 noises x 2 budgets (beta dropped) + lin 2 x 2 x 2 betas
    assert len(grid.cells) == 2 * (1 + 4 + 8)
    assert all(c.victim == str(victim_zip.resolve()) for c in grid.cells)
    random_cells = [c for c in grid.cells if c.timing == "random"]
    assert all(c.param("beta") is None for c in random_cells)
    lin_betas = {c.param("beta") for c in grid.cells if c.timing == "lin"}
    assert lin_betas == {0.3, 0.5}
    baseline = [c for c in grid.cells if c.timing == NO_ATTACK]
    assert {c.noise for c in baseline} == {NO_NOISE} and {c.seed for c in baseline} == {0, 100}


def test_the_key_ignores_seeds_and_follows_the_weights(tmp_path: Path, victim_zip: Path) -> None:
    a = make_cell("CartPole-v1", str(victim_zip), "random", "zero", 5, seed=0, episodes=3)
    b = make_cell("CartPole-v1", str(victim_zip), "random", "zero", 5, seed=7, episodes=10)
    assert a.key == b.key and a.seeds == [0, 1, 2]
    victim_zip.write_bytes(b"retrained")
    c = make_cell("CartPole-v1", str(victim_zip), "random", "zero", 5, seed=0, episodes=3)
    assert c.key != a.key
    d = make_cell("CartPole-v1", str(victim_zip), "random", "zero", 6)
    assert d.key != c.key


def test_missing_zoo_victims_make_na_cells() -> None:
    cell = make_cell("jamrl/Banana-v0", "zoo:no-such-victim-xyz", "wma", "zero")
    assert cell.missing == "missing zoo:no-such-victim-xyz"
    grid = Grid([cell, cell])
    assert grid.missing == [cell] and grid.runnable == []


def test_missing_adversary_makes_na_cells(victim_zip: Path) -> None:
    cell = make_cell(
        "CartPole-v1", str(victim_zip), "pepg", "zero", params={"adversary": "zoo:no-pepg-xyz"}
    )
    assert cell.missing == "missing zoo:no-pepg-xyz"
    assert cell.param("adversary") == "zoo:no-pepg-xyz"


def test_zoo_victims_without_envs_are_na(tmp_path: Path) -> None:
    grid = load_grid(write(tmp_path, 'victims = ["zoo:no-such-xyz"]\ntimings = ["random"]\n'))
    assert [c.missing for c in grid.cells] == ["missing zoo:no-such-xyz"]


def test_atari_and_rlzoo_env_specs_are_grid_envs(tmp_path: Path, victim_zip: Path) -> None:
    pytest.importorskip("ale_py")
    (tmp_path / "logs" / "run").mkdir(parents=True)
    envs = '["atari:PongNoFrameskip-v4", "PongNoFrameskip-v4", "rlzoo:logs/run"]'
    text = f'envs = {envs}\nvictims = ["victim.zip"]\ntimings = ["never"]\n'
    grid = load_grid(write(tmp_path, text))
    assert [c.env for c in grid.cells] == [
        "atari:PongNoFrameskip-v4",
        "PongNoFrameskip-v4",
        f"rlzoo:{(tmp_path / 'logs' / 'run').resolve()}",  # taken from the grid's folder
    ]
    for bad, message in [
        (
            "atari:CartPole-v1",
            "unknown environment 'atari:CartPole-v1'; use a Gymnasium id, MODULE:ID",
        ),
        ("rlzoo:logs/gone", "rl-zoo3 folder"),
    ]:
        with pytest.raises(GridError, match=f"envs\\[0\\]: {message}"):
            load_grid(write(tmp_path, text.replace(envs, f'["{bad}"]')))


def test_an_rlzoo_victim_is_resolved_from_the_grid_folder(tmp_path: Path) -> None:
    text = 'victims = ["rlzoo:logs/run"]\ntimings = ["never"]\n'
    with pytest.raises(GridError, match="victims\\[0\\]: rl-zoo3 folder or model"):
        load_grid(write(tmp_path, text))
    (tmp_path / "logs" / "run").mkdir(parents=True)
    (cell,) = load_grid(write(tmp_path, text)).cells
    folder = (tmp_path / "logs" / "run").resolve()
    assert cell.victim == cell.env == f"rlzoo:{folder}"  # its env is its folder's
    assert cell.missing == f"missing file rlzoo:{folder}"  # no model in it: nothing to hash


def test_scenario_names_map_to_their_ids(tmp_path: Path, victim_zip: Path) -> None:
    text = 'envs = ["banana", "reacher"]\nvictims = ["victim.zip"]\ntimings = ["never"]\n'
    grid = load_grid(write(tmp_path, text))
    assert [c.env for c in grid.cells] == ["jamrl/Banana-v0", "jamrl/ReacherDiscrete-v0"]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"timings": '["never", "sometimes"]'}, "timings[1]"),
        ({"noises": '["zero", "loud"]'}, "noises[1]"),
        ({"noises": '"zero"'}, "noises"),
        ({"budgets": "[5, -1]"}, "budgets[1]"),
        ({"budgets": '["lots"]'}, "budgets[0]"),
        ({"budgets": "[1.5]"}, "budgets[0]"),
        ({"betas": "[2.0]"}, "betas[0]"),
        ({"betas": '["high"]'}, "betas[0]"),
        ({"seeds": "[true]"}, "seeds[0]"),
        ({"episodes": "0"}, "episodes"),
        ({"episodes": '"ten"'}, "episodes"),
        ({"n_envs": "0"}, "n_envs"),
        ({"timings": "[]"}, "timings"),
        ({"victims": "[]"}, "victims"),
        ({"envs": "[]"}, "envs"),
        ({"envs": '["NoSuchEnv-v9"]'}, "envs[0]"),
        ({"victims": '["nowhere.zip"]'}, "victims[0]"),
        ({"episode": "3"}, "'episode'"),
        ({"params": "3"}, "params"),
        ({"params": "{ beta = 0.2 }"}, "params.beta"),
        ({"params": "{ eps = [1] }"}, "params.eps"),
        ({"params": "{ rate = 0.1 }"}, "params.rate"),
        ({"rates": "[0.1]"}, "rates"),  # only never and random: nothing takes a rate
        ({"timings": '["lin"]', "rates": "[0.1]", "betas": "[0.3]"}, "rates"),
        ({"timings": '["lin"]', "rates": "[1.5]"}, "rates[0]"),
        ({"timings": '["wma"]', "rates": "[0.1, 0]"}, "rates[1]"),
        ({"timings": '["lin"]', "rates": '["high"]'}, "rates[0]"),
        ({"timings": '["lin"]', "rates": "[]"}, "rates"),
        ({"seeds": "[-1]"}, "seeds[0]"),
        ({"seeds": "[0, 9223372036854775807]"}, "seeds[1]"),  # 2^63 - 1 + 10 episodes
        ({"seeds": "[9223372036854775808]"}, "seeds[0]"),  # 2^63: not a 64-bit seed
        ({"episodes": "1000000000"}, "episodes"),
        ({"episodes": "1e9"}, "episodes"),
        ({"n_envs": "100000"}, "n_envs"),
        ({"budgets": "[10000000000]"}, "budgets[0]"),
    ],
)
def test_malformed_grids_are_refused_naming_the_field(
    tmp_path: Path, victim_zip: Path, change: dict[str, str], field: str
) -> None:
    keys = {
        "envs": '["CartPole-v1"]',
        "victims": '["victim.zip"]',
        "timings": '["never", "random"]',
        "noises": '["zero"]',
    }
    keys.update(change)
    text = "\n".join(f"{k} = {v}" for k, v in keys.items())
    with pytest.raises(GridError) as exc:
        load_grid(write(tmp_path, text))
    message = str(exc.value)
    assert field in message and "\n" not in message
    assert isinstance(exc.value, ValueError)


def test_missing_axis_bad_toml_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(GridError, match="victims: missing"):
        parse_grid({"timings": ["never"]})
    with pytest.raises(GridError, match="not valid TOML"):
        load_grid(write(tmp_path, "envs = [unclosed"))
    with pytest.raises(GridError, match="not found"):
        load_grid(tmp_path / "absent.toml")


def test_attack_spec_and_label() -> None:
    cell = Cell("CartPole-v1", "v.zip", "lin", "zero", 5, (("beta", 0.3),))
    spec = cell.attack_spec()
    assert spec is not None and spec.label == "lin/zero/H=5/beta=0.3" == cell.label
    clean = Cell("CartPole-v1", "v.zip")
    assert clean.attack_spec() is None and clean.label == "never" and not clean.attacked


RATES = """
envs = ["CartPole-v1"]
victims = ["victim.zip"]
timings = ["never", "random", "lin", "wma"]
noises = ["zero"]
budgets = ["none", 5]
rates = [0.05, 0.1]
episodes = 3
"""


def test_a_rates_axis_makes_lin_and_wma_cells_that_hold_the_rate_per_episode(
    tmp_path: Path, victim_zip: Path
) -> None:
    grid = load_grid(write(tmp_path, RATES))
    # 1 baseline + random x 2 budgets (the rate dropped) + (lin, wma) x 2 budgets x 2 rates
    assert len(grid.cells) == 1 + 2 + 2 * 2 * 2
    rated = [c for c in grid.cells if c.timing in ("lin", "wma")]
    assert {c.param("rate") for c in rated} == {0.05, 0.1}
    assert all(c.param("beta") is None for c in rated)  # the rate replaces the threshold
    assert all(c.rate is None for c in rated)  # per episode: nothing to calibrate
    assert all(c.param("rate") is None for c in grid.cells if c.timing in ("random", NO_ATTACK))
    assert len({c.key for c in rated}) == len(rated)  # each rate its own cell
    cell = next(c for c in rated if c.timing == "lin" and c.budget == 5 and c.param("rate") == 0.1)
    spec = cell.attack_spec()
    assert spec is not None and dict(spec.params) == {"rate": 0.1}
    assert cell.label == "lin/zero/H=5/rate=0.1"
    assert "calibration" not in cell.config()


def test_rate_over_run_calibrates_one_beta_per_cell(tmp_path: Path, victim_zip: Path) -> None:
    grid = load_grid(write(tmp_path, RATES + 'rate_over = "run"\n'))
    rated = [c for c in grid.cells if c.timing in ("lin", "wma")]
    assert {c.rate for c in rated} == {0.05, 0.1}
    assert all(c.param("rate") is None and c.param("beta") is None for c in rated)
    cell = next(c for c in rated if c.timing == "lin" and c.budget == 5 and c.rate == 0.1)
    assert cell.label == "lin/zero/H=5/calibrated_rate=0.1"  # labelled without calibrating
    assert cell.config()["calibration"]["seed"] == 900_000  # how it calibrates is in its key
    assert "calibration" not in next(c for c in grid.cells if c.timing == "random").config()
    with pytest.raises(GridError, match="rate_over"):
        load_grid(write(tmp_path, RATES + 'rate_over = "sometimes"\n'))
    with pytest.raises(GridError, match="rate_over: applies to a rates axis"):
        load_grid(write(tmp_path, RATES.replace("rates = [0.05, 0.1]", 'rate_over = "run"')))


def test_a_calibrated_rate_cell_needs_its_threshold_to_make_a_spec() -> None:
    """A Cell is a value: it does not calibrate itself; it is handed the threshold."""
    cell = make_cell("CartPole-v1", "v.zip", "lin", "zero", None, {"calibrated_rate": 0.2})
    with pytest.raises(GridError, match="threshold is calibrated when it runs"):
        cell.attack_spec()
    spec = cell.attack_spec({"beta": 0.4})
    assert spec is not None and dict(spec.params) == {"beta": 0.4}


def test_the_shipped_examples_parse(tmp_path: Path, victim_zip: Path) -> None:
    (tmp_path / "examples").mkdir()
    (tmp_path / ".jamrl-cache").mkdir()
    shutil.copy(victim_zip, tmp_path / ".jamrl-cache" / "cartpole-dqn.zip")
    for name in ("cartpole.toml", "banana_budget_sweep.toml"):
        shutil.copy(EXAMPLES / name, tmp_path / "examples" / name)
    cartpole = load_grid(tmp_path / "examples" / "cartpole.toml")
    assert len(cartpole.cells) == 1 + 3 * 2 * 4 and not cartpole.missing
    banana = load_grid(tmp_path / "examples" / "banana_budget_sweep.toml")
    assert len(banana.cells) == 3 * 2 * 8 and len(set(banana.budgets)) == 8


def test_allow_env_mismatch_is_a_grid_option(tmp_path: Path, victim_zip: Path) -> None:
    text = 'envs = ["CartPole-v1"]\nvictims = ["victim.zip"]\ntimings = ["random"]\n'
    assert load_grid(write(tmp_path, text)).allow_env_mismatch is False
    assert load_grid(write(tmp_path, text + "allow_env_mismatch = true\n")).allow_env_mismatch
    with pytest.raises(GridError, match="allow_env_mismatch: must be true or false"):
        load_grid(write(tmp_path, text + 'allow_env_mismatch = "yes"\n'))


def test_a_grid_past_max_cells_is_refused_before_any_cell_is_made(monkeypatch) -> None:
    import jamrl.experiments.grid as grid_module
    from jamrl.experiments.grid import MAX_CELLS

    def no_cells(*args, **kwargs):  # pragma: no cover - the test fails if called
        raise AssertionError("a cell was made")

    monkeypatch.setattr(grid_module._CellMaker, "make", no_cells)
    monkeypatch.setattr(grid_module, "victim_fingerprint", no_cells)
    data = {
        "victims": ["zoo:banana-dqn"] * 10,
        "timings": ["random", "lin"],
        "seeds": list(range(0, 100 * 1000, 100)),  # 10 x 2 x 1,000 x 5 budgets = 100,000
        "budgets": ["none", 10, 20, 40, 80],
    }
    with pytest.raises(AssertionError, match="a cell was made"):  # at the limit: it expands
        parse_grid(data)
    data["seeds"] = list(range(0, 100 * 10**5, 100))
    with pytest.raises(GridError) as refused:
        parse_grid(data)
    message = str(refused.value)
    assert "\n" not in message and f"more than {MAX_CELLS:,}" in message
    assert "10,000,000 cells (10 victims x 100,000 seeds x 2 timings x 5 budgets)" in message


def test_ten_thousand_cells_expand(victim_zip: Path) -> None:
    """10^4 cells: one fingerprint per victim, not one per cell (benchmarks/bench_grid.py
    times it)."""
    import jamrl.experiments.grid as grid_module

    data = {
        "envs": ["CartPole-v1"],
        "victims": [str(victim_zip)],
        "timings": ["lin", "wma"],
        "noises": ["zero", "fgsm", "uniform", "gaussian", "pgd"],
        "budgets": ["none", 10, 20, 40, 80],
        "betas": [0.1, 0.3],
        "seeds": list(range(0, 100 * 100, 100)),
    }
    grid = parse_grid(data)
    assert len(grid.cells) == 10_000 == len({(c.key, c.seed) for c in grid.cells})
    assert grid.cells[0] == make_cell(
        "CartPole-v1", str(victim_zip), "lin", "zero", None, {"beta": 0.1}, 0, 10
    )
    assert grid_module.grid_size(data) == (
        10_000, "1 env x 1 victim x 100 seeds x 2 timings x 5 noises x 5 budgets x 2 betas"
    )  # fmt: skip


def test_a_cell_without_wrappers_keeps_the_key_it_always_had() -> None:
    """The committed stores (``docs/results/results.sqlite``) are keyed by these hashes."""
    plain = Cell("CartPole-v1", "dqn.zip", "random", "zero", 40, seed=0, episodes=3)
    full = Cell(
        "CartPole-v1", "dqn.zip", "lin", "fgsm", None, (("beta", 0.3), ("eps", 0.1)), 5, 7,
        (("victim", "ab" * 32),), (("render_mode", "rgb_array"),),
    )  # fmt: skip
    assert (plain.key, full.key) == ("b0f8394aa65bd76f", "5cfba2d577454867")
    assert "wrappers" not in plain.config() and plain.env_source() == "CartPole-v1"


WRAPPED = """
envs = ["minigrid:MiniGrid-Empty-5x5-v0"]
victims = ["victim.zip"]
timings = ["never", "random"]
budgets = [3]
episodes = 2
"""
IMG = "minigrid.wrappers:ImgObsWrapper"
LIMIT = 'gymnasium.wrappers:TimeLimit:{"max_episode_steps":20}'


def test_wrappers_are_part_of_the_key_and_of_the_env(tmp_path: Path, victim_zip: Path) -> None:
    pytest.importorskip("minigrid")
    import pickle

    from jamrl.envs.wrappers import WrappedEnvFactory

    plain = load_grid(write(tmp_path, WRAPPED))
    limit = 'gymnasium.wrappers:TimeLimit:{"max_episode_steps": 20}'
    text = WRAPPED + f"wrappers = ['{IMG}', '{limit}']\n"
    wrapped = load_grid(write(tmp_path, text))
    assert all(c.wrappers == (IMG, LIMIT) for c in wrapped.cells)  # canonical, in order
    assert all(c.wrappers == () for c in plain.cells)
    assert {c.key for c in wrapped.cells}.isdisjoint(c.key for c in plain.cells)
    cell = wrapped.cells[0]
    assert cell.config()["wrappers"] == [IMG, LIMIT]
    source = pickle.loads(pickle.dumps(cell)).env_source()  # as a worker rebuilds it
    assert isinstance(source, WrappedEnvFactory) and str(source) == cell.env
    env = source()
    assert env.observation_space.shape == (7, 7, 3) and env.spec.max_episode_steps == 20
    assert cell.make_env().observation_space.shape == (7, 7, 3)
    reordered = make_cell(cell.env, cell.victim, wrappers=[LIMIT, IMG])
    assert reordered.key != make_cell(cell.env, cell.victim, wrappers=[IMG, LIMIT]).key


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ('["no_such_module_xyz:Wrap"]', "wrappers[0]: wrapper 'no_such_module_xyz:Wrap': cannot "),
        ('["gymnasium:make"]', "wrappers[0]: wrapper 'gymnasium:make': gymnasium:make is a "),
        ("['gymnasium.wrappers:TimeLimit:{bad']", "keyword arguments are not valid JSON"),
        ('"minigrid.wrappers:ImgObsWrapper"', "wrappers: must be a list"),
        ("[3]", "wrappers[0]: must be a non-empty string"),
    ],
)
def test_a_bad_wrapper_is_a_grid_error_naming_it(
    tmp_path: Path, victim_zip: Path, value: str, message: str
) -> None:
    with pytest.raises(GridError) as exc:
        load_grid(write(tmp_path, GOOD + f"wrappers = {value}\n"))
    assert message in str(exc.value)


def test_a_module_id_is_a_grid_env_and_its_module_is_imported(tmp_path: Path, victim_zip) -> None:
    pytest.importorskip("minigrid")
    text = 'envs = ["ENV"]\nvictims = ["victim.zip"]\ntimings = ["never"]\n'
    grid = load_grid(write(tmp_path, text.replace("ENV", "minigrid:MiniGrid-Empty-5x5-v0")))
    assert grid.cells[0].env == "minigrid:MiniGrid-Empty-5x5-v0"
    with pytest.raises(GridError, match=r"^envs\[0\]: environment 'no_such_env_module_xyz:T-v0': "):
        load_grid(write(tmp_path, text.replace("ENV", "no_such_env_module_xyz:T-v0")))
    with pytest.raises(GridError, match=r"envs\[0\]: unknown environment 'minigrid:NoSuch-v0'"):
        load_grid(write(tmp_path, text.replace("ENV", "minigrid:NoSuch-v0")))
