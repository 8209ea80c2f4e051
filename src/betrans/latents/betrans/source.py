"""``BeTransLatent``: the behaviour transformer as SAC's latent source (paper, Algorithm 1).

The source owns the transformer and the dynamics network and trains them: ``pretrain`` and
``update`` (fine-tuning with J_DN, then a refresh of the stored latents). Reading the latents
is ``reading.LatentReader``'s: ``act`` (the live latents, through a KV cache that follows the
window scheme), ``sac_latents`` (from the latent store) and ``encode`` (the plain full-window
forward every fast path must equal), which the source passes on.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict
from typing import Any

import numpy as np
import torch
from torch import Tensor

from betrans import plain
from betrans.buffers import SequenceBuffer
from betrans.devices import to
from betrans.envs.core import BALL, BALL_ROW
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
from betrans.latents.betrans.reading import BeTransContext, LatentReader, window_tokens
from betrans.latents.betrans.store import LatentStore
from betrans.latents.betrans.windows import TrainingWindows, as_step_tokens, sample_windows, tokens
from betrans.latents.gpt import BehaviourTransformer, GPTConfig
from betrans.options import coerce_all, option_table

#: the entries of the next states J_sr scores, by ``BeTransConfig.dn_forecast``
FORECAST_ENTRIES = {"state": slice(None), "ball": BALL, "arrival": slice(None)}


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
        self.reading = LatentReader(self.model, c, n_actions)
        self._copy_reader()
        self.dn_action_steps = dn_action_steps(c.dn_inputs, c.horizon)
        self.dn_clock = dn_clock_size(c.dn_inputs, env_cfg.episode_steps)
        # the next arrival's (N, ball-row entry) for the arrival forecast, else None
        self.dn_arrival = (env_cfg.travel_steps, BALL_ROW) if c.dn_forecast == "arrival" else None
        self.dn = DynamicsNetwork(
            obs_dim,
            n_actions,
            c.latent_dim,
            c.horizon,
            c.dn_hidden,
            action_steps=self.dn_action_steps,
            clock=self.dn_clock,
            arrival=self.dn_arrival is not None,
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
        self.rounds = 0

    # ------------------------------------------------------------------ seam
    @property
    def dim(self) -> int:
        return self.cfg.latent_dim

    def networks(self) -> list[torch.nn.Module]:
        return [self.model, self.dn] + ([] if self.reader is self.model else [self.reader])

    @property
    def reader(self) -> BehaviourTransformer:
        """The transformer SAC's latents are read from (``latent_tau`` 1: the fine-tuned one)."""
        return self.reading.model

    @property
    def version(self) -> int:
        """Updates of the transformer so far (a KV cache of an older version is recomputed)."""
        return self.reading.version

    @version.setter
    def version(self, v: int) -> None:
        self.reading.version = v

    def new_context(self, buffer: SequenceBuffer) -> BeTransContext:
        return self.reading.new_context(buffer)

    def context_state(self, ctx: BeTransContext) -> dict[str, Any]:
        return ctx.state_dict()

    def load_context(self, ctx: BeTransContext, state: dict[str, Any]) -> BeTransContext:
        return self.reading.load_context(ctx, state)

    def act(self, obs: np.ndarray, info: dict, buffer: SequenceBuffer, ctx: Any) -> np.ndarray:
        return self.reading.act(obs, buffer, ctx)

    def sac_latents(
        self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray
    ) -> tuple[Tensor, Tensor]:
        return self.reading.sac_latents(buffer, g, env)

    def encode(self, buffer: SequenceBuffer, g: Any, env: Any, origin: Any, state: Any = None):
        """``LatentReader.encode``: the plain full-window forward the fast paths must equal."""
        return self.reading.encode(buffer, g, env, origin, state)

    def next_latent(self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray) -> Tensor:
        return self.reading.next_latent(buffer, g, env)

    def refresh(self, buffer: SequenceBuffer, fraction: float, chunk_windows: int = 64) -> int:
        return self.reading.refresh(buffer, fraction, chunk_windows)

    # ------------------------------------------------------------------ training
    def sample_windows(
        self, buffer: SequenceBuffer, rng: np.random.Generator, n: int
    ) -> TrainingWindows:
        """``n`` training windows of the cache's shape (``windows.sample_windows``)."""
        return sample_windows(buffer, rng, n, self.cfg.chunk, self.cfg.horizon)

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
            arrival=self.dn_arrival,
        )
        kl = torch.zeros((), device=self.device) if c.kind == "continuous" else None
        if v_override is not None:
            v = v_override.to(self.device)
        else:
            h = self.model(
                **window_tokens(tw.w, 2 * c.chunk, self.n_actions, self.device, self.P)
            )  # (n, P * 2C, H)
            rows = torch.arange(len(tw.first), device=self.device)[:, None]
            hs = h[rows, f.idx * self.P]  # (n, C, H) at s_t tokens
            params = self.model.latent_params(hs)
            if c.kind == "continuous":
                v = gaussian_sample(params["mean"], params["log_std"], self.gen)
                kl = losses.latent_kl(params["mean"], params["log_std"], f.valid)
            else:
                v = gumbel_straight_through(params["logits"], c.gumbel_tau, self.gen)
        s_hat, r_hat, *arrival = self.dn(f.s, v, f.actions, f.clock)
        forecast = losses.forecast_losses(
            s_hat, r_hat, f.s_next, f.r_next, f.mask, FORECAST_ENTRIES[c.dn_forecast]
        )
        if arrival:
            forecast["arrival"] = losses.arrival_loss(arrival[0], f.arrival, f.arrival_mask)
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
            self.reading.model = copy.deepcopy(self.model).eval()
            self.reading.model.requires_grad_(False)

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
            "store": None if self.reading.store is None else self.reading.store.state_dict(),
        }

    def acting_state(self) -> dict[str, Any]:
        """The networks without Adam's moments or the latent store (which only SAC's replay
        batches read)."""
        opt = plain.without_moments(self.opt.state_dict())
        return {**self.state_dict(), "opt": opt, "store": None}

    def fresh_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """Without the latent store: it holds latents of the old buffer's steps."""
        return {**state, "store": None}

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
        self.reading.store = None if store is None else LatentStore.from_state(store)
        self.model.eval()
