"""The dynamics network (DN) of fine-tuning and the latent sample it is fed (Algorithm 1).

The DN forecasts, from s_t, the latent v_t, the robot's action(s) and (by default) the
episode clock, the next H states and rewards (H = 1: the paper's Markovian one-step DN). Its
loss J_DN (``losses.dn_losses``) trains the transformer through the sampled v_t:
reparameterised for the continuous latent, straight-through Gumbel-softmax for the discrete
one. What it reads besides s_t and v_t is ``BeTransConfig.dn_inputs``:

* ``"clock"``: a_t and the one-hot of s_t's step within its episode. The robot can count
  steps, so the clock is given rather than left for v to learn; and no action after a_t,
  since a robot that moves towards the served ball reveals the human's target through them.
  What is left that v can help with is the human's choice.
* ``"first"``: a_t only.
* ``"actions"``: a_t..a_{t+H-1}, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from betrans.envs.core import steps_to_arrival
from betrans.latents.betrans.windows import TrainingWindows


def dn_action_steps(dn_inputs: str, horizon: int) -> int:
    """Actions the DN reads: H for "actions", a_t alone otherwise."""
    return horizon if dn_inputs == "actions" else 1


def dn_clock_size(dn_inputs: str, episode_steps: int) -> int:
    """Width of the DN's clock one-hot: the episode's steps for "clock", else 0."""
    return max(1, episode_steps) if dn_inputs == "clock" else 0


class DynamicsNetwork(nn.Module):
    """MLP 2 x hidden with two heads: (s_t, v_t, actions, clock) -> s_{t+1..t+H}, r_{t+1..t+H}.

    ``action_steps`` one-hot actions (a_t.. onwards) and a ``clock`` one-hot of that width
    (0: none) are read besides s_t and v_t."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        latent_dim: int,
        horizon: int,
        hidden: int,
        action_steps: int | None = None,
        clock: int = 0,
        arrival: bool = False,
    ):
        super().__init__()
        self.obs_dim, self.horizon = obs_dim, horizon
        self.action_steps = horizon if action_steps is None else action_steps
        self.clock = clock
        d_in = obs_dim + latent_dim + self.action_steps * n_actions + clock
        self.trunk = nn.Sequential(
            nn.Linear(d_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()
        )
        self.state_head = nn.Linear(hidden, horizon * obs_dim)
        self.reward_head = nn.Linear(hidden, horizon)
        # the ball's row at its next arrival at the robot's side (dn_forecast "arrival")
        self.arrival_head = nn.Linear(hidden, 1) if arrival else None

    def forward(
        self, s: Tensor, v: Tensor, actions: Tensor, clock: Tensor | None = None
    ) -> tuple[Tensor, ...]:
        """s (..., obs_dim), v (..., latent), actions (..., action_steps, n_actions) one-hot
        (0 if masked), clock (..., clock) one-hot or None; returns s' (..., H, obs_dim) and
        r (..., H), and with the arrival head the ball's row at its next arrival (...)."""
        parts = [s, v, actions.flatten(-2)]
        if self.clock:
            if clock is None:
                raise ValueError("this dynamics network reads the episode clock: pass clock")
            parts.append(clock)
        h = self.trunk(torch.cat(parts, dim=-1))
        s_next = self.state_head(h).unflatten(-1, (self.horizon, self.obs_dim))
        if self.arrival_head is None:
            return s_next, self.reward_head(h)
        return s_next, self.reward_head(h), self.arrival_head(h).squeeze(-1)


@dataclass
class Forecasts:
    """The block steps t of training windows and the H steps each forecasts."""

    idx: Tensor
    """(n, C) index of step t within its window (its s_t token is at 5 * idx)."""
    valid: Tensor
    """(n, C) step t exists (its latent is read)."""
    mask: Tensor
    """(n, C, H) forecast step t+k exists, in t's session, and t is valid."""
    s: Tensor
    """(n, C, obs_dim) the state s_t."""
    actions: Tensor
    """(n, C, A, n_actions) one-hot a_t..a_{t+A-1} (A: the DN's action steps), zero where
    masked."""
    clock: Tensor | None
    """(n, C, clock) one-hot of s_t's step within its episode (capped at clock - 1), or None
    for a DN without the clock."""
    s_next: Tensor
    """(n, C, H, obs_dim) the targets s_{t+1..t+H}."""
    r_next: Tensor
    """(n, C, H) the targets r_{t+1..t+H}."""
    arrival: Tensor | None = None
    """(n, C) the ball's row observed at the next arrival at the robot's side after s_t,
    or None where not asked for."""
    arrival_mask: Tensor | None = None
    """(n, C) that arrival lies in the window, in t's session and episode, and t is valid."""


def forecasts(
    tw: TrainingWindows,
    chunk: int,
    horizon: int,
    n_actions: int,
    device: Any = "cpu",
    action_steps: int | None = None,
    clock: int = 0,
    arrival: tuple[int, int] | None = None,
) -> Forecasts:
    """The DN's inputs and targets for the C block steps of every training window, on
    ``device`` (gathered on the CPU, where the windows are): ``action_steps`` actions (None:
    H) and a clock one-hot ``clock`` wide (0: none). ``arrival`` = (travel steps N, the
    ball-row entry of the state): also the ball's row at each step's next arrival, which
    ends the step from t to t + 1 where t + 1 = 2N + 1 + 2Nj in episode time (j >= 0)."""
    a_steps = horizon if action_steps is None else action_steps
    w = tw.w
    n = len(tw.first)
    idx = torch.from_numpy(tw.first)[:, None] + torch.arange(chunk)[None]  # (n, C)
    rows = torch.arange(n)[:, None]
    mask_all = torch.from_numpy(w.mask)  # (n, 2C+H-1)
    valid = mask_all[rows, idx]
    fidx = idx[..., None] + torch.arange(horizon)  # (n, C, H): steps t..t+H-1 (a, r, s')
    fmask = mask_all[rows[..., None], fidx] & valid[..., None]
    acts = F.one_hot(torch.from_numpy(w.action), n_actions).float()
    aidx, amask = fidx[..., :a_steps], fmask[..., :a_steps]
    tick = None
    if clock:
        t = torch.from_numpy(w.clock)[rows, idx].clamp(0, clock - 1)
        tick = F.one_hot(t, clock).float() * valid[..., None]
    f = Forecasts(
        idx=idx,
        valid=valid,
        mask=fmask,
        s=torch.from_numpy(w.obs)[rows, idx],
        actions=acts[rows[..., None], aidx] * amask[..., None],
        clock=tick,
        s_next=torch.from_numpy(w.next_obs)[rows[..., None], fidx],
        r_next=torch.from_numpy(w.reward)[rows[..., None], fidx],
    )
    if arrival is not None:
        f.arrival, f.arrival_mask = _next_arrival(w, idx, valid, *arrival)
    return Forecasts(**{k: None if v is None else v.to(device) for k, v in vars(f).items()})


def _next_arrival(w: Any, idx: Tensor, valid: Tensor, n: int, row: int) -> tuple[Tensor, Tensor]:
    """The ball's row (entry ``row`` of s') at the next arrival after each block step ``idx``
    of windows ``w`` (N = ``n``), and where it is known: in the window, in the same session
    and episode (the clock runs on unbroken to it) and at a valid step."""
    clock = torch.from_numpy(w.clock)
    mask_all = torch.from_numpy(w.mask)
    rows = torch.arange(len(idx))[:, None]
    c = clock[rows, idx]
    ahead = torch.from_numpy(steps_to_arrival(c.numpy(), n))
    j = idx + ahead
    inside = j < clock.shape[1]
    j = j.clamp(max=clock.shape[1] - 1)
    known = valid & inside & mask_all[rows, j] & (clock[rows, j] == c + ahead)
    landed = torch.from_numpy(w.next_obs)[rows, j, row]
    return torch.where(known, landed, torch.zeros_like(landed)), known


def gaussian_sample(mean: Tensor, log_std: Tensor, gen: torch.Generator) -> Tensor:
    """Reparameterised v = mean + sigma * eps, eps ~ N(0, I) from ``gen``."""
    eps = torch.randn(mean.shape, generator=gen).to(mean.device)  # drawn on the CPU
    return mean + log_std.exp() * eps


def gumbel_straight_through(logits: Tensor, tau: float, gen: torch.Generator) -> Tensor:
    """Straight-through Gumbel-softmax: the one-hot of the argmax forward, the softmax's
    gradient backward (Jang et al.), Gumbel noise from ``gen``."""
    u = torch.rand(logits.shape, generator=gen).clamp(1e-10, 1 - 1e-7).to(logits.device)
    g = -torch.log(-torch.log(u))
    soft = F.softmax((logits + g) / tau, dim=-1)
    hard = F.one_hot(soft.argmax(-1), logits.shape[-1]).float()
    return hard - soft.detach() + soft
