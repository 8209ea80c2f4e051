"""Bad input on the command line gives one clear error line and writes nothing: a latent
source's own range checks run before the run folder is made; an --out that is a file or not
writable is named; a grid run refused by another process's lock leaves that folder alone."""

import json
import os

import pytest

from betrans.cli import main
from betrans.experiments.grid import ERROR, run_one
from betrans.rundir import locked
from betrans.testing import TINY_ARGV, run_cli
from betrans.training import DONE

# the tiny run's options (after `train`), cut to 40 env steps and one evaluation episode
TINY = [*TINY_ARGV[1:], "--steps", "40", "--learning-starts", "20", "--eval-every", "40"]
TINY += ["--eval-envs", "1", "--eval-episodes", "1"]


def test_latent_source_range_error_writes_nothing_and_the_fix_trains(tmp_path, capsys):
    out = tmp_path / "runs"
    argv = ["train", *TINY, "--method", "lili", "--out", str(out)]
    rc = run_cli([*argv, "--latent-opt", "reads=nothing"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("betrans: error:") and err.count("\n") == 1, err
    assert "reads" in err and "nothing" in err
    assert not (out / "fixed-lili-s0").exists()  # no folder that would refuse the fix
    assert run_cli(argv) == 0, capsys.readouterr().err  # the corrected command trains
    assert (out / "fixed-lili-s0" / DONE).exists()


@pytest.mark.parametrize("command", ["train", "sweep", "reproduce", "report"])
@pytest.mark.parametrize("where", ["file", "under-file", "proc"])
def test_unwritable_out_is_one_error_line(command, where, tmp_path, capsys):
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder\n")
    out = {"file": a_file, "under-file": a_file / "sub", "proc": "/proc/betrans-x"}[where]
    grid = ["--quick", "--seeds", "1", "--workers", "1", "--no-progress"]
    argv = {
        "train": ["train", *TINY],
        "sweep": ["sweep", *grid, "--steps", "40", "--method", "oracle"],
        "reproduce": [
            "reproduce",
            *grid,
            "--experiments",
            "fixed",
            "--methods",
            "oracle",
            "--no-estimate",
        ],
        "report": ["report", str(tmp_path)],
    }[command]
    rc = run_cli([*argv, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    last = err.splitlines()[-1]  # the grids print their size first
    assert last.startswith("betrans: error: cannot write ") and err.count("error") == 1, err
    assert str(out) in last
    assert "Traceback" not in err
    assert a_file.read_text() == "not a folder\n"


def test_grid_run_in_a_locked_folder_writes_no_error_file(tmp_path, tiny):
    cfg = tiny(steps=40, learning_starts=20, eval_every=40, eval_envs=1, eval_episodes=1)
    run_dir = tmp_path / cfg.run_name()
    run_dir.mkdir()
    with locked(run_dir):  # as if another process were training it
        status, _, error = run_one(cfg, str(tmp_path))
    assert status == "elsewhere"  # left to the process that trains it, not failed
    assert "another process" in error and f"pid {os.getpid()}" in error
    assert not (run_dir / ERROR).exists()
    assert sorted(p.name for p in run_dir.iterdir()) == [".lock"]  # nothing else written


def test_seeds_and_learning_rates_out_of_range_are_one_line_errors(tmp_path, capsys):
    from betrans.cli import main

    for argv, msg in [
        (["train", "--eval-seed", "-1"], "eval_seed must be an integer in 0.."),
        (["train", "--seed", "99999999999999999999"], "seed must be an integer in 0.."),
        (["train", "--sac.policy-lr", "inf"], "policy_lr=inf is invalid"),
        (["train", "--method", "betrans", "--latent-opt", "bt_lr=Infinity"], "bt_lr must be"),
    ]:
        assert main([*argv, "--out", str(tmp_path / "x")]) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1, (argv, err)
    assert not (tmp_path / "x").exists()


def test_inputs_that_once_slipped_through_are_one_line_errors(tmp_path, capsys):
    """A class that is no partner, BeTrans window sizes that blamed the other option, a
    partner option only its constructor refuses (in a dry-run sweep, not in every run later),
    a replay buffer smaller than a batch, a negative probe cap."""
    out = ["--out", str(tmp_path / "x")]
    dry = ["sweep", "--dry-run", "--method", "sac", *out]
    for argv, msg in [
        (["train", "--partner", "builtins:int", *out], "'builtins:int' is not a partner class"),
        (["train", "--method", "betrans", "--latent-opt", "chunk=0", *out], "chunk must be an"),
        (["train", "--method", "betrans", "--latent-opt", "block_size=5", *out],
         "block_size must be an integer >= 10"),
        (["train", "--method", "betrans", "--latent-opt", "block_size=20", *out],
         "raise block_size to 510 or lower chunk"),
        ([*dry, "--partner", "alternator", "--param", "partner.per=bogus"],
         "partner 'alternator': per must be 'episode' or 'pass', got 'bogus'"),
        ([*dry, "--partner", "lagged-follower", "--partner-opt", "lag=-1"],
         "partner 'lagged-follower': lag must be an integer in 1..100"),
        (["train", "--buffer-size", "10", *out], "buffer_size must be >= sac.batch_size = 256"),
        (["report", str(tmp_path), "--max-probes", "-1"], "--max-probes must be an integer >= 0"),
    ]:  # fmt: skip
        assert run_cli(argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and err.startswith("betrans: error:") and err.count("\n") == 1, (
            argv,
            err,
        )
    assert not (tmp_path / "x").exists()


def test_a_run_is_not_exported_onto_itself(tmp_path, capsys):
    out = tmp_path / "runs"
    assert run_cli(["train", *TINY, "--out", str(out)]) == 0
    run = out / "fixed-oracle-s0"
    before = (run / "checkpoint.pt").read_bytes()
    assert run_cli(["export", str(run), "--out", str(run)]) == 2
    assert "--out must be another folder than the run" in capsys.readouterr().err
    assert (run / "checkpoint.pt").read_bytes() == before


def test_steps_short_of_one_evaluation_are_warned(tmp_path, capsys):
    argv = ["train", *TINY, "--eval-every", "400", "--out", str(tmp_path)]
    assert run_cli(argv) == 0
    assert "warning: --eval-every 400 > --steps 40" in capsys.readouterr().err


@pytest.mark.parametrize("garbage", [b"[]", b"\xff\xfe", b'{"runs": [3, {"no": "key"}]}'])
def test_a_garbled_grid_summary_does_not_stop_the_grid(tmp_path, garbage, tiny):
    from betrans.experiments import run_grid

    summary = tmp_path / "grid-summary.json"
    summary.write_bytes(garbage)
    result = run_grid([(tiny(steps=200), tmp_path / "exp" / "v")], progress=False, summary=summary)
    assert result.ok
    doc = json.loads(summary.read_text())
    assert [e["status"] for e in doc["runs"]] == ["done"]


def test_the_summary_counts_every_run_it_lists_and_this_grids_apart(tmp_path, tiny):
    """Two grids of one root share grid-summary.json: its counts cover both grids' runs."""
    from betrans.experiments import run_grid

    summary = tmp_path / "grid-summary.json"
    other = {"key": "other/v/run", "status": "failed", "owner": "elsewhere:1"}
    summary.write_text(json.dumps({"counts": {"failed": 1}, "runs": [other]}))
    result = run_grid([(tiny(steps=200), tmp_path / "exp" / "v")], progress=False, summary=summary)
    assert result.ok
    doc = json.loads(summary.read_text())
    assert sorted(e["status"] for e in doc["runs"]) == ["done", "failed"]
    assert doc["counts"] == {"failed": 1, "done": 1}
    assert doc["grid"]["counts"] == {"done": 1}


def test_a_sweep_axis_that_does_not_apply_to_a_method_runs_it_once(capsys):
    argv = ["sweep", "--param", "latent.kind=continuous,discrete", "--method", "betrans,sac"]
    assert main([*argv, "--seeds", "1", "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[-1] == "3 runs" and sum("-sac-" in line for line in out) == 1
