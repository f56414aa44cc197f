"""The training curve of an alpha meta-policy run: win and contact rates over the training races.

Reads ``RUN/monitor.csv`` (every training race in the order it ended, as ``train_alpha.py``
logs it: return ``r``, decisions ``l``, ``win``, ``crash`` = contact with the opponent, opponent
type), cuts the races into ``--blocks`` consecutive blocks of (nearly) equal size, writes
``RUN/training_curve.png`` (win and contact rate of every block with 95% Wilson intervals, at the
block's last training race) and prints the blocks as a markdown table. The training races are
played by the *exploring* policy, so the curve tells whether learning moved the outcomes, not
how the deterministic policy races (that is ``gne-race evaluate``'s job)::

    python -m train.training_curve train/runs/v1-linearized --blocks 6
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from gne_racing_env.checks import positive_int
from gne_racing_env.study.stats import wilson_interval

FIGURE = "training_curve.png"


def read_monitor(path: str | Path) -> list[dict]:
    """The races of a ``monitor.csv`` (SB3's ``VecMonitor`` file: a ``#`` line, a header, one row
    per race) as ``{"return", "decisions", "win", "crash", "opponent"}``; ``ValueError`` when the
    file is missing or lacks those columns."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no training log at {path}")
    lines = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    reader = csv.DictReader(lines)
    missing = {"r", "l", "win", "crash", "opponent"} - set(reader.fieldnames or ())
    if missing:
        raise ValueError(f"{path} is not an alpha training log: no column {', '.join(sorted(missing))}")
    return [{"return": float(row["r"]), "decisions": int(row["l"]), "win": row["win"] == "True",
             "crash": row["crash"] == "True", "opponent": row["opponent"]} for row in reader]


def curve(races: list[dict], blocks: int) -> list[dict]:
    """``blocks`` consecutive blocks of ``races`` (``np.array_split`` sizes): for each, its first
    and last race (1-based), races, win and contact rate with 95% Wilson intervals, mean return.
    ``ValueError`` when there are fewer races than blocks."""
    blocks = positive_int("blocks", blocks)
    if len(races) < blocks:
        raise ValueError(f"{len(races)} races cannot make {blocks} blocks")
    rows, first = [], 1
    for part in np.array_split(np.arange(len(races)), blocks):
        chunk = [races[i] for i in part]
        wins, crashes = sum(r["win"] for r in chunk), sum(r["crash"] for r in chunk)
        rows.append({"first": first, "last": first + len(chunk) - 1, "races": len(chunk),
                     "win_rate": wins / len(chunk), "win_ci": wilson_interval(wins, len(chunk)),
                     "crash_rate": crashes / len(chunk), "crash_ci": wilson_interval(crashes, len(chunk)),
                     "mean_return": float(np.mean([r["return"] for r in chunk]))})
        first += len(chunk)
    return rows


def markdown(rows: list[dict]) -> str:
    """The blocks as a markdown table (rates in %, 95% intervals in brackets)."""
    def pct(rate, ci):
        return f"{100 * rate:.1f}% [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"

    lines = ["| training races | mean return | win rate | contact rate |", "|---|---|---|---|"]
    lines += [f"| {r['first']}-{r['last']} | {r['mean_return']:+.3f} | {pct(r['win_rate'], r['win_ci'])} | "
              f"{pct(r['crash_rate'], r['crash_ci'])} |" for r in rows]
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: str | Path, title: str = "") -> Path:
    """Win and contact rates per block against the block's last training race (PNG at ``path``)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    x = [r["last"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for key, label, color in (("win", "win rate", "#1a9850"), ("crash", "contact rate", "#d73027")):
        rate = np.array([r[f"{key}_rate"] for r in rows])
        low, high = np.array([r[f"{key}_ci"] for r in rows]).T
        ax.plot(x, 100 * rate, "o-", color=color, label=label)
        ax.fill_between(x, 100 * low, 100 * high, color=color, alpha=0.2)
    ax.set_xlabel("training races")
    ax.set_ylabel("% of the block's races")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title or f"training curve ({rows[-1]['last']} races, {len(rows)} blocks, 95% intervals)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a train_alpha run directory (with monitor.csv)")
    parser.add_argument("--blocks", type=int, default=6, help="consecutive blocks of training races")
    args = parser.parse_args(argv)
    try:
        rows = curve(read_monitor(args.run / "monitor.csv"), args.blocks)
        figure = plot(rows, args.run / FIGURE)
    except (ValueError, OSError) as exc:
        print(f"training_curve: {exc}", file=sys.stderr)
        return 2
    print(markdown(rows), end="")
    print(f"wrote {figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
