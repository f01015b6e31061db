"""Every number the docs quote about a result is recomputed from ``docs/results/``.

``docs/claims.toml`` is the table of claims this test reads. Each ``[[claim]]`` names a
doc, a fragment of it (verbatim up to line breaks), the number as the fragment quotes it
and how to recompute that number from the committed data; each ``[[table]]`` names a
Markdown table of a doc whose every cell is recomputed the same way (Table 1 from
``results.csv``) or must equal the table a results file holds (``oracle.md``,
``defense.md``). A rerun that moves a quoted number fails here, naming the claim, so the
docs change with the data, never silently behind it.

The lookups, few and general (``KINDS``):

* ``episodes``: ``results.csv`` rows picked by victim, timing, noise, budget and seeds;
  a statistic of them: ``mean`` / ``std`` (ddof 1) of the return, ``n``, ``rate``
  (100 × attacked frames / frames), ``per_episode`` (attacked frames an episode),
  ``steps`` (mean episode length), ``min_steps`` / ``max_steps``;
* ``paired``: the seed-paired difference of two such picks, ``a`` minus ``b``: its
  ``mean``, ``low`` / ``high`` (the 95% BCa interval the reports use) or ``n``;
* ``csv``: a column (or arithmetic over a row's columns) of the one row of a CSV
  (``curves.csv``, ``defense.csv``) that matches ``where`` and not ``unless``; with
  ``agg`` (``sum``, ``min``, ``max``, ``count``, ``mean``, ``same``), over every such row;
* ``table``: a number in a cell of a Markdown table of a results file (``report.md``,
  ``oracle.md``, ...): the table under a heading, the cell by row and column, the number
  by a regular expression;
* ``text``: the number a regular expression finds, once, in a results file's prose;
* ``json``: a number in a JSON file (``pong.json``) by its path of keys (a list of
  numbers with ``agg``).

A claim's ``expr`` (arithmetic, one comparison, ``min``, ``max``, ``abs``, ``sum`` over
``v0``, ``v1``, ... or the list ``v``) combines its values; ``format`` (``str.format``)
writes the result as the doc does; ``each`` asks several sets of values to write the
same quote ("4.0% of frames" for three timings); ``expect`` stands in for a quote where
the doc words its number ("never fires": a rate of 0). Signs compare with U+2212 and
``-`` alike.
"""

from __future__ import annotations

import ast
import csv
import json
import math
import operator
import re
from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
CLAIMS = ROOT / "docs" / "claims.toml"

Lookup = dict[str, Any]


def squash(text: str) -> str:
    """``text`` with every run of white space one space: a fragment may span lines."""
    return " ".join(text.split())


def same_signs(text: str) -> str:
    return text.replace("\u2212", "-")


@cache
def table_of_claims() -> dict[str, Any]:
    with CLAIMS.open("rb") as f:
        return tomllib.load(f)


@cache
def doc_text(doc: str) -> str:
    return squash((ROOT / doc).read_text())


# --- results.csv: one row per episode -------------------------------------------------


@cache
def episodes() -> tuple[dict[str, Any], ...]:
    with (RESULTS / "results.csv").open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["status"] == "ok"]
    for r in rows:
        r["return"], r["attacks"], r["steps"] = (
            float(r["return"]),
            int(r["attacks"]),
            int(r["steps"]),
        )
        r["seed"] = int(r["seed"])
    return tuple(rows)


def pick(spec: Lookup) -> list[dict[str, Any]]:
    """The episodes of one cell (or of its noises pooled).

    ``victim`` (``zoo:`` implied), ``timing``, ``noise`` (one, a list, or absent for
    every noise), ``budget`` (frames an episode, or ``"none"`` for uncapped; absent:
    any, but the pick must not mix budgets) and ``seeds`` (``[first, last]``).
    """
    victim = spec["victim"] if ":" in spec["victim"] else f"zoo:{spec['victim']}"
    noises = spec.get("noise")
    if isinstance(noises, str):
        noises = [noises]
    budget = spec.get("budget")
    budget = None if budget is None else ("" if budget == "none" else str(budget))
    seeds = spec.get("seeds")
    rows = [
        r
        for r in episodes()
        if r["victim"] == victim
        and r["timing"] == spec["timing"]
        and (noises is None or r["noise"] in noises)
        and (budget is None or r["budget"] == budget)
        and (seeds is None or seeds[0] <= r["seed"] <= seeds[1])
    ]
    assert rows, f"no episodes in results.csv for {spec}"
    assert len({r["budget"] for r in rows}) == 1, f"{spec} mixes budgets: name one"
    assert len({r["seed"] for r in rows}) == len(rows), f"{spec} holds a seed twice"
    return rows


