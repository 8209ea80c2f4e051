"""Does the dynamics network need v to know the human? The audit of BeTrans's DN inputs.

A latent can only learn the human's target through J_DN if a DN *given* the target forecasts
better than one given nothing. For each ``dn_inputs`` layout of ``BeTransConfig`` this trains
a fresh DN (the paper's 2 x 256, Adam at ``dn_lr``) with v fixed to (a) zeros, (b) the one-hot
of the human's true target, (c) the one-hot of the episode clock, on a behaviour robot's play
with the training humans, and prints the held-out J_sr (and its state and reward parts) on
the evaluation humans. A layout passes the audit when (b) is well below (a): then only v can
carry what the target adds, and a clock in v would not help the DN (the clock layout gives it
the clock already).

The behaviour robot follows the served ball (``robots.StayRobot``) and moves at random with
probability ``--eps``: its future actions react to the target, as a learning robot's do.

LILI's decoder (which reads (s, a, z) of every step of the current episode, one step ahead)
gets the same test, with and without the episode clock (``decoder_clock``).

Run: python benchmarks/bench_dn_audit.py [--presets fixed changing] [--updates 1500]
     [--steps 20000] [--eps 0.3] [--seed 0] [--inputs clock ...] [--forecasts state ball]
"""

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F

from betrans.buffers import SequenceBuffer
from betrans.envs.config import CoPassConfig
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.latents.betrans import BeTransLatent
from betrans.latents.betrans.config import DN_FORECASTS, DN_INPUTS
from betrans.latents.lili import LILILatent
from betrans.robots import StayRobot
from betrans.training import collect_robot

ENVS = 16


def behaviour_data(cfg: CoPassConfig, steps: int, eps: float, seed: int) -> SequenceBuffer:
    """``steps`` steps (summed over ``ENVS`` envs) of the eps-noisy stay robot's play."""
    return collect_robot(cfg, StayRobot(cfg, seed), steps, ENVS, seed, eps)


def v_of(src: BeTransLatent, tw, kind: str) -> torch.Tensor:
    """v (n, C, dim) for the block steps of ``tw``: zeros, the target's or the clock's one-hot."""
    idx = tw.first[:, None] + np.arange(src.cfg.chunk)[None]
    rows = np.arange(len(idx))[:, None]
    if kind == "none":
        return torch.zeros(len(idx), src.cfg.chunk, src.dim)
    value = tw.w.target[rows, idx] if kind == "target" else tw.w.clock[rows, idx]
    width = src.dim
    v = F.one_hot(torch.from_numpy(value).clamp(0, width - 1), width).float()
    return v


def audit(src: BeTransLatent, train, held, kind: str, updates: int, seed: int) -> dict:
    torch.manual_seed(seed)
    for m in src.dn.modules():
        if isinstance(m, torch.nn.Linear):
            m.reset_parameters()
    opt = torch.optim.Adam(src.dn.parameters(), lr=src.cfg.dn_lr)
    rng = np.random.default_rng(seed)
    for _ in range(updates):
        tw = src.sample_windows(train, rng, src.cfg.batch_size)
        loss = src.dn_losses(tw, v_of(src, tw, kind))["total"]  # J_sr (+ the arrival's)
        opt.zero_grad()
        loss.backward()
        opt.step()
    rng = np.random.default_rng(seed + 1)
    with torch.no_grad():
        parts = [src.dn_losses(tw, v_of(src, tw, kind)) for tw in
                 (src.sample_windows(held, rng, 256) for _ in range(8))]  # fmt: skip
    return {k: float(np.mean([p[k].item() for p in parts])) for k in parts[0] if k != "kl"}


