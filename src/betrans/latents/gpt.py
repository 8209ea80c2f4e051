"""The BeTrans transformer: a GPT-2 trunk over robot experience, its read-out heads, a KV cache.

The paper ("BeTrans") feeds the robot's experience, across episode boundaries, as one long
token stream tau = (s_0, a_0, r_1, s_1, d_1, s_1, a_1, r_2, s_2, d_2, ...): every timestep t
contributes ``TOKENS_PER_STEP = 5`` tokens, each embedded by the linear layer of its type.
The type of a token is fixed by its position in the window, so a chunk of tokens that starts
at window position ``start`` is described by its per-type inputs alone::

    window position  | 5t        | 5t+1      | 5t+2     | 5t+3        | 5t+4
    -----------------+-----------+-----------+----------+-------------+-----------
    token            | s_t       | a_t       | r_{t+1}  | s_{t+1}     | d_{t+1}
    input (B, n, .)  | states    | actions   | rewards  | next_states | dones
    width            | obs_dim   | n_actions | scalar   | obs_dim     | scalar 0/1
    embedding linear | state     | action    | reward   | next_state  | done
    heads read here  | v_t, a_t  | r_{t+1}, s_{t+1}, d_{t+1}

- ``s_t`` and ``s_{t+1}`` carry the same kind of vector but have separate embeddings (five
  linears, one per column above): the next-state token then says "outcome of a_t" by its
  type, not only by its position, and the next window step's ``s_{t+1}`` token is free to
  mean "the state I act in".
- A chunk may start and end at any token. The usual ones are T full steps (``states`` and
  ``actions`` both hold T rows, length 5T) and T full steps plus the state the robot is
  about to act in (``states`` holds T+1 rows, length 5T+1): the latent v_T and the
  prediction of a_T are read at that last token.
- Actions are one-hot floats (B, n, n_actions) or integer indices (B, n); rewards and dones
  are (B, n). States are expected in [-1, 1].
- Learned absolute positional embeddings cover ``block_size`` positions (paper: 125 = 25
  timesteps). A window of the block scheme (``latents/betrans/windows.py``) holds C..2C-1 full
  steps + s_t; at the paper's setting (``chunk=12``) at most 23 + s_t = 116 tokens.

Read-outs (``state_positions``, ``action_positions``): the hidden state at s_t's token has
seen everything up to s_t (latent v_t, prediction of a_t); at a_t's token it has also seen
a_t (predictions of r_{t+1}, s_{t+1}, d_{t+1}). The causal mask keeps it that way.

One token per step (``GPTConfig.tokens_per_step = 1``, an option beside the paper's five):
token k of a window is the arrival of step k's state, the sum of the type linears of s_k and
of the transition into it, a_{k-1}, r_k, s'_{k-1} (the previous step's next state, the final
observation at an episode end) and d_k, plus k's position; the window's first token has no
transition. It sees exactly what the paper's s_k token sees, in a fifth of the positions
(attention's cost falls 25-fold). A chunk then holds ``states`` (B, n, obs_dim), one per
token, and either no transition or ``actions``, ``rewards``, ``next_states``, ``dones`` with n
rows each, row i the transition into token i (ignored at window position 0). v_k and the
prediction of a_k are read at token k, as at the paper's s_k token; the predictions of r_{k+1},
s_{k+1}, d_{k+1} need a_k, which that token has not seen, so ``readouts`` adds the embedded
a_k (``outcome_action``) to token k's hidden state before those heads read it.

Inference (``GPT.init_cache`` / ``GPT.step``): the robot appends tokens as they arrive, for a
batch of environments in lock-step, and reads the new hidden states only. Per env step one
call with the 5 tokens a_{t-1}, r_t, s_t (as next_states), d_t, s_t (as states) does it: the
window position fixes their types. A window is full at ``block_size`` tokens; the caller
then starts a new one. The cache is for inference (no gradients); call ``eval()`` first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from betrans.checks import check_int
from betrans.latents.gaussian import LOG_STD_MAX, LOG_STD_MIN

TOKENS_PER_STEP = 5
"""Tokens per timestep in the paper's layout: s_t, a_t, r_{t+1}, s_{t+1}, d_{t+1}."""
LAYOUTS = (TOKENS_PER_STEP, 1)
"""The layouts (tokens per step): the paper's five, or one token per step."""
LATENT_KINDS = ("continuous", "discrete")
"""The latent's kinds: a diagonal Gaussian, or categories (Gumbel-softmax)."""


