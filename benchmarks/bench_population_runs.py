"""Whole runs: S seeds as S solo runs (the old way) against one population (the new default).

For each method it trains, in this process and one after the other,

- ``solo``: the seeds one by one with ``betrans.training.train`` at the old update budget
  (``--solo-update-every``, default 4: one SAC update per 4 env steps);
- ``population``: the same seeds as one ``betrans.populations`` population at the new budget
  (``--update-every``, default 8, the full profile's; docs/training.md has the measurement
  that chose it);

and prints the wall time of each, their ratio, and both mean final held-out hit rates (so
that "less time" is read beside "the same outcome"). ``--same-budget`` runs the population at
the solo budget too, isolating what stacking alone buys.

The default co-pass and the full profile's run settings, but ``--steps`` (default 20k) and
``--seeds`` (default 10) set the size: 10 seeds x 50k steps of four methods both ways is
hours on 2 cores. The figures need an otherwise idle machine; say which one gave them.

    python benchmarks/bench_population_runs.py --methods oracle,sac --steps 20000
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import torch

from betrans.experiments.presets import PROFILES, make_config
from betrans.populations import train_population
from betrans.training import train

#: small-network options of the latent methods (as the quick profile's) so a run is minutes
LATENT = {
    "betrans": {"n_embd": 64, "n_head": 4},
}


def final_hit(run_dir: Path) -> float:
    return float(json.loads((run_dir / "DONE").read_text())["eval_hit_rate"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--methods", default="oracle,sac,lili,betrans")
    ap.add_argument("--preset", default="fixed")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--solo-update-every", type=int, default=4)
    ap.add_argument("--update-every", type=int, default=8)
    ap.add_argument("--same-budget", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"load average before: {os.getloadavg()[0]:.2f}; torch threads 1")
    print(f"{'method':<9} {'solo s':>8} {'pop s':>8} {'ratio':>6}  {'solo hit':>8} {'pop hit':>8}")
    for method in args.methods.split(","):
        base = make_config(PROFILES["full"], method, 0, {"preset": args.preset}, "bench")
        base = dataclasses.replace(
            base,
            steps=args.steps,
            latent={**base.latent, **LATENT.get(method, {})},
            eval_every=max(args.steps // 4, 1),
        )
        solo_cfg = dataclasses.replace(base, update_every=args.solo_update_every)
        pop_every = args.solo_update_every if args.same_budget else args.update_every
        pop_cfg = dataclasses.replace(base, update_every=pop_every)
        seeds = range(args.seeds)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            solo = [
                train(dataclasses.replace(solo_cfg, seed=s), f"{tmp}/solo", False) for s in seeds
            ]
            t_solo = time.perf_counter() - t0
            t0 = time.perf_counter()
            cfgs = [dataclasses.replace(pop_cfg, seed=s) for s in seeds]
            pop = train_population(cfgs, f"{tmp}/pop", progress=False)
            t_pop = time.perf_counter() - t0
            h_solo = sum(map(final_hit, solo)) / len(solo)
            h_pop = sum(map(final_hit, pop)) / len(pop)
        print(
            f"{method:<9} {t_solo:8.1f} {t_pop:8.1f} {t_solo / t_pop:5.2f}x  "
            f"{h_solo:8.3f} {h_pop:8.3f}",
            flush=True,
        )
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
