"""The command's help: --version, where to start, a description for every command and a help
with its true default for every flag, the partners listing, and `reproduce`'s question
before a grid of the default (full) profile that would run for hours."""

import argparse
import io
import re

import pytest

import betrans
from betrans import partners
from betrans.cli import build_parser, main
from betrans.cli.grids import CONFIRM_HOURS
from betrans.experiments.estimate import Estimate


def _commands() -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def _flags(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]


def _states(help_text: str, default) -> bool:
    """Whether ``help_text`` names ``default`` as the default."""
    names = {str(default), repr(default)}
    if isinstance(default, float):
        names.add(f"{default:g}")
    return "default" in help_text and any(n in help_text for n in names)


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out == f"betrans {betrans.__version__}\n"


def test_help_says_where_to_start():
    text = build_parser().format_help()
    assert "where to start:" in text
    for start in ("betrans demo", "betrans reproduce --quick", "betrans COMMAND --help"):
        assert start in text, start


@pytest.mark.parametrize("name", sorted(_commands()))
def test_every_command_has_a_description_and_every_flag_its_help_and_default(name):
    parser = _commands()[name]
    assert parser.description and len(parser.description) > 40, name
    for action in _flags(parser):
        flag = action.option_strings[0] if action.option_strings else action.dest
        assert action.help and action.help != argparse.SUPPRESS, (name, flag)
        default = action.default
        if default in (None, False, [], argparse.SUPPRESS) or action.required:
            continue  # SUPPRESS: the TrainConfig fields, which state the dataclass's default
        assert _states(action.help, default), (name, flag, default, action.help)


@pytest.mark.parametrize("name", sorted(_commands()))
def test_no_flag_states_its_default_twice(name):
    parser = _commands()[name]
    formatter = parser._get_formatter()
    for action in _flags(parser):
        shown = formatter._get_help_string(action)  # as --help shows it, formatter's additions too
        assert len(re.findall(r"\(default[: ]|; default[: ]", shown)) <= 1, (name, shown)


def test_the_flags_once_without_their_defaults_state_them():
    commands = _commands()
    helps = {
        (c, f): a.help for c, p in commands.items() for a in _flags(p) for f in a.option_strings
    }
    assert "default: 8765" in helps["play", "--port"]
    assert "default: 5" in helps["play", "--speed"]
    for flag, default in [("--preset", "fixed"), ("--travel-steps", "5"), ("--episodes", "50")]:
        assert f"default: {default}" in helps["demo", flag]
    assert "default: 'cpu'" in helps["train", "--device"] and "auto" in helps["train", "--device"]
    assert "default: 10)" in helps["sweep", "--seeds"]
    assert "default: full" in helps["sweep", "--profile"]
    sweep = commands["sweep"].format_help()
    assert "(default: None)" not in sweep and "(default: False)" not in sweep
    assert "the run's own" in helps["evaluate", "--partner"]
    assert "default: biased" not in helps["evaluate", "--partner"]


def test_partners_describes_the_drifting_human_and_every_option(capsys):
    assert main(["partners"]) == 0
    out = capsys.readouterr().out
    (biased,) = [line for line in out.splitlines() if line.startswith("biased:")]
    assert "time-invariant" not in biased and "drift=true, the default" in biased
    assert "miss-seeker:" in out and "(no --partner-opt options)" in out
    for kind in partners.all_partners():
        for opt in partners.option_table(kind).values():
            assert opt.doc, (kind.name, opt.name)
            assert f"--partner-opt {opt.name}=" in out


# ---------------------------------------------------------------------------- reproduce's question
class _Terminal(io.StringIO):
    def isatty(self):
        return True


class _Pipe(io.StringIO):
    def isatty(self):
        return False


@pytest.fixture
def grid(monkeypatch):
    """`reproduce` with an estimate of ``hours`` and a grid that records that it started."""
    import betrans.cli.grids as cli

    started = []
    state = {"hours": 2 * CONFIRM_HOURS}

    def estimate(specs, args):
        s = state["hours"] * 3600
        return Estimate(runs=1, configs=1, cpu_seconds=s, measured_s=0.0, tasks=[s])

    monkeypatch.setattr(cli, "_print_estimate", estimate)
    monkeypatch.setattr(cli, "_run_specs", lambda specs, args, cost=None: started.append(1) or 0)
    state["started"] = started
    return state


def _reproduce(tmp_path, *extra):
    argv = ["reproduce", "--experiments", "fixed", "--seeds", "1", "--workers", "2"]
    return main([*argv, "--no-report", "--out", str(tmp_path), *extra])


def test_a_long_default_grid_with_no_terminal_is_refused_saying_what_to_run(
    grid, tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr("sys.stdin", _Pipe(""))
    assert _reproduce(tmp_path) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("betrans: error: the full profile")
    assert "2.0 h with 2 workers" in err
    assert "betrans reproduce --quick" in err and "make run" in err and "--profile full" in err
    assert not grid["started"]


@pytest.mark.parametrize("extra", [["--profile", "full"], ["--quick"], ["--profile", "paper"]])
def test_a_profile_given_by_name_starts_without_asking(grid, tmp_path, monkeypatch, extra):
    monkeypatch.setattr("sys.stdin", _Pipe(""))  # `make run` and scripts: no terminal
    assert _reproduce(tmp_path, *extra) == 0
    assert grid["started"] == [1]


def test_a_default_grid_under_an_hour_starts_without_asking(grid, tmp_path, monkeypatch):
    grid["hours"] = CONFIRM_HOURS / 2
    monkeypatch.setattr("sys.stdin", _Pipe(""))
    assert _reproduce(tmp_path) == 0
    assert grid["started"] == [1]


@pytest.mark.parametrize("extra", [[], ["--profile", "paper"]])
def test_estimate_only_prints_the_estimate_and_trains_nothing(grid, tmp_path, monkeypatch, extra):
    measured = []
    monkeypatch.setattr("betrans.cli.grids._print_estimate", lambda s, a: measured.append(len(s)))
    monkeypatch.setattr("sys.stdin", _Pipe(""))  # no terminal: nothing to ask either
    assert _reproduce(tmp_path, "--estimate-only", *extra) == 0
    assert measured == [5] and not grid["started"]  # `fixed`: five methods, one seed


@pytest.mark.parametrize("other", ["--no-estimate", "--dry-run"])
def test_estimate_only_refuses_a_flag_that_contradicts_it(grid, tmp_path, capsys, other):
    assert _reproduce(tmp_path, "--estimate-only", other) == 2
    err = capsys.readouterr().err
    assert f"--estimate-only and {other} contradict" in err
    assert not grid["started"]


@pytest.mark.parametrize("answer, rc", [("y\n", 0), ("yes\n", 0), ("n\n", 1), ("\n", 1), ("", 1)])
def test_on_a_terminal_a_long_default_grid_asks_first(
    grid, tmp_path, monkeypatch, capsys, answer, rc
):
    monkeypatch.setattr("sys.stdin", _Terminal(answer))
    assert _reproduce(tmp_path) == rc
    out, err = capsys.readouterr()
    assert "Start it? [y/N]" in out
    assert grid["started"] == ([1] if rc == 0 else [])
    if rc:
        assert "not started" in err and "betrans reproduce --quick" in err
