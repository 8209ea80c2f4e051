"""LILI and RNN-LILI: a latent of the partner inferred from the previous interaction.

LILI (Xie et al., CoRL 2020, "Learning Latent Representations to Influence Multi-Agent
Interaction") models the partner's strategy as a latent that is constant within an
interaction and changes between interactions. Here one interaction is one co-pass episode,
and the partner of an episode is the human of its session:

* an **encoder** reads transitions (s, a, r, s') of the *previous* episode of the same session
  and outputs a diagonal Gaussian q(z | tau_prev) = N(mu, exp(log_std)^2), ``latent_dim`` wide;
* a **decoder** predicts, from (s, a, z) with z ~ q and the episode clock (the one-hot of
  the step within the episode, ``decoder_clock``), the reward and next state of every step
  of the *current* episode (LILI's "dynamics and reward" decoder). The robot can count
  steps; without the clock the decoder cannot tell when a waiting ball will be served (the
  observation is the same each step), and that error, which no z can remove, swamps the
  serve's direction, the part z can help with (``benchmarks/bench_dn_audit.py``);
* loss = reconstruction (squared error, see ``losses``) + ``beta`` * KL(q || N(0, I));
* SAC acts and learns on [observation, mu], mu detached (the paper's Algorithm 1 detaches
  every latent from the RL losses). The latent is held constant within an episode, replaced
  at the boundary, and is the prior mean 0 in the first episode of a session (there is no
  previous interaction with that human).

RNN-LILI (the paper's second baseline, "similar to RILI", Parekh et al. 2022) is the same
class with ``encoder="gru"``: a GRU reads the same transitions one by one, oldest first, and
its last hidden state gives (mu, log_std). Decoder, losses, sampling and conditioning are
shared, so the encoder is the only difference.

Which transitions the encoder reads (``reads``; the encoder needs a fixed-size input, and an
episode has a fixed length T = 2 N P + 1):

* ``"all"`` (default): all T transitions (714 numbers at N = 5, P = 5; the GRU then runs
  T steps). The neutral input: the whole previous interaction, nothing chosen with knowledge
  of the simulated human, as BeTrans reads its history.
* ``"arrivals"``: P + 1 transitions of the previous episode -- its first step
  (index 0: its s' holds the robot's row at the episode's choice moment t = 1) and its P
  arrivals (indices 2N + 2Nj, j = 0..P-1: r is the hit, s' holds the target row the ball came
  to, the robot's row and the hit flag in the ball's x-velocity). These are exactly the
  quantities the simulated human's rule is a function of (preferred row, most-hit row of the
  previous episode, robot row at the choice moment plus an offset; ``betrans.humans.biased``),
  and they fix the MLP input at (P + 1) * 14 = 84 numbers at P = 5 instead of 714, which
  learns from the few hundred episodes a short run has. It was the default until it was
  noticed that it hands LILI knowledge of the human model that BeTrans does not get.

In the long-history experiment the human's rule reads its last ``lf_episodes`` = 10
episodes, so the encoder reads that many previous episodes (``history``, default the game's
``lf_episodes``; 1 elsewhere, LILI's "previous interaction"), concatenated oldest first; the
steps of episodes before the session's start are zeros.

One transition is 14 numbers: s (5), one-hot a (3), r (1), s' (5).

Sizes and schedule (defaults; every one is a ``--latent-opt``): ``latent_dim`` 8, ``hidden``
128 (two hidden layers in the MLP encoder and the decoder; the GRU's hidden size), ``beta``
0.01, Adam ``lr`` 1e-3 (the paper's rate for BeTrans's decoder network), ``batch_size`` 32
(previous, current) episode pairs per gradient step -- each decodes all T steps of the
current episode, 32 * T decoder rows --, ``update_every`` 16 env steps (summed over the
parallel envs; with the "step" SAC schedule that is one LILI step per 4 SAC updates),
``updates_per_round`` 1.

Speed: for acting, the latent is computed once per episode for all environments and cached in
the context. For SAC batches, the latent of a transition depends only on its episode, so
``sac_latents`` encodes only the distinct (episode, env) pairs of a batch, batched, with the
current encoder (no stale cache to refresh after an update); z_next equals z except where the
transition ends an episode, where it is the next episode's latent (whose previous
interaction is that very episode), or 0 when the next episode starts a new session.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from betrans import plain
from betrans.buffers import SequenceBuffer
from betrans.checks import check_int, is_real
from betrans.devices import to
from betrans.latents.base import LatentSource
from betrans.latents.gaussian import LOG_STD_MAX, LOG_STD_MIN, gaussian_kl
from betrans.options import coerce_all, option_table

READS = ("arrivals", "all")
ENCODERS = ("mlp", "gru")


def _mlp(n_in: int, hidden: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(n_in, hidden),
        nn.ReLU(),
        nn.Linear(hidden, hidden),
        nn.ReLU(),
        nn.Linear(hidden, n_out),
    )


class LILINet(nn.Module):
    """Encoder (MLP over the flattened transitions, or GRU over them) and decoder."""

    def __init__(
        self,
        step_dim: int,
        length: int,
        obs_dim: int,
        n_actions: int,
        latent_dim: int,
        hidden: int,
        encoder: str,
        clock: int = 0,
    ):
        super().__init__()
        self.kind, self.latent_dim = encoder, latent_dim
        if encoder == "mlp":
            self.encoder = _mlp(step_dim * length, hidden, 2 * latent_dim)
        else:
            self.gru = nn.GRU(step_dim, hidden, batch_first=True)
            self.head = nn.Linear(hidden, 2 * latent_dim)
        self.decoder = _mlp(obs_dim + n_actions + clock + latent_dim, hidden, 1 + obs_dim)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Transitions (n, L, step_dim) -> mean and log-std (n, latent_dim)."""
        if self.kind == "mlp":
            out = self.encoder(x.flatten(1))
        else:
            _, h = self.gru(x)
            out = self.head(h[-1])
        mu, log_std = out.chunk(2, dim=-1)
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def decode(self, sa: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """[s, one-hot a, one-hot clock] (..., obs + act + clock) and z (..., latent) ->
        [r, s'] (..., 1 + obs)."""
        return self.decoder(torch.cat([sa, z], dim=-1))


@dataclass
class LILIConfig:
    """Options of LILI and RNN-LILI (``--latent-opt name=value``; see the module doc)."""

    latent_dim: int = 8
    """Width of the latent z."""
    hidden: int = 128
    """Width of the MLP encoder's and the decoder's two hidden layers; the GRU's hidden size."""
    beta: float = 0.01
    """Weight of KL(q(z | tau_prev) || N(0, I)) in the loss."""
    lr: float = 1e-3
    """Adam learning rate (the paper's rate for BeTrans's decoder network)."""
    batch_size: int = 32
    """(previous, current) episode pairs per gradient step."""
    update_every: int = 16
    """Env steps (summed over the parallel envs) between training rounds."""
    updates_per_round: int = 1
    """Gradient steps per round."""
    reads: str = "all"
    """Transitions of the previous episode the encoder reads: "all" (neutral: what BeTrans
    sees too) or "arrivals" (hand-picked: what the simulated human's rule depends on)."""
    encoder: str | None = None
    """"mlp" (LILI) or "gru" (RNN-LILI); None: the method's own."""
    decoder_clock: bool = True
    """The decoder also reads the episode clock (one-hot of the step within the episode).
    False: (s, a, z) alone, LILI's decoder as first implemented here."""
    history: int | None = None
    """Previous episodes the encoder reads, oldest first. None: the history the simulated
    human's rule reads (``lf_episodes``: 1 in experiments 1-3, LILI's "previous interaction";
    10 in experiment 4). Episodes before the session's start are zeros."""

    def validate(self) -> None:
        """ValueError naming the first option out of its range."""
        if self.encoder is not None and self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {ENCODERS}, got {self.encoder!r}")
        if self.reads not in READS:
            raise ValueError(f"reads must be one of {READS}, got {self.reads!r}")
        for key in ("latent_dim", "hidden", "batch_size", "update_every", "updates_per_round"):
            check_int(f"LILI option {key}", getattr(self, key), 1)
        if not isinstance(self.decoder_clock, bool):
            raise ValueError(f"LILI option decoder_clock must be true or false, got "
                             f"{self.decoder_clock!r}")  # fmt: skip
        if self.history is not None:
            check_int("LILI option history", self.history, 1, 1000)
        if not is_real(self.beta) or not self.beta >= 0:
            raise ValueError(f"LILI option beta must be a finite number >= 0, got {self.beta!r}")
        if not is_real(self.lr) or not self.lr > 0:
            raise ValueError(f"LILI option lr must be a finite number > 0, got {self.lr!r}")


class LILILatent(LatentSource):
    """LILI (``encoder="mlp"``) and, with ``encoder="gru"``, RNN-LILI. See the module doc."""

    name = "lili"
    default_encoder = "mlp"

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        env_cfg: Any,
        seed: int = 0,
        **options: Any,
    ):
        super().__init__(obs_dim, n_actions, env_cfg, seed=seed)
        c = LILIConfig(**coerce_all(option_table(LILIConfig), options, "LILI option(s)"))
        c.validate()
        latent_dim, hidden, beta, lr = c.latent_dim, c.hidden, c.beta, c.lr
        batch_size, update_every, updates_per_round = (
            c.batch_size,
            c.update_every,
            c.updates_per_round,
        )
        reads, encoder = c.reads, c.encoder or self.default_encoder
        self.latent_dim, self.hidden, self.encoder_kind, self.reads = (
            latent_dim,
            hidden,
            encoder,
            reads,
        )
        self.beta, self.lr, self.batch_size = float(beta), float(lr), batch_size
        self.update_every, self.updates_per_round = update_every, updates_per_round
        n, p = env_cfg.travel_steps, env_cfg.passes
        self.T = env_cfg.episode_steps
        self.session_episodes = env_cfg.session_episodes
        self.history = c.history or env_cfg.lf_episodes
        if reads == "arrivals":
            one = np.array([0] + [2 * n + 2 * n * j for j in range(p)])
        else:
            one = np.arange(self.T)
        # offsets from the current episode's origin of what the encoder reads, oldest first
        back = np.arange(self.history, 0, -1)[:, None] * self.T  # (history, 1)
        self.read_index = (one[None, :] - back).reshape(-1)
        self.step_dim = 2 * obs_dim + n_actions + 1
        self.clock = self.T if c.decoder_clock else 0
        with torch.random.fork_rng():  # initial weights from the seed; global RNG untouched
            torch.manual_seed(seed)
            self.net = LILINet(
                self.step_dim,
                len(self.read_index),
                obs_dim,
                n_actions,
                latent_dim,
                hidden,
                encoder,
                clock=self.clock,
            )
        self.opt = torch.optim.Adam(self.net.parameters(), lr=self.lr)
        self.gen = torch.Generator().manual_seed(seed + 1)  # reparameterisation noise

    @property
    def dim(self) -> int:
        return self.latent_dim

    def networks(self) -> list[torch.nn.Module]:
        return [self.net]

    # ------------------------------------------------------------------ encoder inputs
    def _prev(
        self, buffer: SequenceBuffer, origin: np.ndarray, session: np.ndarray, env: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Encoder inputs (n, L, 14) of the ``history`` episodes before those starting at
        ``origin``, oldest first.

        ``valid`` (n,) is False where there is no previous episode of the same session in
        the buffer (first episode of a session, or already overwritten); its rows are 0, and
        so are the steps of older episodes that are not there.
        """
        start = origin - self.T
        valid = (start >= session) & (start >= buffer.oldest)
        g = origin[:, None] + self.read_index[None, :]  # (n, L)
        there = (g >= session[:, None]) & (g >= buffer.oldest)
        g = np.where(there, g, buffer.oldest)
        s, e = buffer.slot(g), np.broadcast_to(env[:, None], g.shape)
        x = np.concatenate(
            [
                buffer.obs[s, e],
                np.eye(self.n_actions, dtype=np.float32)[buffer.action[s, e]],
                buffer.reward[s, e][..., None],
                buffer.next_obs[s, e],
            ],
            axis=-1,
        )
        x[~there] = 0.0
        return x, valid

    def encoder_inputs(
        self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """What the encoder reads for stored transitions (g, env): (n, L, 14) and valid (n,)."""
        g, env = np.asarray(g), np.asarray(env)
        s = buffer.slot(g)
        return self._prev(buffer, buffer.episode_origin[s, env], buffer.session_origin[s, env], env)

    def _latent(self, x: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Posterior means (n, dim), 0 (the prior mean) where not ``valid``."""
        z = np.zeros((len(valid), self.latent_dim), dtype=np.float32)
        if valid.any():
            with torch.no_grad():
                mu, _ = self.net.encode(to(x[valid], self.device))
            z[valid] = mu.cpu().numpy()
        return z

    # ------------------------------------------------------------------ acting
    def new_context(self, buffer: SequenceBuffer) -> dict[str, Any]:
        return {"origin": None, "z": None}

    def act(self, obs: np.ndarray, info: dict, buffer: SequenceBuffer, ctx: Any) -> np.ndarray:
        origin = np.asarray(buffer.current_episode_origin).copy()
        if ctx["origin"] is None or not np.array_equal(ctx["origin"], origin):
            env = np.arange(buffer.num_envs)
            x, valid = self._prev(buffer, origin, buffer.current_session_origin, env)
            ctx["origin"], ctx["z"] = origin, self._latent(x, valid)
        return ctx["z"]

    # ------------------------------------------------------------------ SAC batches
    def sac_latents(
        self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor]:
        g, env = np.asarray(g), np.asarray(env)
        s = buffer.slot(g)
        origin, session = buffer.episode_origin[s, env], buffer.session_origin[s, env]
        done = buffer.done[s, env]
        # the next episode's latent reads this episode; none when a new session follows
        index = (origin - session) // self.T
        next_same = done & (index + 1 < self.session_episodes)
        # one key per episode whose latent is needed: (origin of the episode, env)
        o_all = np.concatenate([origin, np.where(next_same, origin + self.T, origin)])
        s_all = np.concatenate([session, session])
        e_all = np.concatenate([env, env])
        _, first, inverse = np.unique(
            o_all * buffer.num_envs + e_all, return_index=True, return_inverse=True
        )
        x, valid = self._prev(buffer, o_all[first], s_all[first], e_all[first])
        z_all = self._latent(x, valid)[inverse.reshape(-1)]
        n = len(g)
        z, z_next = z_all[:n], z_all[n:].copy()
        z_next[done & ~next_same] = 0.0
        return torch.from_numpy(z), torch.from_numpy(z_next)

    def late_sac_latents(self, n: int) -> Callable[[], Any]:
        """Late in a run a batch's n transitions lie in ~n distinct episodes, plus the next
        episode of each that ends: that many histories to encode (a short buffer has a few)."""
        rows = n + -(-n // self.T)
        x = np.zeros((rows, len(self.read_index), self.step_dim), dtype=np.float32)
        valid = np.ones(rows, dtype=bool)
        return lambda: self._latent(x, valid)

    # ------------------------------------------------------------------ training
    def sample_pairs(self, buffer: SequenceBuffer, rng: np.random.Generator, n: int) -> dict:
        """Up to ``n`` (previous, current) episode pairs drawn uniformly over stored steps.

        Returns the encoder inputs of the previous episodes and the decoder inputs/targets
        of all T steps of the current episodes (with a mask for steps not yet stored).
        """
        g, env = buffer.sample(rng, 4 * n)
        s = buffer.slot(g)
        origin, session = buffer.episode_origin[s, env], buffer.session_origin[s, env]
        keep = np.flatnonzero((origin - self.T >= session) & (origin - self.T >= buffer.oldest))
        keep = keep[:n]
        origin, session, env = origin[keep], session[keep], env[keep]
        x, _ = self._prev(buffer, origin, session, env)
        gc = origin[:, None] + np.arange(self.T)[None, :]  # (n, T) the current episode
        mask = gc < buffer.total
        sc, ec = (
            buffer.slot(np.minimum(gc, buffer.total - 1)),
            np.broadcast_to(env[:, None], gc.shape),
        )
        parts = [
            buffer.obs[sc, ec],
            np.eye(self.n_actions, dtype=np.float32)[buffer.action[sc, ec]],
        ]
        if self.clock:
            parts.append(
                np.broadcast_to(np.eye(self.T, dtype=np.float32), (len(gc), self.T, self.T))
            )
        sa = np.concatenate(parts, axis=-1)
        target = np.concatenate([buffer.reward[sc, ec][..., None], buffer.next_obs[sc, ec]], -1)
        return {
            "x": to(x, self.device),
            "sa": to(sa, self.device),
            "target": to(target, self.device),
            "mask": to(mask, self.device),
            "true_target": np.where(mask, buffer.target[sc, ec], -1),  # audits only
        }

    def losses(
        self,
        batch: dict,
        beta: float | None = None,
        eps: torch.Tensor | None = None,
        z_override: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """recon: squared error summed over [r, s'] and averaged over stored current-episode
        steps; kl: KL(q || N(0, I)) summed over latent dims, averaged over pairs;
        loss = recon + beta * kl. ``eps`` fixes the reparameterisation noise (tests);
        ``z_override`` (n, T, dim) replaces the sampled latent in the decoder (audits)."""
        beta = self.beta if beta is None else beta
        mu, log_std = self.net.encode(batch["x"])
        if eps is None:
            eps = torch.randn(mu.shape, generator=self.gen).to(mu.device)  # drawn on the CPU
        z = mu + log_std.exp() * eps
        n, t = batch["mask"].shape
        zt = z[:, None, :].expand(n, t, self.latent_dim) if z_override is None else z_override
        pred = self.net.decode(batch["sa"], zt)
        err = ((pred - batch["target"]) ** 2).sum(-1)
        m = batch["mask"].float()
        recon = (err * m).sum() / m.sum().clamp(min=1.0)
        kl = gaussian_kl(mu, log_std).mean()
        return {"loss": recon + beta * kl, "recon": recon, "kl": kl}

    def update(self, buffer: SequenceBuffer, rng: np.random.Generator) -> dict[str, float]:
        out: dict[str, float] = {}
        for _ in range(self.updates_per_round):
            batch = self.sample_pairs(buffer, rng, self.batch_size)
            if len(batch["x"]) == 0:
                return out
            ls = self.losses(batch)
            self.opt.zero_grad()
            ls["loss"].backward()
            self.opt.step()
            out = {f"lili_{k}": float(v.detach()) for k, v in ls.items()}
        return out

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {
            "net": self.net.state_dict(),
            "opt": self.opt.state_dict(),
            "gen": self.gen.get_state(),
        }

    def acting_state(self) -> dict[str, Any]:
        return {**self.state_dict(), "opt": plain.without_moments(self.opt.state_dict())}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])
        self.gen.set_state(state["gen"])


class RNNLILILatent(LILILatent):
    """RNN-LILI: LILI with a GRU encoder over the same transitions (``encoder="gru"``)."""

    name = "rnn-lili"
    default_encoder = "gru"
