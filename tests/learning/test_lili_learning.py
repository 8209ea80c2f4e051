"""The LILI learning check: LILI and RNN-LILI beat plain SAC on held-out humans."""

import pytest
import torch

from betrans.testing import lili_learning
from betrans.training import Trainer

torch.set_num_threads(1)
METHODS = ["lili", "rnn-lili"]

# Fixed preset, N = 2, K = 9, 2 passes (T = 9): the first pass of an episode needs a
# prediction of the human, so a model of the previous episode pays. Measured (seed 0,
# 16 held-out humans x 10 episodes, max return 2): after 10k env steps SAC 0.12 +- 0.03;
# reading the whole previous episode (reads="all", the default) LILI 0.475, RNN-LILI 0.50;
# reading only its arrivals (reads="arrivals") LILI 0.74 +- 0.07, RNN-LILI 0.70 +- 0.08.
MARGIN = 0.3  # held-out return over plain SAC (about 4 standard errors)


@pytest.fixture(scope="module")
def sac_return(tmp_path_factory) -> float:
    trainer = Trainer(lili_learning("sac"), tmp_path_factory.mktemp("sac"))
    return trainer.run(progress=False)["eval_return"]


@pytest.mark.parametrize("method", METHODS)
def test_lili_beats_sac_on_held_out_humans(method, sac_return, tmp_path):
    """On the first-wave human (``drift=False``): its next episode is a function of the
    previous one alone, which is LILI's premise. Re-checked on the drifting human (the
    default since 0.2.0), the margin does not hold at this budget (hit rates, seeds 0/1/2:
    SAC 0.23/0.46/0.04, LILI 0.24/0.48/0.05, RNN-LILI 0.33/0.46/0.07): its offsets take a
    second episode to see, and even with ``history=2`` (LILI 0.24/0.70/0.16, RNN-LILI
    0.14/0.40/0.07) the seed-to-seed spread exceeds the gap. With no margin established on
    the drifting human, this test pins the machinery on a human for which the latent is
    known to pay."""
    trainer = Trainer(lili_learning(method), tmp_path)
    ret = trainer.run(progress=False)["eval_return"]
    assert ret >= sac_return + MARGIN, (method, ret, sac_return)
