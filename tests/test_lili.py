"""LILI and RNN-LILI: encoder inputs, latent timing, losses, the run (the learning check is
tests/learning/test_lili_learning.py)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from betrans.buffers import SequenceBuffer
from betrans.envs.config import CoPassConfig
from betrans.envs.copass import CoPassVectorEnv
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.latents import make_source
from betrans.latents.lili import LILILatent, RNNLILILatent
from betrans.training import Rollout, TrainConfig, train

torch.set_num_threads(1)
METHODS = ["lili", "rnn-lili"]


def small_cfg(**kw) -> CoPassConfig:
    # N = 2, P = 2: T = 9 steps, arrivals at transition indices 4 and 8
    return CoPassConfig(travel_steps=2, n_targets=9, passes=2, session_episodes=3, **kw)


def hand_buffer(cfg: CoPassConfig, episodes: int, num_envs: int = 2) -> SequenceBuffer:
    """``episodes`` episodes written by hand; every value names its (global step, env)."""
    t = cfg.episode_steps
    buf = SequenceBuffer(episodes * t + 5, num_envs, OBS_DIM)
    everyone = np.ones(num_envs, dtype=bool)
    buf.origins(everyone, everyone)
    for g in range(episodes * t):
        env = np.arange(num_envs)
        base = g + 0.01 * env  # (B,)
        obs = base[:, None] + 0.001 * np.arange(OBS_DIM)[None, :]
        done = (g + 1) % t == 0
        buf.add(
            obs.astype(np.float32),
            (g + env) % N_ACTIONS,
            (1000 + base).astype(np.float32),
            (obs + 0.5).astype(np.float32),
            np.full(num_envs, done),
            np.full(num_envs, -1),
            np.full(num_envs, -1),
        )
        if done:
            new_session = np.full(num_envs, (g + 1) // t % cfg.session_episodes == 0)
            buf.origins(everyone, new_session)
    return buf


@pytest.mark.parametrize("cls", [LILILatent, RNNLILILatent])
def test_encoder_reads_the_history_the_human_reads(cls):
    """Long-history: as many previous episodes as the human's z_lf window, oldest first;
    the steps of episodes before the session's start are zeros."""
    cfg = small_cfg(preset="long-history")
    t = cfg.episode_steps
    assert cfg.lf_episodes == 10
    src = cls(OBS_DIM, N_ACTIONS, cfg, seed=0, history=2)
    assert cls(OBS_DIM, N_ACTIONS, cfg, seed=0).history == 10
    buf = hand_buffer(cfg, episodes=4)
    # episode 2 (steps 18..26) reads episodes 0 and 1; episode 1 reads zeros, then episode 0
    x, valid = src.encoder_inputs(buf, np.array([20, 10]), np.array([0, 1]))
    assert x.shape == (2, 2 * t, 14) and valid.all()
    np.testing.assert_allclose(x[0, :, 0], np.arange(2 * t), rtol=0, atol=1e-4)
    assert not x[1, :t].any()
    np.testing.assert_allclose(x[1, t:, 0], np.arange(t) + 0.01, rtol=0, atol=1e-4)
    # the first episode of the second session (step 27) reads nothing of the first
    x, valid = src.encoder_inputs(buf, np.array([3 * t + 1]), np.array([0]))
    assert not valid.any() and not x.any()


@pytest.mark.parametrize("reads", ["arrivals", "all"])
@pytest.mark.parametrize("cls", [LILILatent, RNNLILILatent])
def test_encoder_reads_documented_transitions_of_previous_episode(cls, reads):
    cfg = small_cfg()
    t = cfg.episode_steps
    src = cls(OBS_DIM, N_ACTIONS, cfg, seed=0, reads=reads)
    index = [0, 4, 8] if reads == "arrivals" else list(range(t))
    assert src.history == 1  # the fixed preset's human reads one previous episode
    assert src.read_index.tolist() == [i - t for i in index]  # from the episode's origin
    buf = hand_buffer(cfg, episodes=4)
    # a transition in episode 1 (steps 9..17), env 1 -> reads episode 0 (steps 0..8), env 1
    g, env = np.array([13, 17, 9]), np.array([1, 1, 0])
    x, valid = src.encoder_inputs(buf, g, env)
    assert x.shape == (3, len(index), 14) and valid.all()
    for row, e in enumerate(env):
        steps = np.array(index)  # previous episode starts at global step 0
        base = steps + 0.01 * e
        np.testing.assert_allclose(x[row, :, 0], base, rtol=0, atol=1e-4)  # s
        np.testing.assert_allclose(x[row, :, 4], base + 0.004, rtol=0, atol=1e-4)
        a = (steps + e) % N_ACTIONS
        np.testing.assert_array_equal(x[row, :, 5:8], np.eye(N_ACTIONS)[a])  # one-hot a
        np.testing.assert_allclose(x[row, :, 8], 1000 + base, rtol=0, atol=1e-3)  # r
        np.testing.assert_allclose(x[row, :, 9], base + 0.5, rtol=0, atol=1e-4)  # s'
    # first episode of a session: no previous interaction (episode 0, and episode 3, which
    # starts the second session since session_episodes = 3)
    x, valid = src.encoder_inputs(buf, np.array([0, 8, 3 * t, 4 * t - 1]), np.array([0, 1, 0, 1]))
    assert not valid.any() and not x.any()


