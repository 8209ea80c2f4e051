"""Shared test settings.

Hypothesis runs derandomized (same examples every run, no database). Each pytest-xdist worker
uses one torch thread, so the two workers on a 2-core machine do not oversubscribe it.
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

torch.set_num_threads(1)

settings.register_profile(
    "betrans",
    derandomize=True,
    database=None,
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("betrans")
