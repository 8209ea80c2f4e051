"""Options and helpers the subcommands share: datasets, trusted modules, partners, counts."""

from __future__ import annotations

import argparse
import dataclasses
import textwrap
from typing import Any

from betrans import partners
from betrans.options import parse_kv


def print_options(flag: str, table: dict) -> None:
    """One line per option (type and default, or 'required'), then its doc, indented."""
    for opt in table.values():
        default = "required" if opt.default is dataclasses.MISSING else f"default {opt.default!r}"
        print(f"  {flag} {opt.name}=<{opt.describe_type()}>  ({default})")
        if opt.doc:
            print(textwrap.fill(opt.doc, 79, initial_indent=" " * 6, subsequent_indent=" " * 6))


def add_datasets_option(p: argparse.ArgumentParser, flag: str = "--datasets") -> None:
    p.add_argument(
        flag,
        dest="datasets",
        default=None,
        metavar="DIR",
        help="folder of the datasets (default: $MINARI_DATASETS_PATH, else ~/.minari/datasets)",
    )


def add_trust_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--trust-partner",
        action="store_true",
        help="let a run folder's config.json name a module:Class partner: betrans then imports "
        "that module, which runs its code (without it such a run is refused; docs/extending.md)",
    )


def trusted(args: argparse.Namespace) -> Any:
    """The ``module:Class`` partners run folders may name during this command: the one its
    --partner names, every one with --trust-partner (``betrans.partners.trusting``)."""

    given = getattr(args, "partner", None)
    every = bool(getattr(args, "trust_partner", False))
    return partners.trusting(*([given] if isinstance(given, str) else []), every=every)


def positive(name: str, value: int | None) -> int | None:
    if value is not None and (isinstance(value, bool) or value < 1):
        raise ValueError(f"{name} must be an integer >= 1, got {value}")
    return value


def span(n: int) -> str:
    """Indices 0..n-1 as text: ``0``, ``0-3``."""
    return "0" if n == 1 else f"0-{n - 1}"


def add_partner_options(p: argparse.ArgumentParser, what: str, default: str = "biased") -> None:
    p.add_argument(
        "--partner",
        default=None,
        metavar="NAME",
        help=f"who {what}: biased (the paper's simulated human), replay, module:Class, or a "
        "name registered under the betrans.partners entry points (`betrans partners` lists "
        f"them and their options; default: {default})",
    )
    p.add_argument(
        "--partner-opt",
        dest="partner_opt",
        type=parse_kv,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of the partner, e.g. stochastic=true (repeatable)",
    )


def split_list(text: str | None) -> list[str] | None:
    return None if text is None else [s.strip() for s in text.split(",") if s.strip()]
