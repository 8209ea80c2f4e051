"""Tests of the BeTrans GPT: token layout, causality, KV cache, pre-training, config checks."""

import pytest
import torch
import torch.nn.functional as F

from betrans.latents.betrans.losses import prediction_losses
from betrans.latents.gpt import (
    TOKENS_PER_STEP,
    BehaviourTransformer,
    GPTConfig,
    action_positions,
    state_positions,
)

torch.set_num_threads(1)

OBS, N_ACT = 3, 3


def small_config(**kw) -> GPTConfig:
    base = dict(obs_dim=OBS, n_actions=N_ACT, n_embd=32, n_head=4, block_size=40, n_layer=2)
    return GPTConfig(**(base | kw))


def make_model(seed: int = 0, **kw) -> BehaviourTransformer:
    torch.manual_seed(seed)
    return BehaviourTransformer(small_config(**kw)).eval()


def random_steps(B: int, T: int, seed: int = 1, extra_state: bool = False) -> dict:
    """Different random data in every row; states has T+1 rows with ``extra_state``."""
    g = torch.Generator().manual_seed(seed)
    return {
        "states": torch.rand(B, T + extra_state, OBS, generator=g) * 2 - 1,
        "actions": torch.randint(0, N_ACT, (B, T), generator=g),
        "rewards": torch.randn(B, T, generator=g),
        "next_states": torch.rand(B, T, OBS, generator=g) * 2 - 1,
        "dones": (torch.rand(B, T, generator=g) < 0.3).float(),
    }


def test_positions_helpers():
    assert state_positions(11).tolist() == [0, 5, 10]
    assert action_positions(11).tolist() == [1, 6]
    assert state_positions(5, start=1).tolist() == [4]  # chunk a, r, s', d, s
    assert action_positions(5, start=1).tolist() == [0]


