"""``betrans train`` (generated from ``TrainConfig``/``SACConfig``), ``methods``, ``partners``."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import textwrap
from typing import Any

from betrans import devices, methods, partners
from betrans.cli.common import print_options
from betrans.envs.config import PRESETS
from betrans.options import (
    add_config_options,
    config_values,
    parse_kv,
)
from betrans.populations import parse_seeds, train_population
from betrans.rundir import read_done
from betrans.training import SCHEDULES, TrainConfig, train


def add_train_parser(sub: argparse._SubParsersAction) -> None:
    listing = "\n".join(f"  {m.name:<9} {m.summary}" for m in methods.all_methods())
    p = sub.add_parser(
        "train",
        help="train one robot and write its run folder",
        description=textwrap.fill(
            "Train one robot (discrete SAC conditioned on the method's latent) on co-pass, "
            "evaluating it on held-out humans as it goes. Writes OUT/<preset>-<method>-s<seed>/ "
            "with config.json, metrics.csv, returns.npz, TensorBoard events (tb/), "
            "checkpoint.pt and a DONE marker. Rerunning the same command resumes an "
            "interrupted run and skips a finished one. Every option below is a field of "
            "TrainConfig (betrans.training) or of its SACConfig (--sac.NAME).",
            79,
        )
        + f"\n\nmethods (betrans.methods):\n{listing}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    choices = {"method": methods.names(), "preset": sorted(PRESETS), "schedule": sorted(SCHEDULES)}
    add_config_options(p, TrainConfig, choices=choices)
    labels = ", ".join(f"{m.name}: {m.label}" for m in methods.all_methods() if m.label is not None)
    p.add_argument(
        "--latent",
        dest="latent_label",
        default=None,
        metavar="LABEL",
        help=f"the method's variant label: shorthand for --latent-opt OPTION=LABEL with the "
        f"method's label option ({labels}; e.g. --latent discrete for betrans's kind); not "
        "given: the option's own default",
    )
    p.add_argument(
        "--sac",
        dest="sac_kv",
        type=parse_kv,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="SAC option as KEY=VALUE, the same as --sac.KEY VALUE (repeatable)",
    )
    p.add_argument(
        "--out", default="runs", help="folder that receives the run folder (default: runs)"
    )
    p.add_argument(
        "--seeds",
        default=None,
        metavar="SEEDS",
        help="train these seeds (e.g. 0-9, 0,3,5) as one population: the runs of every seed "
        "in one process, their SAC updates stacked (betrans.populations); each seed writes "
        "its own run folder, the same as its solo run's (default: one run, --seed)",
    )
    p.add_argument(
        "--population",
        type=int,
        default=None,
        metavar="M",
        help="with --seeds: train at most M seeds together (default: all of them; 1: one "
        "after another, each on its own)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--restart",
        action="store_true",
        help="if the run's checkpoint.pt cannot be loaded (corrupt, truncated, unsafe), move "
        "it aside to checkpoint.pt.corrupt-<time>, delete the run's metrics.csv, returns.npz "
        "and tb/, and train the run from the start (a loadable checkpoint is still resumed)",
    )
    p.set_defaults(func=_train)


def _train_config(args: argparse.Namespace) -> Any:
    """The TrainConfig of ``betrans train``'s options (ValueError naming a bad one)."""

    kw = config_values(args, TrainConfig)
    if "device" in kw:  # auto: cuda where torch sees a GPU
        kw["device"] = devices.resolve(kw["device"], "--device")
    kw["sac"] = {**dict(args.sac_kv), **kw.get("sac", {})}
    if args.latent_label is not None:
        method = methods.get(kw.get("method", TrainConfig.method))
        if method.label is None:
            raise ValueError(f"--latent: method {method.name!r} has no variant label option")
        kw["latent"] = {**kw.get("latent", {}), method.label: args.latent_label}
    return TrainConfig(**kw)


def _train(args: argparse.Namespace) -> int:
    cfg = _train_config(args)
    progress = not args.no_progress
    if cfg.eval_every > cfg.steps:
        print(
            f"betrans: warning: --eval-every {cfg.eval_every} > --steps {cfg.steps}: only the "
            "untrained robot (step 0) will be evaluated",
            file=sys.stderr,
        )
    if args.seeds is None:
        if args.population is not None:
            raise ValueError("--population is for --seeds (a population of several seeds)")
        run_dirs = [train(cfg, args.out, progress=progress, restart=args.restart)]
    else:
        if getattr(args, "seed", None) is not None:
            raise ValueError("give --seed or --seeds, not both")
        cfgs = [dataclasses.replace(cfg, seed=s) for s in parse_seeds(args.seeds)]
        run_dirs = train_population(
            cfgs, args.out, progress=progress, restart=args.restart, population=args.population
        )

    for run_dir in run_dirs:
        final = read_done(run_dir)
        print(
            f"{run_dir}: held-out return {final['eval_return']:.3f} "
            f"(hit rate {final['eval_hit_rate']:.3f}) after {final['env_step']} env steps"
        )
    return 0


def add_methods_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "methods",
        help="list the methods and their --latent-opt options",
        description="Every registered method (betrans.methods; built-ins and entry points in "
        "the 'betrans.methods' group) with its options: type, default and meaning.",
    )
    p.set_defaults(func=_methods)


def _methods(args: argparse.Namespace) -> int:
    for m in methods.all_methods():
        label = f"; variant label: {m.label}" if m.label else ""
        print(f"{m.name} ({m.title}): {m.summary or m.source}{label}")
        print_options("--latent-opt", m.option_table())
    return 0


def add_partners_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "partners",
        help="list the partners (who plays the human) and their --partner-opt options",
        description="Every registered partner (betrans.partners; built-ins and entry points in "
        "the 'betrans.partners' group) with its options. --partner also takes module:Class.",
    )
    p.set_defaults(func=_partners)


def _partners(args: argparse.Namespace) -> int:
    for k in partners.all_partners():
        print(f"{k.name}: {k.summary or k.source}")
        table = partners.option_table(k)
        print_options("--partner-opt", table)
        if not table:
            print("  (no --partner-opt options)")
    return 0
