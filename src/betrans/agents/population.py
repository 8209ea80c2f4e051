"""A population of discrete SAC agents (the seeds of one experiment cell) trained together.

``PopulationSAC(members)`` takes M independently initialised ``DiscreteSAC`` agents of the
same sizes and config and stacks every tensor along a leading member axis: twin critics and
their targets ``(M, 2, in, out)`` / ``(M, 2, 1, out)`` and actor biases ``(M, out)`` as
``torch.func.stack_module_state`` stacks them, ``log_alpha`` ``(M,)``, and actor weights
transposed to ``(M, in, out)`` (``torch.bmm`` with a contiguous right operand measured
12-40% faster here than with the transposed nn.Linear layout). Slot ``i`` of a stacked tensor
is member i's solo tensor (transposed for actor weights), so the optimizer states and a
member's checkpoint map one to one.

One update is one backward and one fused Adam step per optimizer for all members. The loss is
the sum over members of each member's solo loss (batch means inside), so member i's gradient
is its solo gradient; Adam and the Polyak target update are elementwise; gradient clipping, if
set, uses each member's own norm. Member i of a population thus follows the run of the solo
agent it was built from, on the same batches, up to float rounding (tests/test_population.py).

The forward passes are batched matmuls (``torch.bmm``): each member's layer is one matrix of a
batch, both critics of all members are one ``(2M, B, in) @ (2M, in, out)``. On this CPU with one
thread that measured faster than ``torch.func.vmap`` over ``functional_call`` of the solo
modules (benchmarks/bench_population.py prints both).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from betrans.agents.sac import (
    LOSS_KEYS,
    OPTIMIZERS,
    Batch,
    DiscreteSAC,
    SACCore,
    autocast,
    check_batch,
    mlp_bmm,
)


def _check_members(members: list[Any]) -> None:
    """Raise a one-line ValueError naming the first reason these cannot form a population."""
    if not members:
        raise ValueError("PopulationSAC needs at least one member, got 0 (M=0)")
    for i, m in enumerate(members):
        if not isinstance(m, DiscreteSAC):
            raise ValueError(f"member {i} is a {type(m).__name__}, not a DiscreteSAC")
    first = members[0]
    cfg0 = asdict(first.cfg)
    for i, m in enumerate(members[1:], start=1):
        for name in ("input_dim", "n_actions"):
            if getattr(m, name) != getattr(first, name):
                raise ValueError(
                    f"member {i} has {name}={getattr(m, name)} but member 0 has "
                    f"{name}={getattr(first, name)}: all members need the same sizes"
                )
        diff = sorted(k for k, v in asdict(m.cfg).items() if cfg0[k] != v)
        if diff:
            raise ValueError(
                f"member {i}'s SACConfig differs from member 0's in {diff}: all members need "
                "the same config"
            )


def _stack(tensors: list[torch.Tensor], transpose: bool) -> torch.Tensor:
    """A new contiguous (M, ...) tensor of the members' tensors (each transposed if asked)."""
    return torch.stack([t.detach().mT if transpose else t.detach() for t in tensors]).contiguous()


def _unstack(t: torch.Tensor, i: int, transpose: bool) -> torch.Tensor:
    """Member i's solo tensor (a copy) of a stacked tensor."""
    return t[i].mT.contiguous() if transpose else t[i].clone()


def _stack_param(
    members: list[DiscreteSAC], module: str, name: str, grad: bool, transpose: bool = False
) -> nn.Parameter:
    tensors = [dict(getattr(m, module).named_parameters())[name] for m in members]
    return nn.Parameter(_stack(tensors, transpose), requires_grad=grad)


