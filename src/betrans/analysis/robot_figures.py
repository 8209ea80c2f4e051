"""The paper's "snapshots" and "traces" figures from a trained run, beside its untrained start.

The run shown is BeTrans's best seed in the ``fixed`` experiment when there is one (else
BeTrans's best in another of the paper's main experiments, else the best run of any method
in ``fixed``, else of any experiment): its robot as initialised (same seed, no training) and
as trained play five episodes with held-out humans, greedily.
"""

from __future__ import annotations

import sys
from pathlib import Path

from betrans.analysis.runs import MAIN_EXPERIMENTS, Run, RunSet
from betrans.envs.copass import CoPassVectorEnv
from betrans.envs.render import plot_snapshots, plot_traces, record_rollout
from betrans.rundir import CHECKPOINT, RunFolderError

EPISODES = 5  # the paper's traces figure: five episodes
SEED = 2024  # held-out humans of the figures


def pick_run(runs: RunSet) -> Run | None:
    """The run whose robot the figures show (see the module docstring)."""
    complete = [r for r in runs.runs if (r.path / CHECKPOINT).exists()]
    for pool in (
        [r for r in complete if r.experiment == "fixed" and r.method == "betrans"],
        [r for r in complete if r.experiment in MAIN_EXPERIMENTS and r.method == "betrans"],
        [r for r in complete if r.experiment == "fixed"],
        complete,
    ):
        if pool:
            return max(pool, key=lambda r: (r.final, -r.seed))
    return None


def robot_figures(runs: RunSet, out_dir: Path) -> dict[str, list[Path]]:
    """Write snapshots.{png,svg} and traces.{png,svg}; empty when no run has a checkpoint
    that loads (the report is then written without them, saying why on stderr)."""
    from betrans.training import RunPolicy  # torch: only when a robot is drawn

    run = pick_run(runs)
    if run is None:
        return {}
    try:
        policies = [RunPolicy(run.path, trained=trained) for trained in (False, True)]
    except RunFolderError as err:  # e.g. a checkpoint of an older betrans (it pickled the env)
        print(f"betrans: report without the robot figures: {err}", file=sys.stderr)
        return {}
    rollouts = {}
    for trained, policy in zip((False, True), policies, strict=True):
        env = CoPassVectorEnv(1, config=policy.cfg.env_config(humans="eval"))
        label = f"{'Trained' if trained else 'Untrained'} {run.method} (seed {run.seed})"
        rollouts[label] = record_rollout(
            env, policy, episodes=EPISODES, seed=SEED, on_step=policy.on_step
        )
    paths: dict[str, list[Path]] = {"snapshots": [], "traces": []}
    trained_rollout = list(rollouts.values())[-1]
    for ext in ("png", "svg"):
        path = out_dir / f"snapshots.{ext}"
        plot_snapshots(trained_rollout, path=path)
        paths["snapshots"].append(path)
        path = out_dir / f"traces.{ext}"
        plot_traces(rollouts, path=path, title=f"{run.experiment}: {run.method}")
        paths["traces"].append(path)
    return paths
