"""Speed of the co-pass game on one CPU core.

(a) Microseconds per gymnasium step of ``gym.make("betrans/CoPass-v0")`` (its wrappers
    included) and of ``gym.make("CartPole-v1")``, measured in the same process with the same
    step/reset loop, interleaved over several rounds (median), and their ratio (target <= 1.5).
(b) Steps per second of the native vector env ``CoPassVectorEnv`` at 1, 16, 256 and 4096
    environments, autoreset included (target >= 10M at 4096).

Run: python benchmarks/bench_env.py [--rounds 7] [--steps 20000]
"""

import os

# one core, one BLAS thread: the figures are per core
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import betrans  # noqa: E402, F401  (registers betrans/CoPass-v0)
from betrans.envs import ENV_ID, CoPassVectorEnv  # noqa: E402


def step_loop(env: gym.Env, actions: list[int]) -> float:
    """Seconds per step of ``env`` over ``actions``, resetting when an episode ends."""
    env.reset(seed=0)
    step, reset = env.step, env.reset
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = step(a)
        if terminated or truncated:
            reset()
    return (time.perf_counter() - t0) / len(actions)


def single_env(rounds: int, steps: int) -> tuple[float, float]:
    envs = {"co-pass": gym.make(ENV_ID), "CartPole-v1": gym.make("CartPole-v1")}
    rng = np.random.default_rng(0)
    actions = {k: rng.integers(0, e.action_space.n, steps).tolist() for k, e in envs.items()}
    times: dict[str, list[float]] = {k: [] for k in envs}
    for k, e in envs.items():  # warm-up
        step_loop(e, actions[k][: steps // 10])
    for _ in range(rounds):
        for k, e in envs.items():
            times[k].append(step_loop(e, actions[k]))
    us = {k: statistics.median(v) * 1e6 for k, v in times.items()}
    print(f"(a) gymnasium single-env step, median of {rounds} rounds x {steps} steps")
    for k, e in envs.items():
        print(f"    {k:12s} {us[k]:6.2f} us/step   ({e})")
    ratio = us["co-pass"] / us["CartPole-v1"]
    verdict = "ok" if ratio <= 1.5 else "above target"
    print(f"    ratio co-pass / CartPole = {ratio:.2f}  (target <= 1.5: {verdict})")
    return us["co-pass"], ratio


def vector_env(sizes: tuple[int, ...], env_steps: int, rounds: int = 3) -> dict[int, float]:
    print("(b) CoPassVectorEnv steps/s on one core (autoreset included; default config)")
    out = {}
    for b in sizes:
        venv = CoPassVectorEnv(b)
        venv.reset(seed=0)
        rng = np.random.default_rng(0)
        pool = [rng.integers(0, 3, b) for _ in range(16)]
        n = min(max(200, env_steps // b), 20000)  # a fraction of a second per round
        rates = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            for i in range(n):
                venv.step(pool[i & 15])
            rates.append(n * b / (time.perf_counter() - t0))
        out[b] = statistics.median(rates)
        us = 1e6 * b / out[b]
        print(f"    {b:5d} envs: {out[b] / 1e6:8.3f} M steps/s   ({us:8.1f} us per batch step)")
    verdict = "ok" if out.get(4096, 0) >= 10e6 else "below target"
    if 4096 in out:
        print(f"    at 4096 envs: {out[4096] / 1e6:.1f} M steps/s (target >= 10M: {verdict})")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--steps", type=int, default=20000, help="steps per round in (a)")
    ap.add_argument("--env-steps", type=int, default=4_000_000, help="env steps per size in (b)")
    args = ap.parse_args()
    print(f"numpy {np.__version__}, gymnasium {gym.__version__}, core {os.sched_getaffinity(0)}")
    single_env(args.rounds, args.steps)
    vector_env((1, 16, 256, 4096), args.env_steps)


if __name__ == "__main__":
    main()