def test_token_layout_two_steps():
    """Identity-like embeddings: each type writes its raw values into its own coordinates."""
    model = make_model(n_embd=16, n_head=2)
    emb = model.gpt.embed
    # columns of the (16-wide) embedding reserved per type
    slots = {"state": [0, 1, 2], "action": [3, 4, 5], "reward": [6], "next_state": [7, 8, 9]}
    slots["done"] = [10]
    with torch.no_grad():
        for name, cols in slots.items():
            linear = getattr(emb, name)
            linear.weight.zero_()
            linear.bias.zero_()
            linear.weight[cols, range(len(cols))] = 1.0
        emb.position.weight.zero_()
        emb.position.weight[:, 11] = torch.arange(emb.position.num_embeddings).float()
    s = torch.tensor([[[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [0.7, 0.8, 0.9]]])  # s_0, s_1, s_2
    a = torch.tensor([[2, 0]])
    r = torch.tensor([[10.0, 20.0]])
    sp = torch.tensor([[[-0.1, -0.2, -0.3], [-0.4, -0.5, -0.6]]])
    d = torch.tensor([[0.0, 1.0]])
    with torch.no_grad():
        x = emb(s, a, r, sp, d)[0]  # (11, 16): 2 full steps + s_2
    assert x.shape == (2 * TOKENS_PER_STEP + 1, 16)
    expected = torch.zeros(11, 16)
    expected[:, 11] = torch.arange(11).float()
    for t in range(2):
        expected[5 * t + 0, 0:3] = s[0, t]
        expected[5 * t + 1, 3 + a[0, t]] = 1.0
        expected[5 * t + 2, 6] = r[0, t]
        expected[5 * t + 3, 7:10] = sp[0, t]
        expected[5 * t + 4, 10] = d[0, t]
    expected[10, 0:3] = s[0, 2]
    torch.testing.assert_close(x, expected)
    # the same tokens as a chunk (a_1, r_2, s_2, d_2, s_2) continuing at window position 6
    with torch.no_grad():
        chunk = emb(s[:, 2:], a[:, 1:], r[:, 1:], sp[:, 1:], d[:, 1:], start=6)[0]
    torch.testing.assert_close(chunk, expected[6:11])
    # one-hot float actions are the same as indices
    with torch.no_grad():
        x_onehot = emb(s, torch.nn.functional.one_hot(a, N_ACT).float(), r, sp, d)[0]
    torch.testing.assert_close(x_onehot, expected)


def test_layout_mismatch_and_overflow_raise():
    model = make_model()
    data = random_steps(2, 2)
    with pytest.raises(ValueError, match="holds 2 states"):
        model(**{**data, "states": data["states"][:, :1], "dones": None})
    with pytest.raises(ValueError, match="block_size"):
        big = random_steps(1, 8, extra_state=True)  # 41 tokens > 40
        model(**big)


@pytest.mark.parametrize("p", [0, 1, 4, 7, 13, 19])
def test_causality(p: int):
    """Changing any token after position p changes nothing at or before p."""
    model = make_model()
    data = random_steps(2, 4, extra_state=True)  # 21 tokens
    with torch.no_grad():
        out = model.readouts(h := model(**data))
    pert = {k: v.clone() for k, v in data.items()}
    # window position of row t of each input: 5t + type index
    for kind, name in enumerate(["states", "actions", "rewards", "next_states", "dones"]):
        pos = torch.arange(pert[name].shape[1]) * TOKENS_PER_STEP + kind
        later = pos > p
        if name == "actions":
            pert[name][:, later] = (pert[name][:, later] + 1) % N_ACT
        else:
            pert[name][:, later] = pert[name][:, later] + 0.7
    with torch.no_grad():
        out2 = model.readouts(h2 := model(**pert))
    torch.testing.assert_close(h2[:, : p + 1], h[:, : p + 1], rtol=0, atol=1e-6)
    assert not torch.allclose(h2[:, p + 1 :], h[:, p + 1 :], atol=1e-4)
    n_s = len([i for i in state_positions(21) if i <= p])
    n_a = len([i for i in action_positions(21) if i <= p])
    for key, value in out.items():
        n = n_a if key in ("reward", "next_state", "done_logit") else n_s
        torch.testing.assert_close(out2[key][:, :n], value[:, :n], rtol=0, atol=1e-6)


def chunks_of(data: dict, cuts: list[int]) -> list[tuple[int, dict]]:
    """Split a window into chunks at the given token positions, as per-type inputs."""
    names = ["states", "actions", "rewards", "next_states", "dones"]
    L = sum(data[n].shape[1] for n in names)
    bounds = [0, *cuts, L]
    out = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        part = {}
        for kind, name in enumerate(names):
            rows = [t for t in range(data[name].shape[1]) if a <= 5 * t + kind < b]
            if rows:
                part[name] = data[name][:, rows[0] : rows[-1] + 1]
        out.append((a, part))
    return out


@pytest.mark.parametrize("latent_kind", ["continuous", "discrete"])
@pytest.mark.parametrize("split", ["token", "env_step", "prefix"])
def test_cache_equals_full_forward(split: str, latent_kind: str):
    """Appending a window through the KV cache gives the full forward's hidden states."""
    model = make_model(latent_kind=latent_kind)
    B, T = 3, 5
    data = random_steps(B, T, extra_state=True)  # rows differ; 26 tokens, ends with s_5
    L = T * TOKENS_PER_STEP + 1
    with torch.no_grad():
        full = model(**data)  # (B, L, H)
    cuts = {
        "token": list(range(1, L)),  # one token per call
        "env_step": list(range(1, L, TOKENS_PER_STEP)),  # s_0 | a r s' d s | ...
        "prefix": [12, 13, 20],  # a prefill, then uneven chunks
    }[split]
    cache = model.init_cache(B)
    hidden = []
    for start, part in chunks_of(data, cuts):
        assert cache.length == start
        hidden.append(model.step(cache, **part))
    cached = torch.cat(hidden, dim=1)
    assert cache.length == L
    torch.testing.assert_close(cached, full, rtol=0, atol=1e-5)
    # the latent read at the last state token agrees too
    lat_full = model.latent_params(full[:, -1])
    lat_cached = model.latent_params(cached[:, -1])
    for key in lat_full:
        torch.testing.assert_close(lat_cached[key], lat_full[key], rtol=0, atol=1e-5)


def test_cache_full_window_raises_and_resets():
    model = make_model()
    data = random_steps(2, 8)  # 40 tokens = block_size
    cache = model.init_cache(2)
    model.step(cache, **data)
    assert cache.free == 0
    with pytest.raises(ValueError, match="start a new window"):
        model.step(cache, states=data["states"][:, :1])
    cache.reset()
    h = model.step(cache, states=data["states"][:, :1])
    with torch.no_grad():
        torch.testing.assert_close(h, model(states=data["states"][:, :1]), rtol=0, atol=1e-5)


def synthetic_batch(g: torch.Generator, B: int = 16, T: int = 4) -> dict:
    """Deterministic dynamics: a = argmax(s), s' = roll(s) shifted by the action, r = [a == 0],
    d = [s'_0 > 0.5], and the next step's state is s'."""
    s = torch.rand(B, OBS, generator=g) * 2 - 1
    states, actions, next_states = [], [], []
    for _ in range(T):
        a = s.argmax(-1)
        sp = 0.8 * s.roll(1, dims=-1)
        sp[:, 0] += 0.2 * (a.float() - 1)
        states.append(s)
        actions.append(a)
        next_states.append(sp)
        s = sp
    actions = torch.stack(actions, 1)
    next_states = torch.stack(next_states, 1)
    return {
        "states": torch.stack(states, 1),
        "actions": actions,
        "rewards": (actions == 0).float(),
        "next_states": next_states,
        "dones": (next_states[..., 0] > 0.5).float(),
    }


def pretrain_losses(model: BehaviourTransformer, batch: dict) -> dict:
    """The pre-training losses on windows of full steps, every step valid."""
    tok = {**batch, "actions": F.one_hot(batch["actions"], model.config.n_actions).float()}
    mask = torch.ones(batch["rewards"].shape, dtype=torch.bool)
    return prediction_losses(model.readouts(model(**tok)), tok, mask)


def test_pretraining_learns():
    model = make_model(n_layer=1, latent_kind="discrete").train()
    opt = torch.optim.Adam(model.parameters(), lr=4e-4)
    g = torch.Generator().manual_seed(0)
    held_out = synthetic_batch(torch.Generator().manual_seed(123), B=64)
    with torch.no_grad():
        initial = pretrain_losses(model, held_out)
    assert set(initial) == {"next_state", "reward", "action", "done", "total"}
    for _ in range(200):
        loss = pretrain_losses(model, synthetic_batch(g))["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        final = pretrain_losses(model, held_out)
    assert final["total"] < 0.3 * initial["total"], (initial, final)


@pytest.mark.parametrize(
    "field, value",
    [
        ("n_embd", 30),  # not divisible by n_head=4
        ("block_size", 42),
        ("block_size", 0),
        ("obs_dim", 0),
        ("n_layer", 0),
        ("dropout", 1.0),
        ("latent_kind", "gaussian"),
    ],
)
def test_bad_config_names_field(field: str, value):
    with pytest.raises(ValueError, match=field):
        small_config(**{field: value})


# ---------------------------------------------------------------- one token per step
def step_inputs(B: int, n: int, seed: int = 1) -> dict:
    """Inputs of n one-token-per-step tokens: states and the transition into each."""
    data = random_steps(B, n, seed=seed)
    return {**data, "states": torch.rand(B, n, OBS, generator=torch.Generator().manual_seed(seed))}


def test_one_token_per_step_is_the_state_plus_the_transition_into_it():
    model = make_model(tokens_per_step=1)
    emb = model.gpt.embed
    data = step_inputs(2, 4)
    with torch.no_grad():
        x = emb(**data)
        a = F.one_hot(data["actions"], N_ACT).float()
        into = (
            emb.action(a)
            + emb.reward(data["rewards"][..., None])
            + emb.next_state(data["next_states"])
            + emb.done(data["dones"][..., None])
        )
        into[:, 0] = 0  # the window's first token has no transition into it
        expect = emb.state(data["states"]) + into + emb.position(torch.arange(4))
        torch.testing.assert_close(x, expect)
        # at a later window position the first row's transition counts
        x2 = emb(**{k: v[:, 1:] for k, v in data.items()}, start=1)
        torch.testing.assert_close(x2, expect[:, 1:])


@pytest.mark.parametrize("p", [0, 1, 3])
def test_one_token_per_step_causality_and_outcome_heads(p: int):
    """Token k sees s_0..s_k and the transitions into them; a_k (the transition into token
    k+1) reaches the outcome heads at k through readouts' actions, not the trunk."""
    model = make_model(tokens_per_step=1)
    data = step_inputs(2, 5)
    own = torch.randint(0, N_ACT, (2, 5), generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        h = model(**data)
        out = model.readouts(h, actions=own)
        pert = {k: v.clone() for k, v in data.items()}
        pert["states"][:, p + 1 :] += 0.7
        pert["actions"][:, p + 1 :] = (pert["actions"][:, p + 1 :] + 1) % N_ACT
        h2 = model(**pert)
        torch.testing.assert_close(h2[:, : p + 1], h[:, : p + 1], rtol=0, atol=1e-6)
        assert not torch.allclose(h2[:, p + 1 :], h[:, p + 1 :], atol=1e-4)
        other = own.clone()
        other[:, p] = (other[:, p] + 1) % N_ACT
        out2 = model.readouts(h, actions=other)
    for key in ("reward", "next_state", "done_logit"):
        assert not torch.allclose(out2[key][:, p], out[key][:, p], atol=1e-6)
        keep = [i for i in range(5) if i != p]
        torch.testing.assert_close(out2[key][:, keep], out[key][:, keep])
    torch.testing.assert_close(out2["action_logits"], out["action_logits"])
    with pytest.raises(ValueError, match="each token's action"):
        model.readouts(h)


@pytest.mark.parametrize("cuts", [[1, 2, 3, 4], [3], [2, 4]])
def test_one_token_per_step_cache_equals_full_forward(cuts):
    model = make_model(tokens_per_step=1)
    data = step_inputs(3, 6)
    with torch.no_grad():
        full = model(**data)
    cache = model.init_cache(3)
    hidden = []
    for a, b in zip([0, *cuts], [*cuts, 6], strict=True):
        hidden.append(model.step(cache, **{k: v[:, a:b] for k, v in data.items()}))
    assert cache.length == 6
    torch.testing.assert_close(torch.cat(hidden, 1), full, rtol=0, atol=1e-5)


def test_one_token_per_step_needs_states_and_whole_transitions():
    model = make_model(tokens_per_step=1)
    data = step_inputs(2, 3)
    with pytest.raises(ValueError, match="needs states"):
        model(actions=data["actions"])
    with pytest.raises(ValueError, match="whole or not at all"):
        model(states=data["states"], actions=data["actions"])
    with pytest.raises(ValueError, match="one row per token"):
        model(**{**data, "rewards": data["rewards"][:, :2]})
    with pytest.raises(ValueError, match="needs the transition"):
        model(states=data["states"][:, :1], start=1)
    with pytest.raises(ValueError, match="needs the transition"):
        model(states=data["states"])
    model(states=data["states"][:, :1])  # a window's first token: no transition
    with pytest.raises(ValueError, match="tokens_per_step"):
        small_config(tokens_per_step=2)
