"""Tests for PopulationSAC: each member follows its solo DiscreteSAC run, members are
independent, acting matches, members round-trip to solo agents, bad input is refused."""

import numpy as np
import pytest
import torch

from betrans.agents import DiscreteSAC, SACConfig
from betrans.agents.population import LOSS_KEYS, PopulationSAC
from betrans.agents.sac import Batch

torch.set_num_threads(1)

IN, A = 7, 3
SEEDS = [3, 11, 5]


def _agents(cfg: SACConfig, seeds=SEEDS, input_dim: int = IN) -> list[DiscreteSAC]:
    out = []
    for s in seeds:
        torch.manual_seed(s)  # as build_robot: the member's networks from its run's seed
        out.append(DiscreteSAC(input_dim, A, cfg))
    return out


def _batches(m: int, b: int, steps: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        yield (
            torch.randn(m, b, IN, generator=g),
            torch.randint(A, (m, b), generator=g),
            torch.randn(m, b, generator=g),
            torch.randn(m, b, IN, generator=g),
            (torch.rand(m, b, generator=g) < 0.2).float(),
        )


def _max_param_diff(pop: PopulationSAC, solos: list[DiscreteSAC]) -> float:
    worst = 0.0
    for i, solo in enumerate(solos):
        mine = pop.member(i).state_dict()
        for k, v in solo.state_dict().items():
            worst = max(worst, (mine[k] - v).abs().max().item())
    return worst


# ---------------------------------------------------------------------------- equivalence


@pytest.mark.parametrize("autotune,clip", [(True, None), (False, None), (True, 0.5), (False, 0.5)])
def test_members_follow_their_solo_runs(autotune: bool, clip: float | None) -> None:
    cfg = SACConfig(
        hidden=16, alpha_autotune=autotune, grad_clip=clip, gamma=0.9, tau=0.05,
        reward_scale=3.0, alpha_init=0.5,
    )  # fmt: skip
    solos = _agents(cfg)
    pop = PopulationSAC(_agents(cfg))
    assert _max_param_diff(pop, solos) == 0.0  # stacked exactly from the solo initialisation
    worst_loss = worst_param = 0.0
    for x, a, r, xn, te in _batches(len(SEEDS), 32, steps=50):
        out = pop.update(Batch(x, a, r, xn, te))
        assert set(out) == set(LOSS_KEYS)
        for i, solo in enumerate(solos):
            ref = solo.update(Batch(x[i], a[i], r[i], xn[i], te[i]))
            for k in LOSS_KEYS:
                assert out[k].shape == (len(SEEDS),)
                worst_loss = max(worst_loss, abs(out[k][i] - ref[k]))
        worst_param = max(worst_param, _max_param_diff(pop, solos))
    assert worst_loss < 1e-5 and worst_param < 1e-5, (worst_loss, worst_param)
    # the config did act: the temperature moved iff it is tuned; the targets moved by tau
    assert (pop.alpha != 0.5).all() == autotune
    assert not torch.equal(pop.q_target_params[0], pop.q_params[0])


def test_clipping_is_per_member() -> None:
    """With a tight clip every member is clipped by its own norm: still its solo run."""
    cfg = SACConfig(hidden=16, grad_clip=1e-3)
    solos = _agents(cfg)
    pop = PopulationSAC(_agents(cfg))
    for x, a, r, xn, te in _batches(3, 16, steps=5, seed=1):
        r = r * torch.tensor([1.0, 100.0, 0.01]).view(3, 1)  # very different gradient norms
        out = pop.update(Batch(x, a, r, xn, te))
        for i, solo in enumerate(solos):
            ref = solo.update(Batch(x[i], a[i], r[i], xn[i], te[i]))
            assert abs(out["critic_loss"][i] - ref["critic_loss"]) <= 1e-5 * max(
                1.0, abs(ref["critic_loss"])
            )
    assert _max_param_diff(pop, solos) < 1e-6


# ---------------------------------------------------------------------------- independence


@pytest.mark.parametrize("what", ["batch", "params"])
def test_members_are_independent(what: str) -> None:
    cfg = SACConfig(hidden=16, grad_clip=1.0)
    base, moved = PopulationSAC(_agents(cfg)), PopulationSAC(_agents(cfg))
    if what == "params":
        with torch.no_grad():
            moved.actor_params[0][0].add_(1.0)
            moved.q_params[0][0].mul_(-2.0)
            moved.log_alpha[0] += 1.0
    for x, a, r, xn, te in _batches(3, 16, steps=10, seed=2):
        xm, rm = x.clone(), r.clone()
        if what == "batch":
            xm[0] += 5.0
            rm[0] *= -3.0
        o1, o2 = base.update(Batch(x, a, r, xn, te)), moved.update(Batch(xm, a, rm, xn, te))
        assert o1["critic_loss"][0] != o2["critic_loss"][0]  # member 0 did change
        for k in LOSS_KEYS:
            np.testing.assert_array_equal(o1[k][1:], o2[k][1:])
    for p1, p2 in zip(base.parameters(), moved.parameters(), strict=True):
        assert torch.equal(p1[1:], p2[1:])  # bitwise
        assert not torch.equal(p1[0], p2[0])


# ---------------------------------------------------------------------------- acting


def test_act_matches_solo_agents() -> None:
    cfg = SACConfig(hidden=16)
    solos = _agents(cfg)
    pop = PopulationSAC(_agents(cfg))
    for x, a, r, xn, te in _batches(3, 16, steps=3, seed=3):  # a few steps away from init
        pop.update(Batch(x, a, r, xn, te))
        for i, s in enumerate(solos):
            s.update(Batch(x[i], a[i], r[i], xn[i], te[i]))
    x = torch.randn(3, 200, IN, generator=torch.Generator().manual_seed(4))
    greedy = pop.act(x, greedy=True)
    assert greedy.shape == (3, 200) and greedy.dtype == torch.long
    sampled = pop.act(x, generators=[torch.Generator().manual_seed(40 + i) for i in range(3)])
    for i, s in enumerate(solos):
        assert torch.equal(greedy[i], s.act(x[i], greedy=True))
        assert torch.equal(sampled[i], s.act(x[i], generator=torch.Generator().manual_seed(40 + i)))
        torch.testing.assert_close(pop.action_probs(x)[i], s.action_probs(x[i]))
    assert pop.act(x).shape == (3, 200)  # the global generator
    with pytest.raises(ValueError, match="one generator per member"):
        pop.act(x, generators=[torch.Generator()])
    with pytest.raises(ValueError, match="x must be"):
        pop.act(x[0])


# ---------------------------------------------------------------------------- members, states


def test_member_round_trip() -> None:
    cfg = SACConfig(hidden=16, grad_clip=1.0)
    pop = PopulationSAC(_agents(cfg))
    batches = list(_batches(3, 16, steps=6, seed=5))
    for batch in batches[:3]:
        pop.update(batch)
    rng_before = torch.get_rng_state()
    solos = [pop.member(i) for i in range(3)]
    assert torch.equal(torch.get_rng_state(), rng_before)  # member() draws no random numbers
    states = [pop.member_state(i) for i in range(3)]
    # a member is a copy: the solo agents and the population go on alike
    again = PopulationSAC(solos)  # stacking trained members carries their Adam states over
    for x, a, r, xn, te in batches[3:]:
        out = pop.update(Batch(x, a, r, xn, te))
        assert all(
            np.array_equal(out[k], v) for k, v in again.update(Batch(x, a, r, xn, te)).items()
        )
        for i, s in enumerate(solos):
            ref = s.update(Batch(x[i], a[i], r[i], xn[i], te[i]))
            assert all(abs(out[k][i] - ref[k]) < 1e-5 for k in LOSS_KEYS)
    # a member state is an ordinary DiscreteSAC checkpoint
    torch.manual_seed(99)
    solo = DiscreteSAC(IN, A, cfg)
    solo.load_full_state(states[1])
    assert torch.equal(solo.log_alpha, states[1]["model"]["log_alpha"])
    # the whole population round-trips through full_state
    snap = pop.full_state()
    other = PopulationSAC(_agents(cfg, seeds=[7, 8, 9]))
    other.load_full_state(snap)
    batch = next(_batches(3, 16, steps=1, seed=6))
    o1, o2 = pop.update(batch), other.update(batch)
    assert all(np.array_equal(o1[k], o2[k]) for k in LOSS_KEYS)
    with pytest.raises(ValueError, match="n_members"):
        PopulationSAC(_agents(cfg, seeds=[1, 2])).load_full_state(snap)
    with pytest.raises(ValueError, match="member index"):
        pop.member(3)


def test_members_at_different_steps_are_refused() -> None:
    cfg = SACConfig(hidden=8)
    members = _agents(cfg, seeds=[0, 1])
    x, a, r, xn, te = next(_batches(1, 8, steps=1))
    members[1].update(Batch(x[0], a[0], r[0], xn[0], te[0]))
    with pytest.raises(ValueError, match="all be fresh or all trained"):
        PopulationSAC(members)
    members[0].update(Batch(x[0], a[0], r[0], xn[0], te[0]))
    members[1].update(Batch(x[0], a[0], r[0], xn[0], te[0]))
    with pytest.raises(ValueError, match="different steps"):
        PopulationSAC(members)


# ---------------------------------------------------------------------------- bad input


def test_bad_members_raise_one_line_errors() -> None:
    cfg = SACConfig(hidden=8)
    cases = [
        ([], "at least one member"),
        ([*_agents(cfg, [0]), *_agents(SACConfig(hidden=8, gamma=0.9), [1])], r"\['gamma'\]"),
        ([*_agents(cfg, [0]), *_agents(cfg, [1], input_dim=IN + 1)], "input_dim"),
        ([*_agents(cfg, [0]), torch.nn.Linear(2, 2)], "not a DiscreteSAC"),
    ]
    for members, match in cases:
        with pytest.raises(ValueError, match=match) as err:
            PopulationSAC(members)
        assert "\n" not in str(err.value)
    pop = PopulationSAC(_agents(cfg, [0, 1]))
    x, a, r, xn, te = next(_batches(2, 4, steps=1))
    with pytest.raises(ValueError, match="x must be"):
        pop.update(Batch(x[:1], a[:1], r[:1], xn[:1], te[:1]))
    with pytest.raises(ValueError, match="r must be"):
        pop.update(Batch(x, a, r[:, :2], xn, te))
