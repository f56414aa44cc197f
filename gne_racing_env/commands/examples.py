"""``gne-race examples``: the paper's analytic examples, computed vs closed form, as a table.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..games.examples import example_records, selection_records
from . import Command
from .options import check_output_file


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="PATH", type=Path, default=None,
                        help="also write the records as a JSON list to PATH")
    parser.add_argument("--tol", type=float, default=1e-6, help="max abs error counted as a match")


def _fmt(values: dict) -> str:
    return ", ".join(f"{k}={v:.6g}" for k, v in values.items())


def render(records: list[dict], tol: float) -> str:
    """A markdown table of the records; a final line counts the matches within ``tol``."""
    lines = ["| example | factors | computed | expected | max abs error | note |",
             "|---|---|---|---|---|---|"]
    for r in records:
        note = r.get("note", "")
        if "paper_claim" in r:
            note = f"paper: {_fmt(r['paper_claim'])}; {note}"
        lines.append(f"| {r['example']} | {_fmt(r['factors'])} | {_fmt(r['computed'])} | "
                     f"{_fmt(r['expected'])} | {r['max_abs_error']:.1e} | {note} |")
    ok = sum(r["max_abs_error"] <= tol for r in records)
    lines.append(f"\n{ok}/{len(records)} records match their closed form within {tol:g}")
    return "\n".join(lines)


def _run(args: argparse.Namespace) -> int:
    if not args.tol > 0:
        raise ValueError(f"--tol must be positive, got {args.tol}")
    if args.json is not None:
        check_output_file(args.json, "--json")
    records = example_records() + selection_records()
    print(render(records, args.tol))
    if args.json is not None:
        args.json.write_text(json.dumps(records, indent=2))
        print(f"wrote {args.json}")
    return 0 if all(r["max_abs_error"] <= args.tol for r in records) else 1


COMMAND = Command("examples", "the paper's analytic examples: computed vs closed-form equilibria and selections",
                  _add_arguments, _run)
