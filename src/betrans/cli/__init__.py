"""The ``betrans`` command: train one robot, play a demo of co-pass, run the paper's
experiment grids (reproduce, sweep) and build their report.

One module per group of subcommands: ``train`` (train, methods, partners), ``play``
(evaluate, record, demo, play, benchmark), ``grids`` (reproduce, sweep, main-job),
``results`` (report, probe, export, export-results, seal); ``common`` what they share. Each
imports at its top what its commands need; only the server of ``betrans play`` (the optional
``play`` extra) is imported when that command runs."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn

from betrans import __version__, provenance
from betrans.cli.common import trusted
from betrans.cli.grids import add_main_job_parser, add_reproduce_parser, add_sweep_parser
from betrans.cli.play import (
    add_benchmark_parser,
    add_demo_parser,
    add_evaluate_parser,
    add_play_parser,
    add_record_parser,
)
from betrans.cli.results import (
    add_export_parser,
    add_export_results_parser,
    add_probe_parser,
    add_report_parser,
    add_seal_parser,
)
from betrans.cli.train import add_methods_parser, add_partners_parser, add_train_parser


class _Parser(argparse.ArgumentParser):
    """argparse with errors on one line: ``betrans: error: ...`` and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"betrans: error: {message} (see `{self.prog} --help`)\n")


_START = """\
where to start:
  betrans demo                     the game and its scripted robots, no training (seconds)
  betrans play --robot pretrained:betrans-fixed
                                   play the human yourself against a shipped robot
  betrans train --method betrans   train one robot (betrans train --help for every option)
  betrans reproduce --quick        the paper's experiments at a small scale, and the report
                                   (minutes; --profile paper: hours; the default full: days)
  betrans COMMAND --help           what a command does and its options with their defaults

docs/ has the details: copass.md (the game), training.md, reproduce.md, play.md."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="betrans",
        description="BeTrans: robots that collaborate with a non-stationary human (co-pass).",
        epilog=_START,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"betrans {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    add_methods_parser(sub)
    add_partners_parser(sub)
    add_evaluate_parser(sub)
    add_record_parser(sub)
    add_demo_parser(sub)
    add_reproduce_parser(sub)
    add_sweep_parser(sub)
    add_report_parser(sub)
    add_main_job_parser(sub)
    add_probe_parser(sub)
    add_benchmark_parser(sub)
    add_export_parser(sub)
    add_export_results_parser(sub)
    add_seal_parser(sub)
    add_play_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with trusted(args), provenance.command(sys.argv[1:] if argv is None else argv):
            return args.func(args)
    except ValueError as err:
        print(f"betrans: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `betrans methods | head`: the reader left; nothing to say
        sys.stderr.close()
        return 0
    except OSError as err:  # an --out that is a file, not writable, ...: one line, no traceback
        path = err.filename if err.filename is not None else ""
        why = err.strerror or str(err)
        print(
            f"betrans: error: cannot write {path}: {why}" if path else f"betrans: error: {why}",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print("\nbetrans: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