@dataclass
class GPTConfig:
    """Hyperparameters of the trunk and of the BehaviourTransformer heads.

    ``n_layer`` defaults to 2, not GPT-2 small's 12: on the 2-core CPU this project runs on
    a layer costs about 139 ms per training step at batch 32 x 125 tokens, and the transformer
    is updated inside the RL loop. Set ``n_layer=12`` for the paper's depth.
    """

    obs_dim: int
    """Width of a state vector (entries in [-1, 1])."""
    n_actions: int
    """Number of discrete robot actions (one-hot width)."""
    n_embd: int = 192
    """Token width H (paper: 192)."""
    n_head: int = 12
    """Attention heads (paper: 12, GPT-2 small); must divide n_embd."""
    block_size: int = 125
    """Window length in tokens (paper: 125 = 25 timesteps); a multiple of 5."""
    n_layer: int = 2
    """Transformer blocks (GPT-2 small: 12; 2 by default for CPU cost, see above)."""
    dropout: float = 0.0
    """Dropout on embeddings, attention and residual branches."""
    bias: bool = True
    """Biases in linears and LayerNorms, as in GPT-2."""
    latent_dim: int = 16
    """Width of the latent v: Gaussian dimensions, or number of categories."""
    latent_kind: str = "continuous"
    """'continuous' (diagonal Gaussian: mean and log-std heads) or 'discrete' (logits)."""
    tokens_per_step: int = TOKENS_PER_STEP
    """Tokens a timestep takes: 5 (the paper's s, a, r, s', d) or 1 (one token per step, the
    state and the transition into it summed; see the module's docstring)."""

    def __post_init__(self) -> None:
        for name in ("obs_dim", "n_actions", "n_embd", "n_head", "n_layer", "latent_dim"):
            check_int(f"GPTConfig.{name}", getattr(self, name), 1)
        if self.n_embd % self.n_head != 0:
            raise ValueError(
                f"GPTConfig.n_embd ({self.n_embd}) must be divisible by n_head ({self.n_head})"
            )
        if self.tokens_per_step not in LAYOUTS:
            raise ValueError(
                f"GPTConfig.tokens_per_step must be one of {LAYOUTS}, got {self.tokens_per_step!r}"
            )
        P = self.tokens_per_step
        if not isinstance(self.block_size, int) or self.block_size < P or self.block_size % P:
            raise ValueError(
                f"GPTConfig.block_size must be a positive multiple of {P} "
                f"(tokens per timestep), got {self.block_size!r}"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"GPTConfig.dropout must be in [0, 1), got {self.dropout!r}")
        if self.latent_kind not in LATENT_KINDS:
            raise ValueError(
                f"GPTConfig.latent_kind must be {' or '.join(map(repr, LATENT_KINDS))}, "
                f"got {self.latent_kind!r}"
            )
        if self.latent_kind == "discrete" and self.latent_dim < 2:
            raise ValueError(
                f"GPTConfig.latent_dim must be >= 2 for a discrete latent, got {self.latent_dim}"
            )


def _positions(kind: int, length: int, start: int, per_step: int) -> Tensor:
    """Chunk indices of the tokens of type ``kind`` in a chunk at window position ``start``."""
    if per_step == 1:  # every token is a step's
        return torch.arange(length)
    first = (kind - start) % per_step
    return torch.arange(first, max(first, length), per_step)


def state_positions(length: int, start: int = 0, per_step: int = TOKENS_PER_STEP) -> Tensor:
    """Indices, within a chunk of ``length`` tokens at window position ``start``, of the s_t
    tokens: read the latent v_t and the prediction of a_t there."""
    return _positions(0, length, start, per_step)


def action_positions(length: int, start: int = 0, per_step: int = TOKENS_PER_STEP) -> Tensor:
    """Indices of the a_t tokens: read the predictions of r_{t+1}, s_{t+1}, d_{t+1} there
    (with one token per step: step t's token, to which ``readouts`` adds a_t)."""
    return _positions(1, length, start, per_step)


