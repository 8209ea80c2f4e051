"""The command line tells what it did: a grid run another process trains is left to it, not
failed; `evaluate --envs N` plays held-out humans 0..N-1 whatever N; a bad robot is named
before a busy port, and the trust gate and pre-training progress read alike everywhere."""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from betrans import partners
from betrans.testing import run_cli

SWEEP = ["sweep", "--quick", "--seeds", "2", "--workers", "1", "--no-progress"]
SWEEP += ["--steps", "40", "--method", "oracle"]


@pytest.fixture
def hold_lock():
    """hold_lock(run_dir): another process takes the run folder's lock, as a grid training it
    would; returns that process (ended after the test)."""
    procs = []

    def hold(run_dir):
        run_dir.mkdir(parents=True, exist_ok=True)
        code = textwrap.dedent(f"""
            import fcntl, os, sys, time
            fd = os.open({str(run_dir / ".lock")!r}, os.O_RDWR | os.O_CREAT, 0o644)
            fcntl.flock(fd, fcntl.LOCK_EX)
            os.write(fd, f"{{os.getpid()}}\\n".encode())
            print("held", flush=True)
            time.sleep(120)
        """)
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        procs.append(proc)
        assert proc.stdout.readline().strip() == "held"
        return proc

    yield hold
    for proc in procs:
        proc.kill()
        proc.wait()


