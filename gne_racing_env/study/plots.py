"""Figures of the racing studies (matplotlib, Agg-safe)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg", force=False)
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402
import numpy as np  # noqa: E402

from ..envs.palette import car_colormap  # noqa: E402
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


def plot_win_rates(results: dict, path: Path) -> None:
    """Grouped bars per opponent type and strategy: win rate with Wilson 95% error bars (top)
    and mean final gap ``s_ego - s_opp`` in m (bottom)."""
    types = results["opponent_types"] + ["all"]
    names = list(results["strategies"])
    width = 0.8 / len(names)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(max(7, 1.6 * len(types)), 6.5), sharex=True)
    for j, name in enumerate(names):
        s = results["strategies"][name]
        rows = [s["by_opponent"][t] for t in types[:-1]] + [s["overall"]]
        rate = np.array([r["win_rate"] for r in rows])
        ci = np.array([r["win_ci95"] for r in rows])
        x = np.arange(len(types)) + (j - (len(names) - 1) / 2) * width
        color = "black" if name == "meta" else f"C{j}"
        top.bar(x, rate, width, yerr=[rate - ci[:, 0], ci[:, 1] - rate], capsize=2, label=name, color=color)
        bottom.bar(x, [r["mean_final_gap"] for r in rows], width, color=color)
    top.set_ylabel("ego win rate")
    top.set_ylim(0, 1)
    top.set_title("Ego strategies per opponent type (95% Wilson intervals)")
    top.legend(fontsize=8, ncol=3)
    bottom.axhline(0.0, color="grey", lw=0.8)
    bottom.set_ylabel("mean final gap (m)")
    bottom.set_xticks(np.arange(len(types)), types)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_alphas_over_time(results: dict, path: Path, dt: float) -> None:
    """The alpha each self-picking ego strategy (``meta``, ``adaptive``: those of
    ``results["geometric_mean_alpha"]``) played over the race (log scale): one row per strategy,
    one panel per opponent type; every race thin, the median over the races still running bold;
    for switching opponents coloured by which way they switch; ``dt`` is the race step (s).
    Shows whether a strategy tells the opponents apart and reacts to a switch."""
    names, types = list(results["geometric_mean_alpha"]), results["opponent_types"]
    fig, axes = plt.subplots(len(names), len(types), figsize=(2.8 * len(types), 3.2 * len(names)), sharey=True,
                             squeeze=False)
    for row, name in zip(axes, names):
        for ax, kind in zip(row, types):
            _plot_alpha_runs(ax, [r for r in results["records"] if r["opponent"]["kind"] == kind], name, kind, dt)
            ax.set_title(f"{name} vs {kind}")
        row[0].set_ylabel(f"{name} alpha")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_alpha_runs(ax, records: list[dict], name: str, kind: str, dt: float) -> None:
    """One panel of :func:`plot_alphas_over_time`: strategy ``name``'s alphas in ``records`` (all
    against opponents of type ``kind``)."""
    groups = {"": records}
    if kind == "switching":
        groups = {"aggressive -> yielding": [r for r in records if r["opponent"]["alpha"] < 1],
                  "yielding -> aggressive": [r for r in records if r["opponent"]["alpha"] >= 1]}
    for j, (label, rows) in enumerate(groups.items()):
        color = "black" if not label else f"C{j}"
        runs = [np.asarray(r[name]["alphas"]) for r in rows if r[name]["alphas"]]
        for a in runs:
            ax.plot(dt * np.arange(a.size), a, color=color, lw=0.4, alpha=0.25)
        if runs:
            padded = np.full((len(runs), max(a.size for a in runs)), np.nan)
            for i, a in enumerate(runs):
                padded[i, :a.size] = a
            ax.plot(dt * np.arange(padded.shape[1]), np.nanmedian(padded, axis=0), color=color, lw=2,
                    label=label or None)
    if kind == "switching":
        ax.legend(fontsize=7)
    ax.axhline(1.0, color="grey", lw=0.8, ls="--")
    ax.set_yscale("log")


def plot_sweep(result, out_dir: str | Path) -> list[Path]:
    """Figures of an alpha sweep (a :class:`~.sweep.SweepResult`): write ``trajectories.png``, ``profiles.png`` and ``costs.png`` into ``out_dir``; return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    norm = LogNorm(result.alphas[0], result.alphas[-1])
    maps = {car: plt.get_cmap(car_colormap(car)) for car in ("car_0", "car_1")}  # the shared palette
    styles = {"car_0": "-", "car_1": "--"}

    def color(car, k):
        if k == result.normalized:
            return "black"
        return maps[car](0.35 + 0.65 * norm(result.alphas[k]))

    ok = [k for k, s in enumerate(result.solutions) if s.converged]
    paths = []

    fig, ax = plt.subplots(figsize=(9, 5))
    s_all = np.concatenate([s.states[c][:, 2] for k in ok for s in [result.solutions[k]] for c in s.states])
    lo, hi = s_all.min() - 0.5, s_all.max() + 0.5
    s_line = np.linspace(lo, hi, 200)
    for e in (-result.track.half_width, result.track.half_width):
        X, Y, _ = result.track.frenet_to_global(s_line, np.full_like(s_line, e))
        ax.plot(X, Y, color="gray", lw=1.5)
    X, Y, _ = result.track.frenet_to_global(s_line, np.zeros_like(s_line))
    ax.plot(X, Y, color="gray", lw=0.8, ls=":")
    for k in ok:
        for car, x in result.solutions[k].states.items():
            lw = 2.0 if k == result.normalized else 1.0
            ax.plot(x[:, 4], x[:, 5], styles[car], color=color(car, k), lw=lw, zorder=3 if k == result.normalized else 2)
    for car, x in result.start.items():
        ax.plot(x[4], x[5], "o", color=maps[car](0.9), label=f"{car} start")
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_title(f"{result.track.name}: predicted trajectories per alpha of car_1 (car_0 solid blue, car_1 dashed orange, "
                 f"normalized black)", fontsize=9)
    ax.legend(loc="best", fontsize=8)
    _colorbar(fig, ax, norm, "Greys")
    paths.append(_save(fig, out / "trajectories.png"))

    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    t = np.arange(result.solutions[0].states["car_0"].shape[0]) * result.dt
    for col, car in enumerate(("car_0", "car_1")):
        for k in ok:
            s = result.solutions[k]
            lw = 2.0 if k == result.normalized else 1.0
            axes[0, col].plot(t, s.states[car][:, 0], color=color(car, k), lw=lw)
            axes[1, col].step(t[:-1], s.inputs[car][:, 1], where="post", color=color(car, k), lw=lw)
        axes[0, col].set_title(f"{car}: speed (m/s)")
        axes[1, col].set_title(f"{car}: steering (rad)")
        axes[1, col].set_xlabel("prediction time (s)")
    paths.append(_save(fig, out / "profiles.png"))

    fig, ax = plt.subplots(figsize=(7, 4))
    for car in ("car_0", "car_1"):
        ax.semilogx(result.alphas, result.costs(car), styles[car] + "o", ms=3, color=maps[car](0.8), label=f"J of {car}")
    for k in result.jumps:
        ax.axvline(np.sqrt(result.alphas[k - 1] * result.alphas[k]), color="red", lw=0.8, ls=":")
    ax.axvline(1.0, color="black", lw=0.8)
    ax.set_xlabel("alpha of car_1 (its factor over car_0's; car_0's alpha is 1 / alpha)")
    ax.set_ylabel("cost J")
    ax.set_title(f"{result.track.name}: costs vs alpha of car_1 (black: normalized, red: jumps)", fontsize=9)
    ax.legend()
    paths.append(_save(fig, out / "costs.png"))
    return paths


