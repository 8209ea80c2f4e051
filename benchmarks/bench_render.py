"""Speed of co-pass rendering: milliseconds per RGB frame and per text frame.

Frames of a game with a full trail (the gym env keeps 3N + 1 positions), for the default
field (N=5, K=15) and the largest (N=20, K=40), beside the cost of one env step.

Run: python benchmarks/bench_render.py [--frames 500]
"""

import argparse
import time

from betrans.envs.copass import CoPassEnv


def per_call_ms(fn, reps: int) -> float:
    """Median milliseconds per call over ``reps`` calls (after two warm-up calls)."""
    fn(), fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * sorted(times)[len(times) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=500)
    args = parser.parse_args()
    for n, k in ((5, 15), (20, 40)):
        env = CoPassEnv(render_mode="rgb_array", travel_steps=n, n_targets=k)
        env.reset(seed=0)
        for _ in range(3 * n + 2):  # fill the trail, stay mid-episode
            env.step(1)
        shape = env.render().shape
        rgb = per_call_ms(env.render, args.frames)
        env.render_mode = "ansi"
        text = per_call_ms(env.render, args.frames)
        env.render_mode = None
        env.reset(seed=0)

        def step(env=env):
            if env.step(1)[3]:
                env.reset()

        stepped = per_call_ms(step, args.frames)
        print(
            f"N={n:2d} K={k:2d} frame {shape[1]}x{shape[0]}: rgb {rgb:.3f} ms, "
            f"ansi {text:.3f} ms, env step {stepped:.4f} ms"
        )


if __name__ == "__main__":
    main()