class PopulationSAC(SACCore):
    """M discrete SAC agents with every parameter stacked along a leading member axis.

    Inputs carry the member axis first: ``x`` ``(M, B, input_dim)``, actions ``(M, B)`` long,
    rewards and ``terminated`` ``(M, B)`` float; each member gets its own batch.
    """

    def __init__(self, members: Sequence[DiscreteSAC]) -> None:
        super().__init__()
        members = list(members)
        _check_members(members)
        first = members[0]
        self.cfg = copy.deepcopy(first.cfg)
        self.input_dim, self.n_actions = first.input_dim, first.n_actions
        self.n_members = len(members)
        self.target_entropy = first.target_entropy
        self._n_layers = self.cfg.n_hidden_layers + 1
        # parameter names of the solo modules, in their parameters() (= optimizer) order
        self._actor_names = [n for n, _ in first.actor.named_parameters()]
        self._q_names = [n for n, _ in first.q.named_parameters()]
        # actor weights are stored (M, in, out), the transpose of nn.Linear's (out, in)
        self._actor_t = [n.endswith("weight") for n in self._actor_names]

        self.actor_params = nn.ParameterList(
            [
                _stack_param(members, "actor", n, True, t)
                for n, t in zip(self._actor_names, self._actor_t, strict=True)
            ]
        )
        self.q_params = nn.ParameterList(
            [_stack_param(members, "q", n, True) for n in self._q_names]
        )
        self.q_target_params = nn.ParameterList(
            [_stack_param(members, "q_target", n, False) for n in self._q_names]
        )
        self.log_alpha = nn.Parameter(
            torch.stack([m.log_alpha.detach() for m in members]).clone(),
            requires_grad=self.cfg.alpha_autotune,
        )

        self._q_params = list(self.q_params)
        self._q_target_params = list(self.q_target_params)
        self._actor_params = list(self.actor_params)
        self._init_optimizers()
        # per optimizer, which of its parameters are stored transposed
        self._transposed = {
            "q_optimizer": [False] * len(self._q_params),
            "actor_optimizer": self._actor_t,
            "alpha_optimizer": [False],
        }
        for attr in OPTIMIZERS:
            if getattr(self, attr) is not None:
                self._stack_optimizer_state(attr, members)

    # ------------------------------------------------------------------ optimizer state

    def _stack_optimizer_state(self, attr: str, members: list[DiscreteSAC]) -> None:
        """Carry the members' Adam states over (they must all be fresh or all at one step)."""
        states = [getattr(m, attr).state_dict()["state"] for m in members]
        if not any(states):
            return
        opt, tr = getattr(self, attr), self._transposed[attr]
        n_params = len(opt.param_groups[0]["params"])
        for i, s in enumerate(states):
            if sorted(s) != list(range(n_params)):
                raise ValueError(
                    f"member {i}'s {attr} has state for {len(s)} of {n_params} parameters "
                    "while another member's differs: members must all be fresh or all trained"
                )
        steps = [float(s[0]["step"]) for s in states]
        if len(set(steps)) > 1:
            raise ValueError(
                f"the members' {attr} are at different steps {steps}: a population steps all "
                "members together"
            )
        stacked = {
            j: {
                k: (v.clone() if k == "step" else _stack([s[j][k] for s in states], tr[j]))
                for k, v in states[0][j].items()
            }
            for j in range(n_params)
        }
        sd = opt.state_dict()
        opt.load_state_dict({"state": stacked, "param_groups": sd["param_groups"]})

    # ------------------------------------------------------------------ forward passes

    def _logits(self, x: torch.Tensor) -> torch.Tensor:
        """x (M, B, in) -> logits (M, B, A)."""
        p = self.actor_params
        return mlp_bmm(x, [(p[2 * k], p[2 * k + 1].unsqueeze(1)) for k in range(self._n_layers)])

    def _twin_q(self, x: torch.Tensor, target: bool = False) -> torch.Tensor:
        """Twin critics (online or target) of every member: x (M, B, in) -> (M, 2, B, A).

        Both critics of all members are one batch of 2M matrices per layer."""
        params = self._q_target_params if target else self._q_params
        m, b, d = x.shape
        h = x.unsqueeze(1).expand(m, 2, b, d).reshape(2 * m, b, d)
        n = self._n_layers
        layers = [(params[k].flatten(0, 1), params[n + k].flatten(0, 1)) for k in range(n)]
        return mlp_bmm(h, layers).view(m, 2, b, -1)

    # ------------------------------------------------------------------ acting

    def _check_x(self, name: str, x: torch.Tensor) -> None:
        if x.dim() != 3 or x.shape[0] != self.n_members or x.shape[2] != self.input_dim:
            raise ValueError(
                f"{name} must be (M={self.n_members}, B, input_dim={self.input_dim}), "
                f"got {tuple(x.shape)}"
            )

    @torch.no_grad()
    def act(
        self,
        x: torch.Tensor,
        greedy: bool = False,
        generators: Sequence[torch.Generator] | None = None,
    ) -> torch.Tensor:
        """x (M, B, input_dim) -> actions LongTensor (M, B).

        greedy=True takes each member's argmax; otherwise member i samples its categorical
        policy with ``generators[i]``, the draws its solo agent makes with that generator
        (``generators=None``: torch's global generator, one draw for all members)."""
        x = x.to(self.device).float()
        self._check_x("x", x)
        with autocast(self.cfg, x):
            logits = self._logits(x)  # (M, B, A)
        if greedy:
            return logits.argmax(dim=-1).cpu()
        probs = F.softmax(logits, dim=-1).cpu()  # sampled on the CPU, with CPU generators
        if generators is None:
            m, b, a = probs.shape
            return torch.multinomial(probs.reshape(m * b, a), 1).view(m, b)
        if len(generators) != self.n_members:
            raise ValueError(
                f"act needs one generator per member ({self.n_members}), got {len(generators)}"
            )
        return torch.stack(
            [
                torch.multinomial(probs[i], 1, generator=g).squeeze(1)
                for i, g in enumerate(generators)
            ]
        )

    def _per_member(self, t: torch.Tensor) -> torch.Tensor:
        return t.view(self.n_members, 1, 1)  # (M,) -> broadcastable to (M, B, A)

    def _check(self, b: Batch) -> None:
        self._check_x("x", b.x)
        check_batch(b, input_dim=self.input_dim, lead="M, B")

    # ------------------------------------------------------------------ learning

    def _clip(self, params: list[nn.Parameter], max_norm: float) -> None:
        """clip_grad_norm_ of each member's own gradients (its global norm over `params`)."""
        grads = [p.grad for p in params if p.grad is not None]
        if not grads:
            return
        m = self.n_members
        sq = torch.stack([g.reshape(m, -1).square().sum(dim=1) for g in grads])  # (P, M)
        total = sq.sum(dim=0).sqrt()  # (M,)
        coef = (max_norm / (total + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(coef.view((m,) + (1,) * (g.dim() - 1)))

    def update(self, batch: Batch | tuple) -> dict[str, np.ndarray]:
        """One SAC step of every member on its own batch (as DiscreteSAC.update; gradient
        clipping by each member's own norm). Returns each loss and diagnostic as a float64
        array over the members (one host sync)."""
        rows = self._step(self._batch(batch)).to(torch.float64).cpu().numpy()
        return {k: rows[j].copy() for j, k in enumerate(LOSS_KEYS)}

    # ------------------------------------------------------------------ members

    def _index(self, i: int) -> int:
        if not isinstance(i, int) or isinstance(i, bool) or not 0 <= i < self.n_members:
            raise ValueError(f"member index must be an int in 0..{self.n_members - 1}, got {i!r}")
        return i

    def member(self, i: int) -> DiscreteSAC:
        """A solo DiscreteSAC holding member i's current parameters and optimizer states (a
        copy: training it leaves the population alone). Torch's global RNG is untouched."""
        i = self._index(i)
        with torch.random.fork_rng(devices=[]):
            solo = DiscreteSAC(self.input_dim, self.n_actions, copy.deepcopy(self.cfg))
        solo.to(self.device)  # before its optimizers load their states
        no_t = [False] * len(self._q_names)
        pairs = [
            (solo.actor, self._actor_names, self.actor_params, self._actor_t),
            (solo.q, self._q_names, self.q_params, no_t),
            (solo.q_target, self._q_names, self.q_target_params, no_t),
        ]
        with torch.no_grad():
            for module, names, stacked, transposed in pairs:
                own = dict(module.named_parameters())
                for name, p, t in zip(names, stacked, transposed, strict=True):
                    own[name].copy_(p[i].mT if t else p[i])
            solo.log_alpha.copy_(self.log_alpha[i])
        for attr in OPTIMIZERS:
            opt = getattr(self, attr)
            if opt is None:
                continue
            sd, tr = opt.state_dict(), self._transposed[attr]
            state = {
                j: {k: (v.clone() if k == "step" else _unstack(v, i, tr[j])) for k, v in s.items()}
                for j, s in sd["state"].items()
            }
            getattr(solo, attr).load_state_dict(
                {"state": state, "param_groups": copy.deepcopy(sd["param_groups"])}
            )
        return solo

    def member_state(self, i: int) -> dict[str, Any]:
        """Member i's ``DiscreteSAC.full_state()``: what its own run folder's checkpoint holds."""
        return self.member(i).full_state()

    # ------------------------------------------------------------------ checkpointing

    def _meta(self) -> dict[str, Any]:
        return {
            "n_members": self.n_members,
            "input_dim": self.input_dim,
            "n_actions": self.n_actions,
            "cfg": asdict(self.cfg),
        }

    def load_full_state(self, d: dict[str, Any]) -> None:
        """Restore a ``full_state()`` snapshot of a population of the same shape and config."""
        if d["meta"] != self._meta():
            diff = sorted(k for k in self._meta() if d["meta"].get(k) != self._meta()[k])
            raise ValueError(f"full_state is for another population: it differs in {diff}")
        self._load_full(d)
