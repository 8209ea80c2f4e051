"""BeTrans: the behaviour transformer as a latent source for SAC (the paper's contribution).

Mapped to the paper (sections "BeTrans", "RL method", Algorithm 1); docs/betrans.md has the
full account with every default and its source.

- **Transformer** (``betrans.latents.gpt.BehaviourTransformer``): GPT-2 trunk over the token
  stream s_t, a_t, r_{t+1}, s_{t+1}, d_{t+1} of the robot's own experience, across episode
  boundaries within a session (one human); windows never cross a session start.
- **Pre-training**: ``pretrain_steps`` random-action steps of co-pass with training humans,
  then ``pretrain_updates`` gradient steps on the prediction losses of (s, a, r, s', d).
- **Fine-tuning** (Algorithm 1): the latent v_t read at s_t's token feeds the dynamics
  network (DN, MLP 2 x 256, heads for s' and r) with s_t and the actions a_t..a_{t+H-1}; the
  DN forecasts s_{t+1..t+H}, r_{t+1..t+H} (H = ``horizon``; H = 1 is the one-step DN).
  J_DN = J_sr (+ ``kl_weight`` * KL(q(v) || N(0, I)) for the continuous latent) updates the
  transformer (lr 4e-4) and the DN (lr 1e-3) together. The discrete latent is sampled by
  straight-through Gumbel-softmax and has no KL term.
- **Latents for SAC** (detached): continuous -> the Gaussian mean; discrete -> the one-hot of
  the argmax (the value of the straight-through sample's forward pass at temperature -> 0).

Window scheme (the KV cache can follow it; training uses the same shapes). Within a session
that began at global step o, steps are grouped into blocks of C = ``chunk`` steps aligned to
o: block b covers steps b..b+C-1 and its window starts at ws = max(o, b - C). The latent of
step t in block b is read at the s_t token of the window holding steps ws..t-1 in full and
then s_t, i.e. C..2C-1 steps of look-back (fewer at a session start). One causal forward over
the full steps ws..b+C-1 therefore yields the latents of all of b's steps; the robot's cache
is rebuilt (re-prefilled with the C steps before b) at each block start and otherwise grows
by 5 tokens per step, for all environments of a rollout at once.

The latent of a stored transition's next state (z_next of step g) is the latent, in this
scheme, at position g+1 of g's session, whose state token is next_obs[g]: it equals the
latent of step g+1 unless g ends an episode (then next_obs is the final observation, not the
reset one) or the session.

Latents used by SAC come from a store owned by the source, indexed like the training buffer
(slot, env): written at acting time, and re-encoded with the current transformer after each
fine-tuning round, ``refresh_fraction`` of the stored steps per round, round robin (1.0: every
latent is current at every SAC update; docs/betrans.md measures what staleness costs).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from betrans.buffers import SequenceBuffer
from betrans.latents.base import LatentSource, NoLatent
from betrans.latents.gpt import TOKENS_PER_STEP, BehaviourTransformer, GPTConfig, KVCache

P = TOKENS_PER_STEP


@dataclass
class BeTransConfig:
    """Options of the BeTrans latent source (``--latent-opt name=value``)."""

    kind: str = "continuous"
    """'continuous' (diagonal Gaussian, KL to N(0, I)) or 'discrete' (Gumbel-softmax);
    paper: both investigated."""
    latent_dim: int | None = None
    """Width of v. None: 16 for continuous (a choice: the paper gives no size; CALIBRATION
    probe used 16), max(16, n_targets) for discrete, which must be >= n_targets (paper: the
    discrete latent needs at least one category per target)."""
    n_layer: int = 2
    """Transformer blocks. Paper: GPT-2 small, 12; 2 by default for CPU cost (~139 ms per
    layer per 32 x 125 training step on this machine). ``n_layer=12`` is the paper's depth."""
    n_embd: int = 192
    """Token width H (paper: 192)."""
    n_head: int = 12
    """Attention heads (paper: 12)."""
    block_size: int = 125
    """Positions of the transformer (paper: 125 tokens = 25 timesteps). The window scheme uses
    at most 5 * 2 * chunk tokens of it."""
    chunk: int = 12
    """C: steps per cache block; latents see C..2C-1 steps of look-back. 12 is the largest C
    with 2C full steps in 125 tokens, so the look-back reaches 23 of the paper's 25 steps."""
    pretrain_steps: int = 10_000
    """Random-action env steps (summed over ``pretrain_envs``) collected for pre-training
    (paper: 10,000 time steps)."""
    pretrain_envs: int = 4
    """Parallel co-pass environments for the pre-training data (choice; as the trainer's)."""
    pretrain_updates: int = 500
    """Gradient steps of pre-training (not in the paper). 500 x 32 windows of 24 steps sees
    each of the 10k steps about 38 times; ~2.5 min at n_layer=2 on one CPU thread."""
    batch_size: int = 32
    """Windows per transformer gradient step, pre-training and fine-tuning (paper: 32)."""
    bt_lr: float = 4e-4
    """Adam learning rate of the transformer (paper: 4e-4), also used for pre-training."""
    dn_lr: float = 1e-3
    """Adam learning rate of the dynamics network (paper: 1e-3)."""
    dn_hidden: int = 256
    """Width of the DN's two hidden layers (paper: 2 x 256)."""
    horizon: int | None = None
    """DN forecast horizon H (steps of s', r predicted from s_t, v_t, a_t..a_{t+H-1}).
    None: 2 * travel_steps, a choice of the paper's non-Markovian variant: CALIBRATION found
    the one-step loss (H=1, the paper's Markovian variant, one flag away) left the latent at
    an untrained encoder's level, while H = 2N did better. 2N is one pass of the ball."""
    kl_weight: float = 1e-3
    """Weight of KL(q(v|h) || N(0, I)) in J_DN, continuous only (paper: KL used, weight not
    given; 1e-3 as in CALIBRATION's probe)."""
    gumbel_tau: float = 1.0
    """Gumbel-softmax temperature of the discrete latent (straight-through; paper: Gumbel-
    softmax, temperature not given; 1.0 is Jang et al.'s starting value)."""
    update_every: int = 1000
    """Env steps (summed over environments) between fine-tuning rounds (paper: every 1000
    timesteps)."""
    updates_per_round: int = 5
    """DN gradient steps per round (paper: five batches per 1000 timesteps)."""
    refresh_fraction: float = 0.1
    """Share of the stored steps whose SAC latents are re-encoded after each round, round
    robin (1.0: all, every round; 0: latents stay as computed at acting time)."""

    def validate(self, n_targets: int, travel_steps: int) -> None:
        def bad(name: str, rng: str) -> None:
            raise ValueError(f"BeTransConfig.{name} must be {rng}, got {getattr(self, name)!r}")

        if self.kind not in ("continuous", "discrete"):
            bad("kind", "'continuous' or 'discrete'")
        ints = {
            "n_layer": 1,
            "n_embd": 1,
            "n_head": 1,
            "block_size": P,
            "chunk": 1,
            "pretrain_steps": 0,
            "pretrain_envs": 1,
            "pretrain_updates": 0,
            "batch_size": 1,
            "dn_hidden": 1,
            "update_every": 1,
            "updates_per_round": 0,
        }
        for name, lo in ints.items():
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                bad(name, f"an integer >= {lo}")
        if self.n_embd % self.n_head:
            bad("n_head", f"a divisor of n_embd={self.n_embd}")
        if self.block_size % P:
            bad("block_size", f"a multiple of {P}")
        if 2 * self.chunk * P > self.block_size:
            bad("chunk", f"<= block_size / 10 = {self.block_size // (2 * P)}")
        for name in ("bt_lr", "dn_lr", "gumbel_tau"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or isinstance(v, bool) or not v > 0:
                bad(name, "a number > 0")
        if not isinstance(self.kl_weight, int | float) or not self.kl_weight >= 0:
            bad("kl_weight", "a number >= 0")
        if not isinstance(self.refresh_fraction, int | float) or not (
            0 <= self.refresh_fraction <= 1
        ):
            bad("refresh_fraction", "a number in [0, 1]")
        if self.horizon is None:
            self.horizon = 2 * travel_steps
        if not isinstance(self.horizon, int) or isinstance(self.horizon, bool) or self.horizon < 1:
            bad("horizon", "an integer >= 1 (or None for 2 * travel_steps)")
        if self.latent_dim is None:
            self.latent_dim = 16 if self.kind == "continuous" else max(16, n_targets)
        if not isinstance(self.latent_dim, int) or isinstance(self.latent_dim, bool):
            bad("latent_dim", "an integer")
        if self.kind == "discrete" and self.latent_dim < n_targets:
            bad("latent_dim", f">= n_targets={n_targets} for a discrete latent")
        if self.latent_dim < 1:
            bad("latent_dim", "an integer >= 1")


def _coerce(cls: type, options: dict[str, Any]) -> dict[str, Any]:
    """CLI options arrive as strings or parsed values; convert to the field's type."""
    known = {f.name: f for f in fields(cls)}
    unknown = set(options) - set(known)
    if unknown:
        raise ValueError(f"unknown BeTrans options {sorted(unknown)}; known: {sorted(known)}")
    out = {}
    for k, v in options.items():
        if isinstance(v, str) and k != "kind":
            if v.lower() == "none":
                v = None
            else:
                try:
                    v = int(v)
                except ValueError:
                    try:
                        v = float(v)
                    except ValueError:
                        pass
        out[k] = v
    return out


class DynamicsNetwork(nn.Module):
    """MLP 2 x hidden with two heads: (s_t, v_t, a_t..a_{t+H-1}) -> s_{t+1..t+H}, r_{t+1..t+H}."""

    def __init__(self, obs_dim: int, n_actions: int, latent_dim: int, horizon: int, hidden: int):
        super().__init__()
        self.obs_dim, self.horizon = obs_dim, horizon
        d_in = obs_dim + latent_dim + horizon * n_actions
        self.trunk = nn.Sequential(
            nn.Linear(d_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()
        )
        self.state_head = nn.Linear(hidden, horizon * obs_dim)
        self.reward_head = nn.Linear(hidden, horizon)

    def forward(self, s: Tensor, v: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
        """s (..., obs_dim), v (..., latent), actions (..., H, n_actions) one-hot (0 if masked);
        returns s' (..., H, obs_dim) and r (..., H)."""
        h = self.trunk(torch.cat([s, v, actions.flatten(-2)], dim=-1))
        s_next = self.state_head(h).unflatten(-1, (self.horizon, self.obs_dim))
        return s_next, self.reward_head(h)


@dataclass
class BeTransContext:
    """Acting state of one rollout: the KV cache and which window it holds."""

    cache: KVCache | None = None
    window_start: int = -1  # global step of the cache window's first step
    last: int = -1  # global step whose state token was fed last
    version: int = -1  # transformer version the cache was computed with
    record: bool = False  # write latents into the source's store (the training rollout)


class BeTransLatent(LatentSource):
    """The BeTrans latent source (see the module docstring)."""

    name = "betrans"

    def __init__(self, obs_dim: int, n_actions: int, env_cfg: Any, seed: int = 0, **options: Any):
        self.obs_dim, self.n_actions, self.env_cfg, self.seed = obs_dim, n_actions, env_cfg, seed
        self.cfg = BeTransConfig(**_coerce(BeTransConfig, options))
        self.cfg.validate(env_cfg.n_targets, env_cfg.travel_steps)
        c = self.cfg
        self.update_every = c.update_every
        torch.manual_seed(seed)
        self.gpt_config = GPTConfig(
            obs_dim=obs_dim,
            n_actions=n_actions,
            n_embd=c.n_embd,
            n_head=c.n_head,
            block_size=c.block_size,
            n_layer=c.n_layer,
            latent_dim=c.latent_dim,
            latent_kind=c.kind,
        )
        self.model = BehaviourTransformer(self.gpt_config)
        self.dn = DynamicsNetwork(obs_dim, n_actions, c.latent_dim, c.horizon, c.dn_hidden)
        self._fine_params = [
            p
            for n, p in self.model.named_parameters()
            if n.startswith("gpt.") or n.startswith("latent_")
        ]
        self.opt = torch.optim.Adam(
            [
                {"params": self._fine_params, "lr": c.bt_lr},
                {"params": self.dn.parameters(), "lr": c.dn_lr},
            ]
        )
        self.gen = torch.Generator().manual_seed(seed + 17)
        self.version = 0
        self.rounds = 0
        self._record_buffer: SequenceBuffer | None = None
        self._store: dict[str, np.ndarray] | None = None
        self._refresh_ptr = 0

    # ------------------------------------------------------------------ seam
    @property
    def dim(self) -> int:
        return self.cfg.latent_dim

    def options(self) -> dict[str, Any]:
        return asdict(self.cfg)

    def new_context(self, buffer: SequenceBuffer) -> BeTransContext:
        """The first buffer a context is made for is the training buffer (the trainer builds
        its rollout first): its latents are recorded into the store."""
        if self._record_buffer is None:
            self._record_buffer = buffer
        return BeTransContext(record=buffer is self._record_buffer)

    # ------------------------------------------------------------------ window scheme
    def window_start(self, g: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """First step of the window in which step g's latent is read (g >= origin)."""
        C = self.cfg.chunk
        b = origin + (g - origin) // C * C
        return np.maximum(origin, b - C)

    def block_start(self, g: np.ndarray, origin: np.ndarray) -> np.ndarray:
        C = self.cfg.chunk
        return origin + (g - origin) // C * C

    # ------------------------------------------------------------------ data access
    @staticmethod
    def gather(
        buffer: SequenceBuffer, start: np.ndarray, env: np.ndarray, length: int, origin: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Steps start..start+length-1 of each (start, env), valid where stored, at or after
        ``origin`` and in the session that began at ``origin``; zero elsewhere."""
        g = np.asarray(start)[:, None] + np.arange(length)[None, :]
        origin = np.asarray(origin)[:, None]
        valid = (g >= np.maximum(origin, buffer.oldest)) & (g < buffer.total)
        s = np.where(valid, g, 0) % buffer.capacity
        e = np.broadcast_to(np.asarray(env)[:, None], s.shape)
        valid &= buffer.session_origin[s, e] == origin
        m3 = valid[..., None]
        return {
            "obs": np.where(m3, buffer.obs[s, e], 0.0).astype(np.float32),
            "action": np.where(valid, buffer.action[s, e], 0),
            "reward": np.where(valid, buffer.reward[s, e], 0.0).astype(np.float32),
            "next_obs": np.where(m3, buffer.next_obs[s, e], 0.0).astype(np.float32),
            "done": (valid & buffer.done[s, e]).astype(np.float32),
            "target": np.where(valid, buffer.target[s, e], -1),
            "mask": valid,
        }

    def _tokens(self, d: dict[str, np.ndarray], T: int) -> dict[str, Tensor]:
        """Token inputs of T full steps from gathered arrays."""
        return {
            "states": torch.from_numpy(d["obs"][:, :T]),
            "actions": F.one_hot(torch.from_numpy(d["action"][:, :T]), self.n_actions).float(),
            "rewards": torch.from_numpy(d["reward"][:, :T]),
            "next_states": torch.from_numpy(d["next_obs"][:, :T]),
            "dones": torch.from_numpy(d["done"][:, :T]),
        }

    def _latent_value(self, h: Tensor) -> Tensor:
        """The latent SAC sees, from hidden states at s_t tokens."""
        params = self.model.latent_params(h)
        if self.cfg.kind == "continuous":
            return params["mean"]
        return F.one_hot(params["logits"].argmax(-1), self.cfg.latent_dim).float()

    @torch.no_grad()
    def encode(
        self,
        buffer: SequenceBuffer,
        g: np.ndarray,
        env: np.ndarray,
        origin: np.ndarray,
        state: np.ndarray | None = None,
    ) -> Tensor:
        """Plain full-window forward: latents (n, dim) at step g of (env, session ``origin``):
        the window's full steps ws..g-1 from ``buffer`` and the state token ``state`` (n,
        obs_dim) or, if None, the stored obs[g]. The reference the fast paths must equal."""
        g, env, origin = np.asarray(g), np.asarray(env), np.asarray(origin)
        if len(g) == 0:
            return torch.zeros(0, self.dim)
        ws = self.window_start(g, origin)
        n_full = g - ws  # (n,)
        T = int(n_full.max())
        d = self.gather(buffer, ws, env, T + 1, origin)
        states = d["obs"].copy()  # (n, T+1, obs)
        rows = np.arange(len(g))
        if state is not None:
            states[rows, n_full] = state
        tok = self._tokens(d, T)
        tok["states"] = torch.from_numpy(states)
        self.model.eval()
        h = self.model(**tok)  # (n, 5T+1, H)
        return self._latent_value(h[torch.from_numpy(rows), torch.from_numpy(n_full * P)])

    # ------------------------------------------------------------------ store
    def _store_for(self, buffer: SequenceBuffer) -> dict[str, np.ndarray] | None:
        if self._record_buffer is None:
            self._record_buffer = buffer
        if buffer is not self._record_buffer:
            return None
        shape = (buffer.capacity, buffer.num_envs)
        if self._store is None or self._store["tag"].shape != shape:
            self._store = {
                "z": np.zeros((*shape, self.dim), dtype=np.float32),
                "z_next": np.zeros((*shape, self.dim), dtype=np.float32),
                "tag": np.full(shape, -1, dtype=np.int64),
                "tag_next": np.full(shape, -1, dtype=np.int64),
                "version": np.full(shape, -1, dtype=np.int64),
            }
        return self._store

    def _write(self, buffer: SequenceBuffer, key: str, g: np.ndarray, env: np.ndarray, z: Tensor):
        store = self._store_for(buffer)
        if store is None or len(g) == 0:
            return
        s = buffer.slot(g)
        store[key][s, env] = z.numpy()
        store["tag" if key == "z" else "tag_next"][s, env] = g
        if key == "z":
            store["version"][s, env] = self.version

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: np.ndarray, info: dict, buffer: SequenceBuffer, ctx: Any) -> np.ndarray:
        B = obs.shape[0]
        G = buffer.total
        origin = np.asarray(buffer.current_session_origin)
        envs = np.arange(B)
        if ctx is None:
            ctx = BeTransContext()
        obs_t = torch.from_numpy(np.asarray(obs, dtype=np.float32))
        prev = G - 1
        prev_same = np.zeros(B, dtype=bool)
        if prev >= buffer.oldest and prev >= 0:
            prev_same = buffer.session_origin[buffer.slot(prev), envs] == origin
        if ctx.record and prev >= 0 and prev >= buffer.oldest and not prev_same.all():
            # the session ended with step G-1: its z_next lives in the old session's window
            old = ~prev_same
            idx = envs[old]
            s = buffer.slot(prev)
            o_old = buffer.session_origin[s, idx]
            z_fin = self.encode(buffer, np.full(len(idx), G), idx, o_old, buffer.next_obs[s, idx])
            self._write(buffer, "z_next", np.full(len(idx), prev), idx, z_fin)
        if not (origin == origin[0]).all():  # not lock-stepped: plain forward per env
            z = self.encode(buffer, np.full(B, G), envs, origin, obs)
            if ctx.record:
                self._write(buffer, "z", np.full(B, G), envs, z)
            return z.numpy()
        o = int(origin[0])
        ws = int(self.window_start(np.array(G), np.array(o)))
        self.model.eval()
        incremental = (
            ctx.cache is not None
            and ctx.cache.batch_size == B
            and ctx.window_start == ws
            and ctx.last == G - 1
            and ctx.version == self.version
            and G - 1 >= ws
        )
        z_next = None
        if incremental:
            d = self.gather(buffer, np.full(B, prev), envs, 1, origin)
            tok = self._tokens(d, 1)
            del tok["states"]
            self.model.step(ctx.cache, **tok)  # a, r, s', d of step G-1
        else:
            if ctx.cache is None or ctx.cache.batch_size != B:
                ctx.cache = self.model.init_cache(B)
            ctx.cache.reset()
            T = G - ws
            if T > 0:
                d = self.gather(buffer, np.full(B, ws), envs, T, origin)
                self.model.step(ctx.cache, **self._tokens(d, T))
        done_prev = G - 1 >= ws and bool(buffer.done[buffer.slot(prev)].any())
        if done_prev:  # z_next of G-1 reads the final observation at this position
            s_fin = torch.from_numpy(buffer.next_obs[buffer.slot(prev), envs])
            h = self.model.step(ctx.cache, states=s_fin[:, None])
            z_next = self._latent_value(h[:, 0])
            ctx.cache.length -= 1
        h = self.model.step(ctx.cache, states=obs_t[:, None])
        z = self._latent_value(h[:, 0])
        ctx.window_start, ctx.last, ctx.version = ws, G, self.version
        if ctx.record:
            self._write(buffer, "z", np.full(B, G), envs, z)
            if G - 1 >= ws:
                self._write(
                    buffer, "z_next", np.full(B, prev), envs, z if z_next is None else z_next
                )
        return z.numpy()

    # ------------------------------------------------------------------ SAC latents
    def sac_latents(
        self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray
    ) -> tuple[Tensor, Tensor]:
        g, env = np.asarray(g), np.asarray(env)
        s = buffer.slot(g)
        origin = buffer.session_origin[s, env]
        store = self._store_for(buffer)
        if store is None:
            z = self.encode(buffer, g, env, origin)
            z_next = self.encode(buffer, g + 1, env, origin, buffer.next_obs[s, env])
            return z, z_next
        z = torch.from_numpy(store["z"][s, env])
        z_next = torch.from_numpy(store["z_next"][s, env])
        miss = store["tag"][s, env] != g
        if miss.any():
            z[torch.from_numpy(miss)] = self.encode(buffer, g[miss], env[miss], origin[miss])
        miss = store["tag_next"][s, env] != g
        if miss.any():
            i = np.nonzero(miss)[0]
            z_next[torch.from_numpy(i)] = self.encode(
                buffer, g[i] + 1, env[i], origin[i], buffer.next_obs[s[i], env[i]]
            )
        return z, z_next

    # ------------------------------------------------------------------ training windows
    def sample_windows(
        self, buffer: SequenceBuffer, rng: np.random.Generator, n: int
    ) -> dict[str, Any]:
        """``n`` training windows of the cache's shape: the block of a uniformly drawn stored
        step, with its window start, plus H-1 steps beyond the block for the forecasts."""
        g, env = buffer.sample(rng, n)
        origin = buffer.session_origin[buffer.slot(g), env]
        b = self.block_start(g, origin)
        ws = self.window_start(g, origin)
        C, H = self.cfg.chunk, self.cfg.horizon
        L = 2 * C  # full steps in the longest window
        d = self.gather(buffer, ws, env, L + H - 1, origin)
        d["first"] = b - ws  # index, within the window, of the block's first step
        d["span"] = (b + C - ws).astype(np.int64)  # steps of the window (block end)
        return d

    def pretrain_losses(self, d: dict[str, Any]) -> dict[str, Tensor]:
        """Masked prediction losses of (s, a, r, s', d) on the window steps."""
        L = 2 * self.cfg.chunk
        span = torch.from_numpy(d["span"])
        mask = torch.from_numpy(d["mask"][:, :L]) & (torch.arange(L)[None] < span[:, None])
        tok = self._tokens(d, L)
        out = self.model.readouts(self.model(**tok))
        m = mask.float()
        denom = m.sum().clamp(min=1)
        se = ((out["next_state"] - tok["next_states"]) ** 2).mean(-1)
        ce = F.cross_entropy(
            out["action_logits"].flatten(0, 1),
            tok["actions"].argmax(-1).flatten(),
            reduction="none",
        ).view_as(m)
        bce = F.binary_cross_entropy_with_logits(out["done_logit"], tok["dones"], reduction="none")
        losses = {
            "next_state": (se * m).sum() / denom,
            "reward": (((out["reward"] - tok["rewards"]) ** 2) * m).sum() / denom,
            "action": (ce * m).sum() / denom,
            "done": (bce * m).sum() / denom,
        }
        losses["total"] = sum(losses.values())
        return losses

    def dn_losses(self, d: dict[str, Any], v_override: Tensor | None = None) -> dict[str, Tensor]:
        """J_sr (+ J_KL) on the block steps of windows ``d`` (from ``sample_windows``).

        ``v_override`` (n, C, dim) replaces the transformer's latent (sanity checks)."""
        C, H = self.cfg.chunk, self.cfg.horizon
        L = 2 * C
        n = len(d["first"])
        idx = torch.from_numpy(d["first"])[:, None] + torch.arange(C)[None]  # (n, C) step index
        rows = torch.arange(n)[:, None]
        mask_all = torch.from_numpy(d["mask"])  # (n, L+H-1)
        valid_t = mask_all[rows, idx]  # the latent's step exists
        # forecast targets: steps t..t+H-1 (their a, r, s')
        fidx = idx[..., None] + torch.arange(H)  # (n, C, H)
        fmask = mask_all[rows[..., None], fidx] & valid_t[..., None]
        acts = F.one_hot(torch.from_numpy(d["action"]), self.n_actions).float()
        a_f = acts[rows[..., None], fidx] * fmask[..., None]  # (n, C, H, n_actions)
        s_f = torch.from_numpy(d["next_obs"])[rows[..., None], fidx]
        r_f = torch.from_numpy(d["reward"])[rows[..., None], fidx]
        s_t = torch.from_numpy(d["obs"])[rows, idx]  # (n, C, obs)
        kl = torch.zeros(())
        if v_override is not None:
            v = v_override
        else:
            tok = self._tokens(d, L)
            h = self.model(**tok)  # (n, 5L, H)
            hs = h[rows, idx * P]  # (n, C, H) at s_t tokens
            params = self.model.latent_params(hs)
            if self.cfg.kind == "continuous":
                mean, log_std = params["mean"], params["log_std"]
                eps = torch.randn(mean.shape, generator=self.gen)
                v = mean + log_std.exp() * eps
                kl_t = 0.5 * (mean**2 + (2 * log_std).exp() - 1 - 2 * log_std).sum(-1)
                kl = (kl_t * valid_t).sum() / valid_t.sum().clamp(min=1)
            else:
                u = torch.rand(params["logits"].shape, generator=self.gen).clamp(1e-10, 1 - 1e-7)
                g = -torch.log(-torch.log(u))
                soft = F.softmax((params["logits"] + g) / self.cfg.gumbel_tau, dim=-1)
                hard = F.one_hot(soft.argmax(-1), self.cfg.latent_dim).float()
                v = hard - soft.detach() + soft  # straight-through
        s_hat, r_hat = self.dn(s_t, v, a_f)
        fm = fmask.float()
        denom = fm.sum().clamp(min=1)
        s_err = ((s_hat - s_f) ** 2).mean(-1)
        j_s = (s_err * fm).sum() / denom
        j_r = (((r_hat - r_f) ** 2) * fm).sum() / denom
        losses = {"sr": j_s + j_r, "s": j_s, "r": j_r}
        if self.cfg.kind == "continuous":
            losses["kl"] = kl
            losses["total"] = losses["sr"] + self.cfg.kl_weight * kl
        else:
            losses["total"] = losses["sr"]
        return losses

    # ------------------------------------------------------------------ pre-training
    def collect_random(self, steps: int, seed: int, humans: str = "train") -> SequenceBuffer:
        """``steps`` random-action co-pass steps (summed over ``pretrain_envs``) in a buffer."""
        from betrans.envs.copass import CoPassVectorEnv
        from betrans.training import Rollout

        n_env = self.cfg.pretrain_envs
        per_env = max(1, math.ceil(steps / n_env))
        env_cfg = self.env_cfg if humans == "train" else self.env_cfg.replace(humans=humans)
        env = CoPassVectorEnv(n_env, config=env_cfg)
        buf = SequenceBuffer(per_env, n_env, self.obs_dim)
        rollout = Rollout(env, buf, NoLatent(self.obs_dim, self.n_actions, env_cfg), seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(per_env):
            rollout.step(rng.integers(0, self.n_actions, size=n_env))
        return buf

    def pretrain(self, progress: bool = False) -> dict[str, float]:
        c = self.cfg
        if c.pretrain_steps == 0 or c.pretrain_updates == 0:
            return {}
        buf = self.collect_random(c.pretrain_steps, seed=self.seed + 101)
        rng = np.random.default_rng([self.seed, 101])
        opt = torch.optim.Adam(self.model.parameters(), lr=c.bt_lr)
        self.model.train()
        losses: dict[str, Tensor] = {}
        for _ in range(c.pretrain_updates):
            losses = self.pretrain_losses(self.sample_windows(buf, rng, c.batch_size))
            opt.zero_grad(set_to_none=True)
            losses["total"].backward()
            opt.step()
        self.model.eval()
        self.version += 1
        return {f"bt_pre_{k}": v.item() for k, v in losses.items()}

    # ------------------------------------------------------------------ fine-tuning
    def update(self, buffer: SequenceBuffer, rng: np.random.Generator) -> dict[str, float]:
        c = self.cfg
        out: dict[str, float] = {}
        if c.updates_per_round > 0:
            self.model.train()
            for _ in range(c.updates_per_round):
                losses = self.dn_losses(self.sample_windows(buffer, rng, c.batch_size))
                self.opt.zero_grad(set_to_none=True)
                losses["total"].backward()
                self.opt.step()
            self.model.eval()
            self.version += 1
            out = {f"bt_{k}": v.item() for k, v in losses.items()}
        self.rounds += 1
        self.refresh(buffer, c.refresh_fraction)
        return out

    @torch.no_grad()
    def refresh(self, buffer: SequenceBuffer, fraction: float, chunk_windows: int = 64) -> int:
        """Re-encode ``fraction`` of the stored steps' latents (round robin); returns the
        number of windows run. One causal forward per block gives all its latents."""
        store = self._store_for(buffer)
        if store is None or fraction <= 0 or buffer.size == 0:
            return 0
        C = self.cfg.chunk
        n_steps = max(1, int(round(fraction * buffer.size)))
        lo, hi = buffer.oldest, buffer.total
        p = self._refresh_ptr if lo <= self._refresh_ptr < hi else lo
        steps = (p + np.arange(n_steps) - lo) % (hi - lo) + lo
        self._refresh_ptr = int(steps[-1]) + 1
        B = buffer.num_envs
        gs = np.repeat(steps, B)
        es = np.tile(np.arange(B), len(steps))
        origin = buffer.session_origin[buffer.slot(gs), es]
        b = self.block_start(gs, origin)
        blocks = np.unique(np.stack([b, es, origin], 1), axis=0)
        self.model.eval()
        for i in range(0, len(blocks), chunk_windows):
            bb, ee, oo = blocks[i : i + chunk_windows].T
            ws = self.window_start(bb, oo)
            d = self.gather(buffer, ws, ee, 2 * C, oo)
            h = self.model(**self._tokens(d, 2 * C))
            first = bb - ws
            idx = torch.from_numpy(first)[:, None] + torch.arange(C)[None]
            rows = torch.arange(len(bb))[:, None]
            z = self._latent_value(h[rows, idx * P]).numpy()  # (n, C, dim)
            g_blk = bb[:, None] + np.arange(C)[None]  # (n, C)
            valid = d["mask"][rows.numpy(), idx.numpy()]
            e2 = np.broadcast_to(ee[:, None], g_blk.shape)
            gv, ev, zv = g_blk[valid], e2[valid], z[valid]
            s = buffer.slot(gv)
            store["z"][s, ev] = zv
            store["tag"][s, ev] = gv
            store["version"][s, ev] = self.version
            # z_next of the previous step (same session, not an episode end) is this latent
            prev = gv - 1
            sp = buffer.slot(prev)
            ok = (prev >= np.maximum(buffer.oldest, 0)) & (
                buffer.session_origin[sp, ev] == buffer.session_origin[s, ev]
            )
            ok &= prev >= self.window_start(gv, buffer.session_origin[s, ev])
            ok &= ~buffer.done[sp, ev]
            store["z_next"][sp[ok], ev[ok]] = zv[ok]
            store["tag_next"][sp[ok], ev[ok]] = prev[ok]
            # episode ends (z_next reads the final observation) and session ends (z_next
            # lives in the old session's window): encoded apart, batched
            nxt = gv + 1
            sn = buffer.slot(nxt)
            o_s = buffer.session_origin[s, ev]
            end = (nxt < buffer.total) & (buffer.session_origin[sn, ev] != o_s)
            end |= buffer.done[s, ev] & (nxt <= buffer.total)
            if end.any():
                ge, ee2, se = gv[end], ev[end], s[end]
                z_e = self.encode(buffer, ge + 1, ee2, o_s[end], buffer.next_obs[se, ee2])
                store["z_next"][se, ee2] = z_e.numpy()
                store["tag_next"][se, ee2] = ge
        return len(blocks)

    # ------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
        return {
            "config": asdict(self.cfg),
            "model": self.model.state_dict(),
            "dn": self.dn.state_dict(),
            "opt": self.opt.state_dict(),
            "gen": self.gen.get_state(),
            "version": self.version,
            "rounds": self.rounds,
            "refresh_ptr": self._refresh_ptr,
            "store": self._store,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.dn.load_state_dict(state["dn"])
        self.opt.load_state_dict(state["opt"])
        self.gen.set_state(state["gen"])
        self.version = state["version"]
        self.rounds = state["rounds"]
        self._refresh_ptr = state["refresh_ptr"]
        self._store = state["store"]
        self.model.eval()
