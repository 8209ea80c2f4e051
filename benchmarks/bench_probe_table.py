"""The probe table: every method after 50k env steps on the default co-pass.

Trains Oracle, SAC, LILI, RNN-LILI and BeTrans (``n_embd=64 n_head=4``) for one seed with the
full profile's run settings (``--preset``, default changing; 50k steps), two at a time, then
prints each run's held-out hit rate and runs ``betrans probe`` on the latent methods (the
table of docs/analysis.md, "Measured"). About 9 minutes on 2 cores; BeTrans is most of it.

    python benchmarks/bench_probe_table.py --out /tmp/probe_runs [--preset changing]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from betrans.cli import main as betrans
from betrans.experiments.grid import run_grid
from betrans.experiments.presets import PROFILES, make_config

METHODS = ("oracle", "sac", "lili", "rnn-lili", "betrans")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="runs/probe-table")
    ap.add_argument("--preset", default="changing")
    ap.add_argument("--steps", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    specs = []
    for m in METHODS:
        cfg = make_config(PROFILES["full"], m, args.seed, {"preset": args.preset}, "probe")
        small = {"n_embd": 64, "n_head": 4} if m == "betrans" else {}
        cfg = dataclasses.replace(
            cfg, steps=args.steps, eval_every=args.steps // 5, latent={**cfg.latent, **small}
        )
        specs.append((cfg, args.out))
    result = run_grid(specs, workers=2, progress=True)
    print(f"trained in {result.wall_s:.0f} s: {result.counts()}")
    for r in result.runs:
        done = json.loads((Path(r.run_dir) / "DONE").read_text())
        print(f"{r.run_dir.name}: held-out hit rate {done['eval_hit_rate']:.3f}")
    # every method with a latent (plain SAC has none)
    betrans(["probe", *(str(r.run_dir) for r in result.runs if r.spec.config.method != "sac")])


if __name__ == "__main__":
    main()