@dataclass
class KVCache:
    """Keys and values of every layer for the tokens of the current window, preallocated.

    Rows are environments stepping in lock-step, so one ``length`` serves them all.
    Entries past ``length`` are stale and never read.
    """

    keys: list[Tensor]
    """Per layer, (B, n_head, block_size, head_dim)."""
    values: list[Tensor]
    """Per layer, (B, n_head, block_size, head_dim)."""
    length: int = 0
    """Tokens held, i.e. the window position of the next token."""

    @property
    def batch_size(self) -> int:
        return self.keys[0].shape[0]

    @property
    def block_size(self) -> int:
        return self.keys[0].shape[2]

    @property
    def free(self) -> int:
        """Tokens that can still be appended before the window is full."""
        return self.block_size - self.length

    def reset(self) -> None:
        """Start a new window, reusing the buffers."""
        self.length = 0

    def state_dict(self) -> dict[str, Any]:
        """Tensors and an int (checkpoints load it with ``weights_only=True``)."""
        return {"keys": list(self.keys), "values": list(self.values), "length": self.length}

    @classmethod
    def from_state(cls, state: dict[str, Any], device: torch.device | str = "cpu") -> KVCache:
        return cls(
            keys=[t.to(device, copy=True) for t in state["keys"]],
            values=[t.to(device, copy=True) for t in state["values"]],
            length=int(state["length"]),
        )