# ---------------------------------------------------------------------------- sweep
def test_a_run_another_grid_trains_is_running_elsewhere_not_failed(tmp_path, capsys, hold_lock):
    out = tmp_path / "runs"
    assert run_cli([*SWEEP, "--out", str(out), "--dry-run"]) == 0
    mine, theirs = [line for line in capsys.readouterr().out.splitlines() if "/" in line]
    mine, theirs = Path(mine), Path(theirs)
    other = hold_lock(theirs)
    rc = run_cli([*SWEEP, "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 1, captured.err  # not every run is complete yet
    assert "grid: 1 done, 1 elsewhere" in captured.out, captured.out
    key = f"sweep/default/{theirs.name}"
    assert f"running elsewhere {key}: " in captured.out and f"pid {other.pid}" in captured.out
    assert "failed" not in captured.out
    assert (mine / "DONE").exists()
    assert not (theirs / "error.txt").exists()
    doc = json.loads((out / "grid-summary.json").read_text())
    statuses = {e["key"]: e["status"] for e in doc["runs"]}
    assert statuses == {f"sweep/default/{mine.name}": "done", key: "elsewhere"}
    assert doc["grid"]["counts"] == {"done": 1, "elsewhere": 1}


def test_the_summary_keeps_the_word_of_the_grid_that_trains_a_run(tmp_path):
    from betrans.experiments.grid import _Tracker, as_specs
    from betrans.testing import tiny

    specs = as_specs([(tiny(steps=200), tmp_path / "exp" / "v")])
    summary = tmp_path / "grid-summary.json"
    tracker = _Tracker(specs, summary, "local", 1, progress=False)
    (r,) = tracker.results
    tracker.set(r, "running")
    owner = f"{socket.gethostname()}:1"  # the other grid, which finished the run meanwhile
    theirs = {"key": r.key, "status": "done", "owner": owner}
    summary.write_text(json.dumps({"runs": [theirs]}))
    tracker.set(r, "elsewhere", 1.0, "being trained by another process (pid 1)")
    (entry,) = json.loads(summary.read_text())["runs"]
    assert (entry["status"], entry["owner"]) == ("done", owner)
    theirs["status"] = "failed"  # a grid that failed it is no word on the run now
    summary.write_text(json.dumps({"runs": [theirs]}))
    tracker.set(r, "elsewhere", 1.0, "being trained by another process (pid 1)")
    (entry,) = json.loads(summary.read_text())["runs"]
    assert (entry["status"], entry["owner"]) == ("elsewhere", tracker.owner)


def test_a_run_finished_elsewhere_by_the_grids_end_is_complete(tmp_path):
    from betrans.experiments.grid import _Tracker, as_specs
    from betrans.testing import tiny
    from betrans.training import train

    cfg = tiny(steps=200)
    specs = as_specs([(cfg, tmp_path / "exp" / "v")])
    tracker = _Tracker(specs, tmp_path / "grid-summary.json", "local", 1, progress=False)
    (r,) = tracker.results
    tracker.set(r, "elsewhere", 1.0, "being trained by another process (pid 1)")
    train(cfg, tmp_path / "exp" / "v", progress=False)  # the other process ends it
    tracker.settle()
    assert (r.status, r.error) == ("skipped", None)


def test_a_run_locked_alone_is_elsewhere(tmp_path, hold_lock):
    from betrans.experiments.grid import ERROR, run_one
    from betrans.testing import tiny

    cfg = tiny(steps=200)
    other = hold_lock(tmp_path / cfg.run_name())
    status, _, error = run_one(cfg, str(tmp_path))
    assert status == "elsewhere" and f"pid {other.pid}" in error
    assert not (tmp_path / cfg.run_name() / ERROR).exists()


# ---------------------------------------------------------------------------- evaluate
def _evaluate(capsys, *extra):
    argv = ["evaluate", "--robot", "pretrained:sac-changing", "--episodes", "2", "--json"]
    assert run_cli([*argv, *extra]) == 0
    return json.loads(capsys.readouterr().out)


def test_held_out_human_i_is_the_same_whatever_envs(capsys):
    every = _evaluate(capsys)  # the run's 16 held-out humans
    assert every["humans"] == every["human_set"] == 16
    for n in (1, 4, 20):
        some = _evaluate(capsys, "--envs", str(n))
        assert some["humans"] == n
        assert some["returns"][: 2 * min(n, 16)] == every["returns"][: 2 * min(n, 16)], n


def test_evaluate_says_which_humans_it_played(capsys):
    argv = ["evaluate", "--robot", "pretrained:sac-changing", "--episodes", "1", "--envs", "4"]
    assert run_cli(argv) == 0
    assert "over 4 humans x 1 episodes (held-out humans 0-3)" in capsys.readouterr().out


def test_the_default_evaluation_is_trainings(tmp_path):
    """The run's own set of held-out humans is played as training plays it; a smaller count
    takes its first humans, a larger one adds sets of new humans."""
    from betrans.testing import tiny
    from betrans.training import build_robot, evaluate, greedy, play_sessions

    cfg = tiny(eval_envs=3, eval_episodes=2)
    source, agent = build_robot(cfg, "cpu")
    env_cfg = cfg.env_config(humans="eval")
    before = play_sessions(env_cfg, source, greedy(agent), 3, 2, cfg.eval_seed)
    np.testing.assert_array_equal(evaluate(cfg, agent, source), before)
    np.testing.assert_array_equal(evaluate(cfg, agent, source, set_size=3), before)
    np.testing.assert_array_equal(evaluate(cfg, agent, source, envs=2, set_size=3), before[:4])
    seven = evaluate(cfg, agent, source, envs=7, set_size=3)
    assert seven.shape == (14,)
    np.testing.assert_array_equal(seven[:6], before)
    np.testing.assert_array_equal(evaluate(cfg, agent, source, envs=5, set_size=3), seven[:10])


def test_a_recording_of_some_held_out_humans_holds_them_alone(tmp_path):
    from betrans.datasets import Recorder
    from betrans.testing import tiny
    from betrans.training import build_robot, evaluate

    cfg = tiny(eval_envs=3, eval_episodes=2)
    source, agent = build_robot(cfg, "cpu")
    weights = {}
    for n in (2, 3, 5):
        rec = Recorder()
        evaluate(cfg, agent, source, envs=n, set_size=3, on_step=rec.on_step)
        kept = rec.kept()
        assert len(kept) == 2 * n
        assert [e["metadata"]["session"] for e in kept] == [i // 2 for i in range(2 * n)]
        weights[n] = [tuple(e["metadata"]["weights"]) for e in kept]
    assert weights[2] == weights[3][:4] and weights[3] == weights[5][:6]


# ---------------------------------------------------------------------------- robot, partner
def test_play_names_a_bad_robot_before_a_busy_port(capsys):
    pytest.importorskip("uvicorn")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        rc = run_cli(["play", "--robot", "pretrained:nope", "--port", str(port), "--no-browser"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert "--robot pretrained:nope: no pretrained robot 'nope'" in err and "--port" not in err


def test_a_missing_pretrain_dataset_names_what_train_takes(tmp_path, capsys, monkeypatch):
    pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    out = tmp_path / "runs"
    rc = run_cli(["train", "--method", "betrans", "--pretrain-data", "betrans/nosuch", "--out",
                str(out), "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert "no dataset betrans/nosuch-v0" in err and "--pretrain-data DIR/" in err
    assert "--datasets" not in err  # a flag train does not have
    assert not out.exists()


PARTNER_MODULE = """
import os

from betrans.humans.partner import Partner

os.environ["BETRANS_TEST_PARTNER_IMPORTS"] = str(
    int(os.environ.get("BETRANS_TEST_PARTNER_IMPORTS", "0")) + 1
)


class Stay(Partner):
    def __init__(self, n_targets=9):
        self.row = n_targets // 2

    def reset(self, rng):
        pass

    def choose(self, history):
        return self.row
"""


@pytest.fixture
def own_partner_run(tmp_path, monkeypatch):
    """A tiny run trained against a module:Class partner (its module then forgotten) and a
    counter of that module's imports."""
    from betrans.testing import TINY_ARGV as ARGV

    (tmp_path / "cli_hardening_partner.py").write_text(PARTNER_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("BETRANS_TEST_PARTNER_IMPORTS", "0")
    monkeypatch.delenv("BETRANS_TRUST_PARTNER", raising=False)
    out = tmp_path / "runs"
    argv = [*ARGV, "--partner", "cli_hardening_partner:Stay", "--out", str(out)]
    assert run_cli(argv) == 0

    def forget():
        sys.modules.pop("cli_hardening_partner", None)
        partners._table.cache_clear()  # the options it read from the class

    forget()
    monkeypatch.setenv("BETRANS_TEST_PARTNER_IMPORTS", "0")
    yield out / "fixed-oracle-s0"
    forget()


def _imports():
    return int(os.environ["BETRANS_TEST_PARTNER_IMPORTS"])


@pytest.mark.parametrize("trust", [[], ["--trust-partner"]])
def test_evaluating_against_another_partner_imports_not_the_runs(own_partner_run, capsys, trust):
    argv = ["evaluate", "--robot", str(own_partner_run), "--partner", "biased", "--json", *trust]
    assert run_cli(argv) == 0, capsys.readouterr().err
    assert json.loads(capsys.readouterr().out)["partner"] == "biased"
    assert _imports() == 0 and "cli_hardening_partner" not in sys.modules


def test_evaluating_against_the_runs_own_partner_still_asks_for_trust(own_partner_run, capsys):
    assert run_cli(["evaluate", "--robot", str(own_partner_run)]) == 2
    assert "--trust-partner" in capsys.readouterr().err and _imports() == 0
    assert run_cli(["evaluate", "--robot", str(own_partner_run), "--trust-partner"]) == 0
    assert _imports() == 1


def test_probe_takes_trust_partner(own_partner_run, capsys):
    argv = ["probe", str(own_partner_run), "--humans", "4", "--episodes", "2"]
    assert run_cli(argv) == 2
    assert "--trust-partner" in capsys.readouterr().err and _imports() == 0
    assert run_cli([*argv, "--trust-partner"]) == 0, capsys.readouterr().err
    assert (own_partner_run / "probe-4.json").exists() and _imports() == 1


# ---------------------------------------------------------------------------- pre-training
def test_pretraining_on_a_dataset_prints_its_progress(tmp_path, capsys, monkeypatch):
    pytest.importorskip("minari")
    from betrans.testing import TINY_ARGV as ARGV

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    game = ["--travel-steps", "2", "--n-targets", "9", "--env", "passes=3"]
    assert run_cli(["record", "--episodes", "4", "--session", "2", "--name", "pre", *game]) == 0
    capsys.readouterr()
    latent = ["n_layer=1", "n_embd=16", "n_head=2", "pretrain_steps=200", "pretrain_updates=3"]
    bt = [x for kv in latent for x in ("--latent-opt", kv)]
    train = [a for a in ARGV if a != "--no-progress"] + ["--method", "betrans", *bt]
    train += ["--pretrain-data", "pre", "--steps", "200", "--out", str(tmp_path / "runs")]
    assert run_cli(train) == 0
    err = capsys.readouterr().err
    assert "betrans: pre-training the latent source on dataset pre\n" in err, err
    assert "betrans: pre-training data ready: " in err
    assert "pre-training: 100%" in err and "3/3" in err  # the bar of its updates
    assert "betrans: pre-trained in " in err
    quiet = train[:]
    quiet[-1] = str(tmp_path / "quiet")
    assert run_cli([*quiet, "--no-progress"]) == 0
    assert "pre-train" not in capsys.readouterr().err
