"""Timing helpers shared by the benchmark scripts (run as ``python benchmarks/<script>.py``)."""

from __future__ import annotations

from collections.abc import Callable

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
