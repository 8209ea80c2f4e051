"""Learning tests on a small co-pass: the Oracle learns, plain SAC stays at the reactive level.

Config: travel_steps=2, n_targets=9 (difficulty 4.5 > 2), the fixed preset with one pass per
episode: every pass is an episode's first, so only prediction wins it. Scripted references
on held-out humans (robots.hit_rate, 100 episodes): oracle 1.00, reactive 0.38, random 0.11.
Measured on the drifting human (10k env steps): Oracle 1.00; SAC 0.41, 0.51, 0.57 (seeds 0-2).

It was the changing preset with 3 passes. There a memoryless robot that stays on the row of
the last hit wins most passes (0.80 on the drifting human, 0.82 on the first-wave one), so
"SAC cannot reach the Oracle" was not a property of the game: on the drifting human SAC
reached 0.85 and 0.86 on seeds 1 and 2 (0.29 on seed 0).
"""

import csv

import pytest
import torch

from betrans.robots import hit_rate
from betrans.testing import sac_learning
from betrans.training import train

torch.set_num_threads(1)


def final_hit_rate(run_dir) -> float:
    with open(run_dir / "metrics.csv") as f:
        return float(list(csv.DictReader(f))[-1]["eval_hit_rate"])


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    return {
        m: final_hit_rate(train(sac_learning(m), out, progress=False)) for m in ["oracle", "sac"]
    }


def test_oracle_reaches_95_percent_of_the_maximum(learned):
    assert learned["oracle"] >= 0.95


def test_plain_sac_reaches_reactive_level_but_not_the_oracle(learned):
    cfg = sac_learning("sac").env_config(humans="eval")
    reactive = hit_rate(cfg, "reactive", 100)
    random = hit_rate(cfg, "random", 100)
    assert learned["sac"] >= reactive - 0.1  # it learns to follow the ball (and more)
    assert learned["sac"] >= random + 0.2
    assert learned["sac"] <= learned["oracle"] - 0.2  # without the target it cannot predict
