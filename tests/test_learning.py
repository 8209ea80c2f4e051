"""Learning tests on a small co-pass: the Oracle learns, plain SAC stays at the reactive level.

Config: travel_steps=2, n_targets=9 (difficulty 4.5 > 2), 3 passes per episode, preset
"changing" (the target moves at every hit or miss, so only prediction wins every pass).
Scripted references on held-out humans (robots.hit_rate, 100 episodes): oracle 1.00,
reactive 0.44, random 0.12.
"""

import csv

import pytest
import torch

from betrans.robots import hit_rate
from betrans.training import TrainConfig, train

torch.set_num_threads(1)


def small(method: str, **kw) -> TrainConfig:
    return TrainConfig(
        method=method,
        preset="changing",
        steps=10_000,
        travel_steps=2,
        n_targets=9,
        env={"passes": 3},
        learning_starts=1000,
        eval_every=5000,
        **kw,
    )


def final_hit_rate(run_dir) -> float:
    with open(run_dir / "metrics.csv") as f:
        return float(list(csv.DictReader(f))[-1]["eval_hit_rate"])


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    return {m: final_hit_rate(train(small(m), out, progress=False)) for m in ["oracle", "sac"]}


def test_oracle_reaches_95_percent_of_the_maximum(learned):
    assert learned["oracle"] >= 0.95


def test_plain_sac_reaches_reactive_level_but_not_the_oracle(learned):
    cfg = small("sac").env_config(humans="eval")
    reactive = hit_rate(cfg, "reactive", 100)
    random = hit_rate(cfg, "random", 100)
    assert learned["sac"] >= reactive - 0.1  # it learns to follow the ball (and more)
    assert learned["sac"] >= random + 0.2
    assert learned["sac"] <= learned["oracle"] - 0.2  # without the target it cannot predict
