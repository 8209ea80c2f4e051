"""Time one PopulationSAC.update against M separate DiscreteSAC.update calls (one thread).

For M = 1, 4, 10 members at batch 64 and 256 (hidden 256, 2 hidden layers, input 5 + 16,
3 actions) it prints milliseconds per update of

- ``bmm``: betrans.agents.population.PopulationSAC (hand-stacked weights, torch.bmm), the one
  kept;
- ``vmap``: the same class with its forward passes done by ``torch.func.vmap`` over
  ``torch.func.functional_call`` of the solo modules (same stacked parameters, losses,
  optimizers and target update, so only the batching mechanism differs);
- ``solo``: M DiscreteSAC agents each doing its own update in turn;
- ``bf16``: the ``bmm`` population with ``SACConfig(bf16=True)`` (bfloat16 autocast: fused
  ``baddbmm`` layers; AMX CPUs run them several times faster than fp32);

the ratio solo / bmm, and the share of a bmm update that is matmul arithmetic: the update's
matmul FLOPs divided by the fp32 matmul FLOP/s of ``timing.matmul_peak_flops`` measured in the
same run, over the measured time. The bf16 matmul peak is printed beside the fp32 one.

The figures need an idle machine (nothing else on its cores): on a loaded one every time is
inflated, unevenly. ``uptime`` before the run tells the load; docs/training.md quotes the run.

    python benchmarks/bench_population.py
"""

from __future__ import annotations

import copy
import dataclasses
import os
import sys

import torch
from torch.func import functional_call, vmap

sys.path.insert(0, os.path.dirname(__file__))
from timing import matmul_peak_flops, timeit  # noqa: E402

from betrans.agents import DiscreteSAC, SACConfig  # noqa: E402
from betrans.agents.population import PopulationSAC  # noqa: E402
from betrans.agents.sac import Batch  # noqa: E402

INPUT_DIM, N_ACTIONS, HIDDEN = 5 + 16, 3, 256
MEMBERS, BATCHES = (1, 4, 10), (64, 256)
REPS = 15


class VmapPopulationSAC(PopulationSAC):
    """PopulationSAC whose actor and critics run as vmap over functional_call of the solo
    modules (the torch.func alternative to the hand-written batched matmuls)."""

    def __init__(self, members: list[DiscreteSAC]) -> None:
        super().__init__(members)
        # templates only: functional_call replaces every parameter, so they hold no data
        self._actor_tmpl = copy.deepcopy(members[0].actor).to("meta")
        self._q_tmpl = copy.deepcopy(members[0].q).to("meta")

    def _logits(self, x: torch.Tensor) -> torch.Tensor:
        params = {  # nn.Linear's (out, in) weights: views of the stacked (M, in, out)
            n: (p.mT if t else p)
            for n, p, t in zip(self._actor_names, self.actor_params, self._actor_t, strict=True)
        }
        return vmap(lambda p, xx: functional_call(self._actor_tmpl, p, (xx,)))(params, x)

    def _twin_q(self, x: torch.Tensor, target: bool = False) -> torch.Tensor:
        params = self._q_target_params if target else self._q_params
        p = dict(zip(self._q_names, params, strict=True))
        return vmap(lambda p, xx: functional_call(self._q_tmpl, p, (xx,)))(p, x)


def update_flops(batch: int, sizes: list[int]) -> float:
    """Matmul FLOPs of one member's DiscreteSAC.update.

    A forward of one MLP costs f = 2 B sum(in*out); its backward 2f less the first layer's
    input gradient (the input needs none). Critic step: actor(x') and both targets(x') without
    grad (f + 2f), both critics(x) forward and backward (2 * 3f - 2 first). Actor step: actor(x)
    forward and backward (3f - first), both critics(x) without grad (2f)."""
    f = 2 * batch * sum(a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))
    first = 2 * batch * sizes[0] * sizes[1]
    return (f + 2 * f) + (6 * f - 2 * first) + (3 * f - first) + 2 * f


def make_members(m: int, cfg: SACConfig) -> list[DiscreteSAC]:
    out = []
    for s in range(m):
        torch.manual_seed(s)
        out.append(DiscreteSAC(INPUT_DIM, N_ACTIONS, cfg))
    return out


def time_update(m: int, batch: int, cfg: SACConfig) -> tuple[float, float, float, float]:
    """Seconds per update of M members: bmm population, vmap population, M solo agents, bmm
    population in bf16."""
    g = torch.Generator().manual_seed(m * 1000 + batch)
    x = torch.randn(m, batch, INPUT_DIM, generator=g)
    a = torch.randint(N_ACTIONS, (m, batch), generator=g)
    r = torch.rand(m, batch, generator=g)
    xn = torch.randn(m, batch, INPUT_DIM, generator=g)
    te = torch.zeros(m, batch)
    pop = PopulationSAC(make_members(m, cfg))
    vpop = VmapPopulationSAC(make_members(m, cfg))
    solos = make_members(m, cfg)
    bf16 = PopulationSAC(make_members(m, dataclasses.replace(cfg, bf16=True)))
    # the two implementations compute the same update
    lb, lv = pop.update(Batch(x, a, r, xn, te)), vpop.update(Batch(x, a, r, xn, te))
    for k in lb:
        assert abs(lb[k] - lv[k]).max() <= 1e-4 * (1 + abs(lb[k]).max()), k

    def solo_round() -> None:
        for i, s in enumerate(solos):
            s.update(Batch(x[i], a[i], r[i], xn[i], te[i]))

    t_bmm = timeit(lambda: pop.update(Batch(x, a, r, xn, te)), REPS, warmup=3)
    t_vmap = timeit(lambda: vpop.update(Batch(x, a, r, xn, te)), REPS, warmup=3)
    t_solo = timeit(solo_round, REPS, warmup=3)
    t_bf16 = timeit(lambda: bf16.update(Batch(x, a, r, xn, te)), REPS, warmup=3)
    return t_bmm, t_vmap, t_solo, t_bf16


def main() -> None:
    torch.set_num_threads(1)
    cfg = SACConfig(hidden=HIDDEN)
    sizes = [INPUT_DIM] + [HIDDEN] * cfg.n_hidden_layers + [N_ACTIONS]
    peak = matmul_peak_flops()
    print(f"fp32 matmul peak (2048^2 torch.mm, 1 thread): {peak / 1e9:.1f} GFLOP/s")
    bf_peak = matmul_peak_flops(dtype=torch.bfloat16)
    print(f"bf16 matmul peak (the same in bfloat16): {bf_peak / 1e9:.1f} GFLOP/s")
    print(f"hidden {HIDDEN}x{cfg.n_hidden_layers}, median of {REPS} updates, ms per update")
    head = f"{'M':>3} {'B':>4} {'bmm':>8} {'vmap':>8} {'solo':>8} {'solo/bmm':>9} {'matmul':>7}"
    head += f" {'bf16':>8} {'bmm/bf16':>9}"
    print(head)
    for batch in BATCHES:
        for m in MEMBERS:
            t_bmm, t_vmap, t_solo, t_bf16 = time_update(m, batch, cfg)
            share = m * update_flops(batch, sizes) / peak / t_bmm
            print(
                f"{m:>3} {batch:>4} {t_bmm * 1e3:>8.2f} {t_vmap * 1e3:>8.2f} {t_solo * 1e3:>8.2f}"
                f" {t_solo / t_bmm:>9.2f} {share:>6.0%} {t_bf16 * 1e3:>8.2f} {t_bmm / t_bf16:>9.2f}"
            )


if __name__ == "__main__":
    main()
