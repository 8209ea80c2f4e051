"""Tests for discrete SAC: hand-computed losses, stacked critics, target update, learning,
checkpoint round-trip and config validation."""

import math

import numpy as np
import pytest
import torch
from torch import nn

from betrans.agents import DiscreteSAC, SACConfig
from betrans.agents.sac import Batch

torch.set_num_threads(1)


def _batch(input_dim: int, n_actions: int, batch: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, input_dim, generator=g)
    a = torch.randint(n_actions, (batch,), generator=g)
    r = torch.randn(batch, generator=g)
    x_next = torch.randn(batch, input_dim, generator=g)
    return x, a, r, x_next


def _softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max())
    return e / e.sum()


# ---------------------------------------------------------------------------- losses by hand


@pytest.mark.parametrize("autotune", [True, False])
def test_losses_match_hand_computation(autotune: bool) -> None:
    torch.manual_seed(0)
    cfg = SACConfig(
        hidden=4, n_hidden_layers=1, gamma=0.9, reward_scale=2.0, alpha_init=0.7,
        alpha_autotune=autotune,
    )  # fmt: skip
    n_actions, input_dim = 3, 5
    agent = DiscreteSAC(input_dim, n_actions, cfg)
    # make the target differ from the online critics so that the test tells them apart
    with torch.no_grad():
        for p in agent.q_target.parameters():
            p.add_(0.3 * torch.randn_like(p))
    x, a, r, x_next = _batch(input_dim, n_actions, batch=3)
    term = torch.tensor([0.0, 1.0, 0.0])
    with torch.no_grad():
        out = agent.compute_losses(Batch(x, a, r, x_next, term))

    with torch.no_grad():
        logits = agent.actor(x).double().numpy()  # (B, A)
        logits_n = agent.actor(x_next).double().numpy()
        q = agent.q(x).double().numpy()  # (2, B, A)
        q_targ_n = agent.q_target(x_next).double().numpy()
    alpha = 0.7
    target_entropy = cfg.target_entropy_scale * math.log(n_actions)

    critic = [0.0, 0.0]
    actor = alpha_loss = entropy = q_sum = 0.0
    for i in range(3):
        pn = _softmax(logits_n[i])
        v = 0.0
        for b in range(n_actions):
            qmin = min(q_targ_n[0, i, b], q_targ_n[1, i, b])
            v += pn[b] * (qmin - alpha * math.log(pn[b]))
        y = 2.0 * float(r[i]) + 0.9 * (1.0 - float(term[i])) * v
        if term[i] == 1.0:
            assert y == pytest.approx(2.0 * float(r[i]))
        for k in range(2):
            critic[k] += (q[k, i, int(a[i])] - y) ** 2 / 3
            q_sum += q[k, i, int(a[i])]
        p = _softmax(logits[i])
        for b in range(n_actions):
            qmin = min(q[0, i, b], q[1, i, b])
            actor += p[b] * (alpha * math.log(p[b]) - qmin) / 3
            alpha_loss += p[b] * (-math.log(alpha) * (math.log(p[b]) + target_entropy)) / 3
            entropy += -p[b] * math.log(p[b]) / 3
    expected = {
        "critic_loss": critic[0] + critic[1],
        "actor_loss": actor,
        "alpha_loss": alpha_loss if autotune else 0.0,
        "q_mean": q_sum / 6,
        "entropy": entropy,
        "alpha": alpha,
    }
    for key, val in expected.items():
        assert out[key].item() == pytest.approx(val, abs=1e-5), key


def test_terminated_cuts_bootstrap() -> None:
    torch.manual_seed(1)
    agent = DiscreteSAC(4, 3, SACConfig(hidden=8, n_hidden_layers=1))
    x, a, r, x_next = _batch(4, 3, batch=3, seed=1)
    term = torch.tensor([0.0, 1.0, 0.0])
    base = agent.compute_losses(Batch(x, a, r, x_next, term))["critic_loss"]
    moved = x_next.clone()
    moved[1] += 10.0  # a terminated row: its next state must not matter
    assert agent.compute_losses(Batch(x, a, r, moved, term))["critic_loss"].item() == pytest.approx(
        base.item(), abs=1e-6
    )
    moved = x_next.clone()
    moved[0] += 10.0  # a non-terminated row: its next state does matter
    assert agent.compute_losses(Batch(x, a, r, moved, term))["critic_loss"].item() != pytest.approx(
        base.item(), abs=1e-3
    )


