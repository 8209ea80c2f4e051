"""Discrete-action soft actor-critic conditioned on a latent.

The robot's policy in BeTrans is discrete SAC (Christodoulou 2019) whose input is the
concatenation [observation, latent]; the caller builds that vector (latent already detached),
so this module knows nothing about where the latent comes from.

With a small discrete action set every expectation over actions is taken exactly (sum over
actions weighted by the policy), never by sampling. Hyperparameters follow CleanRL's
``sac_atari.py`` except where the paper fixes them.

Speed: both soft Q critics live in one stacked ensemble (weights shaped (2, in, out)), so one
batched matmul (``torch.bmm``) per layer evaluates both; the target network is another stacked
copy moved towards the online one with a single ``torch._foreach_lerp_``.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from betrans.checks import check_int
from betrans.options import check_fields


@dataclass
class SACConfig:
    """Hyperparameters of discrete SAC (CleanRL ``sac_atari.py`` style, paper learning rates)."""

    hidden: int = 256
    """width of every hidden layer of the actor and of each critic"""
    n_hidden_layers: int = 2
    """number of hidden layers (each `hidden` wide) in the actor and in each critic"""
    gamma: float = 0.99
    """discount factor"""
    tau: float = 0.005
    """soft target update coefficient, applied after every update:
    targ <- (1-tau) targ + tau online"""
    policy_lr: float = 3e-4
    """learning rate of the actor (paper value)"""
    q_lr: float = 3e-4
    """learning rate of the twin critics and of the temperature (paper value)"""
    batch_size: int = 256
    """minibatch size the caller should sample from the replay buffer (not used inside update)"""
    alpha_autotune: bool = True
    """learn the entropy temperature alpha towards the target entropy"""
    alpha_init: float = 1.0
    """initial temperature alpha (stored as log_alpha); the fixed alpha if autotune is off"""
    target_entropy_scale: float = 0.5
    """target entropy = scale * ln(n_actions). CleanRL sac_atari uses 0.89; on co-pass (3 actions)
    that keeps the policy near uniform and the Oracle stalled at ~0.75 hit rate after 30k steps,
    while 0.5 reaches 1.0 by ~25k (docs/training.md; 0.89 is one flag away)"""
    reward_scale: float = 10.0
    """rewards are multiplied by this inside update; with reward 1 the entropy bonus swamped the
    action-value gaps in a measured prototype"""
    grad_clip: float | None = None
    """max global grad norm for the critic and for the actor, clipped separately; None = no
    clipping"""
    adam_eps: float = 1e-4
    """Adam epsilon for all optimizers (CleanRL sac_atari uses 1e-4)"""
    bf16: bool = False
    """matmuls in bfloat16 (torch.autocast; fast on CPUs with AMX and on GPUs), everything else in
    float32. Off by default: it changes the numbers (docs/training.md measures it)"""
    latent_init: str = "zero"
    """how SAC's networks start on a latent: "default" (nn.Linear's init over the whole input) or
    "zero" (drawn as for the observation alone, the latent's input weights zero: built from the
    run's seed (training.build_robot), every method's SAC then starts as the plain SAC of that
    seed and uses a latent only as far as its gradients find it useful)"""

    def validate(self) -> None:
        """Raise ValueError naming the first field of the wrong type or outside its range."""
        check_fields(self)

        def bad(name: str, valid: str) -> ValueError:
            return ValueError(f"SACConfig.{name}={getattr(self, name)!r} is invalid: {valid}")

        check_int("SACConfig.hidden", self.hidden, 1)
        check_int("SACConfig.n_hidden_layers", self.n_hidden_layers, 1)
        if not 0.0 <= self.gamma < 1.0:
            raise bad("gamma", "must be in [0, 1)")
        if not 0.0 < self.tau <= 1.0:
            raise bad("tau", "must be in (0, 1]")
        if not (self.policy_lr > 0.0 and math.isfinite(self.policy_lr)):
            raise bad("policy_lr", "must be finite and > 0")
        if not (self.q_lr > 0.0 and math.isfinite(self.q_lr)):
            raise bad("q_lr", "must be finite and > 0")
        check_int("SACConfig.batch_size", self.batch_size, 1)
        if not (self.alpha_init > 0.0 and math.isfinite(self.alpha_init)):
            raise bad("alpha_init", "must be finite and > 0")
        if not 0.0 <= self.target_entropy_scale <= 1.0:
            raise bad("target_entropy_scale", "must be in [0, 1]")
        if not (self.reward_scale > 0.0 and math.isfinite(self.reward_scale)):
            raise bad("reward_scale", "must be finite and > 0")
        if self.grad_clip is not None and not self.grad_clip > 0.0:
            raise bad("grad_clip", "must be None or > 0")
        if not self.adam_eps > 0.0:
            raise bad("adam_eps", "must be > 0")
        if self.latent_init not in LATENT_INITS:
            raise bad("latent_init", f"must be one of {LATENT_INITS}")


#: the values of SACConfig.latent_init
LATENT_INITS = ("default", "zero")


class StackedMLP(nn.Module):
    """`n_members` independent ReLU MLPs evaluated together with one batched matmul per layer.

    Layer k holds weight (E, in_k, out_k) and bias (E, 1, out_k). Member e computes exactly what
    an nn.Linear stack with weight W[e].T and bias b[e, 0] computes, with nn.Linear's default
    init (kaiming_uniform a=sqrt(5) on the weight == U(-1/sqrt(fan_in), 1/sqrt(fan_in)); same for
    the bias).
    """

    def __init__(self, n_members: int, sizes: list[int]) -> None:
        super().__init__()
        self.n_members = n_members
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / math.sqrt(fan_in)
            w = torch.empty(n_members, fan_in, fan_out).uniform_(-bound, bound)
            b = torch.empty(n_members, 1, fan_out).uniform_(-bound, bound)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, in) shared by all members -> (E, B, out)."""
        h = x.unsqueeze(0).expand(self.n_members, -1, -1)  # (E, B, in), no copy
        return mlp_bmm(h, list(zip(self.weights, self.biases, strict=True)))


