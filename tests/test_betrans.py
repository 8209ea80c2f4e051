"""Tests of the BeTrans latent source: pre-training, dynamics network, fast path (the learning
checks are tests/learning/test_betrans_learning.py)."""

import io

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from betrans import plain
from betrans.buffers import SequenceBuffer
from betrans.envs.config import CoPassConfig
from betrans.envs.copass import CoPassVectorEnv
from betrans.envs.core import BALL, N_ACTIONS, OBS_DIM, steps_to_arrival
from betrans.latents import make_source
from betrans.latents.betrans import BeTransLatent, losses
from betrans.latents.betrans.dynamics import forecasts
from betrans.latents.betrans.store import next_is_successor
from betrans.latents.betrans.windows import window_start
from betrans.latents.gaussian import gaussian_kl
from betrans.testing import BETRANS_ENV, BETRANS_TINY, tiny_betrans
from betrans.training import Rollout, pretrain

torch.set_num_threads(1)

ENV = BETRANS_ENV
tiny = tiny_betrans  # a tiny BeTrans latent source: tiny(seed, env, **options)


def play(src, n_envs, steps, seed, buf=None, env=ENV):
    """Random-action rollout; returns its buffer and what act gave at every step."""
    buf = buf or SequenceBuffer(steps + 1, n_envs, OBS_DIM)
    ro = Rollout(CoPassVectorEnv(n_envs, config=env), buf, src, seed=seed)
    rng = np.random.default_rng(seed)
    seen = []
    for _ in range(steps):
        ro.policy_input()
        seen.append((buf.total, buf.current_session_origin.copy(), ro.obs.copy(), ro.z.copy()))
        ro.step(rng.integers(0, N_ACTIONS, size=n_envs))
    return buf, seen, ro


def check_act(src, buf, seen, tol=1e-5):
    n = buf.num_envs
    for g, origin, obs, z in seen:
        ref = src.encode(buf, np.full(n, g), np.arange(n), origin, obs).numpy()
        np.testing.assert_allclose(z, ref, atol=tol)


def all_steps(buf):
    g, e = np.meshgrid(np.arange(buf.oldest, buf.total - 1), np.arange(buf.num_envs))
    return g.ravel(), e.ravel()


def check_sac(src, buf, tol=1e-5):
    g, e = all_steps(buf)
    z, z_next = src.sac_latents(buf, g, e)
    s = buf.slot(g)
    o = buf.session_origin[s, e]
    torch.testing.assert_close(z, src.encode(buf, g, e, o), atol=tol, rtol=0)
    ref_next = src.encode(buf, g + 1, e, o, buf.next_obs[s, e])
    torch.testing.assert_close(z_next, ref_next, atol=tol, rtol=0)


def test_registered_and_options_validated():
    src = make_source("betrans", OBS_DIM, N_ACTIONS, ENV, {"kind": "discrete", **BETRANS_TINY}, 0)
    assert isinstance(src, BeTransLatent) and src.dim == 16
    assert tiny(kind="continuous").dim == 16
    assert tiny().cfg.horizon == 2 * ENV.travel_steps
    big = ENV.replace(n_targets=21)
    assert tiny(env=big, kind="discrete").dim == 21
    with pytest.raises(ValueError, match="latent_dim"):
        tiny(kind="discrete", latent_dim=5)
    with pytest.raises(ValueError, match="chunk"):
        tiny(chunk=13, block_size=125)
    with pytest.raises(ValueError, match="refresh_fraction"):
        tiny(refresh_fraction=1.5)
    with pytest.raises(ValueError, match="kind"):
        tiny(kind="gaussian")
    with pytest.raises(ValueError, match="unknown"):
        tiny(nope=1)
    assert tiny(horizon="1").cfg.horizon == 1  # CLI strings are converted
    with pytest.raises(ValueError, match="tokens_per_step must be 5 or 1"):
        tiny(tokens_per_step=2)
    one = tiny(tokens_per_step=1)  # the window: 2C positions, not 10C
    assert one.cfg.block_size == 2 * one.cfg.chunk
    assert tiny(tokens_per_step=1, chunk=12, block_size=125).cfg.block_size == 125


