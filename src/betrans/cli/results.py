"""What runs leave: ``betrans report``, ``probe``, ``export``, ``export-results``, ``seal``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from betrans.analysis import build_report, probe
from betrans.analysis.report import SUMMARY
from betrans.analysis.runs import load_run
from betrans.analysis.summary import write_readme
from betrans.cli.common import add_trust_option
from betrans.rundir import CHECKPOINT, CONFIG, DONE, export_results, read_done, seal
from betrans.training import evaluate_run, export_robot


def add_report_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="build the figures and report.md from the runs that exist",
        description=(
            "Build the figures and report.md from every complete run (DONE) below RUNS, "
            "whatever grid wrote it; incomplete runs are left out."
        ),
    )
    p.add_argument("runs", help="root folder of the runs, e.g. runs/")
    p.add_argument("--out", default=None, help="folder of the report (default: RUNS/report)")
    p.add_argument(
        "--max-probes",
        type=int,
        default=None,
        help="probe at most this many runs anew (fresh probe.json files are reused; "
        "default: all complete runs of latent methods)",
    )
    p.add_argument(
        "--readme",
        default=None,
        metavar="PATH",
        help="also write the summary (the final-score table and a verdict per claim, "
        "summary.md) between the summary markers of this file, e.g. README.md",
    )
    p.add_argument(
        "--probe-humans",
        type=int,
        default=None,
        metavar="N",
        help="the probes on N held-out humans (probe-N.json; made where missing, from the "
        f"run's checkpoint; default {probe.HUMANS}: probe.json)",
    )
    p.add_argument(
        "--doc",
        default=None,
        metavar="PATH",
        help="also write report.md to PATH (e.g. docs/results.md), its figures as PNGs in "
        "PATH's folder/figures/<PATH's stem>-<name>.png",
    )
    p.add_argument(
        "--before",
        default=None,
        metavar="DIR",
        help="root of earlier runs of the same cells (e.g. an older version's results): "
        "the report sets their verdicts and final scores beside these",
    )
    p.add_argument(
        "--notes",
        default=None,
        metavar="PATH",
        help="a markdown file of hand-written notes, one '## Claim N' section per claim "
        "(what changed beside the earlier runs, and why): each set under its claim's verdict",
    )
    p.add_argument(
        "--transfer",
        default=None,
        metavar="DIR",
        help="a folder of transfer tables (each transfer.json that `betrans benchmark --out` "
        "wrote below it): shown as the report's zero-shot transfer section",
    )
    p.add_argument(
        "--no-figures",
        action="store_true",
        help="the tables and verdicts only: no figure drawn, no robot played (seconds sooner)",
    )
    add_trust_option(p)
    p.set_defaults(func=_report)


def _report(args: argparse.Namespace) -> int:
    root = Path(args.runs)
    if not root.is_dir():
        raise ValueError(f"no such folder: {root}")
    out = Path(args.out) if args.out else root / "report"
    if args.max_probes is not None and args.max_probes < 0:
        raise ValueError(f"--max-probes must be an integer >= 0, got {args.max_probes}")
    if args.probe_humans is not None and args.probe_humans < 2:
        raise ValueError(f"--probe-humans must be an integer >= 2, got {args.probe_humans}")
    for flag, value in (("--before", args.before), ("--transfer", args.transfer)):
        if value is not None and not Path(value).is_dir():
            raise ValueError(f"{flag}: no such folder: {value}")
    report = build_report(
        root,
        out,
        max_probes=args.max_probes,
        figures=not args.no_figures,
        before=args.before,
        probe_humans=args.probe_humans,
        doc=args.doc,
        notes=args.notes,
        transfer_root=args.transfer,
    )
    print(f"report: {report}" + (f" (and {args.doc})" if args.doc else ""))
    if args.readme is not None:
        changed = write_readme(args.readme, (out / SUMMARY).read_text())
        print(f"{args.readme}: summary {'rewritten' if changed else 'unchanged'}")
    return 0


def add_probe_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "probe",
        help="what each run's latent knows of the human's next target beyond the state",
        description=(
            "Play each run's trained robot on held-out humans and, per phase, decode the "
            "human's next target with an MLP probe (fit on half of the sessions, scored on the "
            "other half) from the state s alone and from s with the trained latent, with its "
            "untrained encoder's latent and with the previous pass's target: the gains over s; "
            "beside linear and kNN probes of the latent alone, the previous-target rule, chance, "
            "and the episode clock decoded from the latent. Writes RUN_DIR/probe.json (reused "
            "while fresh) and prints the tables."
        ),
    )
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run folder(s)")
    p.add_argument(
        "--humans",
        type=int,
        default=None,
        help=f"held-out humans (default {probe.HUMANS}, written to probe.json; another "
        "number N to probe-N.json, beside it)",
    )
    p.add_argument("--episodes", type=int, default=None, help="episodes per human (default 5)")
    p.add_argument("--force", action="store_true", help="recompute a fresh probe.json too")
    add_trust_option(p)
    p.set_defaults(func=_probe)


def _probe(args: argparse.Namespace) -> int:
    results = {}
    for d in map(Path, args.run_dirs):
        kw = {
            "humans": probe.HUMANS if args.humans is None else args.humans,
            "episodes": probe.EPISODES if args.episodes is None else args.episodes,
        }
        kw["force"] = args.force
        results[d.name] = r = probe.probe_run(d, **kw)
        print(f"{d}: {r['seconds']:.2f} s", file=sys.stderr)
    print(probe.format_table(results))
    return 0


def add_export_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="a finished run's robot alone: a small run folder to share or ship",
        description=(
            "Copy RUN_DIR's config.json, metrics.csv, returns.npz and DONE to --out with a "
            "checkpoint of the trained networks only (no replay buffer, optimizer moments or "
            "latent caches), then re-evaluate it on the run's held-out humans and print its "
            "hit rate beside the recorded one. `betrans play --robot DIR` loads it."
        ),
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="a finished run folder")
    p.add_argument("--out", required=True, help="folder to write the robot into")
    add_trust_option(p)
    p.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    out = export_robot(args.run_dir, args.out)
    size = sum(f.stat().st_size for f in out.iterdir() if f.is_file())
    recorded = float(read_done(out)["eval_hit_rate"])
    again = evaluate_run(out)["eval_hit_rate"]
    print(
        f"{out}: {size / 1e6:.2f} MB ({CHECKPOINT} {(out / CHECKPOINT).stat().st_size / 1e6:.2f}"
        f" MB); held-out hit rate {again:.3f} (recorded {recorded:.3f})"
    )
    return 0


def add_export_results_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export-results",
        help="the results of every finished run below RUNS, without checkpoints, to keep",
        description=(
            "Copy config.json, metrics.csv, returns.npz, probe.json and DONE of every complete "
            "run below RUNS to the same place below --out (a few KB a run: the results to "
            "commit or archive, not the run folders). `betrans report OUT` builds the same "
            "tables from them (the figures that replay a robot need the checkpoints), and a "
            "grid run with --out OUT skips those runs."
        ),
    )
    p.add_argument("runs", help="root folder of the runs, e.g. runs/paper")
    p.add_argument("--out", required=True, help="folder to copy the results into")
    p.set_defaults(func=_export_results)


def _export_results(args: argparse.Namespace) -> int:
    written = export_results(args.runs, args.out)
    size = sum(f.stat().st_size for d in written for f in d.iterdir())
    print(f"{args.out}: {len(written)} runs, {size / 1e6:.2f} MB")
    return 0


def add_seal_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "seal",
        help="record the digest of config and results in the DONE of finished runs without one",
        description=(
            "A run's DONE records the sha256 of its config.json, metrics.csv and returns.npz, "
            "and the analysis leaves out a run whose files no longer match. A run finished "
            "before betrans recorded it has none: this checks every complete run below RUNS "
            "as the analysis does and records the digest of those without one. A run with a "
            "digest is checked, never changed; one that fails a check is not sealed."
        ),
    )
    p.add_argument("runs", help="root folder of the runs or results, e.g. results/paper")
    p.set_defaults(func=_seal)


def _seal(args: argparse.Namespace) -> int:
    root = Path(args.runs)
    if not root.is_dir():
        raise ValueError(f"no such folder: {root}")
    sealed = kept = refused = 0
    for done in sorted(root.rglob(DONE)):
        run = done.parent
        if not (run / CONFIG).is_file():
            continue
        try:
            load_run(run)  # the digest it has, if any, and the results' own checks
            if seal(run):
                sealed += 1
            else:
                kept += 1
        except (KeyError, TypeError, ValueError) as err:
            refused += 1
            print(f"betrans seal: not sealed {run}: {err}", file=sys.stderr)
    print(f"{root}: {sealed} runs sealed, {kept} sealed already, {refused} not sealed")
    return 1 if refused else 0
