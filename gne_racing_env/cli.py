"""The ``gne-race`` command.

Every subcommand is a function ``run(args) -> int`` registered in ``COMMANDS`` together with
an ``add_arguments(parser)`` function. User errors (``ValueError``/``KeyError``) become a
one-line message on stderr and exit status 2, never a traceback; output paths are checked
(:func:`check_output_dir`, :func:`check_output_file`) before any work.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Callable

DESCRIPTION = ("gne-race: generalized Nash equilibria of dynamic games with shared constraints, and GNE-MPC "
               "cars racing in a PettingZoo env")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (the message names the option, not this function)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def _directory_problem(path: Path) -> str | None:
    """Why directory ``path`` cannot take output (it is created if missing), or ``None``."""
    if path.exists() and not path.is_dir():
        return "a file is in the way (it must be a directory)"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"cannot create the directory ({exc.strerror or exc})"
    if not os.access(path, os.W_OK | os.X_OK):
        return "the directory is not writable"
    return None


def check_output_dir(path: Path, option: str = "--out") -> Path:
    """Create the output directory ``path`` now (before the work) or raise ``ValueError`` with a
    one-line reason naming ``option``: a file in the way, no permission, a read-only place."""
    path = Path(path)
    problem = _directory_problem(path)
    if problem:
        raise ValueError(f"{option} {path}: {problem}")
    return path


def check_output_file(path: Path, option: str) -> Path:
    """Make sure the file ``path`` can be written (its directory created, nothing in the way, an
    existing file left untouched) or raise ``ValueError`` with a one-line reason naming ``option``."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{option} {path}: is a directory (it must be a file)")
    problem = _directory_problem(path.parent)
    if problem:
        raise ValueError(f"{option} {path}: {problem.replace('the directory', 'its directory')}")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{option} {path}: the file is not writable")
    return path


# name -> (help, add_arguments, run); filled in by the subcommand modules below.
COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]] = {}


def command(name: str, help: str, add_arguments: Callable[[argparse.ArgumentParser], None]):
    """Decorator registering ``run(args) -> int`` as subcommand ``name``."""

    def register(run):
        COMMANDS[name] = (help, add_arguments, run)
        return run

    return register


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gne-race", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (help_text, add_arguments, run) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        add_arguments(p)
        p.set_defaults(run=run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except (ValueError, KeyError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"gne-race {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gne-race {args.command}: interrupted", file=sys.stderr)
        return 130


# Subcommand modules register themselves on import.
from gne_racing_env import commands  # noqa: E402,F401

if __name__ == "__main__":
    sys.exit(main())
