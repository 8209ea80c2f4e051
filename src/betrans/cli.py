"""The ``betrans`` command: train one robot, play a demo of co-pass."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from typing import Any

from betrans.agents.sac import SACConfig
from betrans.envs.config import PRESETS


def _kv(text: str) -> tuple[str, Any]:
    """Parse KEY=VALUE with a JSON value when it parses (numbers, true/false, lists)."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def _add_train_parser(sub: argparse._SubParsersAction) -> None:
    from betrans.latents import methods
    from betrans.training import SCHEDULES, TrainConfig

    d = TrainConfig()
    p = sub.add_parser(
        "train",
        help="train one robot and write its run folder",
        description=(
            "Train one robot (discrete SAC conditioned on the method's latent) on co-pass, "
            "evaluating it on held-out humans as it goes. Writes OUT/<preset>-<method>-s<seed>/ "
            "with config.json, metrics.csv, returns.npz, TensorBoard events (tb/), "
            "checkpoint.pt and a DONE marker. Rerunning the same command resumes an "
            "interrupted run and skips a finished one."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--method", default=d.method, choices=methods(), help="how the robot knows its partner"
    )
    p.add_argument("--preset", default=d.preset, choices=sorted(PRESETS), help="paper experiment")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the run")
    p.add_argument("--steps", type=int, default=d.steps, help="environment steps to train")
    p.add_argument("--out", default="runs", help="folder that receives the run folder")
    p.add_argument("--travel-steps", type=int, default=d.travel_steps, help="N, 1..20")
    p.add_argument("--n-targets", type=int, default=d.n_targets, help="K, 3..40")
    p.add_argument("--num-envs", type=int, default=d.num_envs, help="parallel environments")
    p.add_argument(
        "--learning-starts", type=int, default=d.learning_starts, help="random steps first"
    )
    p.add_argument(
        "--schedule",
        default=d.schedule,
        choices=sorted(SCHEDULES),
        help="step: 1 SAC update per 4 env steps (CleanRL); paper: 5 per 1000",
    )
    p.add_argument(
        "--eval-every", type=int, default=d.eval_every, help="env steps between evaluations"
    )
    p.add_argument(
        "--eval-envs", type=int, default=d.eval_envs, help="held-out humans per evaluation"
    )
    p.add_argument(
        "--eval-episodes", type=int, default=d.eval_episodes, help="episodes per held-out human"
    )
    p.add_argument(
        "--buffer-size", type=int, default=d.buffer_size, help="replay capacity (transitions)"
    )
    p.add_argument("--threads", type=int, default=d.threads, help="torch threads")
    p.add_argument(
        "--latent",
        choices=["continuous", "discrete"],
        default=None,
        help="BeTrans latent kind (shorthand for --latent-opt kind=...)",
    )
    p.add_argument(
        "--env",
        type=_kv,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="co-pass option, e.g. obs_noise=1 passes=3 ball_observed=false",
    )
    p.add_argument(
        "--sac",
        type=_kv,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="SAC option: " + ", ".join(f.name for f in fields(SACConfig)),
    )
    p.add_argument(
        "--latent-opt",
        type=_kv,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="option of the method's latent source (see docs/methods.md)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    from betrans.training import TrainConfig, train

    latent = dict(args.latent_opt)
    if args.latent:
        latent["kind"] = args.latent
    sac_fields = {f.name for f in fields(SACConfig)}
    bad = [k for k, _ in args.sac if k not in sac_fields]
    if bad:
        raise ValueError(f"unknown --sac option(s) {bad}; valid: {sorted(sac_fields)}")
    cfg = TrainConfig(
        method=args.method,
        preset=args.preset,
        seed=args.seed,
        steps=args.steps,
        travel_steps=args.travel_steps,
        n_targets=args.n_targets,
        env=dict(args.env),
        num_envs=args.num_envs,
        learning_starts=args.learning_starts,
        schedule=args.schedule,
        buffer_size=args.buffer_size,
        eval_every=args.eval_every,
        eval_envs=args.eval_envs,
        eval_episodes=args.eval_episodes,
        threads=args.threads,
        sac=SACConfig(**dict(args.sac)),
        latent=latent,
    )
    run_dir = train(cfg, args.out, progress=not args.no_progress)
    final = json.loads((run_dir / "DONE").read_text())
    print(
        f"{run_dir}: held-out return {final['eval_return']:.3f} "
        f"(hit rate {final['eval_hit_rate']:.3f}) after {final['env_step']} env steps"
    )
    return 0


def _add_demo_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="play co-pass with scripted robots and print hit rates")
    p.add_argument("--preset", default="fixed", choices=sorted(PRESETS))
    p.add_argument("--travel-steps", type=int, default=5)
    p.add_argument("--n-targets", type=int, default=15)
    p.add_argument("--episodes", type=int, default=50)
    p.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    from betrans.envs.config import CoPassConfig
    from betrans.robots import ROBOTS, hit_rate

    cfg = CoPassConfig(travel_steps=args.travel_steps, n_targets=args.n_targets, preset=args.preset)
    print(
        f"co-pass preset={cfg.preset} travel_steps={cfg.travel_steps} n_targets={cfg.n_targets} "
        f"(difficulty {cfg.difficulty:.1f}), {cfg.passes} passes per episode"
    )
    for name in ROBOTS:
        print(f"  {name:>8} robot: hit rate {hit_rate(cfg, name, args.episodes):.3f}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="betrans",
        description="BeTrans: robots that collaborate with a non-stationary human (co-pass).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train_parser(sub)
    _add_demo_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as err:
        print(f"betrans: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nbetrans: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
