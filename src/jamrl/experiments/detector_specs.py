"""The specs of a grid's ``detectors`` key: read, verified, matched to the grid's victims.

``detectors = ["zoo:banana-dqn-detector", "PREFIX"]`` names detector entries as ``jamrl
detect --detector`` takes them (``zoo:NAME``, listed by ``jamrl zoo``, or the path prefix
``jamrl train-detector --out`` wrote, relative to the grid file). Each is verified when
the grid is read (its weights' and manifest's hashes, ``jamrl.zoo.manifest.read_entry``);
each ``(env, victim)`` pair of the grid is watched by the entries trained on that victim
(its weights' SHA-256) and env; a pair that none watches, or an entry that watches no
pair, is a ``GridError``, before any work. What a watched cell plays and how it is scored
is ``jamrl.experiments.detectors``; this module sits below the grid and imports none of it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from jamrl.errors import GridError, JamrlError

__all__ = ["DetectorAxis", "Entry", "detector_fingerprint"]


def detector_fingerprint(spec: str) -> str | None:
    """The ``manifest_sha256`` of a detector entry (it covers the weights' hash, the
    thresholds and the statistics), or None if it cannot be read."""
    from jamrl.zoo.manifest import MANIFEST_HASH, read_manifest

    try:
        return str(read_manifest(spec, "detector").get(MANIFEST_HASH, "")) or None
    except JamrlError:
        return None


@dataclass(frozen=True)
class Entry:
    """A verified detector entry: its spec and what it was trained on."""

    spec: str
    victim: str
    victim_sha256: str
    env: str


@dataclass(frozen=True)
class DetectorAxis:
    """A grid's ``detectors``: the verified entries, in the grid's order."""

    entries: tuple[Entry, ...]

    @classmethod
    def parse(cls, values: Sequence[Any], base: Path) -> DetectorAxis:
        """Each spec verified (``GridError`` naming ``detectors[i]``); duplicates once."""
        from jamrl.zoo.manifest import entry_paths, read_entry

        entries: dict[str, Entry] = {}
        for i, value in enumerate(values):
            where = f"detectors[{i}]"
            if not isinstance(value, str) or not value:
                raise GridError(f"{where}: must be a non-empty string, got {value!r}")
            spec = value
            if not spec.startswith("zoo:"):
                path = Path(spec)
                path = path if path.is_absolute() else (base / path).resolve()
                spec = str(entry_paths(path)[0].with_suffix(""))
            try:
                meta = read_entry(spec, "detector").manifest
            except JamrlError as exc:
                raise GridError(f"{where}: {exc}") from exc
            entries.setdefault(
                spec,
                Entry(
                    spec,
                    str(meta.get("victim", "?")),
                    str(meta.get("victim_sha256", "")),
                    str(meta.get("env", "")),
                ),
            )
        return cls(tuple(entries.values()))

    def assign(
        self, pairs: Sequence[tuple[str, str]], digest: Callable[[str], str | None]
    ) -> dict[tuple[str, str], tuple[str, ...]]:
        """Per ``(env, victim)`` pair, the specs of the entries trained on that victim's
        weights (``digest``: its SHA-256) and env. ``GridError`` for a pair that none
        watches and for an entry that watches no pair; a victim whose weights are missing
        is skipped (its cells are n/a)."""
        fits: dict[tuple[str, str], tuple[str, ...]] = {}
        for env, victim in pairs:
            sha = digest(victim)
            if sha is not None:
                fits[env, victim] = tuple(
                    sorted(e.spec for e in self.entries if (e.victim_sha256, e.env) == (sha, env))
                )
        used = {spec for fit in fits.values() for spec in fit}
        for i, e in enumerate(self.entries):
            if e.spec not in used and fits:
                raise GridError(
                    f"detectors[{i}]: {e.spec} watches {e.victim} on {e.env}, none of the "
                    "grid's victims and envs"
                )
        for (env, victim), fit in fits.items():
            if not fit:
                raise GridError(
                    f"detectors: none watches {victim} on {env} (the entries watch "
                    f"{'; '.join(f'{e.victim} on {e.env}' for e in self.entries)}); add a "
                    f"detector trained on it (`jamrl train-detector --victim {victim}`) or "
                    "give it a grid of its own"
                )
        return fits