@pytest.mark.parametrize("method", METHODS)
def test_sac_latents_constant_within_episode_and_change_at_boundary(method):
    cfg = small_cfg()
    t = cfg.episode_steps
    src = make_source(method, OBS_DIM, N_ACTIONS, cfg, {}, seed=0)
    buf = hand_buffer(cfg, episodes=5)
    g = np.arange(5 * t)
    for e in range(2):
        z, z_next = src.sac_latents(buf, g, np.full(len(g), e))
        z, z_next = z.numpy().reshape(5, t, -1), z_next.numpy().reshape(5, t, -1)
        assert z.shape[-1] == src.dim == 8
        assert (z == z[:, :1]).all(), "latent changes within an episode"
        assert not z[0].any() and not z[3].any(), "first episode of a session: prior mean 0"
        assert np.abs(z[1, 0] - z[2, 0]).max() > 1e-4, "latent does not change at the boundary"
        assert np.abs(z[4, 0] - z[1, 0]).max() > 1e-4
        # z_next = z except at an episode's last step: the next episode's latent ...
        np.testing.assert_array_equal(z_next[:, :-1], z[:, :-1])
        for k in (0, 1, 3):
            np.testing.assert_array_equal(z_next[k, -1], z[k + 1, 0])
        # ... or 0 when the next episode belongs to a new human
        assert not z_next[2, -1].any()


@pytest.mark.parametrize("method", METHODS)
def test_act_latent_per_episode_matches_sac_latents(method):
    cfg = small_cfg()
    t = cfg.episode_steps
    src = make_source(method, OBS_DIM, N_ACTIONS, cfg, {}, seed=0)
    env = CoPassVectorEnv(3, config=cfg)
    buf = SequenceBuffer(8 * t, 3, OBS_DIM)
    rollout = Rollout(env, buf, src, seed=5)
    rng = np.random.default_rng(0)
    zs = []
    for _ in range(6 * t):
        rollout.policy_input()
        zs.append(rollout.z.copy())
        rollout.step(rng.integers(0, N_ACTIONS, size=3))
    zs = np.stack(zs).reshape(6, t, 3, -1)
    assert (zs == zs[:, :1]).all(), "act() latent changes within an episode"
    assert not zs[0].any() and not zs[3].any()
    for k in (1, 2, 4, 5):
        assert np.abs(zs[k, 0]).max() > 0
    assert np.abs(zs[1, 0] - zs[2, 0]).max() > 1e-5
    g = np.repeat(np.arange(6 * t), 3)
    e = np.tile(np.arange(3), 6 * t)
    z, _ = src.sac_latents(buf, g, e)
    np.testing.assert_allclose(z.numpy(), zs.reshape(-1, src.dim), rtol=0, atol=1e-6)


def random_buffer(cfg: CoPassConfig, src, episodes: int, num_envs: int = 4) -> SequenceBuffer:
    env = CoPassVectorEnv(num_envs, config=cfg)
    buf = SequenceBuffer(episodes * cfg.episode_steps, num_envs, OBS_DIM)
    rollout = Rollout(env, buf, src, seed=3)
    rng = np.random.default_rng(1)
    for _ in range(episodes * cfg.episode_steps):
        rollout.policy_input()
        rollout.step(rng.integers(0, N_ACTIONS, size=num_envs))
    return buf


