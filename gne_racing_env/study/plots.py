"""Figures of the racing studies (matplotlib, Agg-safe)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..racing.track import Track  # noqa: E402

WIN, LOSS = "#1a9850", "#d73027"


def draw_track(ax, track: Track) -> None:
    """Track surface outline (boundaries in grey, centre line dashed), equal axes."""
    left, right = track.boundaries()
    for edge in (left, right):
        ax.plot(edge[:, 0], edge[:, 1], color="0.35", lw=1.2)
    s = np.linspace(0.0, track.length, 400)
    X, Y = track.centerline(s)
    ax.plot(X, Y, color="0.7", lw=0.8, ls="--")
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")


def plot_starts(track: Track, races: list[dict], path, alphas: dict[str, float]) -> Path:
    """The paper's Monte Carlo figure: each ego start on the track, green = ego win, red = loss.

    One panel per strategy of ``alphas`` (strategy -> ego alpha); ``races`` are the records
    of :func:`montecarlo.run_study`.
    """
    strategies = list(alphas)
    fig, axes = plt.subplots(1, len(strategies), figsize=(6.2 * len(strategies), 5.6), squeeze=False)
    xy = np.array([r["start"]["car_0"][4:6] for r in races]).reshape(-1, 2)
    for ax, strategy in zip(axes[0], strategies):
        draw_track(ax, track)
        won = np.array([r[strategy]["win"] for r in races], dtype=bool)
        ax.scatter(xy[won, 0], xy[won, 1], s=18, c=WIN, label=f"ego wins ({won.sum()})", zorder=3)
        ax.scatter(xy[~won, 0], xy[~won, 1], s=18, c=LOSS, label=f"ego loses ({(~won).sum()})", zorder=3)
        ax.set_title(f"ego alpha = {alphas[strategy]:g} ({strategy.replace('_', '-')}): "
                     f"{won.mean():.0%} wins of {len(won)}")
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
