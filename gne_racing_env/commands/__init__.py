"""Subcommands of ``gne-race``: each module defines its :class:`Command` (``gne_racing_env.cli`` lists them)."""
from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import NamedTuple


class Command(NamedTuple):
    """One subcommand: its name, one-line help, ``add_arguments(parser)`` and ``run(args) -> exit code``."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
