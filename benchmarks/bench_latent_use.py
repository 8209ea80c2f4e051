"""What a trained robot does with its latent: its held-out hit rate with v as it acted on it,
with v of another held-out human, and with v zeroed.

For each run folder (a method with a latent: betrans, lili, rnn-lili, oracle), the greedy
robot plays the run's held-out evaluation (the same humans, seed and episodes as training's
last evaluation) three times, changing only the latent part of SAC's input [s, v]:

* ``as trained``: v as the latent source gives it (the run's own evaluation; equals DONE);
* ``other human's v``: each environment's v is that of the next environment (another
  held-out human, the same moment of the same game): what v says of *this* human is gone,
  what it says of the game's clock and phase stays;
* ``v = 0``: no latent at all (an input the robot never saw in training, so a drop here
  may be the network's, not the human's).

A robot that reads the human from v loses hit rate under ``other human's v``; one whose v
carries nothing of the human (or that ignores v) does not.

Run: python benchmarks/bench_latent_use.py RUN_DIR [RUN_DIR ...] [--threads 1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from betrans.envs.core import OBS_DIM
from betrans.training import RunPolicy, evaluate, greedy, return_summary

VARIANTS = ("as trained", "other human's v", "v = 0")


def with_latent(act, variant: str):
    """``act`` with the latent part of its input changed as ``variant`` says."""

    def changed(x: np.ndarray, obs: np.ndarray, info: dict) -> np.ndarray:
        x = np.array(x, copy=True)
        if variant == "other human's v":
            x[:, OBS_DIM:] = np.roll(x[:, OBS_DIM:], 1, axis=0)
        elif variant == "v = 0":
            x[:, OBS_DIM:] = 0.0
        return act(x, obs, info)

    return changed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"| run | {' | '.join(VARIANTS)} | s |")
    print("|---" * (len(VARIANTS) + 2) + "|")
    for run in args.runs:
        t0 = time.perf_counter()
        policy = RunPolicy(run)
        cfg, passes = policy.cfg, policy.cfg.env_config().passes
        rates = []
        for variant in VARIANTS:
            act = with_latent(greedy(policy.agent), variant)
            returns = evaluate(cfg, policy.agent, policy.source, act=act)
            rates.append(return_summary(returns, passes)["hit_rate"])
        cells = " | ".join(f"{r:.3f}" for r in rates)
        print(f"| {run} | {cells} | {time.perf_counter() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
