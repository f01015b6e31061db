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
from collections.abc import Callable, Mapping, Sequence

Judgement = tuple[str, Mapping[str, int]]
"""A pair's verdict (as the report words it) and, per attack, Holm's sign (+1: hardening
took damage away, -1: it added damage, 0: no decision)."""


def replicas(labels: Sequence[str]) -> list[tuple[str, str, int]]:
    """``(seed 0's pair, seed K's pair, K)`` for every ``NAME-sK`` whose ``NAME`` is a pair.

    Examples:
        >>> replicas(["x-hard", "x-hard-s1", "y-hard-s2"])
        [('x-hard', 'x-hard-s1', 1)]
    """
    out = []
    for label in labels:
        m = re.fullmatch(r"(.+)-s(\d+)", label)
        if m and m.group(1) in labels:
            out.append((m.group(1), label, int(m.group(2))))
    return out


def markdown(labels: Sequence[str], judge: Callable[[str], Judgement]) -> str:
    """The section: one row per second seed, or an empty string when there is none."""
    found = replicas(labels)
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
        (v0, s0), (vk, sk) = judge(first), judge(second)
        common = sorted(set(s0) & set(sk))
        up = [sum(s[a] > 0 for a in common) for s in (s0, sk)]
        down = [sum(s[a] < 0 for a in common) for s in (s0, sk)]
        both_up = sum(s0[a] > 0 and sk[a] > 0 for a in common)
        both_down = sum(s0[a] < 0 and sk[a] < 0 for a in common)
        lines.append(
            f"| {first} (seed {k}: {second}) | {v0} | {vk} | {len(common)} | "
            f"{up[0]} / {up[1]} / {both_up} | {down[0]} / {down[1]} / {both_down} | "
            f"{'yes' if v0 == vk else 'no'} |"
        )
    return "\n".join(lines) + "\n"
