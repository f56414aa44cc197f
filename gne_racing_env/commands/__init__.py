"""Subcommands of ``gne-race``; each module registers itself with ``gne_racing_env.cli.command``."""
