"""The zoo's extra training seeds (``NAME-sSEED``): each made by its base entry's recipe,
with its wall time, the machine's load, its clean score over 100 episodes and whether it
met the recipe's target."""

from __future__ import annotations

import json
import re

import pytest

from jamrl import zoo

SEEDS = sorted(p for p in zoo.ZOO_DIR.glob("*.json") if re.search(r"-s[0-9]+$", p.stem))


def test_the_seed_names_follow_the_base_names() -> None:
    for path in SEEDS:
        base = re.sub(r"-s[0-9]+$", "", path.stem)
        assert (zoo.ZOO_DIR / f"{base}.json").is_file(), f"{path.stem} has no base entry {base}"


@pytest.mark.parametrize("path", SEEDS, ids=[p.stem for p in SEEDS])
def test_a_seed_records_how_and_where_it_was_made(path) -> None:
    meta = json.loads(path.read_text())
    base = json.loads((zoo.ZOO_DIR / f"{re.sub(r'-s[0-9]+$', '', path.stem)}.json").read_text())
    seed = int(path.stem.rsplit("-s", 1)[1])
    train = meta["train"]
    assert train["seed"] == seed and seed != base["train"]["seed"]
    assert meta["algo"] == base["algo"] and meta["env"] == base["env"]
    if "harden" in meta:  # a hardening run's seed: the base's mix, original and steps
        ours, theirs = meta["harden"], base["harden"]
        assert ours["seed"] == seed and ours["from"] == theirs["from"]
        assert ours["steps"] == theirs["steps"]
        assert [(m["spec"], m["weight"]) for m in ours["mix"]] == [
            (m["spec"], m["weight"]) for m in theirs["mix"]
        ]
        assert train["wall_time_s"] > 0 and ours["machine"]["loadavg_end"]
    else:
        recipe = train["recipe"]  # the base's knobs, unchanged (later fields may be added)
        assert {k: recipe.get(k) for k in base["train"]["recipe"]} == base["train"]["recipe"]
        assert train["wall_time_s"] > 0 and train["machine_load"]["samples"] >= 2
    assert meta["clean"]["episodes"] == 100 and meta["clean"]["seed"] == base["clean"]["seed"]
    target = meta["target"]
    assert target["met"] == (meta["clean"]["mean_return"] >= target["clean_mean_at_least"])
    for suffix in (".safetensors", ".curve.csv", ".curve.png"):
        assert path.with_suffix("").with_name(path.stem + suffix).is_file()


def _row(meta: dict) -> str:
    train, clean, target = meta["train"], meta["clean"], meta["target"]
    met = f"{'yes' if target['met'] else 'no'} (>= {target['clean_mean_at_least']:g})"
    if "harden" in meta:  # jamrl harden records the load average at its start and end
        m = meta["harden"]["machine"]
        load = f"{m['loadavg_start'][0]:.2f} at start, {m['loadavg_end'][0]:.2f} at end"
    else:
        x = train["machine_load"]
        load = f"{x['load1_min']:.2f} / {x['load1_mean']:.2f} / {x['load1_max']:.2f}"
    return (
        f"| {meta['name']} | {train['seed']} | {clean['mean_return']:.2f} ± "
        f"{clean['std_return']:.2f} | {met} | {train['wall_time_s']:.0f} s | {load} |"
    )


def test_the_docs_seeds_table_quotes_every_seed_from_its_manifest() -> None:
    docs = zoo.ZOO_DIR.parents[2] / "docs" / "zoo.md"
    if not docs.is_file():
        pytest.skip("no docs/ beside this install (an installed package, not a checkout)")
    table = docs.read_text().split("<!-- seeds-table -->")[1].split("<!-- /seeds-table -->")[0]
    rows = [line for line in table.strip().splitlines()[2:]]
    assert rows == [_row(json.loads(p.read_text())) for p in SEEDS]
