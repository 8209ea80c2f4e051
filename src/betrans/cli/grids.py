"""Grids of runs: ``betrans reproduce``, ``sweep`` and ``main-job``, with the pre-start
estimate and its confirmation."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import textwrap
from pathlib import Path
from typing import Any

import torch

from betrans import devices, partners
from betrans.analysis import build_report
from betrans.cli.common import add_partner_options, positive, split_list
from betrans.envs.config import PRESETS
from betrans.experiments import estimate as estimates
from betrans.experiments import main_job
from betrans.experiments.grid import POPULATION, run_grid
from betrans.experiments.main_job import MainJob
from betrans.experiments.presets import EXPERIMENTS, PROFILES, expand, experiment_names, seed_list
from betrans.experiments.sweeps import sweep_specs
from betrans.populations import parse_seeds
from betrans.rundir import ERROR, RunFolderError, check_run, steps_done


def _add_grid_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--backend",
        default="local",
        choices=["local", "ray"],
        help="local: a pool of worker processes on this machine; ray: Ray tasks (pip install "
        "'betrans[ray]'), on a private local Ray unless --address is given (default: local)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster to join: 'auto' (the cluster this machine belongs to) or "
        "'ray://HOST:10001' (default: with --backend ray, a private local Ray of --workers CPUs)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="tasks at the same time (default: the number of CPUs; each uses one thread)",
    )
    p.add_argument(
        "--population",
        type=int,
        default=None,
        metavar="M",
        help="train up to M seeds of a cell together as one task, their SAC updates stacked "
        f"(betrans.populations; the same numbers as solo runs, less time; 1: every run on its "
        f"own; default: {POPULATION})",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--dry-run", action="store_true", help="list the runs of the grid and exit (runs nothing)"
    )
    p.add_argument(
        "--device",
        default="cpu",
        help="where every run computes: cpu, cuda, cuda:N or auto (cuda where torch sees a GPU, "
        "else cpu); with --backend ray each task then asks Ray for one GPU (betrans.devices; "
        "default: cpu)",
    )
    add_partner_options(p, "every run trains and is evaluated against")


def _grid_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The TrainConfig overrides of a grid's options: --device, --partner, --partner-opt."""

    if args.backend == "ray" and args.address is not None:  # the GPUs are the cluster's
        device = "cuda" if args.device == "auto" else devices.check_name(args.device, "--device")
    else:
        device = devices.resolve(args.device, "--device")
    return {"device": device, **_partner_overrides(args)}


def _partner_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """``partner``/``partner_options`` TrainConfig overrides from --partner/--partner-opt."""
    out: dict[str, Any] = {}
    if args.partner is not None:
        out["partner"] = args.partner
    if args.partner_opt:
        out["partner_options"] = dict(args.partner_opt)
    return out


def _check_partners(specs: list) -> None:
    """Build each distinct partner of the grid once, so that an option its constructor
    refuses (``per=bogus``, ``lag=-1``) is one error now, not a failure in every run."""

    seen = set()
    for s in specs:
        env = s.config.env_config()
        key = (env.partner, json.dumps(env.partner_options, sort_keys=True, default=str))
        if key not in seen:
            seen.add(key)
            partners.build(env)


def _run_specs(specs: list, args: argparse.Namespace, cost: Any = None) -> int:
    """Run a grid (or list it with --dry-run); 0 if every run is complete, 1 otherwise.
    ``cost``: a run's estimated seconds, to start the longest tasks first."""

    _check_partners(specs)
    if args.dry_run:
        for s in specs:
            print(s.run_dir)
        print(f"{len(specs)} runs")
        return 0
    print(f"betrans: {len(specs)} runs, backend {args.backend}", file=sys.stderr)
    result = run_grid(
        specs,
        backend=args.backend,
        workers=args.workers,
        address=args.address,
        progress=not args.no_progress,
        population=POPULATION if args.population is None else args.population,
        cost=cost,
    )
    counts = ", ".join(f"{n} {k}" for k, n in sorted(result.counts().items()))
    print(f"grid: {counts} in {result.wall_s:.0f} s; summary {result.summary_path}")

    for r in result.failed:
        tb = r.run_dir / ERROR
        print(f"  failed {r.key}: {r.error}" + (f" (see {tb})" if tb.exists() else ""))
    for r in result.elsewhere:  # not failed: the process that holds it goes on training it
        print(f"  running elsewhere {r.key}: {r.error}")
    return 0 if result.ok else 1


