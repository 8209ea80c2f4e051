"""The main job (``betrans main-job``), the report's summary block (the README's table and
verdicts) and the figures that say what they show."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from betrans import methods as registry
from betrans.analysis import figures, load_runs, summary
from betrans.analysis.claims import evaluate_claims
from betrans.analysis.measures import Measures
from betrans.analysis.report import SUMMARY
from betrans.cli import main
from betrans.experiments import main_job

REPO = Path(__file__).resolve().parents[1]
STEPS = np.arange(1, 11) * 1000


def write_run(root, experiment, method, seed, curve, *, kind=None, preset=None, k=15, n=5):
    """A finished run folder whose held-out hit rate at evaluation i is ``curve[i]``."""
    preset = preset or (experiment if experiment in ("noisy", "changing") else "fixed")
    d = root / experiment / f"N{n}-K{k}" / (kind or "default") / f"{preset}-{method}-s{seed}"
    d.mkdir(parents=True)
    train = {
        "method": method, "preset": preset, "seed": seed, "steps": int(STEPS[-1]),
        "travel_steps": n, "n_targets": k, "env": {"passes": 5},
        "latent": {"kind": kind} if kind else {}, "experiment": experiment,
    }  # fmt: skip
    (d / "config.json").write_text(json.dumps({"betrans_version": "0.6.0", "train": train}))
    curve = np.asarray(curve, dtype=float)
    rows = ["env_step,wall_s,updates,eval_return,eval_return_se,eval_hit_rate,train_return"]
    rows += [f"{s},1.0,10,{c * 5},0.0,{c},0.0" for s, c in zip(STEPS, curve, strict=True)]
    (d / "metrics.csv").write_text("\n".join(rows) + "\n")
    np.savez(d / "returns.npz", env_step=STEPS, returns=np.repeat(curve[:, None] * 5, 4, axis=1))
    (d / "DONE").write_text(json.dumps({"env_step": int(STEPS[-1]), "eval_return": curve[-1] * 5}))
    return d


def ramp(top, at=5):
    """A curve that rises linearly to ``top`` by evaluation ``at`` and stays there."""
    return np.minimum(np.arange(1, 11) / at, 1.0) * top


@pytest.fixture
def small_grid(tmp_path):
    root = tmp_path / "runs"
    for s in range(3):
        write_run(root, "fixed", "oracle", s, ramp(1.0))
        write_run(root, "fixed", "sac", s, ramp(0.6 + 0.05 * s))
        write_run(root, "fixed", "betrans", s, ramp(0.8 + 0.05 * s))
        write_run(root, "changing", "sac", s, ramp(0.5))
        write_run(root, "latent", "betrans", s, ramp(0.7), kind="discrete")
        for k in (5, 8):
            write_run(root, "sweep-targets", "sac", s, ramp(0.9), k=k)
    return root


# ---------------------------------------------------------------------------- summary block
def test_the_summary_table_has_a_row_per_experiment_point_and_a_column_per_method(small_grid):
    runs = load_runs(small_grid)
    m = Measures(runs, reps=200)
    lines = summary.final_table(runs, m)
    assert lines[0] == "| experiment | Oracle | SAC | BeTrans | seeds |"
    names = [line.split(" | ")[0].removeprefix("| ") for line in lines[2:]]
    # the paper's main experiments first, then the others; a sweep's points by their value
    assert names == ["fixed", "changing", "latent", "sweep-targets K=5", "sweep-targets K=8"]
    fixed = lines[2].split(" | ")
    assert fixed[1] == m.final(runs.group("fixed", "oracle")).fmt()
    assert fixed[3] == m.final(runs.group("fixed", "betrans")).fmt() and fixed[-1] == "3 |"
    changing = lines[3].split(" | ")
    assert changing[1] == "-" and changing[3] == "-"  # no Oracle or BeTrans runs there
    assert lines[4].split(" | ")[3].endswith(" (discrete)")  # not BeTrans's default latent
    text = "\n".join(summary.summary_lines(runs, m, evaluate_claims(m)))
    assert sum(line.startswith("- Claim ") for line in text.splitlines()) == 7
    assert "from 21 complete runs" in text


def test_splice_replaces_only_the_block_between_the_markers():
    text = f"# title\n\n{summary.BEGIN}\nold table\n{summary.END}\n\nmore\n"
    new = summary.splice(text, "| new |\n")
    assert new == f"# title\n\n{summary.BEGIN}\n| new |\n{summary.END}\n\nmore\n"
    assert summary.block_of(new) == "| new |"
    assert summary.splice(new, "| new |") == new
    with pytest.raises(ValueError, match="no summary markers"):
        summary.splice("# no markers\n", "x")
    assert summary.block_of("# no markers\n") is None


def test_report_writes_the_summary_into_a_readme_and_the_main_job_checks_it(
    small_grid, tmp_path, capsys, monkeypatch
):
    from betrans.analysis import build_report
    from betrans.cli import results as cli

    # fewer bootstrap resamples than the default: the same code, a fraction of the time
    monkeypatch.setattr(cli, "build_report", lambda *a, **kw: build_report(*a, reps=100, **kw))
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n{summary.BEGIN}\nstale\n{summary.END}\n")
    out = tmp_path / "report"
    assert main(["report", str(small_grid), "--out", str(out), "--max-probes", "0",
                 "--readme", str(readme)]) == 0  # fmt: skip
    assert "summary rewritten" in capsys.readouterr().out
    assert summary.block_of(readme.read_text()) == (out / SUMMARY).read_text().strip()
    assert "(checked)" in main_job.readme_check(readme, out)
    readme.write_text(readme.read_text().replace("| fixed |", "| fixed (edited) |"))
    check = main_job.readme_check(readme, out)
    assert "DIFFERS" in check and f"--readme {readme}" in check and str(small_grid) in check


def test_the_readme_shows_the_summary_of_the_committed_runs():
    """Every number of the README's table and every verdict is what `betrans report
    results/paper` gives (`betrans report results/paper --out DIR --readme README.md`
    rewrites the block)."""
    import os

    here = os.getcwd()
    os.chdir(REPO)  # the summary names its runs root relative to the current folder
    try:
        runs = load_runs(main_job.RESULTS)
        m = Measures(runs)
        built = "\n".join(summary.summary_lines(runs, m, evaluate_claims(m)))
    finally:
        os.chdir(here)
    assert summary.block_of((REPO / "README.md").read_text()) == built


# ---------------------------------------------------------------------------- the live part
def test_the_live_comparison_is_betrans_sac_and_the_oracle_on_one_quick_preset(tmp_path):
    specs = main_job.live_specs(tmp_path)
    assert len(specs) == 3 * main_job.SEEDS
    assert {s.config.method for s in specs} == set(main_job.METHODS)
    assert {s.config.preset for s in specs} == {main_job.PRESET}
    assert {s.config.steps for s in specs} == {10_000}  # the quick profile's runs
    assert {s.config.seed for s in specs} == set(range(main_job.SEEDS))
    over = main_job.live_specs(tmp_path, seeds=1, overrides={"steps": 400})
    assert [s.config.steps for s in over] == [400] * 3
    grid = main_job.live_specs(tmp_path, quick_grid=True)
    assert len(grid) > len(specs) and {s.config.steps for s in grid} == {10_000}


def test_the_report_estimate_counts_the_robot_figures_episodes():
    from types import SimpleNamespace

    from betrans.analysis.robot_figures import EPISODES

    class Est:
        def episode_cost(self, cfg):
            return {"sac": 0.01, "betrans": 0.03}[cfg.method]

    specs = [SimpleNamespace(config=SimpleNamespace(method=k)) for k in ("sac", "betrans")]
    seconds = main_job.report_seconds(specs, Est())
    assert seconds == pytest.approx(main_job.FIGURES_S + 2 * EPISODES * 0.03)


def test_the_estimate_keeps_each_cells_episode_cost():
    from betrans.experiments.estimate import Estimate
    from betrans.rundir import cell_key

    specs = main_job.live_specs("runs", seeds=1)
    cfg = specs[0].config
    episodes = cfg.eval_episodes or cfg.env_config().session_episodes
    est = Estimate(1, 1, 1.0, 0.0, units={cell_key(cfg.to_dict()): {"evaluation": 2.0}})
    assert est.episode_cost(cfg) == pytest.approx(2.0 / episodes)
    assert est.episode_cost(specs[1].config) == 0.0


# ---------------------------------------------------------------------------- figures
def test_every_figure_names_a_method_one_way():
    from betrans.analysis.runs import Group

    assert Group("fixed", (), "betrans", "continuous").name == "BeTrans"
    assert Group("latent", (), "betrans", "discrete").name == "BeTrans (discrete)"
    assert Group("fixed", (), "oracle", None).name == "Oracle"
    assert Group("fixed", (), "sac", None).name == "SAC"


def test_the_oracle_is_not_drawn_in_the_grey_of_sac():
    from matplotlib.colors import to_rgb

    oracle, sac = (np.array(to_rgb(figures.colour(k))) for k in ("oracle", "sac"))
    # its ribbon (the colour at low alpha) would be grey too if the Oracle were black or grey
    assert np.ptp(oracle) > 0.2 and np.abs(oracle - sac).max() > 0.2


def _drawn(monkeypatch):
    figs = []
    monkeypatch.setattr(figures, "_save", lambda fig, out_dir, name: figs.append(fig) or [])
    return figs


def test_the_latent_figure_shows_both_arms_of_claim_7(small_grid, monkeypatch):
    """The latent experiment holds only discrete runs; the continuous arm is the `fixed`
    BeTrans runs of the same config, as claim 7 compares them."""
    runs = load_runs(small_grid)
    drawn = _drawn(monkeypatch)
    figures.latent(runs, Measures(runs, reps=50), small_grid)
    labels = drawn[0].axes[0].get_legend_handles_labels()[1]
    assert any(lab.startswith("discrete (n=3") for lab in labels)
    assert any(lab.startswith("continuous (n=3") and "the `fixed` runs" in lab for lab in labels)


@pytest.mark.filterwarnings("error::RuntimeWarning")  # the K/N axis at 0 included
def test_a_sweep_where_nothing_converges_draws_no_time_panel(tmp_path, monkeypatch):
    for s in range(3):
        for n in (5, 10):
            write_run(tmp_path, "sweep-travel-steps", "sac", s, ramp(0.4), k=25, n=n)
    runs = load_runs(tmp_path)
    drawn = _drawn(monkeypatch)
    figures.sweep_travel_steps(runs, Measures(runs, reps=50), tmp_path)
    main_axes = [ax for ax in drawn[0].axes if ax.get_ylabel()]
    assert [ax.get_ylabel() for ax in main_axes] == ["final hit rate (IQM over seeds)"]
    assert "no method converged" in main_axes[0].get_title()


@pytest.mark.filterwarnings("error::RuntimeWarning")  # the K/N axis at 0 included
def test_a_sweep_that_converges_keeps_its_budget_note_off_the_markers(tmp_path, monkeypatch):
    for s in range(3):
        write_run(tmp_path, "sweep-travel-steps", "oracle", s, ramp(1.0), k=25, n=5)
        write_run(tmp_path, "sweep-travel-steps", "oracle", s, ramp(0.4), k=25, n=10)
    runs = load_runs(tmp_path)
    drawn = _drawn(monkeypatch)
    figures.sweep_travel_steps(runs, Measures(runs, reps=50), tmp_path)
    ax_t = next(ax for ax in drawn[0].axes if ax.get_ylabel().startswith("time to converge"))
    assert not ax_t.texts  # no text on the budget line, where the "not reached" x's are
    (note,) = [t.get_text() for t in ax_t.get_legend().get_texts()]
    assert note == "training budget, 10,000 (x: not reached)"


def test_the_robot_figures_show_a_typical_seed_and_say_so(tmp_path):
    from betrans.analysis.robot_figures import describe_pick, pick_run, typical
    from betrans.rundir import CHECKPOINT

    for s, top in enumerate((0.2, 0.9, 0.5, 0.7)):
        d = write_run(tmp_path, "fixed", "betrans", s, ramp(top))
        (d / CHECKPOINT).write_bytes(b"")
    runs = load_runs(tmp_path)
    assert [typical(runs.runs[:k]).seed for k in (1, 2, 3)] == [0, 1, 2]
    run = pick_run(runs)
    assert run.seed == 3  # finals 0.2, 0.5, 0.7, 0.9: the upper middle one, not the best
    text = describe_pick(run, runs)
    assert text.startswith("BeTrans, `fixed` (fixed, N=5, K=15")
    assert "seed 3" in text and "the median of its 4 seeds (finals 0.20 to 0.90)" in text


def test_the_snapshots_have_a_legend():
    from betrans.envs.config import CoPassConfig
    from betrans.envs.copass import CoPassVectorEnv
    from betrans.envs.render import plot_snapshots, record_rollout
    from betrans.robots import OracleRobot

    cfg = CoPassConfig(preset="fixed", travel_steps=2, n_targets=9, passes=3)
    rollout = record_rollout(CoPassVectorEnv(1, config=cfg), OracleRobot(cfg).act, 1, seed=0)
    fig = plot_snapshots(rollout)
    (legend,) = fig.legends
    texts = [t.get_text() for t in legend.get_texts()]
    assert texts[:3] == ["robot: left side, blue paddle", "human: right side, orange paddle",
                         "ball"]  # fmt: skip
    assert "human's target row (robot's side)" in texts and "ball's trail in this flight" in texts


def test_every_method_has_its_own_colour():
    colours = [figures.colour(k) for k in registry.names()]
    assert len(set(colours)) == len(colours)


@pytest.mark.learning  # trains nine tiny runs: with the learning checks (make test-learning)
def test_the_main_job_end_to_end_at_a_tiny_scale(small_grid, tmp_path):
    """Both parts on tiny runs (1 seed of 400 env steps, small networks): the overview names
    what it trained and where its figures are; a second run trains nothing."""
    tiny = {
        "steps": 400, "learning_starts": 100, "eval_every": 200, "eval_envs": 2,
        "eval_episodes": 2, "sac": {"hidden": 16, "batch_size": 16},
        "latent": {"n_layer": 1, "n_embd": 16, "n_head": 2, "pretrain_steps": 400,
                   "pretrain_updates": 5, "update_every": 100, "updates_per_round": 2},
    }  # fmt: skip
    readme = tmp_path / "README.md"
    readme.write_text(f"{summary.BEGIN}\n{summary.END}\n")
    job = main_job.MainJob(tmp_path / "out", results=small_grid, readme=readme, seeds=1,
                           workers=1, progress=False, overrides=tiny)  # fmt: skip
    assert job.run() == 0
    text = (tmp_path / "out" / "README.md").read_text()
    assert "summary DIFFERS" in text and "| fixed |" in text  # the committed part's table
    assert "3 runs trained, 0 already done, 0 failed" in text
    for name in ("live_curves.png", "traces.png", "snapshots.png"):
        assert f"(live/report/{name})" in text
        assert (tmp_path / "out" / "live" / "report" / name).exists()
    assert [p.name for p in job.phases] == [
        "report of the committed runs",
        "estimate",
        "training",
        "report of the runs trained here",
    ]
    again = main_job.MainJob(tmp_path / "out", results=small_grid, readme=readme, seeds=1,
                             workers=1, progress=False, overrides=tiny)  # fmt: skip
    assert again.run() == 0
    assert "0 runs trained, 3 already done" in (tmp_path / "out" / "README.md").read_text()
    elsewhere = main_job.MainJob(tmp_path / "out", results=tmp_path / "none", readme=None,
                                 seeds=1, workers=1, progress=False, overrides=tiny)  # fmt: skip
    assert elsewhere.run() == 0
    assert "not rebuilt" in (tmp_path / "out" / "README.md").read_text()
