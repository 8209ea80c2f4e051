"""Populations (betrans.populations): the seeds of a cell trained together are the solo runs."""

import csv

import numpy as np
import pytest
import torch

from betrans.cli import main
from betrans.populations import (
    check_memory,
    check_population,
    parse_seeds,
    train_population,
)
from betrans.rundir import CHECKPOINT, DONE, ERROR, RunLockedError, locked
from betrans.testing import METHOD_RUNS
from betrans.training import Trainer, train

RUNS = {"sac": dict(method="sac"), **METHOD_RUNS}


def rows(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def assert_same_run(a, b, tol=1e-5):
    """The runs in folders a and b have the same metrics and final SAC parameters (to tol)."""
    ra, rb = rows(a), rows(b)
    assert [r.keys() for r in ra] == [r.keys() for r in rb]
    for x, y in zip(ra, rb, strict=True):
        for k in x:
            if x[k] == y[k]:
                continue
            np.testing.assert_allclose(float(x[k]), float(y[k]), rtol=tol, atol=tol, err_msg=k)
    pa = torch.load(a / CHECKPOINT, weights_only=True)["agent"]["model"]
    pb = torch.load(b / CHECKPOINT, weights_only=True)["agent"]["model"]
    assert pa.keys() == pb.keys()
    for k in pa:
        torch.testing.assert_close(pa[k], pb[k], rtol=tol, atol=tol, msg=k)


@pytest.mark.parametrize("kw", RUNS.values(), ids=RUNS.keys())
def test_a_member_is_the_solo_run_of_its_seed(kw, tmp_path, tiny):
    cfgs = [tiny(seed=s, **kw) for s in (0, 1)]
    for c in cfgs:
        train(c, tmp_path / "solo", progress=False)
    dirs = train_population(cfgs, tmp_path / "pop", progress=False)
    for c, d in zip(cfgs, dirs, strict=True):
        assert (d / DONE).exists()
        assert_same_run(tmp_path / "solo" / c.run_name(), d)
    # 76 SAC updates (from env step 100 to 400, one per 4 env steps): more than 50
    assert rows(dirs[0])[-1]["updates"] == "76"


def test_members_are_independent(tmp_path, tiny):
    """Seed 1's run is the same whether seed 0 (another member) is beside it or not."""
    with_0 = train_population([tiny(seed=s) for s in (0, 1, 2)], tmp_path / "a", progress=False)
    without = train_population([tiny(seed=s) for s in (1, 2)], tmp_path / "b", progress=False)
    assert_same_run(with_0[1], without[0])
    assert_same_run(with_0[2], without[1])
    assert rows(with_0[0]) != rows(with_0[1])  # different seeds, different runs


@pytest.mark.parametrize("n", [3, 4], ids=["killed-between-members", "killed-after-all"])
def test_a_killed_population_resumes_to_the_same_numbers(
    n, tmp_path, monkeypatch, tiny, crash_at_checkpoint
):
    cfgs = [tiny(seed=s) for s in (0, 1)]
    whole = train_population(cfgs, tmp_path / "whole", progress=False)
    # the checkpoints: 1-2 at env step 0 (members 0, 1), 3-4 at step 200, 5-6 at 400
    original = crash_at_checkpoint(n)
    with pytest.raises(KeyboardInterrupt):
        train_population(cfgs, tmp_path / "cut", progress=False)
    cut = [tmp_path / "cut" / c.run_name() for c in cfgs]
    assert [len(rows(d)) for d in cut] == ([2, 1] if n == 3 else [2, 2])
    monkeypatch.setattr(Trainer, "save_checkpoint", original)
    train_population(cfgs, tmp_path / "cut", progress=False)
    for a, b in zip(whole, cut, strict=True):
        assert_same_run(a, b, tol=1e-6)


def test_a_finished_member_is_skipped(tmp_path, tiny):
    done = train(tiny(seed=1), tmp_path, progress=False)
    before = (done / DONE).stat().st_mtime_ns
    dirs = train_population([tiny(seed=s) for s in (0, 1, 2)], tmp_path, progress=False)
    assert (done / DONE).stat().st_mtime_ns == before
    assert all((d / DONE).exists() for d in dirs)


def test_a_finished_population_runs_on_to_a_larger_budget(tmp_path, tiny):
    """Members finished at 400 steps and run on to 800 are the solo runs of 800 steps."""
    dirs = train_population([tiny(seed=s) for s in (0, 1)], tmp_path / "pop", progress=False)
    longer = [tiny(seed=s, steps=800) for s in (0, 1)]
    assert train_population(longer, tmp_path / "pop", progress=False) == dirs
    for c, d in zip(longer, dirs, strict=True):
        assert_same_run(train(c, tmp_path / "solo", progress=False), d)
        assert rows(d)[-1]["env_step"] == "800"


def test_a_member_another_process_trains_is_left_to_it(tmp_path, tiny):
    """The others train; the error names the busy member's folder, which is left as it was."""
    cfgs = [tiny(seed=s) for s in (0, 1, 2)]
    busy = tmp_path / cfgs[1].run_name()
    busy.mkdir()
    with locked(busy), pytest.raises(RunLockedError, match="s1 is being trained"):
        train_population(cfgs, tmp_path, progress=False, population=2)
    assert sorted(p.name for p in busy.iterdir()) == [".lock"]
    for c in (cfgs[0], cfgs[2]):
        assert (tmp_path / c.run_name() / DONE).exists()
    assert not list(tmp_path.rglob(ERROR))
    # two busy members: one error names both
    with locked(tmp_path / cfgs[0].run_name()), locked(busy):
        longer = [tiny(seed=s, steps=800) for s in (0, 1, 2)]
        with pytest.raises(RunLockedError, match=r"s0 is being .*; so are fixed-oracle-s1$"):
            train_population(longer, tmp_path, progress=False)


def test_population_size_splits_the_seeds(tmp_path, tiny):
    dirs = train_population(
        [tiny(seed=s) for s in (0, 1, 2)], tmp_path / "split", progress=False, population=2
    )
    solo = train(tiny(seed=2), tmp_path / "solo", progress=False)
    assert_same_run(dirs[2], solo)


def test_bad_populations_are_clear_errors(tmp_path, tiny):
    assert parse_seeds("0-3,7") == [0, 1, 2, 3, 7]
    assert parse_seeds("5") == [5]
    with pytest.raises(ValueError, match=r"--seeds: the range 3-1 is empty"):
        parse_seeds("3-1")
    with pytest.raises(ValueError, match=r"--seeds must be seeds like 0-9"):
        parse_seeds("a-b")
    with pytest.raises(ValueError, match=r"--seeds: a seed is given twice"):
        parse_seeds("0-2,1")
    with pytest.raises(
        ValueError, match=r"differ only in their seed; seed 1 differs .* \['steps'\]"
    ):
        check_population([tiny(seed=0), tiny(seed=1, steps=800)])
    with pytest.raises(ValueError, match=r"distinct seeds"):
        check_population([tiny(seed=0), tiny(seed=0)])
    with pytest.raises(ValueError, match=r"population must be an integer in 1\.\.1024"):
        train_population([tiny()], tmp_path, population=0)
    trainer = Trainer(tiny(), tmp_path / "x")
    with pytest.raises(ValueError, match=r"--seeds/--population: a population of 10 members"):
        check_memory(trainer, 10, available=1_000)
    check_memory(trainer, 10, available=10**12)
    assert not (tmp_path / "x").exists()


def test_train_seeds_on_the_command_line(tmp_path, capsys, tiny_argv):
    assert main([*tiny_argv, "--out", str(tmp_path), "--seeds", "0-1"]) == 0
    out = capsys.readouterr().out
    for s in (0, 1):
        assert (tmp_path / f"fixed-oracle-s{s}" / DONE).exists()
        assert f"fixed-oracle-s{s}: held-out return" in out
    assert main([*tiny_argv, "--out", str(tmp_path), "--seeds", "3-1"]) == 2
    assert "--seeds: the range 3-1 is empty" in capsys.readouterr().err
    assert main([*tiny_argv, "--out", str(tmp_path), "--seeds", "0-1", "--seed", "3"]) == 2
    assert "give --seed or --seeds, not both" in capsys.readouterr().err
