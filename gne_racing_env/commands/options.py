"""What every ``gne-race`` subcommand checks the same way: argparse number types whose messages
name the option (argparse prefixes them with it), output paths checked before any work, so
that a bad path costs one line and exit status 2, never a traceback after the computing, and
the options several subcommands share."""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from ..racing.game import COLLISION_MODELS


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (the message names the option, not this function)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _integer_at_least(text: str, low: int, what: str) -> int:
    """``text`` as an integer >= ``low``, else ``ArgumentTypeError`` saying it must be ``what``."""
    try:
        value = int(text)
    except ValueError:
        value = low - 1
    if value < low:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
    return value


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _integer_at_least(text, 0, "a non-negative integer")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _integer_at_least(text, 1, "a positive integer")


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


def add_collision_argument(parser: argparse.ArgumentParser) -> None:
    """``--collision exact|linearized``: the GNE-MPC agents' collision rows
    (:class:`~gne_racing_env.racing.game.GameConfig`)."""
    parser.add_argument("--collision", choices=COLLISION_MODELS, default="exact",
                        help="the GNE-MPC agents' collision rows: exact (the paper's) or linearized "
                             "(half-planes, re-linearized every solve: faster)")
