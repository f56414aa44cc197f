"""gne-race: generalized Nash equilibria of dynamic games with shared constraints, and GNE-MPC
cars racing in a PettingZoo env.

Every subcommand is a :class:`~gne_racing_env.commands.Command` of :data:`COMMANDS`. User errors
(``ValueError``/``KeyError``) become a one-line message on stderr and exit status 2, never a
traceback; output paths are checked (:mod:`gne_racing_env.commands.options`) before any work.
"""
from __future__ import annotations

import argparse
import sys

from .commands import evaluate, examples, montecarlo, race, respond, sweep

COMMANDS = (race.DEMO, race.RACE, montecarlo.COMMAND, sweep.COMMAND, examples.COMMAND, evaluate.COMMAND,
            respond.COMMAND)
DESCRIPTION = ("gne-race: generalized Nash equilibria of dynamic games with shared constraints, and GNE-MPC "
               "cars racing in a PettingZoo env")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gne-race", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        p = sub.add_parser(command.name, help=command.help, description=command.help,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        command.add_arguments(p)
        p.set_defaults(run=command.run)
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


if __name__ == "__main__":
    sys.exit(main())