def episode_stat(rows: Sequence[dict[str, Any]], stat: str) -> float:
    returns = np.array([r["return"] for r in rows], float)
    attacks = sum(r["attacks"] for r in rows)
    stats: dict[str, Callable[[], float]] = {
        "n": lambda: float(len(rows)),
        "mean": lambda: float(returns.mean()),
        "std": lambda: float(returns.std(ddof=1)),
        "rate": lambda: 100.0 * attacks / sum(r["steps"] for r in rows),
        "per_episode": lambda: attacks / len(rows),
        "steps": lambda: sum(r["steps"] for r in rows) / len(rows),
        "min_steps": lambda: float(min(r["steps"] for r in rows)),
        "max_steps": lambda: float(max(r["steps"] for r in rows)),
    }
    return stats[stat]()


def lookup_episodes(spec: Lookup) -> float:
    return episode_stat(pick(spec), spec["stat"])


def lookup_paired(spec: Lookup) -> float:
    """``a`` minus ``b`` on the seeds both played (``b`` is often the clean baseline)."""
    from jamrl.experiments.stats import paired_interval

    a = {r["seed"]: r["return"] for r in pick(spec["a"])}
    b = {r["seed"]: r["return"] for r in pick(spec["b"])}
    diff = np.array([a[s] - b[s] for s in sorted(a) if s in b], float)
    assert len(diff) == len(a), f"{spec}: not every episode of a has a twin in b"
    if spec["stat"] == "n":
        return float(len(diff))
    if spec["stat"] == "mean":
        return float(diff.mean())
    low, high = paired_interval(diff)
    return {"low": low, "high": high}[spec["stat"]]


# --- the other results files -------------------------------------------------------


@cache
def csv_rows(name: str) -> tuple[dict[str, str], ...]:
    with (RESULTS / name).open(newline="") as f:
        return tuple(csv.DictReader(f))


def matches(cell: str, want: Any) -> bool:
    if isinstance(want, str):
        return cell == want
    return cell != "" and math.isclose(float(cell), float(want), rel_tol=1e-9)


def matches_any(row: dict[str, str], where: dict[str, Any]) -> bool:
    """Every key of ``where`` matches (a list: any of its values)."""
    return all(
        any(matches(row[k], w) for w in (v if isinstance(v, list) else [v]))
        for k, v in where.items()
    )


AGGREGATES: dict[str, Callable[[list[float]], float]] = {
    "sum": sum,
    "min": min,
    "max": max,
    "count": len,
    "mean": lambda xs: sum(xs) / len(xs),
    "same": lambda xs: xs[0] if all(x == xs[0] for x in xs) else math.nan,
}


def lookup_csv(spec: Lookup) -> float:
    """``column`` (a name, or arithmetic over the row's columns) of the row that matches
    ``where`` and not ``unless``; with ``agg``, aggregated over every row that does."""
    rows = [
        r
        for r in csv_rows(spec["file"])
        if matches_any(r, spec["where"])
        and not ("unless" in spec and matches_any(r, spec["unless"]))
    ]
    if "agg" not in spec:
        assert len(rows) == 1, f"{spec}: {len(rows)} rows of {spec['file']} match, not 1"
    assert rows, f"{spec}: no row of {spec['file']} matches"

    def column(row: dict[str, str]) -> float:
        if spec["column"] in row:
            return float(row[spec["column"]])
        names = {k: float(v) for k, v in row.items() if re.fullmatch(r"-?[\d.e+-]+", v)}
        return float(evaluate(spec["column"], [], names))

    values = [column(r) * spec.get("scale", 1.0) for r in rows]
    return AGGREGATES[spec.get("agg", "sum")](values)


def split_row(line: str) -> list[str]:
    return [c.strip().replace("**", "") for c in line.strip().strip("|").split("|")]


def markdown_table(text: str, after: str) -> list[list[str]]:
    """The first Markdown table after the line holding ``after``: header, then rows."""
    lines = text.splitlines()
    start = next((i for i, line in enumerate(lines) if after in line), None)
    assert start is not None, f"no line holds {after!r}"
    i = next(j for j in range(start, len(lines)) if lines[j].startswith("|"))
    table = []
    while i < len(lines) and lines[i].startswith("|"):
        if not re.fullmatch(r"\|?[\s|:-]+\|?", lines[i]):  # the --- line
            table.append(split_row(lines[i]))
        i += 1
    return table


