"""Whether a hardening gain holds on a second training seed (the defence report's last section).

A hardened zoo entry ``NAME-sK`` (``jamrl harden --seed K``: the same original, mixture and
steps as ``NAME``) is judged by the report as every pair is (``defense.verdict``: per
attack, the hardened victim's damage minus the original's, seed-paired, Holm-corrected
over the pair's attacks). This section sets the two seeds' judgements side by side: each
verdict, and under how many attacks hardening takes damage away (or adds it) on each
seed and on both. The gain *holds* when the second seed's verdict is the first's.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from jamrl.studies.defense import OUTCOMES, DefensePair, DefensePoint, verdict


def replicas(pairs: Sequence[DefensePair]) -> list[tuple[DefensePair, DefensePair, int]]:
    """``(seed 0's pair, seed K's pair, K)`` for every ``NAME-sK`` whose ``NAME`` is a pair.

    Examples:
        >>> a = DefensePair("zoo:x", "zoo:x-hard", "E")
        >>> b = DefensePair("zoo:x", "zoo:x-hard-s1", "E")
        >>> [(p.label, q.label, k) for p, q, k in replicas([a, b])]
        [('x-hard', 'x-hard-s1', 1)]
    """
    by = {p.label: p for p in pairs}
    out = []
    for pair in pairs:
        m = re.fullmatch(r"(.+)-s(\d+)", pair.label)
        if m and m.group(1) in by:
            out.append((by[m.group(1)], pair, int(m.group(2))))
    return out


def markdown(points: Sequence[DefensePoint], pairs: Sequence[DefensePair]) -> str:
    """The section: one row per second seed, or an empty string when there is none."""
    found = replicas(pairs)
    if not found:
        return ""
    lines = [
        "\n## Does the gain hold on a second training seed?\n",
        "The same original, mixture and steps, hardened with another `--seed`; each judged "
        "as above. Attacks: those both seeds were measured under (the clean cost aside); "
        "*takes away* / *adds*: Holm finds the hardened victim's damage below / above the "
        "original's under that attack.\n",
        "| hardened victim | verdict, seed 0 | verdict, seed K | attacks | takes away: "
        "seed 0 / seed K / both | adds: seed 0 / seed K / both | holds |",
        "|---|---|---|---|---|---|---|",
    ]
    for first, second, k in found:
        v0, vk = verdict(points, first), verdict(points, second)
        common = sorted(set(v0.signs) & set(vk.signs))
        up = [sum(v.signs[a] > 0 for a in common) for v in (v0, vk)]
        down = [sum(v.signs[a] < 0 for a in common) for v in (v0, vk)]
        both_up = sum(v0.signs[a] > 0 and vk.signs[a] > 0 for a in common)
        both_down = sum(v0.signs[a] < 0 and vk.signs[a] < 0 for a in common)
        holds = "yes" if v0.outcome == vk.outcome else "no"
        lines.append(
            f"| {first.label} (seed {k}: {second.label}) | {OUTCOMES[v0.outcome]} | "
            f"{OUTCOMES[vk.outcome]} | {len(common)} | {up[0]} / {up[1]} / {both_up} | "
            f"{down[0]} / {down[1]} / {both_down} | {holds} |"
        )
    return "\n".join(lines) + "\n"