def add_reproduce_parser(sub: argparse._SubParsersAction) -> None:
    experiment_names()  # the paper's and the installed packages' (entry points)

    lines = "\n".join(f"  {name:<20} {desc}" for name, (desc, _) in EXPERIMENTS.items())
    p = sub.add_parser(
        "reproduce",
        help="run the paper's experiments and build the report",
        description=textwrap.fill(
            "Run the paper's experiment grid (section Results) and build the figures and "
            "report.md from it. Runs land in OUT/<experiment>/<variant>/<preset>-<method>-"
            "s<seed>/, the grid's status in OUT/grid-summary.json, the report in OUT/report/. "
            "Finished runs (DONE) are skipped and interrupted ones resumed, so rerunning the "
            "same command continues where it stopped. A failed run is reported (its traceback "
            "in <run>/error.txt) without stopping the others; the exit status is then 1.",
            79,
        )
        + f"\n\nexperiments:\n{lines}\n\n"
        + textwrap.fill(
            f"profiles: full = {PROFILES['full'].seeds} seeds, paper settings (N=5, K=15, "
            f"{PROFILES['full'].train['steps']:,} env steps); --quick = "
            f"{PROFILES['quick'].seeds} seeds, a tiny co-pass and short runs (~10-15 min on 2 "
            f"cores with 2 workers); --profile paper = {PROFILES['paper'].seeds} seeds, the "
            f"paper's co-pass, {PROFILES['paper'].train['steps']:,} env steps "
            f"({PROFILES['paper'].per_experiment['noisy']['steps']:,} in noisy) and a narrower "
            "BeTrans, sized for a 2-core machine (see docs/reproduce.md, docs/results.md).",
            79,
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_profile_options(p, "the profile to run")
    p.add_argument("--out", default="runs", help="root folder of the runs (default: runs)")
    p.add_argument(
        "--experiments",
        default="all",
        help="comma-separated experiments to run (default: all), e.g. fixed,noisy",
    )
    p.add_argument(
        "--seeds",
        default=None,
        help="seeds per point: a count S (seeds 0..S-1) or the seeds themselves, e.g. 5-9 or "
        "0,3,5 (default: the profile's 0..9); a grid split by seeds runs on several machines",
    )
    p.add_argument("--methods", default=None, help="comma-separated methods to keep (default: all)")
    p.add_argument(
        "--variant",
        action="append",
        default=None,
        metavar="NAME",
        help="run only this point of the experiments (repeatable; default: every point), e.g. "
        "--variant n_targets=5 --variant n_targets=8 of sweep-targets; --dry-run lists them",
    )
    p.add_argument("--no-report", action="store_true", help="run the grid only")
    p.add_argument(
        "--no-estimate",
        action="store_true",
        help="start at once, without first measuring unit costs to print the estimated time "
        "(--dry-run never measures); without it, a grid of the default profile estimated at "
        "over an hour asks first (or, with no terminal, is refused) unless --profile full is "
        "given",
    )
    p.add_argument(
        "--estimate-only",
        action="store_true",
        help="measure the unit costs, print what the grid's runs still to do would take on "
        "this machine, and exit (trains nothing)",
    )
    _add_grid_options(p)
    p.set_defaults(func=_reproduce)


def _add_profile_options(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--profile", choices=sorted(PROFILES), default=None, help=f"{what} (default: full)"
    )
    p.add_argument("--quick", action="store_true", help="the same as --profile quick")


def _profile_name(args: argparse.Namespace) -> str:
    if args.quick and args.profile not in (None, "quick"):
        raise ValueError(f"--quick and --profile {args.profile} contradict; give one")
    return "quick" if args.quick else args.profile or "full"


def _finished(spec: Any) -> bool:
    """Whether the grid will skip the run (done with this config); a folder it will refuse
    counts as to do: the grid reports it."""

    try:
        return check_run(spec.run_dir, spec.config.to_dict())
    except RunFolderError:
        return False


def _print_estimate(specs: list, args: argparse.Namespace) -> Any:
    """Print the runs still to do and their estimated time, measured on this machine now;
    return the ``Estimate`` (None when nothing is left to do)."""

    todo = [s for s in specs if not _finished(s)]
    done = len(specs) - len(todo)
    workers = args.workers or os.cpu_count() or 1
    starts = [steps_done(s.run_dir) for s in todo]  # resumed or run on: the rest of the work
    begun = sum(1 for k in starts if k)
    more = f", {begun} to resume or run on from their checkpoints" if begun else ""
    print(f"betrans: {len(specs)} runs, {done} already done{more}", file=sys.stderr)
    if not todo:
        return None
    print(
        "betrans: measuring unit costs to estimate the time (--no-estimate skips)", file=sys.stderr
    )

    population = POPULATION if args.population is None else args.population
    est = estimates.estimate([s.config for s in todo], population=population, starts=starts)
    print(f"betrans: to do: {est.describe(workers)}", file=sys.stderr)
    device = todo[0].config.device
    gpu = torch.cuda.is_available()
    print(
        f"betrans: runs compute on {device}"
        + (
            f" ({torch.cuda.get_device_name(0)})"
            if device.startswith("cuda")
            else " (a GPU is present: --device cuda or auto uses it)"
            if gpu
            else " (no GPU present)"
        ),
        file=sys.stderr,
    )
    if gpu and device == "cpu":  # what the same grid would take on the GPU that is here
        on_gpu = [dataclasses.replace(s.config, device="cuda") for s in todo]
        g = estimates.estimate(on_gpu, population=population, starts=starts)
        print(
            f"betrans: with --device cuda: estimated {g.cpu_seconds / 3600:.2f} h of one "
            f"worker, {est.cpu_seconds / max(g.cpu_seconds, 1e-9):.1f}x less than on the CPU (unit "
            f"costs measured on the GPU in {g.measured_s:.0f} s)",
            file=sys.stderr,
        )
    return est


#: the most seeds a grid's point may have (--seeds of reproduce and sweep)
MAX_GRID_SEEDS = 1000


def _grid_seeds(args: argparse.Namespace) -> int | list[int] | None:
    """--seeds of a grid: a count ("10": seeds 0..9) or seeds ("5-9", "0,3,5"); also checks
    --workers and --population, before anything is measured or run."""
    positive("--workers", args.workers)
    positive("--population", args.population)
    if args.seeds is None:
        return None
    text = str(args.seeds).strip()
    if not text.isdigit():
        return parse_seeds(text, "--seeds", most=MAX_GRID_SEEDS)
    if int(text) < 1:
        raise ValueError(f"--seeds must be a count >= 1 or seeds like 5-9, got {text!r}")
    if int(text) > MAX_GRID_SEEDS:
        raise ValueError(f"--seeds: at most {MAX_GRID_SEEDS} seeds, got {text!r}")
    return int(text)


def _reproduce(args: argparse.Namespace) -> int:
    out = Path(args.out)
    specs = expand(
        args.experiments,
        _profile_name(args),
        seeds=_grid_seeds(args),
        root=out,
        methods=split_list(args.methods),
        overrides=_grid_overrides(args),
        variants=args.variant,
    )
    if args.estimate_only:
        clash = [
            f for f, on in (("--no-estimate", args.no_estimate), ("--dry-run", args.dry_run)) if on
        ]
        if clash:
            raise ValueError(f"--estimate-only and {' and '.join(clash)} contradict; give one")
        _print_estimate(specs, args)
        return 0
    est = None if args.no_estimate or args.dry_run else _print_estimate(specs, args)
    if est is not None and args.profile is None and not args.quick and not _confirmed(est, args):
        return 1
    rc = _run_specs(specs, args, cost=est.run_cost if est else None)
    if args.dry_run or args.no_report:
        return rc
    report = build_report(out, out / "report")
    print(f"report: {report}")
    return rc


#: estimated hours of a grid above which `reproduce` without --profile asks before it starts
CONFIRM_HOURS = 1.0


_INSTEAD = (
    "run `betrans reproduce --quick` instead (the quick profile, minutes; what `make run` runs) "
    "or `betrans reproduce --profile paper` (the paper's game sized for 2 cores), or give "
    "--profile full to run this grid"
)


def _confirmed(est: Any, args: argparse.Namespace) -> bool:
    """Whether to start the default (full) profile's grid of estimate ``est``: at once when
    it takes at most CONFIRM_HOURS here; else the answer to a y/N question on a terminal,
    and a ValueError saying what to run instead when there is no terminal to ask."""

    workers = args.workers or os.cpu_count() or 1
    hours = est.wall_seconds(workers) / 3600
    if hours <= CONFIRM_HOURS:
        return True
    what = (
        f"the full profile (the default, the paper's protocol) is estimated at {hours:.1f} h "
        f"with {workers} workers on this machine"
    )
    if not sys.stdin.isatty():
        raise ValueError(f"{what}; not started: {_INSTEAD}")
    try:
        answer = input(f"betrans: {what}. Start it? [y/N] ")
    except EOFError:
        answer = ""
    if answer.strip().lower() in ("y", "yes"):
        return True
    print(f"betrans: not started; {_INSTEAD}", file=sys.stderr)
    return False


def _sweep_specs(args: argparse.Namespace) -> list:
    """The cartesian product of --param values x --method x seeds as RunSpecs."""

    base: dict[str, Any] = {"preset": args.preset, **_grid_overrides(args)}
    if args.steps is not None:
        base["steps"] = args.steps
    return sweep_specs(
        args.param, split_list(args.method) or ["betrans"], seed_list(_grid_seeds(args)),
        _profile_name(args), base, args.name, Path(args.out), args.partner,
    )  # fmt: skip


def add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a cartesian grid of parameter values x methods x seeds",
        description=(
            "Run every combination of the --param values, for each --method and seed. "
            "--param takes any TrainConfig field (steps, travel_steps, n_targets, num_envs, "
            "learning_starts, schedule, eval_every, ...), any co-pass option (obs_noise, "
            "passes, ball_observed, session_episodes, ...), sac.<option>, latent.<option> or "
            "partner.<option> (an option of the --partner, e.g. partner.stochastic=false,true); "
            "values are JSON where they parse (numbers, true/false). Runs land in "
            "OUT/NAME/<k=v,...>/<preset>-<method>-s<seed>/ and are skipped when done, resumed "
            "when interrupted. Example: betrans sweep --param travel_steps=5,10 "
            "--method betrans,sac --seeds 10"
        ),
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="a swept parameter and its values; repeat for more axes (default: none, one point "
        "of the profile's settings)",
    )
    p.add_argument("--method", default="betrans", help="comma-separated methods (default: betrans)")
    p.add_argument(
        "--seeds",
        default="10",
        help="seeds per point: a count S (seeds 0..S-1) or the seeds, e.g. 5-9 (default: 10)",
    )
    p.add_argument(
        "--preset",
        default="fixed",
        choices=sorted(PRESETS),
        help="co-pass preset, the paper's experiment (default: fixed)",
    )
    p.add_argument(
        "--steps", type=int, default=None, help="env steps per run (default: the profile's)"
    )
    _add_profile_options(p, "start from this profile's settings")
    p.add_argument(
        "--name", default="sweep", help="experiment name, its folder under --out (default: sweep)"
    )
    p.add_argument("--out", default="runs", help="root folder of the runs (default: runs)")
    _add_grid_options(p)
    p.set_defaults(func=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    if not args.name or "/" in args.name or args.name in (".", ".."):
        raise ValueError(f"--name must be a plain folder name, got {args.name!r}")
    return _run_specs(_sweep_specs(args), args)


def add_main_job_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "main-job",
        help="the main job (make run): the committed 10-seed results rebuilt and checked, "
        "and BeTrans, SAC and the Oracle trained here (~3.5 min on 2 idle cores)",
        description=textwrap.fill(
            f"Rebuild the report of the committed 10-seed runs ({main_job.RESULTS}, no "
            "training) and check the README's summary against it; train BeTrans, SAC and the "
            f"Oracle on the {main_job.PRESET} preset at the quick profile's scale "
            f"({main_job.SEEDS} seeds) and build their report; write OUT/README.md with "
            "both. Rerunning it skips the runs already trained.",
            79,
        ),
    )
    p.add_argument("--out", default="runs/main", help="output folder (default: runs/main)")
    p.add_argument(
        "--seeds",
        type=int,
        default=main_job.SEEDS,
        help=f"seeds of the live comparison (default: {main_job.SEEDS})",
    )
    p.add_argument(
        "--quick-grid",
        action="store_true",
        help="train the whole quick grid instead (every experiment and method, 2 seeds; "
        "the same runs as `betrans reproduce --quick`)",
    )
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: CPUs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_main_job)


def _main_job(args: argparse.Namespace) -> int:
    positive("--seeds", args.seeds)
    positive("--workers", args.workers)
    job = MainJob(
        Path(args.out),
        seeds=args.seeds,
        workers=args.workers,
        quick_grid=args.quick_grid,
        progress=not args.no_progress,
    )
    return job.run()
