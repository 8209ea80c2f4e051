"""``BeTransLatent``: the behaviour transformer as SAC's latent source (paper, Algorithm 1).

The source owns the transformer, the dynamics network and the latent store, and answers the
seam's questions: ``act`` (the live latents, through a KV cache that follows the window
scheme), ``sac_latents`` (from the store), ``pretrain`` and ``update`` (fine-tuning, then a
store refresh). ``encode`` is the plain full-window forward every fast path must equal.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from betrans import plain
from betrans.buffers import SequenceBuffer
from betrans.devices import to
from betrans.latents.base import LatentSource, PretrainData
from betrans.latents.betrans import losses
from betrans.latents.betrans.config import BeTransConfig
from betrans.latents.betrans.dynamics import (
    DynamicsNetwork,
    dn_action_steps,
    dn_clock_size,
    forecasts,
    gaussian_sample,
    gumbel_straight_through,
)
from betrans.latents.betrans.store import LatentStore, next_is_successor
from betrans.latents.betrans.windows import (
    TrainingWindows,
    as_step_tokens,
    block_start,
    sample_windows,
    step_tokens,
    steps,
    tokens,
    transition,
    window_start,
)
from betrans.latents.gpt import BehaviourTransformer, GPTConfig, KVCache
from betrans.options import coerce_all, option_table


@dataclass
class BeTransContext:
    """Acting state of one rollout: the KV cache and which window it holds."""

    cache: KVCache | None = None
    window_start: int = -1  # global step of the cache window's first step
    last: int = -1  # global step whose state token was fed last
    version: int = -1  # transformer version the cache was computed with
    record: bool = False  # write latents into the source's store (the training rollout)

    def state_dict(self) -> dict[str, Any]:
        """Tensors and plain values (checkpoints load it with ``weights_only=True``)."""
        return {
            "cache": None if self.cache is None else self.cache.state_dict(),
            "window_start": self.window_start,
            "last": self.last,
            "version": self.version,
            "record": self.record,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any], device: Any = "cpu") -> BeTransContext:
        cache = state["cache"]
        return cls(
            cache=None if cache is None else KVCache.from_state(cache, device),
            window_start=int(state["window_start"]),
            last=int(state["last"]),
            version=int(state["version"]),
            record=bool(state["record"]),
        )


class BeTransLatent(LatentSource):
    """The BeTrans latent source (see ``betrans.latents.betrans``)."""

    name = "betrans"

    def __init__(self, obs_dim: int, n_actions: int, env_cfg: Any, seed: int = 0, **options: Any):
        self.obs_dim, self.n_actions, self.env_cfg, self.seed = obs_dim, n_actions, env_cfg, seed
        self.cfg = BeTransConfig(
            **coerce_all(option_table(BeTransConfig), options, "BeTrans option(s)")
        )
        self.cfg.validate(
            env_cfg.n_targets, env_cfg.travel_steps, env_cfg.lf_episodes, env_cfg.episode_steps
        )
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
            tokens_per_step=c.tokens_per_step,
        )
        self.P = c.tokens_per_step
        self.model = BehaviourTransformer(self.gpt_config)
        if c.kind == "continuous" and c.log_std_init is not None:
            with torch.no_grad():  # v starts as its mean plus exp(log_std_init) noise
                self.model.latent_log_std.weight.zero_()
                self.model.latent_log_std.bias.fill_(c.log_std_init)
        if c.kind == "discrete" and c.logit_init_std is not None:
            with torch.no_grad():  # logits spread ~logit_init_std over the categories
                std = c.logit_init_std / math.sqrt(c.n_embd)
                self.model.latent_logits.weight.normal_(0.0, std)
                self.model.latent_logits.bias.zero_()
        # the transformer SAC's latents are read from: the fine-tuned one itself (latent_tau
        # 1, the paper's) or a Polyak-averaged copy of it (below 1), made again after
        # pre-training
        self.reader = self.model
        self._copy_reader()
        self.dn_action_steps = dn_action_steps(c.dn_inputs, c.horizon)
        self.dn_clock = dn_clock_size(c.dn_inputs, env_cfg.episode_steps)
        self.dn = DynamicsNetwork(
            obs_dim,
            n_actions,
            c.latent_dim,
            c.horizon,
            c.dn_hidden,
            action_steps=self.dn_action_steps,
            clock=self.dn_clock,
        )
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
        self._store: LatentStore | None = None

    # ------------------------------------------------------------------ seam
    @property
    def dim(self) -> int:
        return self.cfg.latent_dim

    def networks(self) -> list[torch.nn.Module]:
        return [self.model, self.dn] + ([] if self.reader is self.model else [self.reader])

    def new_context(self, buffer: SequenceBuffer) -> BeTransContext:
        """The first buffer a context is made for is the training buffer (the trainer builds
        its rollout first): its latents are recorded into the store."""
        if self._record_buffer is None:
            self._record_buffer = buffer
        return BeTransContext(record=buffer is self._record_buffer)

    def context_state(self, ctx: BeTransContext) -> dict[str, Any]:
        return ctx.state_dict()

    def load_context(self, ctx: BeTransContext, state: dict[str, Any]) -> BeTransContext:
        loaded = BeTransContext.from_state(state, self.device)
        if loaded.record != ctx.record:
            raise ValueError("the saved BeTrans context records latents and this one does not")
        return loaded

    # ------------------------------------------------------------------ reading latents
    def _latent_value(self, h: Tensor) -> Tensor:
        """The latent SAC sees, from hidden states at s_t tokens: the Gaussian mean, or the
        one-hot of the argmax (the straight-through sample's value as tau -> 0)."""
        params = self.reader.latent_params(h)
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
        obs_dim) or, if None, the stored obs[g]. The reference the fast paths must equal. A
        CPU tensor, on any device."""
        g, env, origin = np.asarray(g), np.asarray(env), np.asarray(origin)
        if len(g) == 0:
            return torch.zeros(0, self.dim)
        ws = window_start(g, origin, self.cfg.chunk)
        n_full = g - ws  # (n,)
        T = int(n_full.max())
        w = steps(buffer, ws, env, T + 1, origin)
        states = w.obs.copy()  # (n, T+1, obs)
        rows = np.arange(len(g))
        if state is not None:
            states[rows, n_full] = state
        if self.P == 1:
            tok = step_tokens(w, T + 1, self.n_actions, self.device)
        else:
            tok = tokens(w, T, self.n_actions, self.device)
        tok["states"] = to(states, self.device)
        self.reader.eval()
        h = self.reader(**tok)  # (n, 5T+1, H); (n, T+1, H) with one token per step
        at = (to(rows, self.device), to(n_full * self.P, self.device))
        return self._latent_value(h[at]).cpu()

    def next_latent(self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray) -> Tensor:
        """The latent of stored step g's next state: position g+1 of g's session, state
        token next_obs[g] (see ``store.next_is_successor`` for when it is step g+1's)."""
        s = buffer.slot(g)
        origin = buffer.session_origin[s, env]
        return self.encode(buffer, g + 1, env, origin, buffer.next_obs[s, env])

    def _store_next_apart(
        self, store: LatentStore, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray
    ) -> None:
        """Store the next-state latents of steps the next-state rule puts apart."""
        store.put_next(buffer, g, env, self.next_latent(buffer, g, env).numpy())

    # ------------------------------------------------------------------ store
    def _store_for(self, buffer: SequenceBuffer) -> LatentStore | None:
        """The store of the training buffer (None for any other buffer)."""
        if self._record_buffer is None:
            self._record_buffer = buffer
        if buffer is not self._record_buffer:
            return None
        if self._store is None or not self._store.fits(buffer):
            self._store = LatentStore(buffer.capacity, buffer.num_envs, self.dim)
        return self._store

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: np.ndarray, info: dict, buffer: SequenceBuffer, ctx: Any) -> np.ndarray:
        """Latents of the live steps G = buffer.total. Lock-stepped envs (one session
        origin) share a KV cache that holds their window; otherwise a plain forward. The
        training rollout also stores them, and the next-state latents of step G-1."""
        B = obs.shape[0]
        G = buffer.total
        origin = np.asarray(buffer.current_session_origin)
        envs = np.arange(B)
        if ctx is None:
            ctx = BeTransContext()
        store = self._store_for(buffer) if ctx.record else None
        obs_t = to(np.asarray(obs, dtype=np.float32), self.device)
        prev = G - 1
        prevs = np.full(B, prev)
        has_prev = prev >= buffer.oldest and prev >= 0
        ended = np.zeros(B, dtype=bool)  # the session ended with step G-1
        if has_prev:
            ended = buffer.session_origin[buffer.slot(prev), envs] != origin
        if store is not None and ended.any():  # its window is no longer the cache's
            self._store_next_apart(store, buffer, prevs[ended], envs[ended])
        if not (origin == origin[0]).all():  # not lock-stepped: plain forward per env
            z = self.encode(buffer, np.full(B, G), envs, origin, obs)
            if store is not None:
                store.put(buffer, np.full(B, G), envs, z.numpy())
            return z.numpy()
        o = int(origin[0])
        ws = int(window_start(np.array(G), np.array(o), self.cfg.chunk))
        self.reader.eval()
        incremental = (
            ctx.cache is not None
            and ctx.cache.batch_size == B
            and ctx.window_start == ws
            and ctx.last == G - 1
            and ctx.version == self.version
            and G - 1 >= ws
        )
        in_window = G - 1 >= ws  # step G-1 is in this window (same session)
        into: dict[str, Tensor] = {}  # the transition of step G-1: a, r, s', d
        if in_window:
            w = steps(buffer, prevs, envs, 1, origin)
            into = transition(tokens(w, 1, self.n_actions, self.device))
        if not incremental:
            if ctx.cache is None or ctx.cache.batch_size != B:
                ctx.cache = self.reader.init_cache(B)
            ctx.cache.reset()
            T = G - ws
            if T > 0:  # steps ws..G-1 (five tokens a step: G-1's transition included)
                w = steps(buffer, np.full(B, ws), envs, T, origin)
                self.reader.step(ctx.cache, **self._window_tokens(w, T))
                if self.P > 1:
                    into = {}
        elif self.P > 1:
            self.reader.step(ctx.cache, **into)
            into = {}
        # with one token per step, G-1's transition goes into s_G's token
        apart = np.zeros(B, dtype=bool)
        if in_window:
            apart = ~next_is_successor(buffer, prevs, envs)
        z_next = None
        if apart.any():  # z_next of G-1 reads the final observation at this position
            s_fin = to(buffer.next_obs[buffer.slot(prev), envs], self.device)
            h = self.reader.step(ctx.cache, states=s_fin[:, None], **into)
            z_next = self._latent_value(h[:, 0])
            ctx.cache.length -= 1
        h = self.reader.step(ctx.cache, states=obs_t[:, None], **into)
        z = self._latent_value(h[:, 0])
        ctx.window_start, ctx.last, ctx.version = ws, G, self.version
        z_np = z.cpu().numpy()
        if store is not None:
            store.put(buffer, np.full(B, G), envs, z_np)
            if in_window:  # z_next of step G-1, by the next-state rule
                prev_next = z_np
                if z_next is not None:
                    prev_next = np.where(apart[:, None], z_next.cpu().numpy(), z_np)
                store.put_next(buffer, prevs, envs, prev_next)
        return z_np

    # ------------------------------------------------------------------ SAC latents
    def sac_latents(
        self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray
    ) -> tuple[Tensor, Tensor]:
        g, env = np.asarray(g), np.asarray(env)
        store = self._store_for(buffer)
        if store is None:
            z = self.encode(buffer, g, env, buffer.session_origin[buffer.slot(g), env])
            return z, self.next_latent(buffer, g, env)
        z_np, z_next_np, miss, miss_next = store.get(buffer, g, env)
        z, z_next = torch.from_numpy(z_np), torch.from_numpy(z_next_np)
        if miss.any():
            origin = buffer.session_origin[buffer.slot(g[miss]), env[miss]]
            z[torch.from_numpy(miss)] = self.encode(buffer, g[miss], env[miss], origin)
        if miss_next.any():
            i = np.nonzero(miss_next)[0]
            z_next[torch.from_numpy(i)] = self.next_latent(buffer, g[i], env[i])
        return z, z_next

    # ------------------------------------------------------------------ training
    def sample_windows(
        self, buffer: SequenceBuffer, rng: np.random.Generator, n: int
    ) -> TrainingWindows:
        """``n`` training windows of the cache's shape (``windows.sample_windows``)."""
        return sample_windows(buffer, rng, n, self.cfg.chunk, self.cfg.horizon)

    def _window_tokens(self, w: Any, n: int) -> dict[str, Tensor]:
        """The transformer's inputs for the first n full steps of windows ``w``."""
        if self.P == 1:
            return step_tokens(w, n, self.n_actions, self.device)
        return tokens(w, n, self.n_actions, self.device)

    def pretrain_losses(self, tw: TrainingWindows) -> dict[str, Tensor]:
        """Masked prediction losses of (s, a, r, s', d) on the window's steps up to its
        block's end (``losses.prediction_losses``)."""
        L = 2 * self.cfg.chunk
        in_block = np.arange(L)[None] < tw.span[:, None]
        mask = to(tw.w.mask[:, :L] & in_block, self.device)
        tok = tokens(tw.w, L, self.n_actions, self.device)
        if self.P == 1:  # the same steps, one token each; the targets stay ``tok``'s
            out = self.model.readouts(self.model(**as_step_tokens(tok)), actions=tok["actions"])
        else:
            out = self.model.readouts(self.model(**tok))
        return losses.prediction_losses(out, tok, mask)

    def dn_losses(self, tw: TrainingWindows, v_override: Tensor | None = None) -> dict[str, Tensor]:
        """J_DN on the block steps of windows ``tw`` (``losses.dn_losses``).

        ``v_override`` (n, C, dim) replaces the transformer's latent (sanity checks)."""
        c = self.cfg
        f = forecasts(
            tw,
            c.chunk,
            c.horizon,
            self.n_actions,
            self.device,
            action_steps=self.dn_action_steps,
            clock=self.dn_clock,
        )
        kl = torch.zeros((), device=self.device) if c.kind == "continuous" else None
        if v_override is not None:
            v = v_override.to(self.device)
        else:
            h = self.model(**self._window_tokens(tw.w, 2 * c.chunk))  # (n, P * 2C, H)
            rows = torch.arange(len(tw.first), device=self.device)[:, None]
            hs = h[rows, f.idx * self.P]  # (n, C, H) at s_t tokens
            params = self.model.latent_params(hs)
            if c.kind == "continuous":
                v = gaussian_sample(params["mean"], params["log_std"], self.gen)
                kl = losses.latent_kl(params["mean"], params["log_std"], f.valid)
            else:
                v = gumbel_straight_through(params["logits"], c.gumbel_tau, self.gen)
        s_hat, r_hat = self.dn(f.s, v, f.actions, f.clock)
        forecast = losses.forecast_losses(s_hat, r_hat, f.s_next, f.r_next, f.mask)
        return losses.dn_losses(forecast, kl, c.kl_weight)

    def pretrain_data(self) -> PretrainData | None:
        """``pretrain_steps`` random-action steps over ``pretrain_envs`` envs (paper: 10,000
        steps), seeded from the run's seed; None when pre-training is switched off."""
        c = self.cfg
        if c.pretrain_steps == 0 or c.pretrain_updates == 0:
            return None
        return PretrainData(c.pretrain_steps, c.pretrain_envs, self.seed + 101)

    def pretrain(self, buffer: SequenceBuffer, progress: bool = False) -> dict[str, float]:
        """``pretrain_updates`` Adam steps of the prediction losses on windows of ``buffer``
        (the random-action data of ``pretrain_data``), plus J_DN on the same windows with
        ``pretrain_dn`` (the latent heads and the DN learn from the start)."""
        c = self.cfg
        if self.pretrain_data() is None:
            return {}
        rng = np.random.default_rng([self.seed, 101])
        groups = [{"params": list(self.model.parameters()), "lr": c.bt_lr}]
        if c.pretrain_dn:
            groups.append({"params": list(self.dn.parameters()), "lr": c.dn_lr})
        opt = torch.optim.Adam(groups)
        self.model.train()
        out: dict[str, Tensor] = {}
        from tqdm import tqdm  # the run's bar goes to stderr: so does this one

        updates = tqdm(
            range(c.pretrain_updates),
            disable=not progress,
            desc="pre-training",
            unit="update",
            dynamic_ncols=True,
        )
        for _ in updates:
            tw = self.sample_windows(buffer, rng, c.batch_size)
            out = self.pretrain_losses(tw)
            if c.pretrain_dn:
                j = self.dn_losses(tw)
                out = {**out, **{f"dn_{k}": v for k, v in j.items()}}
                out["total"] = out["total"] + j["total"]
            opt.zero_grad(set_to_none=True)
            out["total"].backward()
            opt.step()
        updates.close()
        self.model.eval()
        self.version += 1
        self._copy_reader()
        return {f"bt_pre_{k}": v.item() for k, v in out.items()}

    def _copy_reader(self) -> None:
        """With latent_tau < 1: the reader becomes a copy of the transformer as it is now."""
        if self.cfg.latent_tau < 1.0:
            self.reader = copy.deepcopy(self.model).eval()
            self.reader.requires_grad_(False)

    @torch.no_grad()
    def _follow(self) -> None:
        """Move the reader latent_tau of the way to the fine-tuned transformer."""
        if self.reader is not self.model:
            src = list(self.model.parameters()) + list(self.model.buffers())
            dst = list(self.reader.parameters()) + list(self.reader.buffers())
            pairs = [(d, t) for d, t in zip(dst, src, strict=True) if d.is_floating_point()]
            to, frm = [d for d, _ in pairs], [t for _, t in pairs]
            torch._foreach_lerp_(to, frm, self.cfg.latent_tau)

    def update(self, buffer: SequenceBuffer, rng: np.random.Generator) -> dict[str, float]:
        """One fine-tuning round (``updates_per_round`` steps of J_DN), then a refresh."""
        c = self.cfg
        out: dict[str, float] = {}
        if c.updates_per_round > 0:
            self.model.train()
            for _ in range(c.updates_per_round):
                j = self.dn_losses(self.sample_windows(buffer, rng, c.batch_size))
                self.opt.zero_grad(set_to_none=True)
                j["total"].backward()
                self.opt.step()
            self.model.eval()
            self._follow()
            self.version += 1
            out = {f"bt_{k}": v.item() for k, v in j.items()}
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
        todo = store.refresh_steps(buffer, fraction)
        B = buffer.num_envs
        gs = np.repeat(todo, B)
        es = np.tile(np.arange(B), len(todo))
        origin = buffer.session_origin[buffer.slot(gs), es]
        blocks = np.unique(np.stack([block_start(gs, origin, C), es, origin], 1), axis=0)
        self.reader.eval()
        for i in range(0, len(blocks), chunk_windows):
            bb, ee, oo = blocks[i : i + chunk_windows].T
            ws = window_start(bb, oo, C)
            w = steps(buffer, ws, ee, 2 * C, oo)
            h = self.reader(**self._window_tokens(w, 2 * C))
            idx = (bb - ws)[:, None] + np.arange(C)[None]  # (n, C)
            rows = np.arange(len(bb))[:, None]
            at = (to(rows, self.device), to(idx * self.P, self.device))
            z = self._latent_value(h[at]).cpu().numpy()  # (n, C, dim)
            g_blk = bb[:, None] + np.arange(C)[None]  # (n, C)
            valid = w.mask[rows, idx]
            e2 = np.broadcast_to(ee[:, None], g_blk.shape)
            gv, ev = g_blk[valid], e2[valid]
            apart = store.put_with_predecessor(buffer, gv, ev, z[valid])
            if apart.any():  # episode and session ends, batched
                self._store_next_apart(store, buffer, gv[apart], ev[apart])
        return len(blocks)

    # ------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
        return {
            "config": asdict(self.cfg),
            "model": self.model.state_dict(),
            "reader": None if self.reader is self.model else self.reader.state_dict(),
            "dn": self.dn.state_dict(),
            "opt": self.opt.state_dict(),
            "gen": self.gen.get_state(),
            "version": self.version,
            "rounds": self.rounds,
            "store": None if self._store is None else self._store.state_dict(),
        }

    def acting_state(self) -> dict[str, Any]:
        """The networks without Adam's moments or the latent store (which only SAC's replay
        batches read)."""
        opt = plain.without_moments(self.opt.state_dict())
        return {**self.state_dict(), "opt": opt, "store": None}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        if state.get("reader") is not None:  # a Polyak-averaged reader (latent_tau < 1)
            self.reader.load_state_dict(state["reader"])
        self.dn.load_state_dict(state["dn"])
        self.opt.load_state_dict(state["opt"])
        self.gen.set_state(state["gen"])
        self.version = state["version"]
        self.rounds = state["rounds"]
        store = state["store"]
        self._store = None if store is None else LatentStore.from_state(store)
        self.model.eval()