@pytest.mark.parametrize("method", METHODS)
def test_reconstruction_falls_and_kl_is_weighted_by_beta(method):
    cfg = small_cfg()
    src = make_source(method, OBS_DIM, N_ACTIONS, cfg, {"beta": 0.05}, seed=0)
    buf = random_buffer(cfg, src, episodes=30)
    rng = np.random.default_rng(2)
    fixed = src.sample_pairs(buf, np.random.default_rng(9), 64)
    assert len(fixed["x"]) == 64
    eps = torch.randn(64, src.dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        before = src.losses(fixed, eps=eps)
        # loss = recon + beta * KL exactly, for the documented beta and any other
        assert before["kl"] > 0
        torch.testing.assert_close(before["loss"], before["recon"] + 0.05 * before["kl"])
        zero, half = src.losses(fixed, beta=0.0, eps=eps), src.losses(fixed, beta=0.5, eps=eps)
        torch.testing.assert_close(zero["loss"], before["recon"])
        torch.testing.assert_close(half["loss"] - zero["loss"], 0.5 * zero["kl"])
    out = {}
    for _ in range(150):
        out = src.update(buf, rng)
    assert set(out) == {"lili_loss", "lili_recon", "lili_kl"}
    with torch.no_grad():
        after = src.losses(fixed, eps=eps)
    assert after["recon"] < 0.5 * before["recon"], (before["recon"], after["recon"])


def test_options_validated():
    cfg = small_cfg()
    with pytest.raises(ValueError, match="encoder"):
        LILILatent(OBS_DIM, N_ACTIONS, cfg, encoder="lstm2")
    with pytest.raises(ValueError, match="reads"):
        LILILatent(OBS_DIM, N_ACTIONS, cfg, reads="some")
    with pytest.raises(ValueError, match="latent_dim"):
        LILILatent(OBS_DIM, N_ACTIONS, cfg, latent_dim=0)
    with pytest.raises(ValueError, match="unknown LILI option"):
        LILILatent(OBS_DIM, N_ACTIONS, cfg, bogus=1)
    with pytest.raises(ValueError, match="beta"):
        LILILatent(OBS_DIM, N_ACTIONS, cfg, beta=float("inf"))
    with pytest.raises(ValueError, match="decoder_clock"):
        LILILatent(OBS_DIM, N_ACTIONS, cfg, decoder_clock=2)
    src = make_source("rnn-lili", OBS_DIM, N_ACTIONS, cfg, {"latent_dim": 4}, seed=0)
    assert src.encoder_kind == "gru" and src.dim == 4


@pytest.mark.parametrize("clock", [True, False])
def test_decoder_reads_the_episode_clock(clock):
    """With ``decoder_clock`` every decoded step carries the one-hot of its step in the
    episode (the robot can count steps); without it, (s, a) alone."""
    cfg = small_cfg()
    src = LILILatent(OBS_DIM, N_ACTIONS, cfg, decoder_clock=clock)
    t = cfg.episode_steps
    extra = t if clock else 0
    assert src.net.decoder[0].in_features == OBS_DIM + N_ACTIONS + extra + src.dim
    batch = src.sample_pairs(hand_buffer(cfg, 4), np.random.default_rng(0), 5)
    assert batch["sa"].shape[-1] == OBS_DIM + N_ACTIONS + extra
    if clock:
        tick = batch["sa"][..., OBS_DIM + N_ACTIONS :]
        torch.testing.assert_close(tick, torch.eye(t).expand(len(tick), t, t))
    assert torch.isfinite(src.losses(batch)["loss"])


def test_run_folder_metrics_and_determinism(tmp_path):
    kw = dict(
        method="lili",
        travel_steps=2,
        n_targets=9,
        env={"passes": 2, "session_episodes": 3},
        steps=400,
        learning_starts=200,
        eval_every=200,
        eval_envs=2,
        eval_episodes=2,
        sac={"hidden": 32},
        latent={"hidden": 32},
    )
    run = train(TrainConfig(**kw), tmp_path / "a", progress=False)
    assert run.name == "fixed-lili-s0"
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    assert "lili_recon" in rows[-1] and "lili_kl" in rows[-1]
    assert float(rows[-1]["lili_kl"]) >= 0
    again = train(TrainConfig(**kw), tmp_path / "b", progress=False)
    rows_b = list(csv.DictReader(open(again / "metrics.csv")))
    drop = {"wall_s"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in rows] == [
        {k: v for k, v in r.items() if k not in drop} for r in rows_b
    ]
