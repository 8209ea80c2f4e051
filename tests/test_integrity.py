"""What a run folder's files are trusted with: DONE's digest of the config and results (an
edited folder is left out of the analysis, with the reason), and one-line errors for a
config nested too deeply."""

import json
import shutil

import numpy as np
import pytest
from tiny_runs import ARGV, tiny

from betrans.analysis import load_runs
from betrans.cli import main
from betrans.rundir import CONFIG, DIGEST, DONE, METRICS, RETURNS, SEALED
from betrans.training import train


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished tiny run (the Oracle, seconds)."""
    return train(tiny(), tmp_path_factory.mktemp("runs"), progress=False)


@pytest.fixture
def run(finished, tmp_path):
    """A copy of the finished run to edit: (its root, the run folder)."""
    root = tmp_path / "root"
    shutil.copytree(finished, root / finished.name)
    return root, root / finished.name


def _edit_json(path, change):
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc, indent=2))


# ---------------------------------------------------------------------------- the digest
def test_done_records_the_digest_of_the_config_and_results(finished):
    import hashlib

    done = json.loads((finished / DONE).read_text())
    assert set(SEALED) == {CONFIG, METRICS, RETURNS}
    assert done[DIGEST] == {
        name: hashlib.sha256((finished / name).read_bytes()).hexdigest() for name in SEALED
    }
    assert [r.path for r in load_runs(finished.parent).runs] == [finished]


@pytest.mark.parametrize(
    "edit",
    ["passes", "method", "metrics", "returns", "emptied"],
)
def test_an_edited_run_is_left_out_of_the_analysis_with_the_reason(run, edit):
    root, d = run
    if edit == "passes":  # the same returns read as another game's
        _edit_json(d / CONFIG, lambda doc: doc["train"]["env"].update(passes=6))
    elif edit == "method":  # the Oracle's returns under another method's label
        _edit_json(d / CONFIG, lambda doc: doc["train"].update(method="sac"))
    elif edit == "metrics":
        (d / METRICS).write_text((d / METRICS).read_text() + "\n")
    elif edit == "returns":
        with np.load(d / RETURNS) as z:
            env_step, returns = z["env_step"], z["returns"]
        np.savez(d / RETURNS, env_step=env_step, returns=returns[:, ::-1])  # same mean
    else:
        (d / METRICS).write_text("")
    runs = load_runs(root)
    assert runs.runs == [] and runs.incomplete == [d]
    file = {"passes": CONFIG, "method": CONFIG, "returns": RETURNS}.get(edit, METRICS)
    why = runs.problems[d]
    assert str(d / file) in why and "after the run finished" in why and "\n" not in why


def test_the_report_prints_and_lists_an_edited_run(run, capsys):
    root, d = run
    _edit_json(d / CONFIG, lambda doc: doc["train"].update(method="sac"))
    assert main(["report", str(root), "--out", str(root / "report"), "--max-probes", "0"]) == 0
    err = capsys.readouterr().err
    assert f"betrans report: left out {d}: RunFolderError: {d / CONFIG} differs" in err
    text = (root / "report" / "report.md").read_text()
    assert f"- `{d.name}`: RunFolderError: {d / CONFIG} differs" in text


def test_a_done_without_a_digest_is_read_and_sealed(run, capsys):
    root, d = run
    _edit_json(d / DONE, lambda doc: doc.pop(DIGEST))  # a run finished before the digest
    assert [r.path for r in load_runs(root).runs] == [d]
    assert main(["seal", str(root)]) == 0
    assert "1 runs sealed, 0 sealed already, 0 not sealed" in capsys.readouterr().out
    assert DIGEST in json.loads((d / DONE).read_text())
    assert main(["seal", str(root)]) == 0  # sealed: checked, not changed
    assert "0 runs sealed, 1 sealed already" in capsys.readouterr().out
    _edit_json(d / CONFIG, lambda doc: doc["train"].update(seed=7))
    assert load_runs(root).runs == []  # an edit after sealing is caught
    assert main(["seal", str(root)]) == 1  # and is not sealed over
    captured = capsys.readouterr()
    assert f"not sealed {d}: {d / CONFIG} differs" in captured.err
    assert "0 runs sealed, 0 sealed already, 1 not sealed" in captured.out


def test_a_run_that_fails_a_check_is_not_sealed(run, capsys):
    root, d = run
    _edit_json(d / DONE, lambda doc: (doc.pop(DIGEST), doc.update(eval_return=0.123)))
    assert main(["seal", str(root)]) == 1
    assert "eval_return 0.123 is not the last evaluation's" in capsys.readouterr().err
    assert DIGEST not in json.loads((d / DONE).read_text())


def test_a_config_that_is_no_run_config_is_left_out(run):
    """A DONE without a digest (as before it existed) vouches for nothing: a config.json
    that names no seed, preset or budget is no betrans run."""
    root, d = run
    _edit_json(d / DONE, lambda doc: doc.pop(DIGEST))
    (d / CONFIG).write_text(json.dumps({"train": {"method": "sac"}}))
    runs = load_runs(root)
    assert runs.runs == [] and "train.preset must be a str, got nothing" in runs.problems[d]


def test_exported_results_carry_the_digest(run, tmp_path, capsys):
    root, d = run
    dest = tmp_path / "kept"
    assert main(["export-results", str(root), "--out", str(dest)]) == 0
    kept = dest / d.name
    assert (kept / DONE).read_bytes() == (d / DONE).read_bytes()
    assert [r.path for r in load_runs(dest).runs] == [kept]
    _edit_json(kept / CONFIG, lambda doc: doc["train"]["env"].update(passes=6))
    assert load_runs(dest).runs == []
    assert main(["seal", str(dest)]) == 1  # the edit is not sealed over either


def test_a_run_finished_again_at_a_larger_budget_has_the_new_digest(run):
    root, d = run
    cfg = tiny(steps=600)
    train(cfg, root, progress=False)
    done = json.loads((d / DONE).read_text())
    assert done["env_step"] == 600
    assert [r.path for r in load_runs(root).runs] == [d]


# ---------------------------------------------------------------------------- deep JSON
def _deep(depth=100_000):
    return '{"train": ' + "[" * depth + "]" * depth + "}"


def test_a_deeply_nested_config_is_one_line_in_every_command(finished, run, capsys):
    from betrans.play.robot import resolve_robot

    root, d = run
    (d / CONFIG).write_text(_deep())
    said = f"{d / CONFIG} is nested too deeply"
    runs = load_runs(root)
    assert runs.runs == [] and said in runs.problems[d]
    for argv in (
        ["report", str(root), "--out", str(root / "report"), "--max-probes", "0"],
        ["evaluate", "--robot", str(d)],
        [*ARGV, "--out", str(root)],
        ["export", str(d), "--out", str(root / "exported")],
        ["probe", str(d)],
    ):
        code = main(argv)
        err = capsys.readouterr().err
        if argv[0] == "report":  # the run is left out, the report is written
            assert code == 0 and f"left out {d}: RunFolderError: {said}" in err
        else:
            assert code == 2 and err.startswith("betrans: error: ") and err.count("\n") == 1
            assert err.endswith(f"{said} to be a betrans file\n")
    with pytest.raises(ValueError, match=f"--robot {d}: {said}"):
        resolve_robot(str(d))  # betrans play --robot's
    shutil.copy(finished / CONFIG, d / CONFIG)
    (d / DONE).write_text(_deep())
    assert f"{d / DONE} is nested too deeply" in load_runs(root).problems[d]
    assert main([*ARGV, "--out", str(root)]) == 2
    assert f"{d / DONE} is nested too deeply" in capsys.readouterr().err
