"""Experiments: grids of cells, a resumable SQLite store, local and Ray backends, reports.

* ``reproduce(out_dir, quick=...)`` (in ``table1``) runs the paper's Table 1
  grid and writes ``table1.md``, ``results.csv``, ``fig1.png``, ``fig3.png``
  and ``report.md``.
* ``sweep(grid_toml, out_dir, ...)`` (in ``engine``) runs any ``GRID.toml``
  (see ``jamrl.experiments.grid``), with ``budget_sweep.png`` for several budgets.

Both resume: the store keys each episode by its cell's configuration hash and
its seed. The names are imported on first use, so importing this package (and
``jamrl.experiments.command``) stays cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from jamrl.experiments.engine import sweep
    from jamrl.experiments.grid import GridError
    from jamrl.experiments.table1 import reproduce

__all__ = ["GridError", "reproduce", "sweep"]

_WHERE = {"reproduce": "table1", "sweep": "engine", "GridError": "grid"}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(f"jamrl.experiments.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'jamrl.experiments' has no attribute {name!r}")
