"""Whole runs: S seeds as S solo runs (the old way) against one population (the new default).

For each method it trains, in this process and one after the other,

- ``solo``: the seeds one by one with ``betrans.training.train`` at the old update budget
  (``--solo-update-every``, default 4: one SAC update per 4 env steps);
- ``population``: the same seeds as one ``betrans.populations`` population at the new budget
  (``--update-every``, default 8, the full profile's; docs/training.md has the measurement
  that chose it);

- ``bf16`` (with ``--bf16``): that population again with its SAC matmuls in bfloat16
  (``--sac.bf16``; AMX CPUs);

and prints the wall time of each, the ratios, and each one's mean final held-out hit rate (so
that "less time" is read beside "the same outcome"). ``--same-budget`` runs the populations
at the solo budget too, isolating what stacking alone buys.

The default co-pass and the full profile's run settings, but ``--steps`` (default 50k: the
budgets differ before the runs have converged, e.g. the Oracle at 20k steps has 0.58 with one
update per 4 steps and 0.12 with one per 8) and ``--seeds`` (default 10) set the size: 10 seeds
of four methods both ways is hours on 2 cores. The figures need an otherwise idle machine;
say which one gave them.

    python benchmarks/bench_population_runs.py --methods oracle,sac --seeds 3 --bf16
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
    ap.add_argument("--steps", type=int, default=50_000)
    ap.add_argument("--solo-update-every", type=int, default=4)
    ap.add_argument("--update-every", type=int, default=8)
    ap.add_argument("--same-budget", action="store_true")
    ap.add_argument("--bf16", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"load average before: {os.getloadavg()[0]:.2f}; torch threads 1")
    ways = ["solo", "pop"] + (["bf16"] if args.bf16 else [])
    print(f"{'method':<9}" + "".join(f"{w + ' s':>9}" for w in ways), end="")
    print("".join(f"{'solo/' + w:>10}" for w in ways[1:]), end="")
    print("".join(f"{w + ' hit':>10}" for w in ways))
    for method in args.methods.split(","):
        base = make_config(PROFILES["full"], method, 0, {"preset": args.preset}, "bench")
        base = dataclasses.replace(
            base,
            steps=args.steps,
            latent={**base.latent, **LATENT.get(method, {})},
            eval_every=max(args.steps // 5, 1),
        )
        pop_every = args.solo_update_every if args.same_budget else args.update_every
        cfgs = {
            "solo": dataclasses.replace(base, update_every=args.solo_update_every),
            "pop": dataclasses.replace(base, update_every=pop_every),
            "bf16": dataclasses.replace(
                base, update_every=pop_every, sac=dataclasses.replace(base.sac, bf16=True)
            ),
        }
        walls, hits = {}, {}
        with tempfile.TemporaryDirectory() as tmp:
            for way in ways:
                runs = [dataclasses.replace(cfgs[way], seed=s) for s in range(args.seeds)]
                t0 = time.perf_counter()
                if way == "solo":
                    dirs = [train(c, f"{tmp}/{way}", progress=False) for c in runs]
                else:
                    dirs = train_population(runs, f"{tmp}/{way}", progress=False)
                walls[way] = time.perf_counter() - t0
                hits[way] = sum(map(final_hit, dirs)) / len(dirs)
        print(f"{method:<9}" + "".join(f"{walls[w]:9.1f}" for w in ways), end="")
        print("".join(f"{walls['solo'] / walls[w]:9.2f}x" for w in ways[1:]), end="")
        print("".join(f"{hits[w]:10.3f}" for w in ways), flush=True)
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
