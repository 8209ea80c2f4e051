"""Time one DiscreteSAC.update at the training configuration (batch 256, 256x256, 1 thread)."""

import time

import torch

from betrans.agents import DiscreteSAC, SACConfig
from betrans.agents.sac import Batch

BATCH, INPUT_DIM, N_ACTIONS = 256, 5 + 16, 3  # observation 5 + latent 16
WARMUP, ITERS = 50, 300


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    agent = DiscreteSAC(INPUT_DIM, N_ACTIONS, SACConfig())
    x = torch.randn(BATCH, INPUT_DIM)
    a = torch.randint(N_ACTIONS, (BATCH,))
    r = torch.rand(BATCH)
    x_next = torch.randn(BATCH, INPUT_DIM)
    term = (torch.rand(BATCH) < 0.1).float()
    for _ in range(WARMUP):
        agent.update(Batch(x, a, r, x_next, term))
    t0 = time.perf_counter()
    for _ in range(ITERS):
        agent.update(Batch(x, a, r, x_next, term))
    ms = (time.perf_counter() - t0) / ITERS * 1e3
    print(f"sac update: {ms:.2f} ms (batch {BATCH}, 256x256, 1 thread)")


if __name__ == "__main__":
    main()
