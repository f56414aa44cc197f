"""Subcommands of ``gne-race``; each module registers itself with ``gne_racing_env.cli.command``."""
from . import race  # noqa: F401  (gne-race demo, race)
from . import montecarlo  # noqa: F401  (gne-race montecarlo)
from . import sweep  # noqa: F401  (gne-race sweep)
from . import examples  # noqa: F401  (gne-race examples)
from . import evaluate  # noqa: F401  (gne-race evaluate)
