"""``python -m adp_ti.cli``: the ``adp-ti`` command."""

from . import main

main()
