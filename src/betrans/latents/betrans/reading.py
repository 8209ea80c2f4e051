"""Reading BeTrans's latents: the full-window forward, the live latents through a KV cache,
and the store of the training buffer's latents that SAC's batches read.

``LatentReader`` holds the transformer the latents are read from (the fine-tuned one, or its
Polyak-averaged copy) and answers three questions: ``encode`` (the plain full-window forward
every fast path must equal), ``act`` (the live steps' latents, incrementally through a KV
cache that follows the window scheme; the training rollout's are stored) and
``sac_latents`` / ``refresh`` (the store's latents of sampled steps, re-encoded round robin).
It does not train: the source (``source.BeTransLatent``) moves ``version`` on after each
update, which makes the caches compute afresh.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from betrans.buffers import SequenceBuffer
from betrans.devices import to
from betrans.latents.betrans.config import BeTransConfig
from betrans.latents.betrans.store import LatentStore, next_is_successor
from betrans.latents.betrans.windows import (
    block_start,
    step_tokens,
    steps,
    tokens,
    transition,
    window_start,
)
from betrans.latents.gpt import BehaviourTransformer, KVCache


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


def window_tokens(w: Any, n: int, n_actions: int, device: Any, per_step: int) -> dict[str, Tensor]:
    """The transformer's inputs for the first n full steps of windows ``w``: five tokens a
    step, or one (``per_step`` 1)."""
    if per_step == 1:
        return step_tokens(w, n, n_actions, device)
    return tokens(w, n, n_actions, device)


class LatentReader:
    """The latents SAC sees, read from ``model`` (see the module's docstring)."""

    def __init__(self, model: BehaviourTransformer, cfg: BeTransConfig, n_actions: int) -> None:
        self.model = model
        self.cfg = cfg
        self.n_actions = n_actions
        self.P = cfg.tokens_per_step
        self.version = 0  # moved on by the source after each update of the transformer
        self._record_buffer: SequenceBuffer | None = None
        self.store: LatentStore | None = None

    @property
    def device(self) -> torch.device:
        """Where the transformer the latents are read from is."""
        return self.model.gpt.embed.position.weight.device

    # ------------------------------------------------------------------ contexts
    def new_context(self, buffer: SequenceBuffer) -> BeTransContext:
        """The first buffer a context is made for is the training buffer (the trainer builds
        its rollout first): its latents are recorded into the store."""
        if self._record_buffer is None:
            self._record_buffer = buffer
        return BeTransContext(record=buffer is self._record_buffer)

    def load_context(self, ctx: BeTransContext, state: dict[str, Any]) -> BeTransContext:
        loaded = BeTransContext.from_state(state, self.device)
        if loaded.record != ctx.record:
            raise ValueError("the saved BeTrans context records latents and this one does not")
        return loaded

    def _store_for(self, buffer: SequenceBuffer) -> LatentStore | None:
        """The store of the training buffer (None for any other buffer)."""
        if self._record_buffer is None:
            self._record_buffer = buffer
        if buffer is not self._record_buffer:
            return None
        if self.store is None or not self.store.fits(buffer):
            self.store = LatentStore(buffer.capacity, buffer.num_envs, self.cfg.latent_dim)
        return self.store

    # ------------------------------------------------------------------ reading latents
    def _tokens(self, w: Any, n: int) -> dict[str, Tensor]:
        return window_tokens(w, n, self.n_actions, self.device, self.P)

    def value(self, h: Tensor) -> Tensor:
        """The latent SAC sees, from hidden states at s_t tokens: the Gaussian mean, or the
        one-hot of the argmax (the straight-through sample's value as tau -> 0)."""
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
        obs_dim) or, if None, the stored obs[g]. The reference the fast paths must equal. A
        CPU tensor, on any device."""
        g, env, origin = np.asarray(g), np.asarray(env), np.asarray(origin)
        if len(g) == 0:
            return torch.zeros(0, self.cfg.latent_dim)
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
        self.model.eval()
        h = self.model(**tok)  # (n, 5T+1, H); (n, T+1, H) with one token per step
        at = (to(rows, self.device), to(n_full * self.P, self.device))
        return self.value(h[at]).cpu()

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

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: np.ndarray, buffer: SequenceBuffer, ctx: Any) -> np.ndarray:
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
        model = self.model
        model.eval()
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
                ctx.cache = model.init_cache(B)
            ctx.cache.reset()
            T = G - ws
            if T > 0:  # steps ws..G-1 (five tokens a step: G-1's transition included)
                w = steps(buffer, np.full(B, ws), envs, T, origin)
                model.step(ctx.cache, **self._tokens(w, T))
                if self.P > 1:
                    into = {}
        elif self.P > 1:
            model.step(ctx.cache, **into)
            into = {}
        # with one token per step, G-1's transition goes into s_G's token
        apart = np.zeros(B, dtype=bool)
        if in_window:
            apart = ~next_is_successor(buffer, prevs, envs)
        z_next = None
        if apart.any():  # z_next of G-1 reads the final observation at this position
            s_fin = to(buffer.next_obs[buffer.slot(prev), envs], self.device)
            h = model.step(ctx.cache, states=s_fin[:, None], **into)
            z_next = self.value(h[:, 0])
            ctx.cache.length -= 1
        h = model.step(ctx.cache, states=obs_t[:, None], **into)
        z = self.value(h[:, 0])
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
        """The latents of stored steps (g, env) and of their next states: the store's, any
        it lacks (or all, for another buffer than the training one) encoded afresh."""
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
        self.model.eval()
        for i in range(0, len(blocks), chunk_windows):
            bb, ee, oo = blocks[i : i + chunk_windows].T
            ws = window_start(bb, oo, C)
            w = steps(buffer, ws, ee, 2 * C, oo)
            h = self.model(**self._tokens(w, 2 * C))
            idx = (bb - ws)[:, None] + np.arange(C)[None]  # (n, C)
            rows = np.arange(len(bb))[:, None]
            at = (to(rows, self.device), to(idx * self.P, self.device))
            z = self.value(h[at]).cpu().numpy()  # (n, C, dim)
            g_blk = bb[:, None] + np.arange(C)[None]  # (n, C)
            valid = w.mask[rows, idx]
            e2 = np.broadcast_to(ee[:, None], g_blk.shape)
            gv, ev = g_blk[valid], e2[valid]
            apart = store.put_with_predecessor(buffer, gv, ev, z[valid])
            if apart.any():  # episode and session ends, batched
                self._store_next_apart(store, buffer, gv[apart], ev[apart])
        return len(blocks)
