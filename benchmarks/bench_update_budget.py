"""Learning against update cost: which SAC update budget reaches the same final hit rate
for the least time (prints a table; figures in docs/training.md).

    python benchmarks/bench_update_budget.py [--seeds 0 1 2] [--steps 50000] [--workers 2]
        [--methods oracle sac] [--presets fixed changing] [--settings default b64 ...]
        [--profile quick]

Default co-pass (N=5, K=15, 5 passes), the drifting human; ``--profile quick`` starts each
run from the quick grid's run of that method and preset instead (its tiny co-pass, its
10k steps, SAC batch 128; ``--steps`` then defaults to the profile's). Each setting is a set
of TrainConfig / SACConfig overrides over that base:

* ``default``: the base itself (without a profile: one update of batch 256 per 4 env steps,
  CleanRL's schedule, 250 per 1000);
* ``b64``: the same with batch 64 (CleanRL's discrete SAC batch);
* ``half``: one update per 8 env steps (125 per 1000);
* ``quarter``: one update per 16 env steps;
* ``paper``: the paper's "five batches every 1000 timesteps";
* ``h128``, ``half-h128``: SAC's hidden layers 128 wide instead of 256, at the base's
  schedule and at one update per 8 env steps.

Printed per setting: SAC updates per 1000 env steps, the median wall time of a run, and per
(method, preset) the mean final held-out hit rate over seeds (the mean of the last two
evaluations of each seed, which damps SAC's evaluation-to-evaluation swings) with its
standard error. The cheapest setting whose final hit rates are within 0.02 of the
default's for every (method, preset) is named at the end. Runs use one thread each;
``--workers`` run at a time (the wall times are then measured under that load).
"""

from __future__ import annotations

import argparse
import csv
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

SETTINGS = {
    "default": {},
    "b64": {"sac": {"batch_size": 64}},
    "half": {"update_every": 8},
    "quarter": {"update_every": 16},
    "paper": {"schedule": "paper"},
    "h128": {"sac": {"hidden": 128}},
    "half-h128": {"update_every": 8, "sac": {"hidden": 128}},
}


def base_config(method: str, preset: str, seed: int, steps: int | None, profile: str | None):
    """The run a setting is layered over: the default TrainConfig, or the profile's run of
    this method in the experiment named after the preset."""
    import dataclasses

    from betrans.training import TrainConfig

    if profile is None:
        return TrainConfig(method=method, preset=preset, seed=seed, steps=steps or 50_000)
    from betrans.experiments.presets import expand

    (spec,) = expand([preset], profile, seeds=[seed], methods=[method])
    cfg = spec.config
    return cfg if steps is None else dataclasses.replace(cfg, steps=steps)


def with_setting(cfg, setting: str):
    import dataclasses

    over = dict(SETTINGS[setting])
    if "sac" in over:
        over["sac"] = dataclasses.replace(cfg.sac, **over["sac"])
    return dataclasses.replace(cfg, **over)


def run(job: tuple) -> tuple:
    import torch

    torch.set_num_threads(1)
    from betrans.training import Trainer

    setting, method, preset, seed, steps, profile = job
    cfg = with_setting(base_config(method, preset, seed, steps, profile), setting)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        final = Trainer(cfg, Path(tmp)).run(progress=False)
        wall = time.perf_counter() - t0
        with open(Path(tmp) / "metrics.csv") as f:
            hits = [float(r["eval_hit_rate"]) for r in csv.DictReader(f)]
    every, per_round = cfg.update_schedule()
    return job, float(np.mean(hits[-2:])), wall, 1000 * per_round / every, final["updates"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=None, help="default: 50000, or the profile's")
    p.add_argument("--profile", choices=["quick", "paper", "full"], default=None)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--methods", nargs="+", default=["oracle", "sac"])
    p.add_argument("--presets", nargs="+", default=["fixed", "changing"])
    p.add_argument("--settings", nargs="+", choices=list(SETTINGS), default=list(SETTINGS))
    args = p.parse_args()
    jobs = [
        (s, m, pr, seed, args.steps, args.profile)
        for s in args.settings
        for m in args.methods
        for pr in args.presets
        for seed in args.seeds
    ]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as ex:
        results = list(ex.map(run, jobs))
    base = f"the {args.profile} profile's runs" if args.profile else "default co-pass"
    print(f"{len(jobs)} runs ({base}) in {time.perf_counter() - t0:.0f} s")
    cells = [(m, pr) for m in args.methods for pr in args.presets]
    head = " | ".join(f"{m} {pr}" for m, pr in cells)
    print(f"| setting | SAC updates / 1000 steps | wall per run (median) | {head} |")
    print("|---" * (3 + len(cells)) + "|")
    means: dict[str, dict] = {}
    for s in args.settings:
        rows = [r for r in results if r[0][0] == s]
        wall = statistics.median(r[2] for r in rows)
        per_k = rows[0][3]
        out = []
        for m, pr in cells:
            hits = np.array([r[1] for r in rows if r[0][1:3] == (m, pr)])
            se = hits.std(ddof=1) / np.sqrt(len(hits)) if len(hits) > 1 else 0.0
            means.setdefault(s, {})[m, pr] = hits.mean()
            out.append(f"{hits.mean():.3f} ± {se:.3f} ({' '.join(f'{h:.2f}' for h in hits)})")
        print(f"| {s} | {per_k:g} | {wall:.0f} s | " + " | ".join(out) + " |")
    if "default" in means:
        ok = [
            s
            for s in args.settings
            if all(means[s][c] >= means["default"][c] - 0.02 for c in cells)
        ]
        walls = {s: statistics.median(r[2] for r in results if r[0][0] == s) for s in args.settings}
        best = min(ok, key=walls.get)
        print(f"cheapest setting within 0.02 of the default everywhere: {best}")


if __name__ == "__main__":
    main()
