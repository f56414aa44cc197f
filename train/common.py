"""What the training scripts share: a safe output directory, whole PPO updates, a progress bar
with a wall-clock budget."""
from __future__ import annotations

import json
import math
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from tqdm import tqdm

#: Where runs go by default: a new directory per run (``train/models`` holds the shipped models).
RUNS_DIR = Path("train/runs")


def default_out(name: str) -> Path:
    """A fresh run directory ``train/runs/<name>-<UTC time>`` (never a shipped model's)."""
    return RUNS_DIR / f"{name}-{datetime.now(timezone.utc):%Y%m%d-%H%M%S}"


def check_out(out: Path, model_name: str) -> Path:
    """``out`` as a run directory, before any work: ``ValueError`` if it is a file, if it already
    holds a model ``model_name`` (a shipped or earlier model is never overwritten), or if it
    cannot be created."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory")
    if (out / model_name).exists():
        raise ValueError(f"--out {out} already holds {model_name}; give a new directory (models are never "
                         "overwritten)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out {out}: cannot create it ({exc.strerror or exc})") from None
    return out


def whole_updates(steps: int, per_update: int) -> int:
    """``steps`` rounded up to whole PPO updates of ``per_update`` env steps (SB3 always
    collects whole rollouts, so that is what a run of ``steps`` does)."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    return per_update * math.ceil(steps / per_update)


def say_rounding(script: str, steps: int, per_update: int, unit: str) -> None:
    """Tell the user (stderr) when ``steps`` will run as more, in whole PPO updates of ``per_update`` ``unit``."""
    rounded = whole_updates(steps, per_update)
    if rounded != steps:
        print(f"{script}: --steps {steps} rounded up to {rounded} (whole PPO updates of {per_update} {unit})",
              file=sys.stderr)


def run_training(script: str, train, out: Path, model_name: str) -> int:
    """Run ``train()`` (returning ``(model, summary)``) as a command: a ``ValueError`` is one
    line on stderr and exit status 2; else the summary (JSON) and the saved model's path."""
    try:
        _, summary = train()
    except ValueError as exc:
        print(f"{script}: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    print(f"saved {out / model_name}")
    return 0


def build_callbacks(total: int, out: Path, n_envs: int, minutes: float | None, prefix: str):
    """A tqdm bar over ``total`` env steps (showing the episodes finished so far) that stops
    training past ``minutes`` of wall time, and checkpoints
    ``out/checkpoints/<prefix>_<steps>_steps.zip`` every ~10,000 steps."""
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    class Progress(BaseCallback):
        def _on_training_start(self):
            self.bar = tqdm(total=total, desc="PPO", unit="step", mininterval=5)
            self.start = time.monotonic()
            self.episodes = 0

        def _on_step(self):
            self.episodes += int(sum(self.locals["dones"]))
            self.bar.set_postfix(episodes=self.episodes, refresh=False)
            self.bar.update(self.training_env.num_envs)
            return minutes is None or time.monotonic() - self.start < 60 * minutes

        def _on_training_end(self):
            self.bar.close()

    every = max(1, 10_000 // n_envs)
    return [Progress(), CheckpointCallback(every, str(out / "checkpoints"), name_prefix=prefix)]


def learn_and_save(model, venv, total: int, callbacks, path: Path, summary: dict, hyper: dict) -> dict:
    """Train ``model`` for ``total`` steps (``venv`` closed whatever happens), save it to ``path``
    and ``summary`` -- completed with the PPO settings ``hyper``, ``steps_done`` (the policy's
    total), ``seconds`` and ``steps_per_second`` (this run's steps: a resumed policy's
    ``steps_before`` are not counted) -- to ``path.with_suffix(".json")``; return the completed summary."""
    start = time.monotonic()
    try:
        model.learn(total_timesteps=total, callback=callbacks, reset_num_timesteps=False)
    finally:
        venv.close()
    seconds = time.monotonic() - start
    model.save(path)
    summary = {**summary, "ppo": {k: v for k, v in hyper.items() if k != "policy_kwargs"},
               "net_arch": hyper["policy_kwargs"]["net_arch"], "log_std_init": hyper["policy_kwargs"]["log_std_init"],
               "steps_done": int(model.num_timesteps), "seconds": round(seconds, 1),
               "steps_per_second": round((model.num_timesteps - summary.get("steps_before", 0)) / max(seconds, 1e-9), 2)}
    path.with_suffix(".json").write_text(json.dumps(summary, indent=2))
    return summary
