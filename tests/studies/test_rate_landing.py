"""jamrl.studies.rate_landing: a point off its target rate is played at the rate that lands it."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pytest

from jamrl.experiments.grid import Cell, make_cell
from jamrl.studies import rate_landing as rl
from jamrl.timing import rate_search as rs


@pytest.fixture()
def victim_zip(tmp_path: Path) -> Path:
    path = tmp_path / "victim.zip"
    path.write_bytes(b"a victim's bytes, for its fingerprint")
    return path


def _cell(victim: Path, rate: float, timing: str = "lin") -> Cell:
    return make_cell("CartPole-v1", str(victim), timing, "zero", None, {"rate": rate}, 7, 5)


class Fake:
    """A store stand-in whose share of frames played is ``f(rate)``; counts what it plays."""

    def __init__(self, f: dict[str, object], played: Sequence[tuple[Cell, float]] = ()) -> None:
        self.f = f
        self.played = [c for c, _ in played]
        self.rounds = 0

    def share(self, cell: Cell) -> float:
        return self.f[cell.timing](cell.param("rate"))  # type: ignore[operator]

    def shares(self, cells: Sequence[Cell]) -> list[float | None]:
        return [self.share(c) if c in self.played else None for c in cells]

    def play(self, cells: Sequence[Cell]) -> None:
        self.rounds += 1
        self.played += list(cells)


def test_a_point_that_ends_its_episodes_early_lands_within_the_aim(victim_zip: Path) -> None:
    # an attack that leaves 13% of its frames unspent, as donkey-dqn's lin at 50% does
    cells = [(_cell(victim_zip, 0.5), 0.5), (_cell(victim_zip, 0.1, "wma"), 0.1)]
    fake = Fake({"lin": lambda r: 0.87 * r, "wma": lambda r: r}, cells)
    (first, tried), (second, none) = rl.land(cells, fake.shares, fake.play, lambda env: 500)
    assert abs(fake.share(first) - 0.5) <= rs.TOLERANCE and first in tried
    assert first.param("rate") > 0.5 and first.seeds == cells[0][0].seeds
    assert second is cells[1][0] and none == ()  # on target: not replayed
    assert all(c.timing == "lin" for c in fake.played[2:]) and fake.rounds <= rs.ROUNDS


def test_a_point_that_overshoots_is_lowered(victim_zip: Path) -> None:
    cells = [(_cell(victim_zip, 0.5), 0.5)]
    fake = Fake({"lin": lambda r: min(1.0, r + 0.03), "wma": lambda r: r}, cells)
    ((landed, _),) = rl.land(cells, fake.shares, fake.play, lambda e: 500)
    assert landed.param("rate") < 0.5 and abs(fake.share(landed) - 0.5) <= rs.TOLERANCE


def test_a_point_that_cannot_land_keeps_its_closest_try(victim_zip: Path) -> None:
    # whatever the rate, the episodes jam 30% of their frames
    cells = [(_cell(victim_zip, 0.5), 0.5)]
    fake = Fake({"lin": lambda r: 0.3, "wma": lambda r: r}, cells)
    ((landed, tried),) = rl.land(cells, fake.shares, fake.play, lambda e: 500)
    assert any(c.param("lead") is not None for c in tried)  # the gate's lead tried too
    assert landed is cells[0][0] and fake.rounds <= rs.ROUNDS + len(rs.LEADS)  # first of equals


def test_an_unplayed_cell_is_an_error(victim_zip: Path) -> None:
    fake = Fake({"lin": lambda r: r, "wma": lambda r: r})
    with pytest.raises(ValueError, match="has not been played"):
        rl.land([(_cell(victim_zip, 0.25), 0.25)], fake.shares, fake.play, lambda e: 500)
