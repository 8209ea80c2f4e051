"""One member of a BeTrans cell against plain SAC, at the `paper` profile, in one run.

For the same env steps (the profile's 50k by default) this trains plain SAC and BeTrans in
each layout asked for (``--tokens-per-step``: the paper's 5 tokens a step, or 1) in this
process, in turns of ``--every`` env steps (``Trainer.run(until=...)``: the same numbers as
one call), so that every run sees the same state of a shared machine, and prints

* the wall time of each and BeTrans's ratio to SAC's,
* where BeTrans's time goes: pre-training, fine-tuning (J_DN steps), refresh of the stored
  latents, acting (the latent of every live step), SAC updates (their latents included),
  evaluation, and the rest (the game, the buffer),
* the fine-tuning step's matmul FLOP/s as a share of this machine's fp32 ``torch.mm``
  (2048 x 2048), timed in the same run.

Run: python benchmarks/bench_betrans_run.py [--steps 50000] [--preset changing]
     [--tokens-per-step 5 1] [--threads 1] [--param latent.NAME=VALUE ...] [--kernels]
     [--every 1000]
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from timing import fine_tuning_step, matmul_peak_flops, timeit, train_flops

from betrans.experiments.presets import PAPER, make_config
from betrans.training import Trainer, collect_random

PARTS = ("pre-training", "fine-tuning", "refresh", "acting", "SAC updates", "evaluation")


def timed(fn: Callable, spent: dict[str, float], part: str, active: list[str]) -> Callable:
    """``fn`` that adds its own wall time to ``spent[part]``: a part called inside another
    (the refresh after fine-tuning) is taken out of the outer one, and everything inside an
    evaluation stays the evaluation's."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if "evaluation" in active:
            return fn(*args, **kwargs)
        active.append(part)
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            dt = time.perf_counter() - t0
            active.pop()
            spent[part] += dt
            if active:
                spent[active[-1]] -= dt

    return wrapper


def config(method: str, steps: int, preset: str, latent: dict[str, Any]) -> Any:
    over = {"preset": preset, "steps": steps, "latent": latent}
    return make_config(PAPER, method, 0, over, preset)


def instrumented(
    method: str, steps: int, preset: str, latent: dict[str, Any], run_dir: Path
) -> tuple[Trainer, dict[str, float]]:
    """A run's trainer whose parts add their time to the returned dict."""
    spent: dict[str, float] = defaultdict(float)
    active: list[str] = []
    tr = Trainer(config(method, steps, preset, latent), run_dir)
    src = tr.source
    if method == "betrans":
        src.pretrain = timed(src.pretrain, spent, "pre-training", active)
        src.refresh = timed(src.refresh, spent, "refresh", active)
        src.update = timed(src.update, spent, "fine-tuning", active)
        src.act = timed(src.act, spent, "acting", active)
    tr.sac_update = timed(tr.sac_update, spent, "SAC updates", active)
    tr.evaluate_now = timed(tr.evaluate_now, spent, "evaluation", active)
    return tr, spent


def train_interleaved(
    runs: dict[str, tuple[str, dict[str, Any]]], steps: int, preset: str, every: int
) -> dict[str, tuple[float, dict[str, float]]]:
    """Wall time and parts of each run (name -> (method, latent options)), the runs trained
    ``every`` env steps at a time in turn, so that they share the machine's state (a shared
    host's speed drifts over minutes)."""
    with tempfile.TemporaryDirectory() as d:
        trainers = {
            name: instrumented(method, steps, preset, latent, Path(d) / str(i))
            for i, (name, (method, latent)) in enumerate(runs.items())
        }
        wall = dict.fromkeys(runs, 0.0)
        for until in range(every, steps + every, every):
            for name, (tr, _) in trainers.items():
                t0 = time.perf_counter()
                tr.run(progress=False, until=min(until, steps))
                wall[name] += time.perf_counter() - t0
        return {name: (wall[name], dict(spent)) for name, (_, spent) in trainers.items()}