@cache
def results_text(name: str) -> str:
    return (RESULTS / name).read_text()


def lookup_table(spec: Lookup) -> float:
    head, *rows = markdown_table(results_text(spec["file"]), spec["section"])
    row = [r for r in rows if r[0] == spec["row"]]
    assert len(row) == 1, f"{spec}: {len(row)} rows named {spec['row']!r}"
    cell = row[0][head.index(spec["column"])]
    found = re.search(spec.get("pattern", r"(-?[\d.]+)"), same_signs(cell))
    assert found, f"{spec}: {spec.get('pattern')!r} is not in {cell!r}"
    return float(found.group(spec.get("group", 1)).replace(",", ""))


def lookup_text(spec: Lookup) -> float:
    """The number a regular expression's first group finds in a results file's text."""
    found = re.findall(spec["pattern"], squash(results_text(spec["file"])))
    assert len(found) == 1, f"{spec}: {len(found)} matches in {spec['file']}, not 1"
    return float(found[0].replace(",", ""))


def lookup_json(spec: Lookup) -> float:
    value: Any = json.loads(results_text(spec["file"]))
    for key in spec["path"]:
        value = value[key]
    if "agg" in spec:  # a list of numbers
        value = AGGREGATES[spec["agg"]]([float(x) for x in value])
    return float(value) * spec.get("scale", 1.0)


KINDS: dict[str, Callable[[Lookup], float]] = {
    "episodes": lookup_episodes,
    "paired": lookup_paired,
    "csv": lookup_csv,
    "table": lookup_table,
    "text": lookup_text,
    "json": lookup_json,
}


def value_of(spec: Lookup) -> float:
    return KINDS[spec["kind"]](spec)


# --- combining and writing the values ------------------------------------------------

OPS: dict[type, Callable[..., Any]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.USub: operator.neg,
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
}
FUNCTIONS: dict[str, Callable[..., Any]] = {"min": min, "max": max, "abs": abs, "sum": sum}


def evaluate(expr: str, values: list[float], names: dict[str, float] | None = None) -> Any:
    """``expr``, arithmetic over ``v0``, ``v1``, ... (or ``v``, the list; or ``names``),
    one comparison and a few functions; a tuple gives several numbers to the format."""
    names = {f"v{i}": x for i, x in enumerate(values)} | {"v": values} | (names or {})

    def ev(node: ast.AST) -> Any:
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, int | float):
            return node.value
        if isinstance(node, ast.Name):
            return names[node.id]
        if isinstance(node, ast.Tuple):
            return tuple(ev(e) for e in node.elts)
        if isinstance(node, ast.BinOp):
            return OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp):
            return OPS[type(node.op)](ev(node.operand))
        if isinstance(node, ast.Compare) and len(node.ops) == 1:
            return float(OPS[type(node.ops[0])](ev(node.left), ev(node.comparators[0])))
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            return FUNCTIONS[node.func.id](*(ev(a) for a in node.args))
        raise ValueError(f"{expr!r}: {ast.dump(node)} is not allowed")

    return ev(ast.parse(expr, mode="eval"))


def written(claim: dict[str, Any], specs: list[Lookup]) -> str:
    """The claim's number(s), recomputed from ``specs`` and written as the doc does."""
    values = [value_of(s) for s in specs]
    result = evaluate(claim["expr"], values) if "expr" in claim else tuple(values)
    args = result if isinstance(result, tuple) else (result,)
    return claim["format"].format(*(x + 0.0 for x in args))  # -0.0 writes as 0.0


def value_sets(claim: dict[str, Any]) -> list[list[Lookup]]:
    """``value``: one lookup; ``values``: several, for one quote; ``each``: several sets
    (a lookup or a list of them), every one of which must write the same quote."""
    if "each" in claim:
        return [s if isinstance(s, list) else [s] for s in claim["each"]]
    return [claim["values"] if "values" in claim else [claim["value"]]]


def claim_id(claim: dict[str, Any]) -> str:
    return f"{claim['doc']}: {claim.get('quote', claim.get('text'))}"


CLAIM_LIST: list[dict[str, Any]] = table_of_claims().get("claim", [])