def test_dn_layouts_read_what_they_say():
    """ "actions" (the future-action DN) reads a_t..a_{t+H-1} and no clock; "clock" a_t and the
    clock; an unknown layout is refused by name."""
    old, new = tiny(dn_inputs="actions"), tiny()
    h, k, t = ENV.travel_steps * 2, N_ACTIONS, ENV.episode_steps
    width = OBS_DIM + 16
    assert old.dn.trunk[0].in_features == width + h * k
    assert new.dn.trunk[0].in_features == width + k + t
    buf, _, _ = play(tiny(), 2, 80, seed=3)
    tw = new.sample_windows(buf, np.random.default_rng(0), 4)
    for src in (old, new):
        assert torch.isfinite(src.dn_losses(tw)["total"])
    with pytest.raises(ValueError, match="dn_inputs"):
        tiny(dn_inputs="future")
    with pytest.raises(ValueError, match="log_std_init"):
        tiny(log_std_init=5.0)


def test_a_ball_forecast_scores_the_ball_and_not_the_robots_row():
    """dn_forecast="ball": J_sr's state part is the ball's four entries of s' alone, so the
    robot's own row (which its later actions set) cannot move it; "state" scores all five."""
    s_hat, s_next = torch.zeros(2, 3, 4, OBS_DIM), torch.zeros(2, 3, 4, OBS_DIM)
    r, mask = torch.zeros(2, 3, 4), torch.ones(2, 3, 4, dtype=torch.bool)
    row, ball = s_next.clone(), s_next.clone()
    row[..., 4], ball[..., 1] = 1.0, 1.0  # the robot's row, the ball's row forecast wrong
    entries = {"state": slice(None), "ball": BALL}  # as the source's FORECAST_ENTRIES
    score = {
        (f, what): losses.forecast_losses(s_hat, r, target, r, mask, entries[f])["s"].item()
        for f in entries
        for what, target in (("row", row), ("ball", ball))
    }
    assert score == {
        ("state", "row"): pytest.approx(1 / 5),
        ("state", "ball"): pytest.approx(1 / 5),
        ("ball", "row"): 0.0,
        ("ball", "ball"): pytest.approx(1 / 4),
    }
    buf, _, _ = play(tiny(), 2, 80, seed=3)
    src = tiny(dn_forecast="ball")
    tw = src.sample_windows(buf, np.random.default_rng(0), 4)
    assert torch.isfinite(src.dn_losses(tw)["total"])
    with pytest.raises(ValueError, match="dn_forecast"):
        tiny(dn_forecast="paddle")


def test_an_arrival_forecast_reads_the_row_the_human_chose():
    """dn_forecast="arrival": each block step's forecast target is the ball's row at its next
    arrival at the robot's side, found from the episode clock alone: one value per target
    the human chose there (the game is noise-free here), rising with the target's row; J_DN
    adds its squared error to J_sr."""
    src = tiny(dn_forecast="arrival")
    buf, _, _ = play(tiny(), 2, 120, seed=3)
    tw = src.sample_windows(buf, np.random.default_rng(0), 8)
    f = forecasts(tw, src.cfg.chunk, src.cfg.horizon, N_ACTIONS, arrival=src.dn_arrival)
    rows, idx = np.arange(len(tw.first))[:, None], f.idx.numpy()
    ahead = steps_to_arrival(tw.w.clock[rows, idx], ENV.travel_steps)
    chosen = tw.w.target[rows, np.minimum(idx + ahead, tw.w.clock.shape[1] - 1)]
    known = f.arrival_mask.numpy()
    assert known.mean() > 0.8 and not known[~f.valid.numpy()].any()
    seen = {
        t: np.unique(f.arrival.numpy()[known & (chosen == t)]) for t in np.unique(chosen[known])
    }
    assert len(seen) > 2 and all(len(v) == 1 for v in seen.values())
    assert np.all(np.diff([seen[t][0] for t in sorted(seen)]) > 0)
    out = src.dn_losses(tw)
    want = out["sr"] + out["arrival"] + src.cfg.kl_weight * out["kl"]
    assert out["arrival"] > 0 and torch.isclose(out["total"], want)
    assert "arrival" not in tiny(dn_forecast="state").dn_losses(tw)


