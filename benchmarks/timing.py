"""Timing helpers shared by the benchmark scripts (run as ``python benchmarks/<script>.py``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from betrans.experiments.estimate import median_time


def timeit(fn: Callable[[], object], reps: int, warmup: int = 2) -> float:
    """Median seconds per call of ``fn`` after ``warmup`` untimed calls (the estimate's
    ``median_time``)."""
    return median_time(fn, reps, warmup)


def matmul_peak_flops(n: int = 2048, dtype: torch.dtype = torch.float32) -> float:
    """FLOP/s of a large ``torch.mm`` (n x n, fp32 unless ``dtype``), this machine's practical
    matmul peak."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    return 2 * n**3 / timeit(lambda: torch.mm(a, b), reps=10)


def fine_tuning_step(src: Any, windows: list) -> Callable[[], None]:
    """One BeTrans fine-tuning step (J_DN forward, backward, Adam) per call, cycling through
    ``windows`` (``src.sample_windows`` batches)."""
    src.model.train()
    count = [0]

    def step() -> None:
        loss = src.dn_losses(windows[count[0] % len(windows)])["total"]
        src.opt.zero_grad(set_to_none=True)
        loss.backward()
        src.opt.step()
        count[0] += 1

    return step


def train_flops(src: Any, tokens: int, batch: int) -> float:
    """Matmul FLOPs of one transformer training step over ``batch`` windows of ``tokens``:
    per layer the qkv, projection and 4H MLP (12 H^2 a token) and q k^T, att v (causal: half
    of 2 * 2 * L^2 * H a window); backward twice the forward."""
    c = src.cfg
    H, n = c.n_embd, batch * tokens
    per_layer = 2 * n * 12 * H * H + 2 * 2 * batch * tokens * tokens * H / 2
    return 3 * c.n_layer * per_layer
