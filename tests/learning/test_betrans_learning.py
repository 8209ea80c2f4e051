"""The BeTrans learning checks: pre-training lowers the prediction losses, the dynamics
network reads what its layout says, and BeTrans beats plain SAC and its untrained encoder on
held-out humans (the first-wave human at 8k env steps; ``-m slow``: the drifting human at
24k)."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from betrans.envs.core import N_ACTIONS
from betrans.robots import StayRobot
from betrans.testing import BETRANS_ENV as ENV
from betrans.testing import betrans_learning
from betrans.testing import tiny_betrans as tiny
from betrans.training import Trainer, collect_random, collect_robot, pretrain

torch.set_num_threads(1)


def test_pretraining_lowers_prediction_losses_on_held_out_data():
    src = tiny(pretrain_steps=2000, pretrain_updates=150)
    held = collect_random(ENV.replace(humans="eval"), 800, 4, seed=99)
    rng = np.random.default_rng(0)
    windows = [src.sample_windows(held, rng, 32) for _ in range(4)]

    def loss(key):
        with torch.no_grad():
            return np.mean([src.pretrain_losses(w)[key].item() for w in windows])

    keys = ("next_state", "reward", "done", "action")
    before = {k: loss(k) for k in keys}
    pretrain(src, ENV)
    after = {k: loss(k) for k in keys}
    for k in ("next_state", "done"):  # predictable: far lower
        assert after[k] < 0.5 * before[k], (k, before, after)
    assert after["reward"] < 0.8 * before["reward"], (before, after)  # rare under random play
    assert after["action"] < np.log(N_ACTIONS) + 0.05  # random actions: chance level


def stay_play(n_envs, steps, seed, env=ENV, eps=0.3):
    """The eps-noisy stay robot's play (it follows the served ball, as a learning robot
    does: its future actions reveal the target)."""
    return collect_robot(env, StayRobot(env, seed), n_envs * steps, n_envs, seed, eps)


def dn_given(src, buf, held, v_kind, updates=250, key="s"):
    """Held-out J_sr part ``key`` of src's DN trained alone with v fixed to zeros, the true
    target's one-hot or the episode clock's one-hot."""

    def v_of(d):
        idx = d.first[:, None] + np.arange(src.cfg.chunk)[None]
        rows = np.arange(len(idx))[:, None]
        if v_kind == "none":
            return torch.zeros(len(idx), src.cfg.chunk, src.dim)
        value = d.w.target[rows, idx] if v_kind == "target" else d.w.clock[rows, idx]
        return F.one_hot(torch.from_numpy(value).clamp(0, src.dim - 1), src.dim).float()

    torch.manual_seed(0)
    for m in src.dn.modules():
        if isinstance(m, torch.nn.Linear):
            m.reset_parameters()
    opt = torch.optim.Adam(src.dn.parameters(), lr=3e-3)
    rng = np.random.default_rng(0)
    for _ in range(updates):
        d = src.sample_windows(buf, rng, 64)
        loss = src.dn_losses(d, v_of(d))["sr"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    rng = np.random.default_rng(1)
    with torch.no_grad():
        ds = [src.sample_windows(held, rng, 128) for _ in range(4)]
        return float(np.mean([src.dn_losses(d, v_of(d))[key].item() for d in ds]))


@pytest.fixture(scope="module")
def stay_data():
    return stay_play(4, 700, seed=5), stay_play(4, 300, seed=9, env=ENV.replace(humans="eval"))


def test_dn_reads_the_clock_and_only_v_tells_it_the_target(stay_data):
    """The audit of ``benchmarks/bench_dn_audit.py`` at a tiny scale: the default DN
    ("clock": a_t and the episode clock) forecasts the state better with the true target as
    v than with nothing, and gains nothing from a clock in v (it has one); without the clock
    ("first"), a clock in v helps: the clock reaches the DN only in the clock layout."""
    buf, held = stay_data
    src = tiny(latent_dim=ENV.episode_steps)
    assert src.cfg.dn_inputs == "clock" and src.dn_clock == ENV.episode_steps
    j = {k: dn_given(src, buf, held, k) for k in ("none", "target", "clock")}
    assert j["target"] < 0.85 * j["none"], j
    assert abs(j["clock"] - j["none"]) < 0.05 * j["none"], j
    first = tiny(latent_dim=ENV.episode_steps, dn_inputs="first")
    assert first.dn_clock == 0 and first.dn_action_steps == 1
    jf = {k: dn_given(first, buf, held, k) for k in ("none", "clock")}
    assert jf["clock"] < 0.85 * jf["none"], jf


def learn(method: str, tmp_path, seed: int = 0, **kw) -> float:
    cfg = betrans_learning(method, seed, **kw)
    run = tmp_path / f"{method}-s{seed}-{len(kw)}"
    run.mkdir()
    return Trainer(cfg, run).run(progress=False)["eval_hit_rate"]


UNTRAINED = {"updates_per_round": 0, "pretrain_updates": 0}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_betrans_beats_plain_sac_and_its_untrained_encoder(seed, tmp_path):
    """Changing preset, N=2, K=9, 5 passes, 8000 env steps, SAC batch 128, seeds 0-2, 64
    held-out episodes each, on the first-wave human (``drift=False``); every method's SAC
    starts as the plain SAC of its seed (``latent_init="zero"``, the default since 0.4.0).

    Measured (``benchmarks/bench_learning.py --config betrans``, this machine), seeds 0/1/2:
    SAC 0.403 / 0.478 / 0.594 (mean 0.492), BeTrans 0.762 / 0.713 / 0.781 (mean 0.752), its
    untrained encoder (no pre-training, no fine-tuning) 0.403 / 0.438 / 0.716 (mean 0.519).
    Required on every seed (one test each, so that they run in parallel): BeTrans ahead of
    SAC by 0.1 (so on the mean by 0.1 too) and ahead of its untrained encoder.

    It does not hold on the drifting human (the default since 0.2.0), same settings: SAC
    0.753 / 0.694 / 0.916, BeTrans 0.181 / 0.762 / 0.403, untrained 0.931 / 0.787 / 0.469.
    There BeTrans's greedy policy is still swinging at 8k steps (held-out hit rate 0.37,
    0.08, 0.43, 0.23, 0.18 at steps 4k-8k of seed 0 while its training return keeps rising;
    trained on to 24k steps it reaches 0.88 at 12k and 0.956 at 24k), so this budget cannot
    tell the methods apart on that human (docs/betrans.md).
    """
    sac = learn("sac", tmp_path, seed)
    bt = learn("betrans", tmp_path, seed)
    untrained = learn("betrans", tmp_path, seed, **UNTRAINED)
    assert bt > sac + 0.1, (sac, bt)
    assert bt > untrained, (untrained, bt)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_on_the_drifting_human_betrans_beats_sac_and_its_untrained_encoder(seed, tmp_path):
    """Opt-in (``pytest -m slow``; 70 + 209 + 106 s per seed on a 2-core Xeon under load): the
    test above on the drifting
    human (the default since 0.2.0), where 8k env steps are too few for BeTrans's greedy
    policy to settle (docs/betrans.md, "Why the swing"), so at 24k env steps.

    Measured (``benchmarks/bench_learning.py --config betrans --humans drifting --steps
    24000``, plus ``--latent-opt updates_per_round=0 --latent-opt pretrain_updates=0`` for the
    untrained encoder), seeds 0/1/2: SAC 0.738 / 0.791 / 0.903 (mean 0.811), BeTrans 0.956 /
    0.959 / 0.969 (mean 0.961), untrained encoder 0.909 / 0.666 / 0.881 (mean 0.819).
    Required on every seed: BeTrans ahead of SAC by 0.05 (the mean margin is 0.15) and ahead
    of its untrained encoder.
    """
    kw = {"steps": 24_000, "drift": True}
    sac = learn("sac", tmp_path, seed, **kw)
    bt = learn("betrans", tmp_path, seed, **kw)
    untrained = learn("betrans", tmp_path, seed, **kw, **UNTRAINED)
    assert bt > sac + 0.05, (sac, bt)
    assert bt > untrained, (untrained, bt)
