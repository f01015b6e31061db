"""The zoo's shipped detectors (``NAME-detector``): one per victim, each recording how it
was made, and the docs' table of them quoting their manifests."""

from __future__ import annotations

import json

import pytest

from jamrl import zoo

DETECTORS = sorted(zoo.ZOO_DIR.glob("*-detector.json"))


def test_every_scenario_victim_has_a_detector() -> None:
    names = {p.stem.removesuffix("-detector") for p in DETECTORS}
    assert names == {f"{s}-{a}" for s in ("banana", "reacher", "donkey") for a in ("dqn", "a3c")}


@pytest.mark.parametrize("path", DETECTORS, ids=[p.stem for p in DETECTORS])
def test_a_detector_records_its_victim_data_time_and_held_out_rates(path) -> None:
    meta = json.loads(path.read_text())
    victim = json.loads((zoo.ZOO_DIR / f"{path.stem.removesuffix('-detector')}.json").read_text())
    assert meta["kind"] == "detector" and meta["victim"] == f"zoo:{victim['name']}"
    assert meta["victim_sha256"] == victim["sha256"] and meta["env"] == victim["env"]
    assert meta["seconds"] > 0 and meta["load_average"]["start"] and meta["train"]["command"]
    seeds = {meta["data"][part]["seed"] for part in ("train", "calibration", "heldout")}
    assert len(seeds) == 3  # disjoint blocks of seeds
    for d in meta["detectors"].values():
        low, high = d["heldout_fpr_interval"]
        assert low <= d["heldout_fpr"] <= high and d["calibration_fpr"] <= meta["fpr"] + 1e-9


def _row(meta: dict) -> str:
    held = meta["data"]["heldout"]["episodes"]
    rates = ", ".join(
        f"{name} {100 * d['heldout_fpr']:.2f}% [{100 * d['heldout_fpr_interval'][0]:.2f}, "
        f"{100 * d['heldout_fpr_interval'][1]:.2f}]"
        for name, d in meta["detectors"].items()
    )
    return f"| {meta['name']} | {held} | {rates} | {meta['seconds']:.0f} s |"


def test_the_docs_detectors_table_quotes_every_detector_from_its_manifest() -> None:
    docs = zoo.ZOO_DIR.parents[2] / "docs" / "zoo.md"
    if not docs.is_file():
        pytest.skip("no docs/ beside this install (an installed package, not a checkout)")
    text = docs.read_text()
    table = text.split("<!-- detectors-table -->")[1].split("<!-- /detectors-table -->")[0]
    rows = table.strip().splitlines()[2:]
    assert rows == [_row(json.loads(p.read_text())) for p in DETECTORS]