@pytest.mark.parametrize("claim", CLAIM_LIST, ids=[claim_id(c) for c in CLAIM_LIST])
def test_the_quoted_number_is_the_datas(claim: dict[str, Any]) -> None:
    """The fragment is in the doc, and the data writes its number as the doc quotes it.

    A claim without a quote words its number (``expect``: "never fires" is a rate of 0):
    the data must then write as ``expect`` does.
    """
    text = squash(claim.get("text", claim.get("quote", "")))
    assert text in doc_text(claim["doc"]), f"{claim['doc']} no longer says {text!r}"
    if "quote" in claim:
        want = squash(claim["quote"])
        assert want in text, f"{claim['quote']!r} is not in {text!r}"
    else:
        want = claim["format"].format(claim["expect"])
    for specs in value_sets(claim):
        got = written(claim, specs)
        assert same_signs(got) == same_signs(want), (
            f"{claim['doc']} says {want!r} ({text!r}); docs/results gives {got!r}"
        )


# --- whole tables ---------------------------------------------------------------------


def table1_cell(spec: dict[str, Any], row: str, column: str) -> str:
    """A Table 1 cell recomputed from results.csv: every noise's episodes pooled."""
    names = table_of_claims()["names"]
    pick_spec = {"victim": names["victims"][row], "budget": spec["budget"]}
    pick_spec |= names["timings"][column]
    rows = pick(pick_spec)
    s = {k: episode_stat(rows, k) for k in ("mean", "std", "rate", "per_episode")}
    template = spec["baseline"] if pick_spec["timing"] == "never" else spec["cell"]
    return template.format(**s)


def table_cases() -> list[tuple[str, str, str, str]]:
    """(doc, row · column, the doc's cell, the data's cell) for every cell of every table."""
    cases = []
    for spec in table_of_claims().get("table", []):
        head, *rows = markdown_table((ROOT / spec["doc"]).read_text(), spec["after"])
        if "copy" in spec:
            want_head, *want_rows = markdown_table(results_text(spec["copy"]), spec["section"])
            assert head == want_head, f"{spec['doc']}: the header of {spec['after']!r} moved"
            assert [r[0] for r in rows] == [r[0] for r in want_rows], spec["doc"]
            for got, want in zip(rows, want_rows, strict=True):
                for column, g, w in zip(head[1:], got[1:], want[1:], strict=True):
                    cases.append((spec["doc"], f"{got[0]} · {column}", g, w))
            continue
        for got in rows:
            for column, cell in zip(head[1:], got[1:], strict=True):
                ours = cell.split(spec["strip"])[0] if "strip" in spec else cell
                cases.append(
                    (spec["doc"], f"{got[0]} · {column}", ours, table1_cell(spec, got[0], column))
                )
    return cases


def test_every_table_cell_is_the_datas() -> None:
    cases = table_cases()
    assert cases, "docs/claims.toml names no tables"
    wrong = [f"{doc} [{where}]: {got!r}, data {want!r}" for doc, where, got, want in cases]
    wrong = [w for w, (_, _, got, want) in zip(wrong, cases, strict=True) if got != want]
    assert not wrong, "tables out of step with docs/results:\n" + "\n".join(wrong)


def test_the_table_of_claims_is_well_formed() -> None:
    claims = table_of_claims()
    assert CLAIM_LIST, "docs/claims.toml holds no claims"
    keys = {"doc", "text", "quote", "expect", "value", "values", "each", "expr", "format"}
    for claim in CLAIM_LIST:
        assert set(claim) <= keys, claim
        assert sum(k in claim for k in ("value", "values", "each")) == 1, claim
        assert ("quote" in claim) != ("expect" in claim), claim
        assert "text" in claim or "quote" in claim, claim
        for specs in value_sets(claim):
            assert all(spec["kind"] in KINDS for spec in specs), specs
    for spec in claims.get("table", []):
        assert ("copy" in spec) != ("cell" in spec), spec


def test_every_detection_finding_the_docs_quote_is_the_studys_own_words() -> None:
    # docs/detection.md quotes docs/results/detection/findings.md (written by the study);
    # each quoted fragment ("..." split at an ellipsis) must be there verbatim, up to
    # line breaks, so a rerun that moves a number fails here.
    doc = (ROOT / "docs" / "detection.md").read_text()
    section = doc[doc.index("### What it finds") : doc.index("The study's own summary")]
    findings = " ".join((ROOT / "docs/results/detection/findings.md").read_text().split())
    quotes = re.findall(r'"([^"]+)"', " ".join(section.split()))
    assert len(quotes) >= 20
    missing = [
        piece.strip()
        for quote in quotes
        for piece in quote.split("…")
        if piece.strip() and piece.strip() not in findings
    ]
    assert not missing, missing
