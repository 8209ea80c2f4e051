"""Training speed and sample efficiency of the Oracle and plain SAC (prints figures).

    python benchmarks/bench_training.py            # Oracle to 95% on the default fixed preset
    python benchmarks/bench_training.py --steps 20000 --methods oracle sac

For each method: env steps and wall seconds until the held-out return first reaches 95% of
the maximum, env steps/s and SAC updates/s, and the share of wall time spent outside network
forward/backward passes (agent.act, agent.update and the latent source's networks count as
network time; the rest is env stepping, buffer work, evaluation bookkeeping and Python).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from betrans.agents.sac import DiscreteSAC
from betrans.training import TrainConfig, Trainer


class Timer:
    """Accumulates the time spent inside wrapped callables."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def wrap(self, fn):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0

        return timed


def bench(method: str, steps: int, eval_every: int) -> None:
    cfg = TrainConfig(method=method, preset="fixed", steps=steps, eval_every=eval_every)
    net = Timer()
    originals = (DiscreteSAC.update, DiscreteSAC.act)
    DiscreteSAC.update = net.wrap(DiscreteSAC.update)
    DiscreteSAC.act = net.wrap(DiscreteSAC.act)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            trainer = Trainer(cfg, Path(tmp))
            src = trainer.source
            for name in ("act", "sac_latents", "update"):
                if name in type(src).__dict__:
                    setattr(src, name, net.wrap(getattr(src, name)))
            t0 = time.perf_counter()
            trainer.run(progress=False)
            wall = time.perf_counter() - t0
    finally:
        DiscreteSAC.update, DiscreteSAC.act = originals
    hit = [r for r in trainer.rows if r["eval_hit_rate"] >= 0.95]
    first = f"{hit[0]['env_step']} env steps, {hit[0]['wall_s']:.0f} s" if hit else "not reached"
    print(
        f"{method}: 95% of max return at: {first}; final hit rate "
        f"{trainer.rows[-1]['eval_hit_rate']:.3f}"
    )
    print(
        f"  {steps / wall:,.0f} env steps/s, {trainer.updates / wall:,.0f} SAC updates/s, "
        f"{wall:.0f} s total; outside network passes: {100 * (1 - net.seconds / wall):.1f}%"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--eval-every", type=int, default=2_500)
    p.add_argument("--methods", nargs="+", default=["oracle", "sac"])
    args = p.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, 1 thread; default fixed preset (N=5, K=15, 5 passes)")
    for m in args.methods:
        bench(m, args.steps, args.eval_every)


if __name__ == "__main__":
    main()