class CausalSelfAttention(nn.Module):
    """Multi-head causal self-attention, optionally continuing a KV cache."""

    def __init__(self, config: GPTConfig) -> None:
        super().__init__()
        self.n_head = config.n_head
        self.n_embd = config.n_embd
        self.c_attn = nn.Linear(config.n_embd, 3 * config.n_embd, bias=config.bias)
        self.c_proj = nn.Linear(config.n_embd, config.n_embd, bias=config.bias)
        self.resid_dropout = nn.Dropout(config.dropout)
        self.dropout = config.dropout

    def forward(self, x: Tensor, kv: tuple[Tensor, Tensor] | None = None, start: int = 0) -> Tensor:
        """``kv``: this layer's cache buffers; the new tokens sit at window positions
        ``start .. start+T-1`` and attend to the cached ones before them."""
        B, T, C = x.size()
        q, k, v = self.c_attn(x).split(self.n_embd, dim=2)
        q = q.view(B, T, self.n_head, C // self.n_head).transpose(1, 2)  # (B, nh, T, hd)
        k = k.view(B, T, self.n_head, C // self.n_head).transpose(1, 2)  # (B, nh, T, hd)
        v = v.view(B, T, self.n_head, C // self.n_head).transpose(1, 2)  # (B, nh, T, hd)
        dropout_p = self.dropout if self.training else 0.0
        if kv is None:
            y = F.scaled_dot_product_attention(q, k, v, dropout_p=dropout_p, is_causal=True)
        else:
            k_buf, v_buf = kv
            k_buf[:, :, start : start + T] = k
            v_buf[:, :, start : start + T] = v
            k = k_buf[:, :, : start + T]  # (B, nh, S, hd), S = start + T
            v = v_buf[:, :, : start + T]
            # new token i (position start+i) sees keys j <= start+i; one token sees them all
            mask = None
            if T > 1:
                mask = torch.ones(T, start + T, dtype=torch.bool, device=x.device)
                mask = mask.tril(diagonal=start)
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=dropout_p)
        y = y.transpose(1, 2).contiguous().view(B, T, C)  # (B, T, C)
        return self.resid_dropout(self.c_proj(y))


class MLP(nn.Module):
    """Position-wise feed-forward, 4H with GELU."""

    def __init__(self, config: GPTConfig) -> None:
        super().__init__()
        self.c_fc = nn.Linear(config.n_embd, 4 * config.n_embd, bias=config.bias)
        self.gelu = nn.GELU()
        self.c_proj = nn.Linear(4 * config.n_embd, config.n_embd, bias=config.bias)
        self.dropout = nn.Dropout(config.dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.dropout(self.c_proj(self.gelu(self.c_fc(x))))


class Block(nn.Module):
    """GPT-2 pre-LayerNorm block: x + attn(ln(x)), then x + mlp(ln(x))."""

    def __init__(self, config: GPTConfig) -> None:
        super().__init__()
        self.ln_1 = nn.LayerNorm(config.n_embd, bias=config.bias)
        self.attn = CausalSelfAttention(config)
        self.ln_2 = nn.LayerNorm(config.n_embd, bias=config.bias)
        self.mlp = MLP(config)

    def forward(self, x: Tensor, kv: tuple[Tensor, Tensor] | None = None, start: int = 0) -> Tensor:
        x = x + self.attn(self.ln_1(x), kv, start)
        x = x + self.mlp(self.ln_2(x))
        return x


class TokenEmbedding(nn.Module):
    """One linear per token type, interleaved into the window order, plus positions."""

    def __init__(self, config: GPTConfig) -> None:
        super().__init__()
        H = config.n_embd
        self.state = nn.Linear(config.obs_dim, H, bias=config.bias)
        self.action = nn.Linear(config.n_actions, H, bias=config.bias)
        self.reward = nn.Linear(1, H, bias=config.bias)
        self.next_state = nn.Linear(config.obs_dim, H, bias=config.bias)
        self.done = nn.Linear(1, H, bias=config.bias)
        self.position = nn.Embedding(config.block_size, H)
        self.drop = nn.Dropout(config.dropout)
        self.config = config

    def forward(
        self,
        states: Tensor | None = None,
        actions: Tensor | None = None,
        rewards: Tensor | None = None,
        next_states: Tensor | None = None,
        dones: Tensor | None = None,
        start: int = 0,
    ) -> Tensor:
        """Embed a chunk starting at window position ``start``; returns (B, L, H)."""
        cfg = self.config
        inputs = {
            "states": _check(states, "states", cfg.obs_dim),
            "actions": _as_one_hot(actions, cfg.n_actions),
            "rewards": _as_column(rewards, "rewards"),
            "next_states": _check(next_states, "next_states", cfg.obs_dim),
            "dones": _as_column(dones, "dones"),
        }
        if cfg.tokens_per_step == 1:
            return self._embed_steps(inputs, start)
        given = {name: t for name, t in inputs.items() if t is not None}
        if not given:
            raise ValueError("embed needs at least one of states, actions, rewards, ...")
        batch_sizes = {t.shape[0] for t in given.values()}
        if len(batch_sizes) != 1:
            raise ValueError(f"inputs disagree on the batch size: {sorted(batch_sizes)}")
        B = batch_sizes.pop()
        counts = [0 if t is None else t.shape[1] for t in inputs.values()]
        L = sum(counts)
        for kind, (name, n) in enumerate(zip(inputs, counts, strict=True)):
            expected = len(range((kind - start) % TOKENS_PER_STEP, L, TOKENS_PER_STEP))
            if n != expected:
                raise ValueError(
                    f"a chunk of {L} tokens at window position {start} holds {expected} "
                    f"{name} token(s), got {n}; see the layout in betrans.latents.gpt"
                )
        ref = next(iter(given.values()))
        x = torch.zeros(B, L, cfg.n_embd, device=ref.device, dtype=self.position.weight.dtype)
        linears = (self.state, self.action, self.reward, self.next_state, self.done)
        for kind, (linear, t) in enumerate(zip(linears, inputs.values(), strict=True)):
            if t is not None and t.shape[1] > 0:
                first = (kind - start) % TOKENS_PER_STEP
                x[:, first::TOKENS_PER_STEP] = linear(t)  # (B, n_kind, H)
        return self._with_positions(x, start)

    def _with_positions(self, x: Tensor, start: int) -> Tensor:
        L = x.shape[1]
        if start < 0 or start + L > self.config.block_size:
            raise ValueError(
                f"tokens at window positions {start}..{start + L - 1} exceed block_size="
                f"{self.config.block_size}; start a new window"
            )
        pos = torch.arange(start, start + L, device=x.device)
        return self.drop(x + self.position(pos))  # (B, L, H)

    def _embed_steps(self, inputs: dict[str, Tensor | None], start: int) -> Tensor:
        """One token per step: s_k's embedding plus those of the transition into it."""
        states = inputs.pop("states")
        if states is None:
            raise ValueError("with one token per step a chunk needs states, one per token")
        B, n = states.shape[:2]
        given = [name for name, t in inputs.items() if t is not None]
        if given and len(given) != len(inputs):
            missing = sorted(set(inputs) - set(given))
            raise ValueError(
                f"with one token per step the transition into a token is given whole or not at "
                f"all; got {given} without {missing}"
            )
        x = self.state(states)
        if given:
            for name, t in inputs.items():
                if t.shape[:2] != (B, n):
                    raise ValueError(
                        f"{name} must hold one row per token, (B, n) = {(B, n)}, got "
                        f"{tuple(t.shape[:2])}"
                    )
            linears = (self.action, self.reward, self.next_state, self.done)
            into = sum(lin(t) for lin, t in zip(linears, inputs.values(), strict=True))
            if start == 0:  # the window's first token has no transition into it
                keep = torch.ones(n, 1, device=x.device, dtype=x.dtype)
                keep[0] = 0
                into = into * keep
            x = x + into
        elif start > 0 or n > 1:
            raise ValueError(
                "with one token per step a token after the window's first needs the "
                "transition into it (actions, rewards, next_states, dones)"
            )
        return self._with_positions(x, start)


def _check(x: Tensor | None, name: str, width: int) -> Tensor | None:
    if x is not None and (x.dim() != 3 or x.shape[-1] != width):
        raise ValueError(f"{name} must be (B, n, {width}), got {tuple(x.shape)}")
    return x


def _as_one_hot(actions: Tensor | None, n_actions: int) -> Tensor | None:
    if actions is None:
        return None
    if not actions.is_floating_point():
        if actions.dim() != 2:
            raise ValueError(f"integer actions must be (B, n), got {tuple(actions.shape)}")
        return F.one_hot(actions.long(), n_actions).float()
    return _check(actions, "actions", n_actions)


def _as_column(x: Tensor | None, name: str) -> Tensor | None:
    if x is None:
        return None
    if x.dim() != 2:
        raise ValueError(f"{name} must be (B, n), got {tuple(x.shape)}")
    return x.float().unsqueeze(-1)  # (B, n, 1)


class GPT(nn.Module):
    """The trunk: token embeddings, causal blocks, final LayerNorm; hidden states out."""

    def __init__(self, config: GPTConfig) -> None:
        super().__init__()
        self.config = config
        self.embed = TokenEmbedding(config)
        self.blocks = nn.ModuleList([Block(config) for _ in range(config.n_layer)])
        self.ln_f = nn.LayerNorm(config.n_embd, bias=config.bias)
        self.apply(_init_weights)
        for name, p in self.named_parameters():  # GPT-2: scaled init of residual projections
            if name.endswith("c_proj.weight"):
                nn.init.normal_(p, mean=0.0, std=0.02 / math.sqrt(2 * config.n_layer))

    def forward(self, start: int = 0, **tokens: Tensor | None) -> Tensor:
        """Hidden states (B, L, H) at every token of a chunk (a whole window by default);
        ``tokens``: the named token inputs of ``TokenEmbedding.forward``."""
        x = self.embed(start=start, **tokens)  # (B, L, H)
        for block in self.blocks:
            x = block(x)
        return self.ln_f(x)

    def init_cache(self, batch_size: int) -> KVCache:
        """An empty window for ``batch_size`` environments."""
        cfg = self.config
        p = self.embed.position.weight
        shape = (batch_size, cfg.n_head, cfg.block_size, cfg.n_embd // cfg.n_head)
        return KVCache(
            keys=[p.new_zeros(shape) for _ in range(cfg.n_layer)],
            values=[p.new_zeros(shape) for _ in range(cfg.n_layer)],
        )

    @torch.no_grad()
    def step(self, cache: KVCache, **tokens: Tensor | None) -> Tensor:
        """Append a chunk (the named token inputs of ``TokenEmbedding.forward``) at window
        position ``cache.length``; hidden states (B, n, H) of the new tokens, equal to those
        of a full forward over the window. Inference only."""
        if self.config.tokens_per_step == 1:
            states = tokens.get("states")
            n = 0 if states is None else states.shape[1]
        else:
            n = sum(t.shape[1] for t in tokens.values() if t is not None)
        if n > cache.free:
            raise ValueError(
                f"the window holds {cache.length} of {cache.block_size} tokens; {n} more do "
                f"not fit: start a new window (cache.reset() and refill)"
            )
        x = self.embed(start=cache.length, **tokens)  # (B, n, H)
        if x.shape[0] != cache.batch_size:
            raise ValueError(f"batch of {x.shape[0]} rows for a cache of {cache.batch_size}")
        for block, k_buf, v_buf in zip(self.blocks, cache.keys, cache.values, strict=True):
            x = block(x, (k_buf, v_buf), cache.length)
        cache.length += n
        return self.ln_f(x)


def _init_weights(module: nn.Module) -> None:
    """GPT-2 initialisation: N(0, 0.02) weights, zero biases."""
    if isinstance(module, nn.Linear):
        nn.init.normal_(module.weight, mean=0.0, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Embedding):
        nn.init.normal_(module.weight, mean=0.0, std=0.02)


class BehaviourTransformer(nn.Module):
    """The GPT trunk plus BeTrans's read-out heads.

    At s_t tokens: the latent v_t (Gaussian mean and log-std, or category logits) and the
    logits of a_t. At a_t tokens: r_{t+1}, s_{t+1} and the logit of d_{t+1}.
    """

    def __init__(self, config: GPTConfig) -> None:
        super().__init__()
        self.config = config
        self.gpt = GPT(config)
        H = config.n_embd
        if config.latent_kind == "continuous":
            self.latent_mean = nn.Linear(H, config.latent_dim)
            self.latent_log_std = nn.Linear(H, config.latent_dim)
        else:
            self.latent_logits = nn.Linear(H, config.latent_dim)
        self.action_head = nn.Linear(H, config.n_actions)
        self.reward_head = nn.Linear(H, 1)
        self.next_state_head = nn.Linear(H, config.obs_dim)
        self.done_head = nn.Linear(H, 1)
        if config.tokens_per_step == 1:  # a_t for the outcome heads at step t's token
            self.outcome_action = nn.Linear(config.n_actions, H)
        for name, head in self.named_children():
            if name != "gpt":  # the trunk has its own (scaled) initialisation
                head.apply(_init_weights)

    def forward(self, start: int = 0, **tokens: Tensor | None) -> Tensor:
        """Hidden states (B, L, H) of the trunk; see ``GPT.forward``."""
        return self.gpt(start=start, **tokens)

    def init_cache(self, batch_size: int) -> KVCache:
        return self.gpt.init_cache(batch_size)

    def step(self, cache: KVCache, **tokens: Tensor | None) -> Tensor:
        """See ``GPT.step``: hidden states of the appended tokens."""
        return self.gpt.step(cache, **tokens)

    def latent_params(self, h: Tensor) -> dict[str, Tensor]:
        """Latent distribution from hidden states at s_t tokens (..., H).

        Continuous: {"mean", "log_std"} of a diagonal Gaussian (log-std clamped to
        [LOG_STD_MIN, LOG_STD_MAX]). Discrete: {"logits"} over latent_dim categories.
        """
        if self.config.latent_kind == "continuous":
            log_std = self.latent_log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)
            return {"mean": self.latent_mean(h), "log_std": log_std}
        return {"logits": self.latent_logits(h)}

    def readouts(
        self, h: Tensor, start: int = 0, actions: Tensor | None = None
    ) -> dict[str, Tensor]:
        """Every head at its tokens of a chunk's hidden states h (B, L, H). With one token
        per step, ``actions`` (B, L) or one-hot (B, L, n_actions) are each token's own a_t,
        which the outcome heads need."""
        P = self.config.tokens_per_step
        hs = h[:, state_positions(h.shape[1], start, P).to(h.device)]  # (B, n_s, H)
        ha = h[:, action_positions(h.shape[1], start, P).to(h.device)]  # (B, n_a, H)
        if P == 1:
            a = _as_one_hot(actions, self.config.n_actions)
            if a is None or a.shape[:2] != h.shape[:2]:
                raise ValueError(
                    "with one token per step readouts needs each token's action a_t, "
                    f"(B, L) = {tuple(h.shape[:2])}"
                )
            ha = ha + self.outcome_action(a)
        return {
            "action_logits": self.action_head(hs),  # (B, n_s, n_actions)
            "reward": self.reward_head(ha).squeeze(-1),  # (B, n_a)
            "next_state": self.next_state_head(ha),  # (B, n_a, obs_dim)
            "done_logit": self.done_head(ha).squeeze(-1),  # (B, n_a)
            **self.latent_params(hs),
        }
