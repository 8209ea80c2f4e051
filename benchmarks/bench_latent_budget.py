"""The representation budget: what BeTrans's latent knows of the human after U fine-tuning
updates, at the `paper` profile's transformer.

A BeTrans source with the `paper` profile's settings (n_embd 64, 4 heads, 2 layers, 110
pre-training updates on 10,000 random steps) is pre-trained as in a run, then fine-tuned with
J_DN alone (``updates`` batches of 32 windows) on a behaviour robot's play with the training
humans (the stay robot, which follows the served ball, moving at random with probability
``--eps``). After each budget in ``--budgets`` the probe of ``betrans.analysis.probe`` plays
the same behaviour robot with held-out humans and scores, per phase, the MLP probe's gain of
[s, v] over [s] for the next target, for the fine-tuned latent and for the same source as
initialised (the untrained-encoder control), beside the gain of [s, previous target] (the
trivial rule's information) and the episode clock decoded from v.

Both windows: the one derived from the human's history (``chunk`` = lf_episodes x episode
steps, 51 steps at the default co-pass) and the paper's 125-token block (``chunk=12``, 25
steps: ``block_size=125`` in the paper's five-token layout, 25 with one token per step, the
`paper` profile's). The training gain ([s, v] over [s, v untrained], with its 95% interval
over the scored sessions) is what fine-tuning added to the latent. ``--variant "KEY=VALUE ..."``
adds a row set with those BeTrans options changed (e.g. ``pretrain_dn=false``,
``log_std_init=null``, ``"kind=discrete gumbel_tau=0.5"``).

Run: python benchmarks/bench_latent_budget.py [--presets fixed changing]
     [--budgets 0 125 250 500 1000] [--windows derived paper] [--variant KEY=VALUE ...]
"""

import argparse
import time

import numpy as np
import torch

from betrans.analysis import probe
from betrans.envs.config import CoPassConfig
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.experiments.presets import PAPER
from betrans.latents.betrans import BeTransLatent
from betrans.options import parse_value
from betrans.robots import StayRobot
from betrans.training import collect_robot, pretrain

WINDOWS = {"derived": {}, "paper": {"chunk": 12, "block_size": 125}}
TOKENS = 5  # tokens a step of the paper's layout: its 125-token block is 25 steps


def window_options(name: str, opts: dict) -> dict:
    """The options of a window: the paper's is 25 steps (125 tokens in its layout, 25 with
    one token per step), the derived one the source's default."""
    out = dict(WINDOWS[name])
    if "block_size" in out:
        out["block_size"] = out["block_size"] * opts.get("tokens_per_step", TOKENS) // TOKENS
    return out


PHASES = ("start", "miss", "return", "hit")


def fine_tune(src: BeTransLatent, buffer, rng: np.random.Generator, updates: int) -> float:
    """``updates`` Adam steps of J_DN on windows of ``buffer``; returns the last J_sr."""
    src.model.train()
    j = {"sr": torch.zeros(())}
    for _ in range(updates):
        j = src.dn_losses(src.sample_windows(buffer, rng, src.cfg.batch_size))
        src.opt.zero_grad(set_to_none=True)
        j["total"].backward()
        src.opt.step()
    src.model.eval()
    src.version += 1
    return float(j["sr"].item())


def variant_options(text: str) -> dict:
    """A row set's BeTrans options from ``"KEY=VALUE [KEY=VALUE ...]"`` (values as JSON)."""
    pairs = [kv.split("=", 1) for kv in text.split()]
    if not pairs or any(len(kv) != 2 for kv in pairs):
        raise SystemExit(f"--variant: expected KEY=VALUE [KEY=VALUE ...], got {text!r}")
    return {k: parse_value(v) for k, v in pairs}


def stay_act(cfg: CoPassConfig, eps: float, seed: int):
    robot, rng = StayRobot(cfg, seed), np.random.default_rng(seed)

    def act(obs, z, info):
        a = robot.act(obs, info)
        return np.where(rng.random(len(a)) < eps, rng.integers(0, N_ACTIONS, len(a)), a)

    return act


def cell(v) -> str:
    return "-" if v is None else f"{v:+.2f}"


def ci_cell(row: dict, key: str) -> str:
    """A gain with its interval over the scored sessions: ``+0.05 [-0.02, +0.11]``."""
    ci = row.get(f"{key}_ci")
    return cell(row.get(key)) + ("" if ci is None else f" [{cell(ci[0])}, {cell(ci[1])}]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", nargs="+", default=["fixed", "changing"])
    ap.add_argument("--budgets", nargs="+", type=int, default=[0, 125, 250, 500, 1000])
    ap.add_argument("--windows", nargs="+", default=list(WINDOWS), choices=list(WINDOWS))
    ap.add_argument("--variant", action="append", default=[], metavar="'KEY=VALUE ...'")
    ap.add_argument("--steps", type=int, default=20_000, help="behaviour steps to fine-tune on")
    ap.add_argument("--eps", type=float, default=0.3)
    ap.add_argument("--humans", type=int, default=probe.HUMANS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    variants = [("default", {})] + [(v, variant_options(v)) for v in args.variant]
    base = dict(PAPER.latent["betrans"])
    print(
        f"latent budget: MLP probe gain of [s, v] over [s] (next target), {args.humans} held-out "
        f"humans; behaviour: stay robot, eps {args.eps}; paper-profile BeTrans {base}; "
        f"seed {args.seed}"
    )
    head = " | ".join(f"{p} gain (untrained)" for p in PHASES)
    print(f"| preset | window | variant | updates | J_sr | {head} | training gain start / miss "
          "| [s, previous] start / miss | clock from v | fine-tune s |")  # fmt: skip
    print("|" + "---|" * (9 + len(PHASES)))
    for preset in args.presets:
        cfg = CoPassConfig(preset=preset)
        train = collect_robot(cfg, StayRobot(cfg, args.seed), args.steps, 16, args.seed, args.eps)
        held_cfg = cfg.replace(humans="eval")
        for window in args.windows:
            for name, extra in variants:
                opts = {**base, **extra}
                opts.update(window_options(window, opts))
                src = BeTransLatent(OBS_DIM, N_ACTIONS, cfg, seed=args.seed, **opts)
                untrained = BeTransLatent(OBS_DIM, N_ACTIONS, cfg, seed=args.seed, **opts)
                pretrain(src, cfg)
                rng, done, j_sr, spent = np.random.default_rng(args.seed), 0, float("nan"), 0.0
                for budget in sorted(args.budgets):
                    t0 = time.perf_counter()
                    if budget > done:
                        j_sr = fine_tune(src, train, rng, budget - done)
                    spent += time.perf_counter() - t0
                    done = budget
                    act = stay_act(held_cfg, args.eps, args.seed + 1)
                    data = probe.collect_play(
                        held_cfg, [src, untrained], act, args.humans, probe.EPISODES, probe.SEED
                    )
                    sc = probe.score(data, cfg.n_targets)
                    gains = " | ".join(
                        f"{cell(sc[p]['trained_gain'])} ({cell(sc[p]['untrained_gain'])})"
                        for p in PHASES
                    )
                    prev = " / ".join(cell(sc[p]["previous_gain"]) for p in ("start", "miss"))
                    credit = " / ".join(ci_cell(sc[p], "training_gain") for p in ("start", "miss"))
                    clock = probe.score_clock(data)
                    print(
                        f"| {preset} | {window} | {name} | {budget} | {j_sr:.4f} | {gains} | "
                        f"{credit} | {prev} | {clock['trained']:.2f} "
                        f"(untrained {clock['untrained']:.2f}) | "
                        f"{spent:.0f} |",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
