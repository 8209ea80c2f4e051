"""The experiment grids: presets expand to the paper's runs; the estimate; the
reproduce/sweep/report commands (the runner itself: tests/test_grid.py)."""

import dataclasses
import json
import time
from collections import Counter

import numpy as np
import pytest

from betrans.cli import main
from betrans.experiments import expand
from betrans.experiments.presets import FULL, PAPER, QUICK, check_difficulty, paper_methods
from betrans.training import DONE, TrainConfig


# ---------------------------------------------------------------------------- presets
def test_a_profile_sets_a_budget_per_experiment(tmp_path):
    longer = dataclasses.replace(
        QUICK, per_method={"sac": {"steps": 4_000}}, per_experiment={"noisy": {"steps": 30_000}}
    )
    specs = expand(["fixed", "noisy"], longer, seeds=1, root=tmp_path, methods=["oracle", "sac"])
    steps = {(s.experiment, s.config.method): s.config.steps for s in specs}
    # the experiment's budget wins over the method's, the profile's is the rest
    assert steps == {
        ("fixed", "oracle"): 10_000,
        ("fixed", "sac"): 4_000,
        ("noisy", "oracle"): 30_000,
        ("noisy", "sac"): 30_000,
    }


def test_presets_expand_quick_and_full(tmp_path):
    quick = expand(None, "quick", root=tmp_path)
    full = expand(None, "full", root=tmp_path)
    for specs, p in ((quick, QUICK), (full, FULL)):
        assert len({s.run_dir for s in specs}) == len(specs)  # distinct folders
        assert all(s.config.experiment == s.experiment for s in specs)
        assert all(s.out == tmp_path / s.experiment / s.variant for s in specs)
        assert {s.config.seed for s in specs} == set(range(p.seeds))
        by = Counter(s.experiment for s in specs)
        for main_exp in ("fixed", "noisy", "changing", "long-history"):
            assert by[main_exp] == len(paper_methods()) * p.seeds
            preset = {s.config.preset for s in specs if s.experiment == main_exp}
            assert preset == {main_exp}
        assert by["sweep-travel-steps"] == len(p.travel_steps) * 3 * p.seeds
        assert by["sweep-targets"] == len(p.n_targets) * len(paper_methods()) * p.seeds
        assert by["latent"] == 2 * p.seeds
        travel = [s.config for s in specs if s.experiment == "sweep-travel-steps"]
        assert all(c.n_targets / c.travel_steps > 2 for c in travel)  # the paper's K/N > 2
        assert len({c.n_targets for c in travel}) == 1  # only N varies
        ns = {c.travel_steps for c in travel}
        assert any(2 * n in ns for n in ns)  # a doubling of the travel steps (paper: 5 -> 10)
        targets = [s.config for s in specs if s.experiment == "sweep-targets"]
        assert len({c.travel_steps for c in targets}) == 1
        assert min(c.n_targets / c.travel_steps for c in targets) < 2
        kinds = {s.variant: s.config.latent["kind"] for s in specs if s.experiment == "latent"}
        assert kinds == {"latent=continuous": "continuous", "latent=discrete": "discrete"}
    assert len(quick) == 76 and len(full) == 750
    assert {s.config.steps for s in full} == {200_000}
    assert {s.config.update_schedule() for s in full} == {(8, 1)}  # the measured budget
    assert {s.config.steps for s in quick} == {QUICK.train["steps"]}
    f = next(s.config for s in full if s.experiment == "fixed")
    assert (f.travel_steps, f.n_targets, f.env) == (5, 15, {})
    q = next(s.config for s in quick if s.experiment == "fixed" and s.config.method == "betrans")
    assert q.env == {"passes": 3} and q.latent["n_layer"] == 1
    # the long-history preset keeps its own passes=1 over the quick profile's passes=3
    lh = next(s.config for s in quick if s.experiment == "long-history")
    assert "passes" not in lh.env and lh.env_config().passes == 1