def test_a_batch_of_the_wrong_shape_is_one_clear_error() -> None:
    """A (B, 1) reward or flag would broadcast the critic's target to (B, B) and train on
    nonsense without a word; every tensor of the batch is checked against x."""
    agent = DiscreteSAC(4, 3, SACConfig(hidden=8, n_hidden_layers=1))
    x, a, r, x_next = _batch(4, 3, batch=3, seed=1)
    term = torch.zeros(3)
    for step in (agent.compute_losses, agent.update):
        with pytest.raises(ValueError, match=r"r must be \(B\)=\(3,\) like x's leading axes"):
            step(Batch(x, a, r[:, None], x_next, term))
        with pytest.raises(ValueError, match=r"terminated must be \(B\)"):
            step(Batch(x, a, r, x_next, term[:2]))
        with pytest.raises(ValueError, match=r"x must be \(B, input_dim=4\), got \(3, 5\)"):
            step(Batch(torch.zeros(3, 5), a, r, x_next, term))
        with pytest.raises(ValueError, match=r"x_next must be shaped like x"):
            step(Batch(x, a, r, x_next[:2], term))
        with pytest.raises(ValueError, match=r"a SAC batch is \(x, a, r, x_next, terminated\)"):
            step((x, a, r, x_next))


# ---------------------------------------------------------------------------- stacked critics


def test_stacked_critic_equals_two_linear_mlps() -> None:
    torch.manual_seed(2)
    cfg = SACConfig(hidden=16, n_hidden_layers=2)
    agent = DiscreteSAC(6, 4, cfg)
    x = torch.randn(10, 6)
    stacked = agent.q(x)  # (2, B, A)
    assert stacked.shape == (2, 10, 4)
    (stacked * torch.arange(1.0, 3.0).view(2, 1, 1)).square().sum().backward()
    for e in range(2):
        layers: list[nn.Module] = []
        for k, (w, b) in enumerate(zip(agent.q.weights, agent.q.biases, strict=True)):
            lin = nn.Linear(w.shape[1], w.shape[2])
            with torch.no_grad():
                lin.weight.copy_(w[e].T)
                lin.bias.copy_(b[e, 0])
            layers.append(lin)
            if k < len(agent.q.weights) - 1:
                layers.append(nn.ReLU())
        ref = nn.Sequential(*layers)(x)
        torch.testing.assert_close(stacked[e], ref, rtol=1e-5, atol=1e-6)
        # gradients agree too (in-place ops in the stacked forward must not corrupt backward)
        ((e + 1.0) * ref).square().sum().backward()
        lins = [m for m in layers if isinstance(m, nn.Linear)]
        for lin, w, b in zip(lins, agent.q.weights, agent.q.biases, strict=True):
            torch.testing.assert_close(w.grad[e], lin.weight.grad.T, rtol=1e-4, atol=1e-5)
            torch.testing.assert_close(b.grad[e, 0], lin.bias.grad, rtol=1e-4, atol=1e-5)
    # the two critics are initialised independently, with nn.Linear's default bounds
    w0 = agent.q.weights[0]
    assert not torch.equal(w0[0], w0[1])
    assert w0.abs().max() <= 1 / math.sqrt(6)
    # the targets start as exact copies
    for p, t in zip(agent.q.parameters(), agent.q_target.parameters(), strict=True):
        assert torch.equal(p, t) and not t.requires_grad


def test_target_soft_update() -> None:
    torch.manual_seed(3)
    cfg = SACConfig(hidden=8, n_hidden_layers=1, tau=0.1)
    agent = DiscreteSAC(4, 3, cfg)
    x, a, r, x_next = _batch(4, 3, batch=16, seed=3)
    term = torch.zeros(16)
    agent.update(Batch(x, a, r, x_next, term))  # target != online from here on
    old_target = [t.detach().clone() for t in agent.q_target.parameters()]
    old_online = [p.detach().clone() for p in agent.q.parameters()]
    agent.update(Batch(x, a, r, x_next, term))
    for t_old, p_old, t, p in zip(
        old_target, old_online, agent.q_target.parameters(), agent.q.parameters(), strict=True
    ):
        assert not torch.equal(p, p_old)  # the critic did step
        torch.testing.assert_close(t, 0.9 * t_old + 0.1 * p, rtol=0, atol=1e-6)


# ---------------------------------------------------------------------------- acting


def test_act_greedy_and_seeded_sampling() -> None:
    torch.manual_seed(4)
    agent = DiscreteSAC(4, 3, SACConfig(hidden=8, n_hidden_layers=1))
    x = torch.randn(64, 4)
    greedy = agent.act(x, greedy=True)
    assert greedy.dtype == torch.long and greedy.shape == (64,)
    assert torch.equal(greedy, agent.actor(x).argmax(-1))
    s1 = agent.act(x, generator=torch.Generator().manual_seed(7))
    s2 = agent.act(x, generator=torch.Generator().manual_seed(7))
    assert torch.equal(s1, s2) and s1.min() >= 0 and s1.max() < 3
    assert agent.act(x[0]).shape == ()


# ---------------------------------------------------------------------------- learning


