"""What stale cached BeTrans latents cost in held-out return (prints figures).

    python benchmarks/bench_staleness.py [--seeds 0 1] [--fractions 1.0 0.1 0.0]

BeTrans's SAC batches read latents from a store written at acting time and re-encoded with
the current transformer after each fine-tuning round, ``refresh_fraction`` of the stored
steps per round. This trains the BeTrans learning check's configuration
(``betrans.testing.betrans_learning``, tests/learning/test_betrans_learning.py: changing
preset, N=2, K=9, 5 passes, 8000 env steps, 1-layer transformer of width 32) for
each fraction and seed and prints the final held-out hit rate and the wall time.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from betrans.testing import betrans_learning
from betrans.training import Trainer


def run(fraction: float, seed: int) -> tuple[float, float]:
    cfg = betrans_learning("betrans", seed, refresh_fraction=fraction)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        hit = Trainer(cfg, Path(tmp)).run(progress=False)["eval_hit_rate"]
        return hit, time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--fractions", type=float, nargs="+", default=[1.0, 0.1, 0.0])
    args = p.parse_args()
    torch.set_num_threads(1)
    for fraction in args.fractions:
        results = [run(fraction, s) for s in args.seeds]
        hits = ", ".join(f"{h:.3f}" for h, _ in results)
        wall = sum(w for _, w in results) / len(results)
        print(
            f"refresh_fraction {fraction:.2f}: held-out hit rate per seed {hits}; "
            f"mean wall {wall:.0f} s"
        )


if __name__ == "__main__":
    main()