def test_paper_profile_is_the_papers_game_at_a_budget_that_runs_here(tmp_path):
    paper = expand(None, "paper", root=tmp_path)
    full = {s.key: s.config for s in expand(None, "full", root=tmp_path)}
    assert {s.config.seed for s in paper} == set(range(10))
    main = [s for s in paper if s.experiment in ("fixed", "noisy", "changing", "long-history")]
    assert len(main) == 4 * 5 * 10
    for s in main:  # the same game, SAC and methods as the full profile's run of that name
        f = full[s.key]
        assert (s.config.travel_steps, s.config.n_targets, s.config.env) == (5, 15, {})
        assert (s.config.env, s.config.sac, s.config.partner) == (f.env, f.sac, f.partner)
        assert s.config.update_schedule() == f.update_schedule() == (8, 1)
        # 50k, but noisy learns slower and gets 100k (measured, docs/results-0.5.md)
        assert s.config.steps == (100_000 if s.experiment == "noisy" else 50_000)
        assert PAPER.train["steps"] == 50_000
        if s.config.method == "betrans":  # the one departure: a narrower BeTrans, one token a step
            assert s.config.latent == {
                "n_embd": 64,
                "n_head": 4,
                "pretrain_updates": 110,
                "tokens_per_step": 1,
            }
        else:
            assert s.config.latent == f.latent
    travel = [s.config for s in paper if s.experiment == "sweep-travel-steps"]
    assert {c.travel_steps for c in travel} == {5, 10}  # the claim's "doubled from 5 to 10"
    # at K = 25 the Oracle flattens at ~70k (N = 5) and ~100k (N = 10): measured, 200k
    assert {c.steps for c in travel} == {200_000}
    targets = {s.config.steps for s in paper if s.experiment == "sweep-targets"}
    assert targets == {50_000}


def test_presets_options_and_errors(tmp_path):
    specs = expand("fixed,latent", "quick", seeds=[3, 5], root=tmp_path, methods=["betrans"])
    assert {s.config.seed for s in specs} == {3, 5}
    assert {s.experiment for s in specs} == {"fixed", "latent"}
    assert {s.config.method for s in specs} == {"betrans"}
    assert len(specs) == 3 * 2
    with pytest.raises(ValueError, match="unknown experiment"):
        expand("fixd", "quick")
    with pytest.raises(ValueError, match="unknown method"):
        expand("fixed", "quick", methods=["nope"])
    with pytest.raises(ValueError, match="seeds"):
        expand("fixed", "quick", seeds=0)
    with pytest.raises(ValueError, match="K/N > 2"):
        check_difficulty(40, 20)


