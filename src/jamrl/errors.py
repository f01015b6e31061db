"""jamrl's errors: one base, a few kinds; the CLI maps every one to exit code 2.

``JamrlError`` subclasses ``ValueError``, so code that caught ``ValueError``
before keeps working. Library modules raise these and never import the CLI.
"""

from __future__ import annotations

__all__ = [
    "AdversaryError",
    "GridError",
    "JamrlError",
    "JamrlWarning",
    "NonFiniteError",
    "RolloutError",
    "SpecError",
    "VictimError",
]


class JamrlError(ValueError):
    """Bad input to jamrl: a message that says what was wrong and what to do."""


class JamrlWarning(UserWarning):
    """Something that runs but may not mean what it seems; the CLI prints it as one line."""


class VictimError(JamrlError):
    """A victim cannot be loaded or does not fit the environment."""


class AdversaryError(JamrlError):
    """A PEPG adversary cannot be loaded, trained as asked, or used on this victim."""


class GridError(JamrlError):
    """A sweep grid (GRID.toml) is malformed; the message names the offending field."""


class SpecError(JamrlError):
    """A spec string (``zoo:NAME``, ``PREFIX.json``, ``algo:PATH``...) names nothing usable."""


class RolloutError(JamrlError):
    """An environment, a victim or an attack raised during a rollout.

    The message names the env, the episode seed and step, and the original
    error's type; the original is the ``__cause__``.
    """


class NonFiniteError(RolloutError):
    """A NaN or an infinity entered a rollout (observation, reward, victim output)."""
