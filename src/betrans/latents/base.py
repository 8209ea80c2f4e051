"""The latent-source seam: what the SAC agent is conditioned on.

Every method in the paper is one discrete SAC acting and learning on ``[observation,
latent]``; the methods differ only in where the latent comes from:

=========  ===================================================  =======================
method     latent                                               trained on
=========  ===================================================  =======================
sac        nothing (dim 0)                                      --
oracle     one-hot of the human's true target (``info``)        --
lili       MLP VAE over the previous episode's transitions      reconstruction + KL
rnn-lili   the same with a recurrent encoder                    reconstruction + KL
betrans    causal transformer over the steps the human's        pre-training, J_sr (+KL)
           history spans (paper: the last 25)
=========  ===================================================  =======================

A source answers two questions: the latent of the live environments (``act``, once per step
for all of them) and the latents of a batch of stored transitions and of their next states
(``sac_latents``). Latents are detached from the RL losses (paper, Algorithm 1); a source
trains its own networks in ``update`` on its own schedule.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from betrans.buffers import SequenceBuffer


@dataclass(frozen=True)
class PretrainData:
    """What a source asks the trainer to collect before training: ``steps`` random-action
    co-pass steps (summed over ``envs`` parallel environments, training humans), the
    environments reset and the actions drawn with ``seed``."""

    steps: int
    envs: int
    seed: int


class LatentSource:
    """Base class: the source of plain SAC (no latent). Subclasses override what they need."""

    name = "sac"
    #: env steps between two calls of ``update`` (0: never)
    update_every = 0
    #: where the source's networks and their inputs live (``to``); its results cross back to
    #: numpy (``act``) and CPU tensors (``sac_latents``) whatever it is
    device = torch.device("cpu")

    def __init__(self, obs_dim: int, n_actions: int, env_cfg: Any, seed: int = 0, **options: Any):
        if options:
            raise ValueError(f"method {self.name!r} takes no latent options, got {sorted(options)}")
        self.obs_dim, self.n_actions, self.env_cfg, self.seed = obs_dim, n_actions, env_cfg, seed

    @property
    def dim(self) -> int:
        """Size of the latent appended to the observation."""
        return 0

    def networks(self) -> list[torch.nn.Module]:
        """The modules ``to`` moves (a source with networks lists them)."""
        return []

    def to(self, device: torch.device | str) -> LatentSource:
        """Move the source's networks to ``device`` (``betrans.devices``); returns it."""
        self.device = torch.device(device)
        for net in self.networks():
            net.to(self.device)
        return self

    def new_context(self, buffer: SequenceBuffer) -> Any:
        """Per-rollout acting state (e.g. a KV cache); one for training, one per evaluation."""
        return None

    def context_state(self, ctx: Any) -> Any:
        """``ctx`` as arrays, tensors and plain values (``betrans.plain``), for checkpoints;
        the default keeps it as it is (None, or a dict of arrays, as LILI's)."""
        return ctx

    def load_context(self, ctx: Any, state: Any) -> Any:
        """The context that ``context_state`` saved, for a rollout whose fresh context is
        ``ctx`` (made by ``new_context`` for the same buffer)."""
        return state

    def act(self, obs: np.ndarray, info: dict, buffer: SequenceBuffer, ctx: Any) -> np.ndarray:
        """Latents (B, dim) for the live environments, whose last steps are in ``buffer``."""
        return np.zeros((obs.shape[0], self.dim), dtype=np.float32)

    def sac_latents(
        self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Detached latents (n, dim) of stored transitions (g, env) and of their next states,
        as CPU tensors."""
        z = torch.zeros((len(g), self.dim))
        return z, z

    def late_sac_latents(self, n: int) -> Callable[[], Any] | None:
        """A call doing the work of ``sac_latents`` for a batch of ``n`` transitions late in
        a long run, when each lies in another stored episode; ``experiments.estimate`` times
        it, because the few hundred steps it stores to measure do not show that cost. None:
        the work does not grow with what is stored."""
        return None

    def pretrain_data(self) -> PretrainData | None:
        """The random-action data ``pretrain`` wants, collected by the trainer; None: none."""
        return None

    def pretrain(self, buffer: SequenceBuffer, progress: bool = False) -> dict[str, float]:
        """Train before the RL loop starts on the data of ``pretrain_data`` (BeTrans).
        Returns final losses."""
        return {}

    def update(self, buffer: SequenceBuffer, rng: np.random.Generator) -> dict[str, float]:
        """One round of the source's own training. Returns its losses."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        """The source's trained state: tensors, numpy arrays and plain values only (a
        checkpoint stores it through ``betrans.plain`` and loads it with weights_only)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass

    def acting_state(self) -> dict[str, Any]:
        """What acting needs of ``state_dict()`` (``betrans export``; loads with
        ``load_state_dict``): sources with optimizers or caches drop their moments and caches."""
        return self.state_dict()

    def fresh_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """A ``state_dict()`` (of a checkpoint) for a run that trains on with a new, empty
        replay buffer (``TrainConfig.init_from``; loads with ``load_state_dict``): sources
        that cache something of the old buffer drop it; the rest is kept."""
        return state


class NoLatent(LatentSource):
    """Plain SAC: conditioned on nothing."""


class OracleLatent(LatentSource):
    """The Oracle: one-hot of the human's true target, read from ``info`` (zero if unset)."""

    name = "oracle"

    @property
    def dim(self) -> int:
        return self.env_cfg.n_targets

    def _one_hot(self, target: np.ndarray) -> np.ndarray:
        z = np.zeros((len(target), self.dim), dtype=np.float32)
        known = target >= 0
        z[np.nonzero(known)[0], target[known]] = 1.0
        return z

    def act(self, obs: np.ndarray, info: dict, buffer: SequenceBuffer, ctx: Any) -> np.ndarray:
        return self._one_hot(np.asarray(info["target"]))

    def sac_latents(
        self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor]:
        s = buffer.slot(g)
        z = self._one_hot(buffer.target[s, env])
        z_next = self._one_hot(buffer.next_target[s, env])
        return torch.from_numpy(z), torch.from_numpy(z_next)
