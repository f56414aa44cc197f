"""Subcommands of ``gne-race``; each module registers itself with ``gne_racing_env.cli.command``."""
from . import examples  # noqa: F401  (gne-race examples, demo)
from . import sweep  # noqa: F401  (gne-race sweep)
from . import evaluate  # noqa: F401  (gne-race evaluate)