def test_latent_starts_with_little_noise_and_pretraining_shapes_it():
    """log_std_init sets the continuous latent's initial noise; pre-training with
    ``pretrain_dn`` moves the latent heads and the DN (the paper's pre-training does not)."""
    src = tiny()
    h = torch.randn(3, src.cfg.n_embd)
    np.testing.assert_allclose(src.model.latent_params(h)["log_std"].detach(), -2.0)
    assert tiny(log_std_init=None).model.latent_params(h)["log_std"].abs().max() < 1.5
    h = F.layer_norm(torch.randn(256, src.cfg.n_embd), (src.cfg.n_embd,))
    for init, lo, hi in ((None, 0.0, 0.5), (3.0, 2.4, 3.6)):
        logits = tiny(kind="discrete", logit_init_std=init).model.latent_params(h)["logits"]
        assert lo < logits.detach().std(-1).mean() < hi  # their spread over the categories
    with pytest.raises(ValueError, match="logit_init_std"):
        tiny(kind="discrete", logit_init_std=0)
    moved = {}
    for shaped in (True, False):
        s = tiny(pretrain_dn=shaped)
        before = [
            p.detach().clone() for p in (*s.model.latent_mean.parameters(), *s.dn.parameters())
        ]
        out = pretrain(s, ENV)
        after = [*s.model.latent_mean.parameters(), *s.dn.parameters()]
        moved[shaped] = any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
        assert ("bt_pre_dn_sr" in out) == shaped
    assert moved == {True: True, False: False}