# ---------------------------------------------------------------------------- the commands
def test_cli_dry_runs_and_errors(tmp_path, capsys):
    assert main(["reproduce", "--quick", "--dry-run", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip().endswith("76 runs")
    argv = ["reproduce", "--quick", "--dry-run", "--experiments", "fixed,noisy", "--seeds", "3"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip().endswith(f"{2 * 5 * 3} runs")
    argv = ["reproduce", "--profile", "paper", "--dry-run", "--experiments", "changing"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip().endswith(f"{5 * 10} runs")
    assert main(["reproduce", "--profile", "quick", "--dry-run", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip().endswith("76 runs")
    # the points of a sweep one claim needs: sweep-targets at K = 5 and 8, every method
    argv = ["reproduce", "--profile", "paper", "--dry-run", "--experiments", "sweep-targets"]
    argv += ["--variant", "n_targets=5", "--variant", "n_targets=8", "--out", str(tmp_path)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.strip().endswith(f"{2 * 5 * 10} runs")
    assert f"{tmp_path}/sweep-targets/n_targets=8/fixed-rnn-lili-s9" in out
    assert "n_targets=15" not in out and "n_targets=25" not in out
    # seeds as a range: the other half of a grid split by seeds between two machines
    assert main([*argv, "--seeds", "5-9"]) == 0
    out = capsys.readouterr().out
    assert out.strip().endswith(f"{2 * 5 * 5} runs")
    assert "fixed-sac-s5" in out and "fixed-sac-s9" in out and "fixed-sac-s4" not in out
    sweep = ["sweep", "--param", "travel_steps=2", "--method", "sac", "--dry-run"]
    assert main([*sweep, "--seeds", "3,7", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "fixed-sac-s3" in out and "fixed-sac-s7" in out and out.strip().endswith("2 runs")
    sweep = ["sweep", "--param", "travel_steps=5,10", "--param", "obs_noise=0,1"]
    sweep += ["--method", "betrans,sac", "--seeds", "2", "--dry-run", "--out", str(tmp_path)]
    assert main(sweep) == 0
    out = capsys.readouterr().out
    assert out.strip().endswith("16 runs")
    assert f"{tmp_path}/sweep/travel_steps=10,obs_noise=1/fixed-sac-s1" in out
    for argv, msg in [
        (["reproduce", "--experiments", "fixd", "--dry-run"], "unknown experiment"),
        (
            ["reproduce", "--experiments", "sweep-targets", "--variant", "n_targets=7"],
            "variant: unknown point(s) ['n_targets=7']",
        ),
        (["reproduce", "--quick", "--profile", "paper", "--dry-run"], "--quick and --profile"),
        (["sweep", "--param", "bogus=1", "--dry-run"], "unknown sweep parameter"),
        (["sweep", "--param", "sac.nope=1", "--dry-run"], "unknown SAC option"),
        (["sweep", "--param", "travel_steps=99", "--dry-run"], "travel_steps"),
        (["sweep", "--method", "nope", "--dry-run"], "unknown method"),
        (["reproduce", "--quick", "--seeds", "0", "--dry-run"], "--seeds must be a count >= 1"),
        (["reproduce", "--quick", "--seeds", "9-5", "--dry-run"], "--seeds: the range 9-5"),
        (["sweep", "--seeds", "x", "--dry-run"], "--seeds must be seeds like 0-9"),
        (["reproduce", "--seeds", "0-99999999", "--dry-run"], "--seeds: at most 1000 seeds"),
        (["reproduce", "--seeds", "5000", "--dry-run"], "--seeds: at most 1000 seeds"),
        (["reproduce", "--quick", "--workers", "0"], "--workers must be an integer >= 1"),
        (["reproduce", "--quick", "--population", "0"], "--population must be an integer >= 1"),
        (["sweep", "--population", "-1", "--dry-run"], "--population must be an integer >= 1"),
        (["sweep", "--backend", "local", "--address", "auto"], "ray backend only"),
        (["report", str(tmp_path / "missing")], "no such folder"),
        # bad co-pass options end in one line and exit status 2, before anything runs
        # on the command line a boolean is true/false (yes/no, on/off, 1/0); anything else errs
        (["train", "--env", "stochastic=maybe"], "stochastic"),
        (["train", "--env", "obs_noise=Infinity"], "obs_noise must be a finite number >= 0"),
        (["train", "--env", "obs_noise=NaN"], "obs_noise must be a finite number >= 0"),
        (["train", "--env", "passes=true"], "CoPassConfig.passes=True is invalid"),
        (["train", "--env", 'population={"lam": 0.3}'], "unknown population option(s) ['lam']"),
        (["train", "--env", "travel_steps=3"], "travel_steps: set it directly (--travel-steps)"),
        (["train", "--env", "humans=eval"], "humans is set by the trainer"),
        (["sweep", "--param", "stochastic=maybe", "--dry-run"], "stochastic"),
    ]:
        assert main([*argv, "--out", str(tmp_path / "bad")]) == 2, argv
        err = capsys.readouterr().err
        assert msg in err, argv
        assert err.splitlines()[-1].startswith("betrans: error: "), argv
        assert err.count("betrans: error:") == 1 and "Traceback" not in err, argv
        if "humans" in argv[-1]:
            assert "--humans" not in err  # no such flag
    assert not (tmp_path / "bad").exists()
    # a repeated sweep value is one run, listed once
    argv = ["sweep", "--param", "travel_steps=2,2,3", "--method", "sac", "--seeds", "1"]
    assert main([*argv, "--dry-run", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert out.count("travel_steps=2/") == 1 and out.strip().endswith("2 runs")


def test_cli_sweep_runs(tmp_path, capsys):
    argv = ["sweep", "--param", "travel_steps=2,3", "--method", "oracle", "--seeds", "1"]
    argv += ["--quick", "--steps", "300", "--workers", "2", "--no-progress"]
    argv += ["--out", str(tmp_path), "--name", "mini"]
    assert main(argv) == 0
    done = sorted(p.parent.relative_to(tmp_path) for p in tmp_path.rglob(DONE))
    assert [str(p) for p in done] == [
        "mini/travel_steps=2/fixed-oracle-s0",
        "mini/travel_steps=3/fixed-oracle-s0",
    ]
    cfg = json.loads((tmp_path / done[0] / "config.json").read_text())["train"]
    assert cfg["experiment"] == "mini" and cfg["steps"] == 300 and cfg["travel_steps"] == 2
    assert "2 done" in capsys.readouterr().out


def test_the_estimate_counts_each_runs_work_from_its_unit_costs(monkeypatch):
    from betrans.experiments.estimate import estimate, run_seconds, unit_costs

    cfg = TrainConfig(
        method="lili",
        steps=1000,
        learning_starts=200,
        eval_every=500,
        num_envs=4,
        latent={"hidden": 16, "update_every": 100},
    )
    costs = {"collect_step": 1.0, "sac_update": 0.5, "source_round": 2.0, "pretrain": 7.0}
    costs |= {"evaluation": 3.0, "source_every": 100.0, "refresh_step": 0.0, "refresh_share": 0.0}
    # 250 collection steps, (1000 - 200) / 4 = 200 SAC updates, 3 evaluations, and LILI's
    # rounds from learning_starts on as SAC's: (1000 - 200) / 100 = 8
    assert run_seconds(cfg, costs) == 250 * 1.0 + 200 * 0.5 + 8 * 2.0 + 7.0 + 3 * 3.0
    # a source that re-encodes half of what is stored after each round: round k comes at env
    # step 200 + 100 k, when the buffer holds (200 + 100 k) / 4 steps of the 4 envs, capped
    refresh = {**costs, "refresh_step": 0.01, "refresh_share": 0.5}
    stored = sum(50 + 25 * k for k in range(1, 9))
    assert run_seconds(cfg, refresh) == pytest.approx(run_seconds(cfg, costs) + 0.5 * stored * 0.01)
    small = dataclasses.replace(cfg, buffer_size=400)  # capacity 100 steps: full from round 2
    stored = sum(min(100, 50 + 25 * k) for k in range(1, 9))
    extra = run_seconds(small, refresh) - run_seconds(small, costs)
    assert extra == pytest.approx(0.5 * stored * 0.01)
    # resumed (or run on) from step 500: 125 collection steps, 125 SAC updates, LILI's rounds
    # 6-10, the evaluation at 1000, no pre-training; from its last step: nothing left
    assert run_seconds(cfg, costs, start=0) == run_seconds(cfg, costs)
    assert run_seconds(cfg, costs, start=500) == 125 * 1.0 + 125 * 0.5 + 5 * 2.0 + 3.0
    assert run_seconds(cfg, refresh, start=1000) == 0.0
    paper = TrainConfig(steps=3000, learning_starts=0, eval_every=3000, schedule="paper")
    no_source = {"source_round": 0.0, "source_every": 0.0, "pretrain": 0.0}
    assert run_seconds(paper, {**costs, **no_source}) == (750 * 1.0 + 15 * 0.5 + 2 * 3.0)
    measured = unit_costs(cfg)
    assert set(measured) == set(costs) and all(v >= 0 for v in measured.values())
    assert measured["sac_update"] > 0 and measured["source_round"] > 0
    assert measured["source_every"] == 100  # the run's LILI update_every
    assert measured["refresh_share"] == 0 == measured["refresh_step"]  # LILI keeps no latents
    from betrans.experiments.estimate import refresh_share
    from betrans.training import build_robot

    bt = TrainConfig(method="betrans", latent={"n_layer": 1, "n_embd": 16, "n_head": 2})
    assert refresh_share(build_robot(bt)[0]) == 0.1  # BeTrans's refresh_fraction
    no_refresh = dataclasses.replace(bt, latent={**bt.latent, "refresh_fraction": 0.0})
    assert refresh_share(build_robot(no_refresh)[0]) == 0.0
    est = estimate([cfg, TrainConfig.from_dict({**cfg.to_dict(), "seed": 1})])
    assert (est.runs, est.configs) == (2, 1)  # seeds share their unit costs
    assert len(est.tasks) == 2 and est.wall_seconds(2) == pytest.approx(max(est.tasks))
    assert "2 runs (1 distinct configurations; 2 tasks, one run each)" in est.describe(2)
    # a population is one task: it is not split between workers
    together = estimate([cfg, TrainConfig.from_dict({**cfg.to_dict(), "seed": 1})], population=2)
    assert len(together.tasks) == 1
    assert "1 tasks, each the seeds of a cell, up to 2" in together.describe(2)
    assert together.wall_seconds(2) == pytest.approx(together.cpu_seconds)
    assert together.run_cost(cfg) == pytest.approx(together.cpu_seconds / 2)  # the grid's cost
    assert together.run_cost(TrainConfig(method="sac")) == 0.0  # a cell it did not measure
    # longest first, to the worker free first
    from betrans.experiments.estimate import Estimate

    assert Estimate(4, 1, 10.0, 0.0, [5.0, 3.0, 1.0, 1.0]).wall_seconds(2) == 5.0
    assert Estimate(3, 1, 9.0, 0.0, [3.0, 3.0, 3.0]).wall_seconds(2) == 6.0
    # in a population of 2 a run's SAC update is its share of one stacked update, plus the
    # sampling of its own batch: with every timed call costing 1 s, 1 / 2 + 1
    from betrans.experiments import estimate as estimate_module

    monkeypatch.setattr(estimate_module, "median_time", lambda fn, reps, warmup=1: (fn(), 1.0)[1])
    assert unit_costs(cfg, members=2)["sac_update"] == 1.5
    assert unit_costs(cfg, members=4)["sac_update"] == 1.25


def test_the_estimate_counts_lilis_encoding_late_in_a_run(monkeypatch, tmp_path):
    """Late in a run a SAC batch lies in ~256 distinct episodes, each a history for LILI's
    encoder to read; the few episodes stored to measure must not hide that cost."""
    from betrans.experiments.estimate import unit_costs
    from betrans.latents.lili import LILILatent
    from betrans.training import build_robot

    per_row = 1e-3

    def slow(self, x, valid):  # encoding costs per_row seconds per history
        time.sleep(per_row * len(x))
        return np.zeros((len(x), self.latent_dim), dtype=np.float32)

    monkeypatch.setattr(LILILatent, "_latent", slow)
    cfg = TrainConfig(method="lili", steps=1000, learning_starts=200, eval_every=500)
    t = cfg.env_config().episode_steps
    # 512 stored steps hold ~40 episodes; late, a batch of 256 needs 256 + 256 / T histories
    assert unit_costs(cfg)["sac_update"] >= per_row * (256 + 256 // t)
    assert unit_costs(cfg, members=2)["sac_update"] >= per_row * (256 + 256 // t)
    # a member of a population samples (and encodes) its own batch besides its share of
    # the stacked update
    from betrans.experiments.estimate import _population_update, median_time
    from betrans.training import Trainer

    tr = Trainer(cfg, tmp_path)
    for _ in range(128):
        tr.collect_step()
    per_row = 5e-3  # slow() reads it at each call: a slower encoder from here on
    assert _population_update(tr, 2) >= median_time(tr.sample_batch, 3)
    assert build_robot(TrainConfig(method="sac"))[0].late_sac_latents(256) is None


def test_the_estimate_counts_pre_training_data_once_and_each_update(monkeypatch):
    """Pre-training is its data collected once, then its updates: a probe that timed both
    together and scaled them by the update count overcounted the collection that many times."""
    from betrans.experiments import estimate as est
    from betrans.latents.betrans.source import BeTransLatent

    collect, per_update = 0.2, 0.02

    def slow_collect(*a, **kw):
        time.sleep(collect)
        return None

    def slow_pretrain(self, buffer, progress=False):
        time.sleep(per_update * self.cfg.pretrain_updates)
        return {}

    monkeypatch.setattr("betrans.training.collect_random", slow_collect)
    monkeypatch.setattr(BeTransLatent, "pretrain", slow_pretrain)
    latent = {"n_layer": 1, "n_embd": 16, "n_head": 2, "pretrain_updates": 20}
    got = est._pretrain_seconds(TrainConfig(method="betrans", latent=latent))
    # 0.6 s; the old probe (collection and 2 updates, scaled by 20 / 2) said 2.4 s. The margin
    # is for a loaded machine: a call's overhead counts 20 times
    assert collect + 20 * per_update <= got < 2 * (collect + 20 * per_update), got
    off = {**latent, "pretrain_updates": 0}
    assert est._pretrain_seconds(TrainConfig(method="betrans", latent=off)) == 0.0
    assert est._pretrain_seconds(TrainConfig(method="sac")) == 0.0


def test_reproduce_prints_its_estimate_before_it_starts(tmp_path, capsys):
    import argparse

    from betrans.cli.grids import _print_estimate
    from betrans.experiments.presets import RunSpec
    from betrans.training import train

    cfg = TrainConfig(steps=200, learning_starts=100, eval_every=200, eval_envs=1)
    specs = [RunSpec(cfg, tmp_path, "fixed", "default")]
    _print_estimate(specs, argparse.Namespace(workers=1, population=None))
    err = capsys.readouterr().err
    assert "1 runs, 0 already done" in err and "estimated" in err and "h of one worker" in err
    assert "GPU" in err
    train(cfg, tmp_path, progress=False)
    args = argparse.Namespace(workers=1, population=None)
    _print_estimate(specs, args)  # nothing to do, nothing measured
    err = capsys.readouterr().err
    assert "1 runs, 1 already done" in err and "measuring" not in err
    longer = [RunSpec(dataclasses.replace(cfg, steps=400), tmp_path, "fixed", "default")]
    _print_estimate(longer, args)  # runs on from step 200
    err = capsys.readouterr().err
    assert "1 runs, 0 already done, 1 to resume or run on from their checkpoints" in err
