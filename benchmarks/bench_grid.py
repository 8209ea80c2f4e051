"""Grid runner throughput: a small grid with 1 then 2 local workers (runs per hour each).

    python benchmarks/bench_grid.py                 # 8 quick oracle/sac runs, 1 and 2 workers
    python benchmarks/bench_grid.py --runs 12 --steps 3000 --workers 1,2,4
    python benchmarks/bench_grid.py --quick-wall    # time `betrans reproduce --quick`

The runs are short quick-profile runs (tiny co-pass); their length sets the absolute numbers,
the ratio between worker counts is the runner's parallel efficiency on this machine.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from betrans.experiments import expand, run_grid
from betrans.experiments.presets import QUICK


def small_grid(root: Path, runs: int, steps: int | None) -> list:
    specs = expand("fixed", "quick", seeds=runs, root=root, methods=["oracle", "sac"])
    specs = specs[:runs]
    if steps:
        for s in specs:
            s.config.steps = steps
    return specs


def bench_workers(workers: list[int], runs: int, steps: int | None) -> None:
    n = steps or QUICK.train["steps"]
    print(f"grid of {runs} runs (quick oracle/sac, {n} env steps each), local backend")
    base = None
    for w in workers:
        with tempfile.TemporaryDirectory() as tmp:
            specs = small_grid(Path(tmp), runs, steps)
            t0 = time.perf_counter()
            res = run_grid(specs, backend="local", workers=w, progress=False)
            wall = time.perf_counter() - t0
        assert res.ok, res.counts()
        per_hour = runs / wall * 3600
        mean_run = sum(r.wall_s for r in res.runs) / runs
        base = base or per_hour
        print(
            f"  {w} worker(s): {wall:6.1f} s wall, {per_hour:7.0f} runs/hour "
            f"(x{per_hour / base:.2f} of 1 worker; mean run {mean_run:.1f} s)"
        )


def quick_wall(out: str | None, workers: int, backend: str) -> None:
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory()
        out = tmp.name
    cmd = [sys.executable, "-m", "betrans.cli", "reproduce", "--quick", "--out", out]
    cmd += ["--workers", str(workers), "--backend", backend, "--no-progress"]
    print("$", " ".join(cmd), flush=True)
    t0 = time.perf_counter()
    rc = subprocess.call(cmd)
    wall = time.perf_counter() - t0
    print(
        f"betrans reproduce --quick: {wall:.0f} s wall ({wall / 60:.1f} min), exit {rc}, "
        f"{workers} workers, {os.cpu_count()} CPUs"
    )
    if tmp is not None:
        tmp.cleanup()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--steps", type=int, default=None, help="env steps per run (default: quick's)")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--quick-wall", action="store_true", help="time betrans reproduce --quick")
    ap.add_argument("--out", default=None, help="--quick-wall: keep the runs here")
    ap.add_argument("--backend", default="local", choices=["local", "ray"])
    args = ap.parse_args()
    if args.quick_wall:
        quick_wall(args.out, max(int(w) for w in args.workers.split(",")), args.backend)
    else:
        bench_workers([int(w) for w in args.workers.split(",")], args.runs, args.steps)


if __name__ == "__main__":
    main()