@pytest.mark.parametrize(
    ("kind", "per_step"), [("continuous", 5), ("discrete", 5), ("continuous", 1), ("discrete", 1)]
)
def test_fast_path_equals_full_window_forward(kind, per_step):
    src = tiny(kind=kind, tokens_per_step=per_step)
    pretrain(src, ENV)
    train_buf, seen, ro = play(src, 3, 70, seed=3)  # the training rollout: recorded
    check_act(src, train_buf, seen)
    check_sac(src, train_buf)
    # an evaluation rollout at another point of its episodes, another human, other width
    eval_buf, seen_eval, _ = play(src, 2, 33, seed=11)
    check_act(src, eval_buf, seen_eval)
    # the training rollout goes on after a fine-tuning round (cache rebuilt mid-block)
    src.update(train_buf, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    more = []
    for _ in range(17):
        ro.policy_input()
        more.append(
            (train_buf.total, train_buf.current_session_origin.copy(), ro.obs.copy(), ro.z.copy())
        )
        ro.step(rng.integers(0, N_ACTIONS, size=3))
    check_act(src, train_buf, more)
    src.refresh(train_buf, 1.0)
    check_sac(src, train_buf)


@pytest.mark.parametrize("per_step", [5, 1])
def test_windows_never_cross_a_session_start(per_step):
    src = tiny(tokens_per_step=per_step)
    buf, seen, _ = play(src, 2, 60, seed=4)
    session = ENV.episode_steps * ENV.session_episodes
    g = np.array([session, session + 3])
    e = np.array([0, 1])
    o = buf.session_origin[buf.slot(g), e]
    assert (o == session).all()
    ws = window_start(g, o, src.cfg.chunk)
    assert (ws >= session).all()
    # changing history before the session start changes nothing
    z = src.encode(buf, g, e, o)
    buf.obs[: session - 1] += 0.5
    buf.reward[: session - 1] += 1
    torch.testing.assert_close(src.encode(buf, g, e, o), z)


@pytest.mark.parametrize("kind", ["continuous", "discrete"])
def test_fine_tuning_losses_fall_and_kl_only_continuous(kind):
    src = tiny(kind=kind, updates_per_round=25, refresh_fraction=0.0)
    buf, _, _ = play(src, 4, 300, seed=6)
    rng = np.random.default_rng(0)
    fixed = [src.sample_windows(buf, np.random.default_rng(7), 64) for _ in range(2)]

    def j_sr():
        with torch.no_grad():
            return np.mean([src.dn_losses(w)["sr"].item() for w in fixed])

    before = j_sr()
    for _ in range(2):  # 50 updates: about a quarter of the start (a sixth after 150)
        last = src.update(buf, rng)
    assert j_sr() < 0.5 * before, (before, j_sr())
    assert ("bt_kl" in last) == (kind == "continuous")
    d = src.sample_windows(buf, rng, 8)
    losses = src.dn_losses(d)
    forecast = losses["sr"] + losses["arrival"]  # the default dn_forecast, "arrival"
    if kind == "continuous":
        expect = forecast + src.cfg.kl_weight * losses["kl"]
        torch.testing.assert_close(losses["total"], expect)
        assert losses["kl"].item() > 0
    else:
        assert "kl" not in losses
        torch.testing.assert_close(losses["total"], forecast)


@pytest.mark.parametrize("tau", [0.0, 0.5, 1.0])
def test_latent_tau_reads_sacs_latents_from_a_polyak_copy(tau):
    src = tiny(latent_tau=tau, updates_per_round=5, refresh_fraction=0.0)
    pretrain(src, ENV)
    pretrained = {k: v.clone() for k, v in src.model.state_dict().items()}
    assert (src.reader is src.model) == (tau == 1.0)
    buf, _, _ = play(src, 4, 100, seed=6)
    src.update(buf, np.random.default_rng(0))
    tuned = src.model.state_dict()
    assert any(not torch.equal(tuned[k], pretrained[k]) for k in tuned)  # J_DN trained it
    for k, v in src.reader.state_dict().items():
        expect = torch.lerp(pretrained[k], tuned[k], tau) if v.is_floating_point() else tuned[k]
        torch.testing.assert_close(v, expect, msg=k)
    # acting and SAC's batches read the reader: the fast paths still equal its full forward
    buf2, seen, _ = play(src, 2, 30, seed=3)
    check_act(src, buf2, seen)
    check_sac(src, buf2)
    # a checkpoint holds the reader
    other = tiny(latent_tau=tau, updates_per_round=5, refresh_fraction=0.0, seed=9)
    other.load_state_dict(plain.decode(plain.encode(src.state_dict())))
    for k, v in src.reader.state_dict().items():
        torch.testing.assert_close(other.reader.state_dict()[k], v)
    with pytest.raises(ValueError, match=r"latent_tau must be a number in \[0, 1\]"):
        tiny(latent_tau=1.5)


def test_latent_tau_without_pre_training_follows_the_initial_transformer():
    src = tiny(latent_tau=0.0, pretrain_updates=0, updates_per_round=5, refresh_fraction=0.0)
    assert src.pretrain_data() is None and src.reader is not src.model
    initial = {k: v.clone() for k, v in src.model.state_dict().items()}
    buf, _, _ = play(src, 4, 100, seed=6)
    src.update(buf, np.random.default_rng(0))
    assert any(not torch.equal(v, initial[k]) for k, v in src.model.state_dict().items())
    for k, v in src.reader.state_dict().items():
        torch.testing.assert_close(v, initial[k], msg=k)


def test_state_dict_round_trip():
    src = tiny(kind="discrete")
    buf, _, _ = play(src, 2, 40, seed=2)
    src.update(buf, np.random.default_rng(0))
    blob = io.BytesIO()
    torch.save(plain.encode(src.state_dict()), blob)  # as in a checkpoint
    blob.seek(0)
    other = tiny(kind="discrete", seed=5)
    other.new_context(buf)
    other.load_state_dict(plain.decode(torch.load(blob, weights_only=True)))
    g, e = all_steps(buf)
    for a, b in zip(src.sac_latents(buf, g, e), other.sac_latents(buf, g, e), strict=True):
        torch.testing.assert_close(a, b)
    r1 = src.update(buf, np.random.default_rng(3))
    r2 = other.update(buf, np.random.default_rng(3))
    assert r1 == r2


@pytest.mark.parametrize("preset", ["fixed", "changing", "long-history"])
@pytest.mark.parametrize(("n", "k"), [(2, 9), (5, 15)])
def test_look_back_spans_the_history_the_human_reads(preset, n, k):
    """Every latent after the session's first lf_episodes episodes sees all of them: the
    window is derived from the game, not fixed at the paper's 25 steps."""
    env = CoPassConfig(travel_steps=n, n_targets=k, preset=preset)
    need = env.lf_episodes * env.episode_steps  # 110 steps at N=5 in long-history
    src = tiny(env=env)
    c = src.cfg.chunk
    assert c >= need and src.cfg.block_size == 2 * 5 * c
    origin = 7
    g = np.arange(origin, origin + 4 * c)
    look_back = g - window_start(g, np.full_like(g, origin), c)  # full steps before step g
    assert np.all(look_back[g - origin >= need] >= need)
    np.testing.assert_array_equal(look_back[g - origin < need], (g - origin)[g - origin < need])
    # the paper's 25-step window is one flag away
    paper = tiny(env=env, chunk=12, block_size=125)
    assert (paper.cfg.chunk, paper.cfg.block_size, paper.gpt_config.block_size) == (12, 125, 125)


def test_gaussian_kl_by_hand():
    mean = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    log_std = torch.tensor([[0.0, np.log(2.0)], [0.0, 0.0]])
    # 0.5 (1 + 1 - 1 - 0) + 0.5 (0 + 4 - 1 - 2 ln 2) = 2 - ln 2; N(0, I) against itself: 0
    expect = torch.tensor([2 - np.log(2.0), 0.0])
    torch.testing.assert_close(gaussian_kl(mean, log_std), expect)
    q = torch.distributions.Normal(mean, log_std.exp())
    p = torch.distributions.Normal(torch.zeros(2), torch.ones(2))
    kl = torch.distributions.kl_divergence(q, p).sum(-1)
    torch.testing.assert_close(gaussian_kl(mean, log_std), kl)
    valid = torch.tensor([True, False])
    torch.testing.assert_close(losses.latent_kl(mean, log_std, valid), expect[0])


def test_forecast_and_dn_losses_ignore_masked_steps():
    g = torch.Generator().manual_seed(0)
    s_hat, s_next = torch.randn(3, 2, 4, generator=g), torch.randn(3, 2, 4, generator=g)
    r_hat, r_next = torch.randn(3, 2, generator=g), torch.randn(3, 2, generator=g)
    mask = torch.tensor([[True, False], [True, True], [False, False]])
    out = losses.forecast_losses(s_hat, r_hat, s_next, r_next, mask)
    j_s = ((s_hat - s_next) ** 2).mean(-1)[mask].mean()
    j_r = ((r_hat - r_next) ** 2)[mask].mean()
    torch.testing.assert_close(out["s"], j_s)
    torch.testing.assert_close(out["r"], j_r)
    torch.testing.assert_close(out["sr"], j_s + j_r)
    s_hat[~mask] += 100.0  # errors on masked steps change nothing
    r_hat[~mask] -= 100.0
    again = losses.forecast_losses(s_hat, r_hat, s_next, r_next, mask)
    torch.testing.assert_close(again["sr"], out["sr"])
    none = losses.forecast_losses(s_hat, r_hat, s_next, r_next, torch.zeros_like(mask))
    assert none["sr"].item() == 0.0  # no valid step: 0, not NaN
    kl = torch.tensor(3.0)
    j = losses.dn_losses(out, kl, 0.5)
    torch.testing.assert_close(j["total"], out["sr"] + 1.5)
    assert j["kl"] is kl
    assert "kl" not in losses.dn_losses(out, None, 0.5)
    assert losses.dn_losses(out, None, 0.5)["total"] is out["sr"]


def test_prediction_losses_masked_and_equal_to_plain_means_when_all_valid():
    g = torch.Generator().manual_seed(1)
    B, T, n_a, d = 2, 3, 5, 4
    out = {
        "next_state": torch.randn(B, T, d, generator=g),
        "reward": torch.randn(B, T, generator=g),
        "action_logits": torch.randn(B, T, n_a, generator=g),
        "done_logit": torch.randn(B, T, generator=g),
    }
    acts = torch.randint(0, n_a, (B, T), generator=g)
    tok = {
        "next_states": torch.randn(B, T, d, generator=g),
        "rewards": torch.randn(B, T, generator=g),
        "actions": F.one_hot(acts, n_a).float(),
        "dones": (torch.rand(B, T, generator=g) > 0.5).float(),
    }
    full = losses.prediction_losses(out, tok, torch.ones(B, T, dtype=torch.bool))
    mse_s = F.mse_loss(out["next_state"], tok["next_states"])
    torch.testing.assert_close(full["next_state"], mse_s)
    torch.testing.assert_close(full["reward"], F.mse_loss(out["reward"], tok["rewards"]))
    ce = F.cross_entropy(out["action_logits"].flatten(0, 1), acts.flatten())
    torch.testing.assert_close(full["action"], ce)
    bce = F.binary_cross_entropy_with_logits(out["done_logit"], tok["dones"])
    torch.testing.assert_close(full["done"], bce)
    parts = sum(full[k] for k in ("next_state", "reward", "action", "done"))
    torch.testing.assert_close(full["total"], parts)
    mask = torch.tensor([[True, True, False], [False, True, False]])
    part = losses.prediction_losses(out, tok, mask)
    for k in out:
        out[k][~mask] += 50.0
    torch.testing.assert_close(losses.prediction_losses(out, tok, mask)["total"], part["total"])


@pytest.mark.parametrize("per_step", [5, 1])
def test_one_next_state_rule_in_act_refresh_and_store(per_step):
    """z_next of g is z of g+1 exactly where g ends no episode (and hence no session);
    elsewhere it is read apart, with the final observation, in g's session."""
    src = tiny(tokens_per_step=per_step)
    buf, _, _ = play(src, 2, 90, seed=8)  # the training rollout: spans sessions
    g, e = all_steps(buf)
    rule = next_is_successor(buf, g, e)
    s = buf.slot(g)
    np.testing.assert_array_equal(rule, ~buf.done[s, e])
    session = ENV.episode_steps * ENV.session_episodes
    assert not next_is_successor(buf, np.array([session - 1]), np.array([0]))[0]
    for refreshed in (False, True):
        if refreshed:
            src.refresh(buf, 1.0)
        z, z_next = src.sac_latents(buf, g, e)
        z_succ, _ = src.sac_latents(buf, g + 1, e)
        torch.testing.assert_close(z_next[rule], z_succ[rule], atol=1e-5, rtol=0)
        apart = torch.from_numpy(~rule)
        torch.testing.assert_close(z_next[apart], src.next_latent(buf, g[~rule], e[~rule]))
        assert (z_next[apart] - z_succ[apart]).abs().max() > 1e-4  # the final obs matters