def mlp_bmm(h: torch.Tensor, layers: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """A ReLU MLP of batched matmuls: h (E, B, in), layers [(weight (E, in, out), bias
    broadcastable to (E, B, out))] -> (E, B, out) in float32. Under a bfloat16 autocast the
    layers run fused (baddbmm: bias, matmul and output in bfloat16, no cast between layers)."""
    fused = torch.is_autocast_enabled(h.device.type)
    last = len(layers) - 1
    for k, (w, b) in enumerate(layers):
        if fused:
            h = torch.baddbmm(b, h, w)
            h = torch.relu(h) if k < last else h
        else:
            # bmm + in-place bias add measured ~10% faster than baddbmm(b, h, w) in float32
            h = torch.bmm(h, w).add_(b)
            if k < last:
                h = h.relu_()  # in place: bmm's backward needs its inputs, not its output
    return h.float()


#: what an update returns, in this order (DiscreteSAC: floats; PopulationSAC: arrays)
LOSS_KEYS = ("critic_loss", "actor_loss", "alpha_loss", "q_mean", "entropy", "alpha")


class Batch(NamedTuple):
    """A SAC batch: inputs ``x`` and ``x_next`` (..., B, input_dim), actions ``a`` (..., B)
    long, rewards ``r`` and ``terminated`` flags (..., B) float (``terminated`` 0 for a
    time-limit truncation, which still bootstraps). One agent's batch has no leading axes; a
    population's has the member axis first."""

    x: torch.Tensor
    a: torch.Tensor
    r: torch.Tensor
    x_next: torch.Tensor
    terminated: torch.Tensor


def soft_target(
    cfg: SACConfig,
    logits_n: torch.Tensor,
    min_q_targ_n: torch.Tensor,
    alpha: torch.Tensor,
    r: torch.Tensor,
    terminated: torch.Tensor,
) -> torch.Tensor:
    """The soft Bellman target y = scale r + gamma (1 - terminated) V(x') of a batch, V(x') =
    sum_a pi(a|x') (min of the twin target critics - alpha log pi(a|x')): ``logits_n`` and
    ``min_q_targ_n`` (..., B, A), ``alpha`` broadcastable to them, ``r``, ``terminated``
    (..., B). One agent's batch or every member's at once (a leading member axis)."""
    pi_n = F.softmax(logits_n, dim=-1)
    logpi_n = F.log_softmax(logits_n, dim=-1)
    v_n = (pi_n * (min_q_targ_n - alpha * logpi_n)).sum(dim=-1)
    return cfg.reward_scale * r + cfg.gamma * (1.0 - terminated) * v_n


def policy_losses(
    cfg: SACConfig,
    logits: torch.Tensor,
    min_q: torch.Tensor,
    alpha: torch.Tensor,
    log_alpha: torch.Tensor,
    target_entropy: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Discrete SAC's actor loss (Q detached), temperature loss and mean policy entropy,
    each averaged over the batch axis: ``logits``, ``min_q`` (..., B, A); ``alpha`` and
    ``log_alpha`` broadcastable to them. Each result has the leading shape ``...``."""
    pi = F.softmax(logits, dim=-1)
    logpi = F.log_softmax(logits, dim=-1)
    actor = (pi * (alpha * logpi - min_q)).sum(dim=-1).mean(dim=-1)
    pi_d, logpi_d = pi.detach(), logpi.detach()
    entropy = -(pi_d * logpi_d).sum(dim=-1).mean(dim=-1)
    if cfg.alpha_autotune:
        alpha_loss = (pi_d * (-log_alpha * (logpi_d + target_entropy))).sum(dim=-1).mean(dim=-1)
    else:
        alpha_loss = torch.zeros(logits.shape[:-2], dtype=torch.float32, device=logits.device)
    return actor, alpha_loss, entropy


def autocast(cfg: SACConfig, x: torch.Tensor) -> Any:
    """The bfloat16 autocast of ``cfg.bf16`` on ``x``'s device (a no-op context if off)."""
    return torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=cfg.bf16)


def check_batch(batch: Batch, *, input_dim: int, lead: str) -> None:
    """A SAC batch's shapes: ``x`` and ``x_next`` (``lead``..., input_dim), ``a``, ``r`` and
    ``terminated`` shaped like x's leading axes (``lead``: their names, e.g. "B"). A (B, 1)
    reward would otherwise broadcast the critic's target to (B, B) without a word."""
    x = batch.x
    shape = tuple(x.shape[:-1])
    if x.dim() != len(lead.split(",")) + 1 or x.shape[-1] != input_dim:
        raise ValueError(f"x must be ({lead}, input_dim={input_dim}), got {tuple(x.shape)}")
    if tuple(batch.x_next.shape) != tuple(x.shape):
        raise ValueError(
            f"x_next must be shaped like x {tuple(x.shape)}, got {tuple(batch.x_next.shape)}"
        )
    for name in ("a", "r", "terminated"):
        t = getattr(batch, name)
        if tuple(t.shape) != shape:
            raise ValueError(
                f"{name} must be ({lead})={shape} like x's leading axes, got {tuple(t.shape)}"
            )


def _actor_mlp(input_dim: int, hidden: int, n_hidden_layers: int, n_actions: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    d = input_dim
    for _ in range(n_hidden_layers):
        layers += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    layers.append(nn.Linear(d, n_actions))
    return nn.Sequential(*layers)


def _adam(params: list[nn.Parameter], lr: float, eps: float) -> torch.optim.Adam:
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    except (RuntimeError, ValueError):  # fused unsupported for this device/dtype
        return torch.optim.Adam(params, lr=lr, eps=eps, foreach=True)


#: the optimizers of an agent, in the order of its checkpoint
OPTIMIZERS = ("q_optimizer", "actor_optimizer", "alpha_optimizer")


class SACCore(nn.Module):
    """The discrete SAC algorithm, written once for one agent and for a population.

    A subclass owns the parameters and says how to run them: ``_logits(x)`` (..., B, A) and
    ``_twin_q(x, target)`` (..., 2, B, A) in float32, ``_per_member(t)`` (a per-agent tensor
    made broadcastable to (..., B, A)), ``_check(batch)``, ``_clip(params, max_norm)`` and
    ``_meta()``. It sets ``cfg``, ``input_dim``, ``n_actions``, ``target_entropy``,
    ``log_alpha``, the parameter lists ``_q_params``, ``_q_target_params``, ``_actor_params``
    and the three optimizers (``alpha_optimizer`` None when the temperature is fixed). The
    losses, the update and the snapshot are the same for both.
    """

    cfg: SACConfig
    input_dim: int
    n_actions: int
    target_entropy: float
    log_alpha: nn.Parameter
    q_optimizer: torch.optim.Optimizer
    actor_optimizer: torch.optim.Optimizer
    alpha_optimizer: torch.optim.Optimizer | None

    def _init_optimizers(self) -> None:
        """The Adam optimizers of ``_q_params``, ``_actor_params`` and ``log_alpha`` (CleanRL:
        the temperature uses the critic's learning rate)."""
        cfg = self.cfg
        self.q_optimizer = _adam(self._q_params, cfg.q_lr, cfg.adam_eps)
        self.actor_optimizer = _adam(self._actor_params, cfg.policy_lr, cfg.adam_eps)
        self.alpha_optimizer = (
            _adam([self.log_alpha], cfg.q_lr, cfg.adam_eps) if cfg.alpha_autotune else None
        )

    @property
    def alpha(self) -> torch.Tensor:
        """Current temperature(s) exp(log_alpha), detached: shape () or (M,)."""
        return self.log_alpha.detach().exp()

    @property
    def device(self) -> torch.device:
        """Where the agent's networks are (``.to(device)`` moves them)."""
        return self.log_alpha.device

    @torch.no_grad()
    def action_probs(self, x: torch.Tensor) -> torch.Tensor:
        """Policy probabilities (..., B, A), on the agent's device."""
        x = x.to(self.device)
        with autocast(self.cfg, x):
            return F.softmax(self._logits(x.float()), dim=-1)

    def _batch(self, batch: Batch | tuple) -> Batch:
        """``batch`` on the agent's device (inputs, rewards and flags float32), checked."""
        if not isinstance(batch, tuple) or len(batch) != len(Batch._fields):
            got = f"{len(batch)} items" if isinstance(batch, tuple) else type(batch).__name__
            raise ValueError(f"a SAC batch is (x, a, r, x_next, terminated), got {got}")
        x, a, r, x_next, terminated = batch
        x, r, x_next, terminated = (t.to(self.device).float() for t in (x, r, x_next, terminated))
        out = Batch(x, a.to(self.device), r, x_next, terminated)
        self._check(out)
        return out

    # ------------------------------------------------------------------ losses

    def _critic_loss(self, b: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        """Per agent: the sum over the twin critics of the MSE to the soft Bellman target,
        and the mean Q(x, a)."""
        with torch.no_grad():
            logits_n = self._logits(b.x_next)  # (..., B, A)
            q_targ_n = self._twin_q(b.x_next, target=True).amin(dim=-3)  # min over the twins
            alpha = self._per_member(self.alpha)
            y = soft_target(self.cfg, logits_n, q_targ_n, alpha, b.r, b.terminated)  # (..., B)
        q = self._twin_q(b.x)  # (..., 2, B, A)
        index = b.a.long().unsqueeze(-2).unsqueeze(-1).expand(*q.shape[:-1], 1)
        q_a = q.gather(-1, index).squeeze(-1)  # (..., 2, B)
        loss = (q_a - y.unsqueeze(-2)).square().mean(dim=-1).sum(dim=-1)  # qf1 + qf2 losses
        return loss, q_a.detach().mean(dim=(-2, -1))

    def _actor_alpha_losses(
        self, x: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per agent: actor loss (Q detached), temperature loss, mean entropy, alpha used."""
        alpha = self.alpha
        logits = self._logits(x)  # (..., B, A)
        with torch.no_grad():
            min_q = self._twin_q(x).amin(dim=-3)  # (..., B, A)
        a, la = self._per_member(alpha), self._per_member(self.log_alpha)
        losses = policy_losses(self.cfg, logits, min_q, a, la, self.target_entropy)
        return (*losses, alpha)

    def compute_losses(self, batch: Batch | tuple) -> dict[str, torch.Tensor]:
        """Every ``LOSS_KEYS`` value at the current parameters (no step), per agent."""
        b = self._batch(batch)
        with autocast(self.cfg, b.x):
            critic, q_mean = self._critic_loss(b)
            actor, alpha_loss, entropy, alpha = self._actor_alpha_losses(b.x)
        vals = (critic, actor, alpha_loss, q_mean, entropy, alpha)
        return dict(zip(LOSS_KEYS, vals, strict=True))

    # ------------------------------------------------------------------ learning

    def _step(self, b: Batch) -> torch.Tensor:
        """One SAC step: critic step, then actor and temperature steps (the actor sees the
        updated critics, as CleanRL), then the soft target update. The losses are summed
        before backward (a scalar for one agent; a population's members have disjoint
        graphs, so each gets its own gradient); ``_clip`` clips gradients when
        ``grad_clip`` is set. Returns the ``LOSS_KEYS`` values stacked along a first axis,
        detached."""
        cfg = self.cfg
        with autocast(cfg, b.x):
            critic, q_mean = self._critic_loss(b)
        self.q_optimizer.zero_grad(set_to_none=True)
        critic.sum().backward()
        if cfg.grad_clip is not None:
            self._clip(self._q_params, cfg.grad_clip)
        self.q_optimizer.step()

        # actor and alpha losses touch disjoint parameters, so one backward serves both
        with autocast(cfg, b.x):
            actor, alpha_loss, entropy, alpha = self._actor_alpha_losses(b.x)
        self.actor_optimizer.zero_grad(set_to_none=True)
        if self.alpha_optimizer is not None:
            self.alpha_optimizer.zero_grad(set_to_none=True)
            (actor.sum() + alpha_loss.sum()).backward()
        else:
            actor.sum().backward()
        if cfg.grad_clip is not None:
            self._clip(self._actor_params, cfg.grad_clip)
        self.actor_optimizer.step()
        if self.alpha_optimizer is not None:
            self.alpha_optimizer.step()

        with torch.no_grad():
            torch._foreach_lerp_(self._q_target_params, self._q_params, cfg.tau)
        return torch.stack(
            [critic.detach(), actor.detach(), alpha_loss.detach(), q_mean, entropy, alpha]
        )

    # ------------------------------------------------------------------ checkpointing

    def full_state(self) -> dict[str, Any]:
        """Deep-copied snapshot: parameters, targets, log_alpha and every optimizer state."""
        opts = {
            a: None if getattr(self, a) is None else getattr(self, a).state_dict()
            for a in OPTIMIZERS
        }
        return copy.deepcopy({"meta": self._meta(), "model": self.state_dict(), **opts})

    def _load_full(self, d: dict[str, Any]) -> None:
        """Load a checked ``full_state()`` snapshot (a copy: optimizers would otherwise alias
        the snapshot's tensors)."""
        d = copy.deepcopy(d)
        self.load_state_dict(d["model"])
        for attr in OPTIMIZERS:
            if getattr(self, attr) is not None:
                getattr(self, attr).load_state_dict(d[attr])


class DiscreteSAC(SACCore):
    """Discrete SAC: categorical actor, stacked twin soft Q critics, autotuned temperature.

    Input x is the caller-built float32 vector [observation, latent] (B, input_dim); a batch
    is a ``Batch`` without leading axes.
    """

    def __init__(
        self, input_dim: int, n_actions: int, cfg: SACConfig, latent_from: int | None = None
    ) -> None:
        """``latent_from``: the index of the input where the latent begins (after the
        observation), for ``cfg.latent_init``; None: the input holds no latent."""
        super().__init__()
        cfg.validate()
        if input_dim < 1:
            raise ValueError(f"input_dim={input_dim} is invalid: must be >= 1")
        if n_actions < 2:
            raise ValueError(f"n_actions={n_actions} is invalid: must be >= 2")
        self.cfg = cfg
        self.input_dim = input_dim
        self.n_actions = n_actions

        zero = cfg.latent_init == "zero" and latent_from is not None and latent_from < input_dim
        # with latent_init="zero" the networks are drawn for the observation alone (the draws
        # of a plain SAC agent), then the latent's input weights are appended as zeros
        built_dim = latent_from if zero else input_dim
        self.actor = _actor_mlp(built_dim, cfg.hidden, cfg.n_hidden_layers, n_actions)
        sizes = [built_dim] + [cfg.hidden] * cfg.n_hidden_layers + [n_actions]
        self.q = StackedMLP(2, sizes)  # both critics: (2, B, A)
        if zero:
            extra = input_dim - built_dim
            first = self.actor[0]
            wide = nn.Linear(input_dim, cfg.hidden)
            with torch.no_grad():
                wide.weight.copy_(F.pad(first.weight, (0, extra)))  # (out, in): zero columns
                wide.bias.copy_(first.bias)
            self.actor[0] = wide
            w0 = self.q.weights[0]  # (2, in, out): zero rows
            self.q.weights[0] = nn.Parameter(F.pad(w0.detach(), (0, 0, 0, extra)))
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        # temperature; a Parameter even when fixed so that it lives in state_dict
        self.log_alpha = nn.Parameter(
            torch.tensor(math.log(cfg.alpha_init), dtype=torch.float32),
            requires_grad=cfg.alpha_autotune,
        )
        self.target_entropy = cfg.target_entropy_scale * math.log(n_actions)
        self._q_params = list(self.q.parameters())
        self._q_target_params = list(self.q_target.parameters())
        self._actor_params = list(self.actor.parameters())
        self._init_optimizers()

    # ------------------------------------------------------------------ how it runs

    def _logits(self, x: torch.Tensor) -> torch.Tensor:
        return self.actor(x).float()

    def _twin_q(self, x: torch.Tensor, target: bool = False) -> torch.Tensor:
        return (self.q_target if target else self.q)(x).float()

    def _per_member(self, t: torch.Tensor) -> torch.Tensor:
        return t  # one agent: a scalar broadcasts as it is

    def _check(self, b: Batch) -> None:
        check_batch(b, input_dim=self.input_dim, lead="B")

    def _clip(self, params: list[nn.Parameter], max_norm: float) -> None:
        nn.utils.clip_grad_norm_(params, max_norm, foreach=True)

    @torch.no_grad()
    def act(
        self, x: torch.Tensor, greedy: bool = False, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """x (B, input_dim) or (input_dim,) on any device -> actions LongTensor (B,) or (),
        on the CPU.

        greedy=True takes the argmax of the logits (evaluation); otherwise samples the categorical
        policy with `generator` (a CPU generator: deterministic for a seeded one, the same
        draws on every device).
        """
        x = x.to(self.device)
        with autocast(self.cfg, x):
            logits = self._logits(x.float())  # (B, A) or (A,)
        if greedy:
            return logits.argmax(dim=-1).cpu()
        probs = F.softmax(logits, dim=-1).cpu()
        if probs.dim() == 1:
            return torch.multinomial(probs, 1, generator=generator).squeeze(0)
        return torch.multinomial(probs, 1, generator=generator).squeeze(1)

    def update(self, batch: Batch | tuple) -> dict[str, float]:
        """One SAC step on a batch on any device. Returns the losses and diagnostics of
        compute_losses as floats (one host sync)."""
        vals = self._step(self._batch(batch)).tolist()
        return dict(zip(LOSS_KEYS, vals, strict=True))

    # ------------------------------------------------------------------ checkpointing

    def _meta(self) -> dict[str, Any]:
        return {"input_dim": self.input_dim, "n_actions": self.n_actions, "cfg": asdict(self.cfg)}

    def acting_state(self) -> dict[str, Any]:
        """What a robot that only acts ships: the actor's weights (no critics, targets,
        temperature or optimizers). ``load_full_state`` restores it into the actor alone;
        such an agent acts, it does not train."""
        return copy.deepcopy({"meta": self._meta(), "actor": self.actor.state_dict()})

    def load_full_state(self, d: dict[str, Any]) -> None:
        """Restore a full_state() snapshot into this agent (same input_dim, n_actions, nets),
        or an ``acting_state()`` into its actor."""
        meta = d["meta"]
        if (meta["input_dim"], meta["n_actions"]) != (self.input_dim, self.n_actions):
            raise ValueError(
                f"full_state is for input_dim={meta['input_dim']}, n_actions={meta['n_actions']}; "
                f"this agent has input_dim={self.input_dim}, n_actions={self.n_actions}"
            )
        if "model" not in d and "actor" in d:  # an exported robot: the actor alone
            self.actor.load_state_dict(copy.deepcopy(d["actor"]))
            return
        if (d["alpha_optimizer"] is None) != (self.alpha_optimizer is None):
            raise ValueError("full_state and this agent disagree on alpha_autotune")
        self._load_full(d)
