"""jamrl's errors: one base, a few kinds; the CLI maps every one to exit code 2.

``JamrlError`` subclasses ``ValueError``, so code that caught ``ValueError``
before keeps working. Library modules raise these and never import the CLI.
"""

from __future__ import annotations

__all__ = ["AdversaryError", "GridError", "JamrlError", "SpecError", "VictimError"]


class JamrlError(ValueError):
    """Bad input to jamrl: a message that says what was wrong and what to do."""


class VictimError(JamrlError):
    """A victim cannot be loaded or does not fit the environment."""


class AdversaryError(JamrlError):
    """A PEPG adversary cannot be loaded, trained as asked, or used on this victim."""


class GridError(JamrlError):
    """A sweep grid (GRID.toml) is malformed; the message names the offending field."""


class SpecError(JamrlError):
    """A spec string (``zoo:NAME``, ``PREFIX.json``, ``algo:PATH``...) names nothing usable."""