def audit_lili(cfg, train, held, clock: bool, kind: str, updates: int, seed: int) -> dict:
    """LILI's decoder, trained alone with z = 0 or the one-hot of the true target of each
    step (what an ideal latent would hold); held-out reconstruction error."""
    src = LILILatent(OBS_DIM, N_ACTIONS, cfg, seed=seed, latent_dim=cfg.n_targets,
                     hidden=128, decoder_clock=clock)  # fmt: skip
    opt = torch.optim.Adam(src.net.decoder.parameters(), lr=src.lr)
    rng = np.random.default_rng(seed)

    def z_of(batch):
        t = torch.from_numpy(batch["true_target"])
        z = F.one_hot(t.clamp(min=0), cfg.n_targets).float()
        return z if kind == "target" else torch.zeros_like(z)

    for _ in range(updates):
        b = src.sample_pairs(train, rng, src.batch_size)
        loss = src.losses(b, z_override=z_of(b))["recon"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    rng = np.random.default_rng(seed + 1)
    with torch.no_grad():
        out = [src.losses(b, z_override=z_of(b))["recon"].item()
               for b in (src.sample_pairs(held, rng, 128) for _ in range(8))]  # fmt: skip
    return float(np.mean(out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--presets", nargs="+", default=["fixed", "changing"])
    ap.add_argument("--updates", type=int, default=1500)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--eps", type=float, default=0.3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--inputs", nargs="+", default=list(DN_INPUTS), choices=DN_INPUTS,
                    help="the dn_inputs layouts to audit (default: all)")  # fmt: skip
    ap.add_argument("--forecasts", nargs="+", default=list(DN_FORECASTS), choices=DN_FORECASTS,
                    help="the dn_forecast scores to audit (default: all)")  # fmt: skip
    ap.add_argument("--lili", action=argparse.BooleanOptionalAction, default=True,
                    help="also audit LILI's decoder (default: on)")  # fmt: skip
    ap.add_argument("--dn", action=argparse.BooleanOptionalAction, default=True,
                    help="audit BeTrans's DN layouts (default: on)")  # fmt: skip
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"DN audit: held-out J_DN less its KL (state part, reward part[, arrival part]) after "
        f"{args.updates} updates; "
        f"behaviour: stay robot, eps {args.eps}, {args.steps} steps; seed {args.seed}"
    )
    print("| preset | dn_inputs | dn_forecast | v = 0 | v = true target | v = episode clock | "
          "target gain |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    data = {}
    for preset in args.presets:
        cfg = CoPassConfig(preset=preset)
        train = behaviour_data(cfg, args.steps, args.eps, args.seed)
        held = behaviour_data(cfg.replace(humans="eval"), args.steps // 4, args.eps, args.seed + 9)
        layouts = [(i, f) for i in args.inputs for f in args.forecasts] if args.dn else []
        for dn_inputs, dn_forecast in layouts:
            t0 = time.perf_counter()
            src = BeTransLatent(OBS_DIM, N_ACTIONS, cfg, seed=args.seed, dn_inputs=dn_inputs,
                                dn_forecast=dn_forecast, latent_dim=cfg.episode_steps,
                                n_layer=1, n_embd=16, n_head=1)  # fmt: skip
            res = {k: audit(src, train, held, k, args.updates, args.seed)
                   for k in ("none", "target", "clock")}  # fmt: skip
            cells = [f"{r['total']:.4f} ({r['s']:.4f}, {r['r']:.4f}"
                     + (f", {r['arrival']:.4f})" if "arrival" in r else ")")
                     for r in res.values()]  # fmt: skip
            gain = 1 - res["target"]["total"] / res["none"]["total"]
            print(f"| {preset} | {dn_inputs} | {dn_forecast} | " + " | ".join(cells) +
                  f" | {gain:+.1%} |  ({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
        data[preset] = (cfg, train, held)
    if args.lili:
        print("\nLILI's decoder: held-out reconstruction error (r and s' summed)")
        print("| preset | decoder_clock | z = 0 | z = true target | target gain |")
        print("|---|---|---|---|---|")
        for preset, (cfg, train, held) in data.items():
            for clock in (True, False):
                res = {k: audit_lili(cfg, train, held, clock, k, args.updates, args.seed)
                       for k in ("none", "target")}  # fmt: skip
                gain = 1 - res["target"] / res["none"]
                print(f"| {preset} | {clock} | {res['none']:.4f} | {res['target']:.4f} | "
                      f"{gain:+.1%} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
