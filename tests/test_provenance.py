"""What a finished run says of how it was made (DONE's ``made``: date, commit, command,
machine), and the report's table of it."""

import json
import os
import re
import shlex
from datetime import UTC, datetime, timedelta

from betrans import __version__, provenance
from betrans.analysis import load_runs
from betrans.analysis.report import _provenance_table
from betrans.cli import main
from betrans.rundir import DIGEST, DONE, MADE
from betrans.testing import TINY_ARGV as ARGV
from betrans.testing import tiny
from betrans.training import train


def _made(run_dir):
    return json.loads((run_dir / DONE).read_text())[MADE]


def test_a_run_of_the_cli_records_its_command_date_commit_and_machine(tmp_path, capsys):
    before = datetime.now(UTC).replace(microsecond=0)
    argv = [*ARGV, "--out", str(tmp_path)]
    assert main(argv) == 0
    (run_dir,) = [p.parent for p in tmp_path.rglob(DONE)]
    made = _made(run_dir)
    assert made["command"] == shlex.join(["betrans", *argv])
    assert provenance.COMMAND_ENV not in os.environ  # restored once the command returned
    finished = datetime.fromisoformat(made["finished"])
    assert before <= finished <= datetime.now(UTC) + timedelta(seconds=1)
    assert made["betrans"] == __version__
    assert made["commit"] is None or re.fullmatch(r"[0-9a-f]{40}(\+dirty)?", made["commit"])
    assert made["commit"] == provenance.IMPORTED_COMMIT  # what this process runs, not HEAD now
    assert made["machine"]["cores"] == os.cpu_count()
    assert set(made["machine"]["isa"]) <= set(provenance.ISA.values())
    assert made["machine"]["cpu"] and made["torch"] and made["python"]

    (row,) = [line for line in _provenance_table(load_runs(tmp_path)) if "| fixed |" in line]
    assert f"| {__version__} | {made['finished'][:10]} |" in row
    assert "| [1] |" in row and "not recorded" not in row
    assert f"1. `{made['command']}`" in _provenance_table(load_runs(tmp_path))


def test_a_run_trained_from_python_has_no_command_and_an_older_run_reads_not_recorded(tmp_path):
    run_dir = train(tiny(), tmp_path, progress=False)
    assert _made(run_dir)["command"] is None
    done = json.loads((run_dir / DONE).read_text())
    del done[MADE], done[DIGEST]  # a run finished before betrans kept either
    (run_dir / DONE).write_text(json.dumps(done))
    assert main(["seal", str(tmp_path)]) == 0
    assert MADE not in json.loads((run_dir / DONE).read_text())  # sealing invents no origin
    (run,) = load_runs(tmp_path).runs
    assert run.made is None and run.version == __version__
    (row,) = [line for line in _provenance_table(load_runs(tmp_path)) if "| fixed |" in line]
    assert "| not recorded | - | - | - |" in row


def test_outside_a_git_checkout_the_commit_is_none(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "_SOURCE", tmp_path)
    assert provenance.source_commit() is None


def test_a_change_to_the_package_marks_the_commit_dirty(tmp_path, monkeypatch):
    import subprocess

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "a.py").write_text("x = 1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "a")
    monkeypatch.setattr(provenance, "_SOURCE", pkg)
    clean = provenance.source_commit()
    assert clean is not None and re.fullmatch(r"[0-9a-f]{40}", clean)
    (tmp_path / "elsewhere.txt").write_text("not the package\n")
    git("add", "elsewhere.txt")  # a change outside the package's folder leaves it clean
    assert provenance.source_commit() == clean
    (pkg / "a.py").write_text("x = 2\n")
    assert provenance.source_commit() == clean + "+dirty"