def test_learns_contextual_bandit() -> None:
    """One-hot context c, reward 1 iff action == c, every step terminal: the greedy policy must
    become the identity. A flipped actor-loss sign would make it avoid the rewarded action."""
    torch.manual_seed(5)
    n = 3
    cfg = SACConfig(hidden=32, n_hidden_layers=1, policy_lr=1e-3, q_lr=1e-3, batch_size=64)
    agent = DiscreteSAC(n, n, cfg)
    g = torch.Generator().manual_seed(5)
    eye = torch.eye(n)
    ctx = torch.arange(n)
    for _ in range(300):
        c = torch.randint(n, (64,), generator=g)
        a = torch.randint(n, (64,), generator=g)  # off-policy uniform behaviour data
        r = (a == c).float()
        stats = agent.update(Batch(eye[c], a, r, eye[c], torch.ones(64)))
    assert torch.equal(agent.act(eye, greedy=True), ctx)  # 100% greedy accuracy
    p_correct = agent.action_probs(eye)[ctx, ctx]
    assert (p_correct > 0.6).all()  # the stochastic policy beats chance (1/3) clearly too
    assert math.isfinite(stats["critic_loss"]) and stats["alpha"] > 0


# ---------------------------------------------------------------------------- checkpointing


def test_full_state_round_trip() -> None:
    torch.manual_seed(6)
    cfg = SACConfig(hidden=16, n_hidden_layers=2, grad_clip=1.0)
    a1 = DiscreteSAC(5, 3, cfg)
    x, a, r, x_next = _batch(5, 3, batch=32, seed=6)
    term = (torch.rand(32) < 0.2).float()
    for _ in range(5):
        a1.update(Batch(x, a, r, x_next, term))
    state = a1.full_state()
    torch.manual_seed(123)
    a2 = DiscreteSAC(5, 3, cfg)
    a2.load_full_state(state)
    for _ in range(3):
        assert a1.update(Batch(x, a, r, x_next, term)) == a2.update(Batch(x, a, r, x_next, term))
    for p1, p2 in zip(a1.state_dict().values(), a2.state_dict().values(), strict=True):
        assert torch.equal(p1, p2)
    # the snapshot is a copy: training after it did not change it
    assert not torch.equal(state["model"]["log_alpha"], a1.log_alpha.detach())


# ---------------------------------------------------------------------------- config


@pytest.mark.parametrize(
    "field,value",
    [
        ("gamma", 1.0),
        ("gamma", -0.1),
        ("tau", 0.0),
        ("policy_lr", 0.0),
        ("q_lr", -1e-3),
        ("hidden", 0),
        ("n_hidden_layers", 0),
        ("batch_size", 0),
        ("alpha_init", 0.0),
        ("target_entropy_scale", 1.5),
        ("reward_scale", 0.0),
        ("grad_clip", 0.0),
    ],
)
def test_bad_config_raises(field: str, value: float) -> None:
    cfg = SACConfig(**{field: value})
    with pytest.raises(ValueError, match=field):
        cfg.validate()
    with pytest.raises(ValueError, match=field):
        DiscreteSAC(4, 3, cfg)


def test_default_config_is_valid() -> None:
    SACConfig().validate()
    with pytest.raises(ValueError, match="n_actions"):
        DiscreteSAC(4, 1, SACConfig(hidden=4))


def test_zero_latent_init_starts_as_plain_sac() -> None:
    """latent_init="zero": the networks are drawn as a plain SAC agent's (observation only,
    the same draws) and the weights from the latent's inputs are appended as zeros, so the
    latent changes nothing until SAC learns to use it."""
    torch.manual_seed(0)
    plain = DiscreteSAC(5, 3, SACConfig(hidden=8))
    torch.manual_seed(0)
    zero = DiscreteSAC(7, 3, SACConfig(hidden=8, latent_init="zero"), latent_from=5)
    assert zero.actor[0].weight.shape == (8, 7) and zero.q.weights[0].shape == (2, 7, 8)
    assert torch.all(zero.actor[0].weight[:, 5:] == 0)
    for q in (zero.q, zero.q_target):
        assert torch.all(q.weights[0][:, 5:, :] == 0)
    torch.testing.assert_close(zero.actor[0].weight[:, :5], plain.actor[0].weight)
    torch.testing.assert_close(zero.q.weights[0][:, :5], plain.q.weights[0])
    for (n, a), b in zip(zero.named_parameters(), plain.parameters(), strict=True):
        if a.shape == b.shape:
            torch.testing.assert_close(a, b, msg=n)
    x = torch.randn(4, 7)
    y = x.clone()
    y[:, 5:] = torch.randn(4, 2)  # another latent: the plain agent's policy and values
    torch.testing.assert_close(zero.action_probs(x), zero.action_probs(y))
    torch.testing.assert_close(zero.action_probs(x), plain.action_probs(x[:, :5]))
    torch.testing.assert_close(zero.q(x), plain.q(x[:, :5]))
    # the latent's weights learn (their gradient is not zero)
    a, r = torch.randint(0, 3, (4,)), torch.ones(4)
    zero.update(Batch(x, a, r, y, torch.zeros(4)))
    assert zero.q.weights[0][:, 5:, :].abs().sum() > 0
    with pytest.raises(ValueError, match=r"latent_init='ones' is invalid: must be one of"):
        SACConfig(latent_init="ones").validate()
