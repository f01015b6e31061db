"""``python -m jamrl.cli``: the ``jamrl`` command."""

from jamrl.cli import main

main()
