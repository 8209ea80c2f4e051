"""Wall time of LILI and RNN-LILI training relative to plain SAC over the same env steps.

Each method trains for ``--steps`` env steps (default 10k) on the same config (default
co-pass, N = 5, K = 15, 4 envs, the "step" schedule, SAC 256x256, batch 256, 1 thread),
evaluation all but excluded (one 2-env, 1-episode evaluation at step 0).
Also times the two per-update hot paths: ``sac_latents`` for a batch of 256 and one
``update`` round of the latent source.

    .venv/bin/python benchmarks/bench_lili.py [--steps 10000] [--travel-steps 5] [--n-targets 15]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from betrans.training import TrainConfig, Trainer

METHODS = ("sac", "lili", "rnn-lili")


def run(method: str, args: argparse.Namespace) -> tuple[float, Trainer]:
    cfg = TrainConfig(
        method=method,
        travel_steps=args.travel_steps,
        n_targets=args.n_targets,
        steps=args.steps,
        learning_starts=args.learning_starts,
        eval_every=args.steps,
        eval_envs=2,
        eval_episodes=1,
        seed=0,
    )
    with tempfile.TemporaryDirectory() as d:
        trainer = Trainer(cfg, Path(d))
        trainer.run(progress=False)
        # wall_s at the last evaluation: collection + updates (+ the step-0 evaluation, tiny)
        return trainer.rows[-1]["wall_s"], trainer


def hot_paths(trainer: Trainer, iters: int = 200) -> tuple[float, float]:
    src, buf = trainer.source, trainer.buffer
    rng = np.random.default_rng(0)
    batches = [buf.sample(rng, 256) for _ in range(iters)]
    t0 = time.perf_counter()
    for g, env in batches:
        src.sac_latents(buf, g, env)
    lat = (time.perf_counter() - t0) / iters * 1e3
    t0 = time.perf_counter()
    for _ in range(iters // 4):
        src.update(buf, rng)
    upd = (time.perf_counter() - t0) / (iters // 4) * 1e3
    return lat, upd


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--learning-starts", type=int, default=2_000)
    p.add_argument("--travel-steps", type=int, default=5)
    p.add_argument("--n-targets", type=int, default=15)
    args = p.parse_args()
    torch.set_num_threads(1)
    base = None
    for method in METHODS:
        wall, trainer = run(method, args)
        base = base or wall
        line = f"{method:9s} {wall:7.1f} s for {args.steps} env steps  x{wall / base:.2f} vs sac"
        if method != "sac":
            lat, upd = hot_paths(trainer)
            line += f"   sac_latents(256) {lat:.2f} ms, update round {upd:.2f} ms"
        print(line, flush=True)


if __name__ == "__main__":
    main()
