"""Speed of the BeTrans latent source on CPU (paper-default sizes unless told otherwise).

(a) Per env step cost of ``act`` (KV-cache window scheme) for 1, 16 and 64 environments,
    against the plain full-window forward (``encode``) of the same windows.
(b) One fine-tuning step (forward over 32 windows of 2C steps, DN, J_DN backward, Adam)
    and its matmul FLOP/s as a share of a 2048 x 2048 fp32 torch.mm timed in the same run.
(a) and (b) for the window derived from the game (the default: C = 51 at the default co-pass)
and the paper's 25-step window (C = 12, block 125), in the same run.
(c) Wall time of a short BeTrans training run relative to plain SAC over the same env steps
    (pre-training reported apart).

Run: python benchmarks/bench_betrans.py [--threads 1] [--n-layer 2] [--steps 4000]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from timing import fine_tuning_step, matmul_peak_flops, timeit, train_flops

from betrans.buffers import SequenceBuffer
from betrans.envs.config import CoPassConfig
from betrans.envs.copass import CoPassVectorEnv
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.latents.betrans import BeTransLatent
from betrans.training import Rollout, TrainConfig, Trainer, collect_random, pretrain


def bench_act(src: BeTransLatent, env_cfg: CoPassConfig, n_envs: int, steps: int = 48) -> tuple:
    """Seconds per env step (all envs together) of act, and of the full-window forward."""
    buf = SequenceBuffer(steps + 100, n_envs, OBS_DIM)
    ro = Rollout(CoPassVectorEnv(n_envs, config=env_cfg), buf, src, seed=1)
    rng = np.random.default_rng(0)
    for _ in range(30):  # get into a session's second block
        ro.policy_input()
        ro.step(rng.integers(0, N_ACTIONS, size=n_envs))
    t_act = t_full = 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        ro.policy_input()
        t_act += time.perf_counter() - t0
        g = np.full(n_envs, buf.total)
        t0 = time.perf_counter()
        src.encode(buf, g, np.arange(n_envs), buf.current_session_origin, ro.obs)
        t_full += time.perf_counter() - t0
        ro.step(rng.integers(0, N_ACTIONS, size=n_envs))
    return t_act / steps, t_full / steps


def run_trainer(method: str, steps: int, latent: dict) -> float:
    cfg = TrainConfig(
        method=method,
        preset="changing",
        steps=steps,
        learning_starts=min(2000, steps // 2),
        eval_every=10**9,
        eval_envs=1,
        eval_episodes=1,
        latent=latent,
    )
    with tempfile.TemporaryDirectory() as d:
        tr = Trainer(cfg, Path(d))
        t0 = time.perf_counter()
        tr.run(progress=False)
        return time.perf_counter() - t0


def bench_window(src: BeTransLatent, env_cfg: CoPassConfig, peak: float) -> None:
    """(a) and (b) for one window setting."""
    print("(a) latent per env step (all envs together)")
    for n in (1, 16, 64):
        t_act, t_full = bench_act(src, env_cfg, n, steps=max(48, 2 * src.cfg.chunk))
        print(
            f"  {n:3d} envs: act {t_act * 1e3:7.2f} ms  full-window forward "
            f"{t_full * 1e3:7.2f} ms  ({t_full / t_act:4.1f}x)"
        )
    buf = collect_random(env_cfg, 4000, src.cfg.pretrain_envs, seed=0)
    rng = np.random.default_rng(0)
    windows = [src.sample_windows(buf, rng, src.cfg.batch_size) for _ in range(4)]
    step = fine_tuning_step(src, windows)
    t_step = timeit(step, 6)
    L = 2 * src.cfg.chunk * src.cfg.tokens_per_step
    flops = train_flops(src, L, src.cfg.batch_size) / t_step
    print(
        f"(b) fine-tuning step, batch {src.cfg.batch_size} x {L} tokens: "
        f"{t_step * 1e3:.1f} ms, {flops / 1e9:.0f} GFLOP/s = {flops / peak:.0%} of fp32 mm "
        f"({peak / 1e9:.0f} GFLOP/s)"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--n-layer", type=int, default=2)
    ap.add_argument("--steps", type=int, default=4000, help="env steps of (c)")
    ap.add_argument("--pretrain-updates", type=int, default=20, help="for (c)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    env_cfg = CoPassConfig(preset="changing")
    peak = matmul_peak_flops()
    # the window derived from the game (the default) and the paper's 25-step one
    for label, window in [("derived", {}), ("paper", {"chunk": 12, "block_size": 125})]:
        src = BeTransLatent(OBS_DIM, N_ACTIONS, env_cfg, n_layer=args.n_layer, **window)
        print(
            f"BeTrans n_layer={args.n_layer} H={src.cfg.n_embd}, {label} window: chunk "
            f"{src.cfg.chunk}, block_size {src.cfg.block_size}; {args.threads} thread(s)"
        )
        bench_window(src, env_cfg, peak)
    lat = {"n_layer": args.n_layer, "pretrain_updates": args.pretrain_updates}
    t0 = time.perf_counter()
    pretrain(BeTransLatent(OBS_DIM, N_ACTIONS, env_cfg, **lat), env_cfg)
    t_pre = time.perf_counter() - t0
    t_bt = run_trainer("betrans", args.steps, lat) - t_pre
    t_sac = run_trainer("sac", args.steps, {})
    print(
        f"(c) {args.steps} env steps (4 envs, step schedule): SAC {t_sac:.1f} s, BeTrans "
        f"{t_bt:.1f} s ({t_bt / t_sac:.1f}x) + pre-training {t_pre:.1f} s "
        f"({args.pretrain_updates} updates)"
    )


if __name__ == "__main__":
    main()