def _colorbar(fig, ax, norm, cmap):
    bar = fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, fraction=0.03)
    bar.set_label("alpha of car_1 (darker = larger)")


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_response_map(results: dict, path) -> Path:
    """Heatmaps of the alpha response map (:mod:`.respond`): ego win rate, contact rate and mean
    final gap ``s_ego - s_opp`` (m) per cell, rows the ego's alpha and columns the opponent's (each
    the agent's own factor over the other's, log-spaced); the best response marked by a ring."""
    egos, opps = results["config"]["ego_alphas"], results["config"]["opponent_alphas"]
    cells = results["cells"]

    def grid(key):
        return np.array([[cells[f"ego={a:g},opp={b:g}"][key] for b in opps] for a in egos])

    panels = (("win_rate", "ego win rate", "Greens", (0, 1)), ("crash_rate", "contact rate", "Reds", (0, 1)),
              ("mean_final_gap", "mean final gap (m)", "RdBu", (None, None)))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    best = {r["opponent_alpha"]: r["ego_alpha"] for r in results["best_response"]}
    for ax, (key, title, cmap, (lo, hi)) in zip(axes, panels):
        values = grid(key)
        if key == "mean_final_gap":
            bound = float(np.nanmax(np.abs(values))) or 1.0
            lo, hi = -bound, bound
        image = ax.imshow(values, cmap=cmap, vmin=lo, vmax=hi, origin="lower", aspect="auto")
        for i in range(len(egos)):
            for j in range(len(opps)):
                ax.text(j, i, f"{values[i, j]:.2f}", ha="center", va="center", fontsize=7)
        for j, b in enumerate(opps):
            ax.scatter(j, egos.index(best[b]), s=420, facecolors="none", edgecolors="black", linewidths=1.5)
        ax.set_xticks(range(len(opps)), [f"{b:.3g}" for b in opps])
        ax.set_yticks(range(len(egos)), [f"{a:.3g}" for a in egos])
        ax.set_xlabel("opponent alpha (its factor over the ego's)")
        ax.set_ylabel("ego alpha")
        ax.set_title(title)
        fig.colorbar(image, ax=ax, fraction=0.046)
    c = results["config"]
    fig.suptitle(f"alpha response map, {results['starts']} {c['scenario']} starts, {c['steps'] * 0.1:g} s races "
                 "(ring: best response within the normalized pair's contact rate)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
