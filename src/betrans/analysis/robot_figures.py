"""The paper's "snapshots" and "traces" figures from a trained run, beside its untrained start.

The run shown is a typical seed of BeTrans in the ``fixed`` experiment when there is one
(else of BeTrans in another of the paper's main experiments, else of any method in
``fixed``, else of any experiment): the seed whose final hit rate is the median of its
group's (the upper of the middle two for an even count), not the best. Its robot as
initialised (same seed, no training) and as trained play five episodes with held-out humans,
greedily; each figure's title names the run, the preset and why that seed.
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

from betrans.analysis.measures import describe_variant
from betrans.analysis.runs import MAIN_EXPERIMENTS, Group, Run, RunSet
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
            return typical(_largest_group(pool))
    return None


def _largest_group(pool: list[Run]) -> list[Run]:
    """The runs of one cell (experiment, variant, method, label) of ``pool``: the one with
    the most seeds, the first in ``pool``'s order on a tie."""
    cells: dict[tuple, list[Run]] = {}
    for r in pool:
        cells.setdefault((r.experiment, r.variant, r.method, r.variant_label), []).append(r)
    return max(cells.values(), key=len)


def typical(runs: list[Run]) -> Run:
    """The run of median final hit rate (the upper middle one for an even count; ties by
    seed)."""
    ranked = sorted(runs, key=lambda r: (r.final, r.seed))
    return ranked[len(ranked) // 2]


def describe_pick(run: Run, runs: RunSet | None = None) -> str:
    """Which run the figures show and why: its experiment, preset, N and K, seed, and its
    final hit rate against its group's."""
    same = [
        r
        for r in (runs.runs if runs is not None else [run])
        if (r.experiment, r.variant, r.method, r.variant_label)
        == (run.experiment, run.variant, run.method, run.variant_label)
    ]
    name = Group(run.experiment, run.variant, run.method, run.variant_label).name
    finals = sorted(r.final for r in same)
    why = (
        f"the median of its {len(same)} seeds (finals {finals[0]:.2f} to {finals[-1]:.2f}), "
        "not the best"
        if len(same) > 1
        else "its only seed"
    )
    return (
        f"{name}, `{run.experiment}` ({describe_variant(run.variant)}), seed {run.seed}: "
        f"final hit rate {run.final:.2f}, {why}"
    )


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
        label = f"{'Trained' if trained else 'Untrained'} (seed {run.seed})"
        rollouts[label] = record_rollout(
            env, policy, episodes=EPISODES, seed=SEED, on_step=policy.on_step
        )
    which = textwrap.fill(describe_pick(run, runs), 90)  # the title no wider than the panels
    snapshots = plot_snapshots(list(rollouts.values())[-1])
    head = snapshots.get_suptitle()
    snapshots.suptitle(f"{head}\n{which}", fontsize=9)
    traces = plot_traces(rollouts)
    traces.suptitle(f"The ball's traces, five episodes with held-out humans\n{which}", fontsize=9)
    paths: dict[str, list[Path]] = {"snapshots": [], "traces": []}
    for name, fig in (("snapshots", snapshots), ("traces", traces)):
        for ext in ("png", "svg"):
            path = out_dir / f"{name}.{ext}"
            fig.savefig(path, dpi=150, bbox_inches="tight")
            paths[name].append(path)
    return paths