def time_fine_tuning(
    steps: int, preset: str, latent: dict[str, Any], kernels: bool = False
) -> tuple[float, float, dict[str, float]]:
    """Seconds of one fine-tuning step (J_DN forward, backward, Adam on 32 windows), its
    transformer matmul FLOPs and, with ``kernels``, the step's seconds with the trunk under
    ``torch.compile`` (inductor) and under bf16 autocast (and the compile's seconds)."""
    tr = Trainer(config("betrans", steps, preset, latent), Path(tempfile.mkdtemp()))
    src, c = tr.source, tr.source.cfg
    buf = collect_random(tr.cfg.env_config(), 4000, c.pretrain_envs, seed=0)
    rng = np.random.default_rng(0)
    windows = [src.sample_windows(buf, rng, c.batch_size) for _ in range(4)]
    step = fine_tuning_step(src, windows)
    t = timeit(step, 6)
    other: dict[str, float] = {}
    if kernels:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            other["bf16 autocast"] = timeit(step, 6)
        eager = src.model.gpt
        src.model.gpt = torch.compile(eager)
        t0 = time.perf_counter()
        step()
        other["compile (once)"] = time.perf_counter() - t0
        other["torch.compile"] = timeit(step, 6)
        src.model.gpt = eager
    return t, train_flops(src, 2 * c.chunk * c.tokens_per_step, c.batch_size), other


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=PAPER.train["steps"])
    ap.add_argument("--preset", default="changing")
    ap.add_argument("--tokens-per-step", type=int, nargs="+", default=[5, 1])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--every", type=int, default=1000, help="env steps each run trains in its turn")
    ap.add_argument("--param", action="append", default=[], help="latent.NAME=VALUE (JSON)")
    ap.add_argument(
        "--kernels",
        action="store_true",
        help="also time the fine-tuning step under torch.compile and bf16 autocast",
    )
    ap.add_argument("--json", help="also write the figures to this file")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    extra = {}
    for p in args.param:
        k, _, v = p.partition("=")
        extra[k.removeprefix("latent.")] = json.loads(v)
    peak = matmul_peak_flops()
    print(
        f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{args.threads} thread(s); fp32 mm 2048^2: {peak / 1e9:.0f} GFLOP/s; "
        f"{args.steps} env steps of `{args.preset}` at the paper profile"
    )
    runs = {"SAC": ("sac", {})}
    for per_step in args.tokens_per_step:
        latent = {**PAPER.latent["betrans"], "tokens_per_step": per_step, **extra}
        runs[f"BeTrans, {per_step} token(s) a step"] = ("betrans", latent)
    done = train_interleaved(runs, args.steps, args.preset, args.every)
    t_sac, parts_sac = done.pop("SAC")
    print(f"SAC: {t_sac:.1f} s (SAC updates {parts_sac.get('SAC updates', 0):.1f} s)")
    out: dict[str, Any] = {"steps": args.steps, "sac_s": t_sac, "peak_flops": peak}
    for name, (t_bt, parts) in done.items():
        latent = runs[name][1]
        t_ft, flops, other = time_fine_tuning(args.steps, args.preset, latent, args.kernels)
        rest = t_bt - sum(parts.get(k, 0.0) for k in PARTS)
        print(f"{name}: {t_bt:.1f} s = {t_bt / t_sac:.2f}x SAC")
        for k in PARTS:
            v = parts.get(k, 0.0)
            print(f"  {k:13s} {v:7.1f} s  {v / t_bt:5.1%}")
        print(f"  {'the rest':13s} {rest:7.1f} s  {rest / t_bt:5.1%}")
        print(
            f"  fine-tuning step: {t_ft * 1e3:.1f} ms, {flops / t_ft / 1e9:.1f} GFLOP/s = "
            f"{flops / t_ft / peak:.0%} of fp32 mm"
        )
        for k, v in other.items():
            print(f"  fine-tuning step, {k}: {v * 1e3:.1f} ms")
        out[name] = {
            "wall_s": t_bt,
            "ratio": t_bt / t_sac,
            "parts_s": {**parts, "rest": rest},
            "fine_tuning_step_s": t_ft,
            "flop_share": flops / t_ft / peak,
            "fine_tuning_step_other_s": other,
        }
    print(f"fp32 mm 2048^2 at the end: {matmul_peak_flops() / 1e9:.0f} GFLOP/s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
