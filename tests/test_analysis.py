"""Analysis: statistics against hand computation, run loading, figures and the report."""

import json
import shutil

import numpy as np
import pytest
from scipy.stats import trim_mean

from betrans.analysis import build_report, load_runs, stats
from betrans.analysis.claims import evaluate_claims
from betrans.analysis.measures import Measures

STEPS = np.arange(1, 11) * 1000.0  # ten evaluations


def make_run(
    root,
    experiment,
    method,
    seed,
    curve,
    *,
    preset=None,
    travel_steps=5,
    n_targets=15,
    latent=None,
    passes=5,
    episodes=4,
    done=True,
    steps=STEPS,
):
    """A run folder whose held-out hit rate at evaluation i is ``curve[i]``."""
    preset = preset or (experiment if experiment in ("noisy", "changing") else "fixed")
    d = root / experiment / f"N{travel_steps}-K{n_targets}" / f"{preset}-{method}-s{seed}"
    if latent:
        d = d.parent / latent / d.name
    d.mkdir(parents=True)
    train = {
        "method": method,
        "preset": preset,
        "seed": seed,
        "steps": int(steps[-1]),
        "travel_steps": travel_steps,
        "n_targets": n_targets,
        "env": {"passes": passes},
        "latent": {"kind": latent} if latent else {},
        "experiment": experiment,
    }
    (d / "config.json").write_text(json.dumps({"betrans_version": "0.2.0", "train": train}))
    curve = np.asarray(curve, dtype=float)
    returns = np.repeat((curve * passes)[:, None], episodes, axis=1)
    rows = ["env_step,wall_s,updates,eval_return,eval_return_se,eval_hit_rate,train_return"]
    rows += [f"{s:.0f},1.0,10,{c * passes},0.0,{c},0.0" for s, c in zip(steps, curve, strict=True)]
    (d / "metrics.csv").write_text("\n".join(rows) + "\n")
    np.savez(d / "returns.npz", env_step=np.asarray(steps, dtype=int), returns=returns)
    if done:  # the final metrics row, as training writes it
        final = {"env_step": int(steps[-1]), "eval_return": float(returns[-1].mean())}
        (d / "DONE").write_text(json.dumps(final))
    return d


def rise(t_half, top=1.0, noise=0.0, seed=0, steps=STEPS):
    """A learning curve rising to ``top`` around step ``t_half``."""
    rng = np.random.default_rng(seed)
    c = top / (1 + np.exp(-(steps - t_half) / 700.0)) + rng.normal(0, noise, len(steps))
    return np.clip(c, 0, 1)


def paper_grid(root, seeds=5, tops=None, speed=None, travel=None, easy_sac=1.0, latent=None):
    """A synthetic grid shaped like the paper's results (every claim holds), with overrides
    that break one claim: ``tops`` {experiment: {method: final}}, ``speed`` {method: t_half},
    ``travel`` [(N, BeTrans t_half)], ``easy_sac`` (SAC's final at K/N < 2), ``latent``
    [(kind, t_half)]."""
    fine = np.arange(1, 101) * 100.0  # 100 evaluations: times resolved to 100 steps
    speed = {"oracle": 2500, "lili": 4500, "rnn-lili": 4500, "betrans": 3500, "sac": 4000} | (
        speed or {}
    )
    base = {
        "fixed": {"sac": 0.8},
        "noisy": {"sac": 0.7, "lili": 0.85, "rnn-lili": 0.85},
        "changing": {"sac": 0.6, "lili": 0.7, "rnn-lili": 0.72},
        "long-history": {"sac": 0.3, "lili": 0.5, "rnn-lili": 0.55},
    }
    for exp, top in (tops or {}).items():
        base[exp] = base[exp] | top
    for exp, top in base.items():
        for method, t in speed.items():
            for s in range(seeds):
                curve = rise(t + 100 * s, top.get(method, 1.0), 0.01, s, fine)
                passes = 1 if exp == "long-history" else 5
                make_run(root, exp, method, s, curve, passes=passes, steps=fine)
    # times into the band are t_half + ~2060: (T10 - T5) / T5 = 1500 / 5060 = ~30%
    for n, t in travel or [(5, 3000), (10, 4500), (2, 2800)]:
        for method in ("oracle", "betrans"):
            for s in range(seeds):
                curve = rise((t if method == "betrans" else 2000) + 20 * s, 1.0, 0.0, s, fine)
                make_run(root, "sweep-travel-steps", method, s, curve, travel_steps=n, steps=fine)
    for k in (3, 9, 15, 25):
        for method in ("oracle", "sac", "lili", "rnn-lili", "betrans"):
            for s in range(seeds):
                top = 1.0 if k < 10 or method in ("oracle", "betrans") else 0.6
                top = easy_sac if (k < 10 and method == "sac") else top
                curve = rise(3000, top, 0.0, s, fine)
                make_run(root, "sweep-targets", method, s, curve, n_targets=k, steps=fine)
    for kind, t in latent or [("discrete", 2000), ("continuous", 4000)]:  # ~33% faster
        for s in range(seeds):
            curve = rise(t + 50 * s, 1.0, 0.0, s, fine)
            make_run(root, "latent", "betrans", s, curve, latent=kind, steps=fine)


# ------------------------------------------------------------------------------ statistics
def test_mean_se_and_iqm_by_hand():
    x = np.array([[0.0, 1.0], [0.5, 1.0], [1.0, 1.0]])
    mean, se = stats.mean_se(x)
    assert mean == pytest.approx([0.5, 1.0])
    assert se == pytest.approx([0.5 / np.sqrt(3), 0.0])  # std ddof=1 of 0, .5, 1 is .5
    one_mean, one_se = stats.mean_se(x[:1])
    assert one_se == pytest.approx([0.0, 0.0])
    # 8 values: drop the 2 lowest and 2 highest, mean of the middle four
    v = np.array([10.0, 0.0, 3.0, 1.0, 2.0, 4.0, 100.0, -5.0])
    assert stats.iqm(v) == pytest.approx((1 + 2 + 3 + 4) / 4)
    assert stats.iqm(v) == pytest.approx(trim_mean(v, 0.25))
    assert stats.iqm_tasks([v[:4], v[4:]]) == pytest.approx(2.5)


def test_stratified_bootstrap_interval():
    tasks = [np.array([0.1, 0.4, 0.5, 0.9]), np.array([0.6, 0.7, 0.8, 1.0, 0.2])]
    point, lo, hi = stats.iqm_ci(tasks, reps=500, seed=3)
    assert point == pytest.approx(stats.iqm(np.concatenate(tasks)))
    assert lo <= point <= hi and lo < hi
    assert stats.iqm_ci(tasks, reps=500, seed=3) == (point, lo, hi)  # deterministic
    assert stats.iqm_ci(tasks, reps=500, seed=4) != (point, lo, hi)
    # stratified: each resample keeps every task's size and draws only from that task
    rng = np.random.default_rng(0)
    r = stats.stratified_resample(tasks, rng)
    assert [len(t) for t in r] == [4, 5]
    assert set(r[0]) <= set(tasks[0]) and set(r[1]) <= set(tasks[1])
    # constant scores give a zero-width interval
    assert stats.iqm_ci([np.ones(5)], reps=50) == (1.0, 1.0, 1.0)
    # a statistic of k numbers: (reps, k), each column the scalar statistic's own resamples
    both = stats.bootstrap_distribution(
        lambda a, b: (stats.iqm_tasks(a), stats.iqm_tasks(b)), tasks, tasks[::-1], reps=50, seed=3
    )
    first = stats.bootstrap_distribution(
        lambda a, b: stats.iqm_tasks(a), tasks, tasks[::-1], reps=50, seed=3
    )
    assert both.shape == (50, 2)
    np.testing.assert_array_equal(both[:, 0], first)


def test_rank_correlation_is_spearmans_with_an_interval_over_the_pairs():
    from scipy.stats import spearmanr

    rng = np.random.default_rng(0)
    x = rng.normal(size=10)
    y = x + rng.normal(scale=0.5, size=10)
    y[3] = y[4]  # a tie
    rho, lo, hi = stats.rank_correlation_ci(x, y, reps=500)
    assert rho == pytest.approx(spearmanr(x, y).statistic)
    assert lo < rho < hi and lo > 0  # strongly related: the interval is above 0
    assert stats.rank_correlation_ci(x, x[::-1] * 0 - x)[:1] == (-1.0,)
    zigzag = stats.rank_correlation_ci(np.arange(10), [4, 9, 1, 8, 2, 7, 3, 6, 0, 5], reps=500)
    assert zigzag[1] < 0 < zigzag[2]  # no clear order: the interval holds 0
    assert np.isnan(stats.rank_correlation(x, np.ones(10)))  # a constant side
    with pytest.raises(ValueError, match=">= 3 pairs"):
        stats.rank_correlation_ci([1, 2], [1, 2])


def test_paired_cluster_interval_resamples_whole_clusters():
    a = np.array([1, 1, 0, 0, 1, 0], dtype=float)
    assert stats.paired_cluster_ci(a, a, np.arange(6)) == (0.0, 0.0, 0.0)
    ones, zeros = np.ones(6), np.zeros(6)
    assert stats.paired_cluster_ci(ones, zeros, [0, 0, 1, 1, 2, 2]) == (1.0, 1.0, 1.0)
    # a probe right on every step of half the sessions and wrong on the rest: the difference
    # of 0.5 is known only as well as 10 sessions tell it, not as well as 1,000 steps would
    rng = np.random.default_rng(0)
    session = np.repeat(np.arange(10), 100)
    right = (session % 2 == 0).astype(float)
    point, lo, hi = stats.paired_cluster_ci(right, np.zeros(1000), session)
    assert point == 0.5 and lo <= 0.25 and hi >= 0.75
    _, lo_i, hi_i = stats.paired_cluster_ci(right, np.zeros(1000), np.arange(1000))
    assert hi_i - lo_i < 0.1  # the same steps taken as independent: a false precision
    # the interval covers a true difference of independent noise, and the call is seeded
    b = (rng.random(4000) < 0.3).astype(float)
    c = (rng.random(4000) < 0.4).astype(float)
    groups = np.repeat(np.arange(200), 20)
    point, lo, hi = stats.paired_cluster_ci(c, b, groups)
    assert lo < 0.1 < hi and lo < point < hi
    assert stats.paired_cluster_ci(c, b, groups) == (point, lo, hi)
    with pytest.raises(ValueError, match="one non-zero length"):
        stats.paired_cluster_ci(c, b[:10], groups)


def test_probability_of_improvement_by_hand():
    poi = stats.probability_of_improvement
    assert poi([np.array([2.0, 3.0])], [np.array([0.0, 1.0])]) == 1.0
    assert poi([np.array([1.0, 1.0])], [np.array([1.0, 1.0])]) == 0.5
    assert poi([np.array([0.0])], [np.array([1.0])]) == 0.0
    # x = (1, 3) vs y = (2, 3): pairs 1>2 no, 1>3 no, 3>2 yes, 3=3 half -> 1.5 / 4
    assert poi([np.array([1.0, 3.0])], [np.array([2.0, 3.0])]) == pytest.approx(0.375)
    # averaged over tasks: 1 and 0.5 -> 0.75
    assert poi([np.array([1.0]), np.array([1.0])], [np.array([0.0]), np.array([1.0])]) == 0.75
    p, lo, hi = stats.probability_of_improvement_ci(
        [np.array([0.9, 1.0, 0.8])], [np.array([0.1, 0.2, 0.3])], reps=200
    )
    assert (p, lo, hi) == (1.0, 1.0, 1.0)


def test_moving_average_and_time_to_converge():
    assert stats.moving_average([3.0, 0.0, 3.0, 6.0]) == pytest.approx([3, 1.5, 2, 3])
    steps = np.array([10, 20, 30, 40, 50, 60])
    # smoothed: .2, .3, .467, .733, .933, 1.0 -> first >= .95 (and staying) at step 60
    curve = [0.2, 0.4, 0.8, 1.0, 1.0, 1.0]
    assert stats.moving_average(curve)[4] == pytest.approx((0.8 + 1 + 1) / 3)
    assert stats.time_to_converge(steps, curve, 1.0) == 60
    # smoothed: .2, .6, .933, .967, .967, 1.0 -> from step 40 on
    assert stats.time_to_converge(steps, [0.2, 1.0, 1.0, 0.9, 1.0, 1.0], 1.0) == 40
    # reaches (smoothed .967 at 40) then drops (.9, .8 at 50, 60): not converged
    assert stats.time_to_converge(steps, [1.0, 1.0, 1.0, 0.9, 0.7, 0.7], 1.0) == np.inf
    # reaches, drops, comes back for good: converged where it comes back
    c = [1.0, 1.0, 1.0, 0.5, 1.0, 1.0, 1.0, 1.0]
    assert stats.time_to_converge(np.arange(8) * 10, c, 1.0) == 60
    assert stats.time_to_converge(steps, np.full(6, 0.5), 1.0) == np.inf  # never
    assert stats.time_to_converge(steps, np.full(6, 0.5), 0.5) == 10  # target relative
    assert stats.time_to_converge(steps, [0.94] * 6, 1.0, window=1) == np.inf  # 5% band
    assert stats.time_to_converge(steps, [0.95] * 6, 1.0, window=1) == 10


def test_convergence_interval_over_seeds():
    steps = np.arange(1, 7) * 10.0
    curves = np.array([[0, 0, 1, 1, 1, 1], [0, 1, 1, 1, 1, 1], [0, 0, 0, 1, 1, 1.0]])
    point, lo, hi = stats.convergence_ci(steps, curves, 1.0, window=1, reps=300)
    assert point == 40  # the mean curve reaches 1.0 at the fourth evaluation
    # a resample of only the fastest seed (chance 1/27 > 2.5%) reaches it at 20; any resample
    # with the slowest seed at 40
    assert lo == 20 and hi == 40
    never = np.zeros((3, 6))
    assert stats.convergence_ci(steps, never, 1.0, reps=50) == (np.inf, np.inf, np.inf)


# ------------------------------------------------------------------------------ loading
def test_load_runs_groups_seeds_and_excludes_incomplete(tmp_path):
    make_run(tmp_path, "fixed", "oracle", 0, np.full(10, 1.0))
    make_run(tmp_path, "fixed", "oracle", 1, np.full(10, 0.8))
    make_run(tmp_path, "fixed", "sac", 0, np.full(10, 0.4))
    half = make_run(tmp_path, "fixed", "sac", 1, np.full(10, 0.9), done=False)
    make_run(tmp_path, "long-history", "lili", 0, np.full(10, 0.5), passes=1)
    runs = load_runs(tmp_path)
    assert runs.incomplete == [half]
    keys = [(g.experiment, g.method, g.seeds) for g in runs.groups]
    assert keys == [
        ("fixed", "oracle", [0, 1]),
        ("fixed", "sac", [0]),
        ("long-history", "lili", [0]),
    ]
    oracle = runs.group("fixed", "oracle")
    assert oracle.finals == pytest.approx([1.0, 0.8])
    assert oracle.curves.shape == (2, 10)
    assert runs.group("long-history", "lili").finals == pytest.approx([0.5])  # passes 1
    m = Measures(runs, reps=100)
    assert m.target("fixed", oracle.variant)[0] == pytest.approx(0.9)
    assert m.target("noisy", oracle.variant)[0] == pytest.approx(0.9)  # same variant elsewhere
    # the Oracle (0.9) is itself below the optimum band: too short to tell
    assert m.reaches(runs.group("fixed", "sac")) == "unclear"


def test_the_optimum_is_every_pass_intercepted_not_the_oracles_mean(tmp_path):
    for s in range(3):
        make_run(tmp_path, "fixed", "oracle", s, np.full(10, 1.0))
        make_run(tmp_path, "fixed", "sac", s, np.full(10, 0.93))
        make_run(tmp_path, "fixed", "betrans", s, np.full(10, 0.97))
        make_run(tmp_path, "changing", "oracle", s, np.full(10, 0.93))
        make_run(tmp_path, "changing", "sac", s, np.full(10, 0.93))
    m = Measures(load_runs(tmp_path), reps=100)
    runs = m.runs
    assert m.reaches(runs.group("fixed", "sac")) == "no"  # 0.93 < 0.95, whatever the Oracle
    assert m.reaches(runs.group("fixed", "betrans")) == "yes"
    assert m.reaches(runs.group("changing", "sac")) == "unclear"  # as good as its Oracle
    assert m.time(runs.group("fixed", "sac")).point == np.inf


def test_a_groups_intervals_do_not_move_when_other_groups_arrive(tmp_path):
    """The bootstrap of a group is seeded by what the group is, so a finished experiment's
    numbers stay the same when runs of another method or experiment are added."""
    rng = np.random.default_rng(0)
    for s in range(6):
        make_run(
            tmp_path,
            "fixed",
            "sac",
            s,
            rise(4000, top=0.6 + 0.3 * rng.random(), noise=0.05, seed=s),
        )
    m = Measures(load_runs(tmp_path), reps=200)
    g = m.runs.group("fixed", "sac")
    before = (m.final(g), m.time(g))
    for s in range(6):  # groups that sort before and after it
        make_run(tmp_path, "fixed", "betrans", s, rise(3000, top=0.9))
        make_run(tmp_path, "changing", "oracle", s, rise(2000))
    m = Measures(load_runs(tmp_path), reps=200)
    assert len(m.runs.groups) == 3
    g = m.runs.group("fixed", "sac")
    assert (m.final(g), m.time(g)) == before
    assert before[0].lo < before[0].hi  # a real interval, not a degenerate one


def test_variant_label_separates_betrans_groups(tmp_path):
    make_run(tmp_path, "latent", "betrans", 0, np.full(10, 1.0), latent="discrete")
    make_run(tmp_path, "latent", "betrans", 0, np.full(10, 0.5), latent="continuous")
    make_run(tmp_path, "fixed", "betrans", 0, np.full(10, 0.5))
    runs = load_runs(tmp_path)
    assert {g.label for g in runs.groups} == {
        "betrans (discrete)",
        "betrans (continuous)",
    }
    assert runs.group("latent", "betrans", label="discrete").finals == pytest.approx([1.0])


# ------------------------------------------------------------------------------ report
def _verdicts(report_text):
    return [line for line in report_text.splitlines() if line.startswith("**Verdict (claim")]


def test_build_report_paper_shaped_grid(tmp_path):
    paper_grid(tmp_path / "runs")
    make_run(tmp_path / "runs", "fixed", "sac", 9, np.zeros(10), done=False)
    out, doc = tmp_path / "report", tmp_path / "docs" / "results.md"
    path = build_report(tmp_path / "runs", out, reps=300, doc=doc)
    assert path == out / "report.md"
    text = path.read_text()
    # the same report as a document elsewhere, its figures' PNGs beside it
    import re

    link = re.compile(r"!\[(\w+)\]\((\w+)\.png\) \(\[svg\]\(\w+\.svg\)\)")
    assert doc.read_text() == link.sub(r"![\1](figures/results-\2.png)", text)
    shown = doc.read_text()
    assert "![learning_curves](figures/results-learning_curves.png)" in shown
    assert (doc.parent / "figures" / "results-learning_curves.png").read_bytes() == (
        out / "learning_curves.png"
    ).read_bytes()
    assert "[svg]" not in shown and "\nBuilt " in text
    for name in ("learning_curves", "sweep_travel_steps", "sweep_targets", "latent"):
        assert (out / f"{name}.png").stat().st_size > 1000
        assert (out / f"{name}.svg").exists()
        assert f"({name}.png)" in text
    assert (out / "aggregate_iqm.png").exists()
    verdicts = _verdicts(text)
    assert len(verdicts) == 7
    assert "1 incomplete" in text and "sac-s9" in text
    assert "## Final scores" in text and "## Probability of improvement" in text
    # the synthetic grid was drawn so that every claim holds (claim 5: ~30%, claim 7: ~33%)
    assert all(v.endswith(": holds**") for v in verdicts), text


def test_report_with_some_experiments_missing(tmp_path):
    for s in range(5):
        make_run(tmp_path / "runs", "fixed", "oracle", s, rise(2500, seed=s))
        make_run(tmp_path / "runs", "fixed", "betrans", s, rise(3000, seed=s))
    path = build_report(tmp_path / "runs", tmp_path / "out", reps=100)
    text = path.read_text()
    verdicts = _verdicts(text)
    assert len(verdicts) == 7
    # claim 1 lacks SAC/LILI/RNN-LILI; claims 2-7 lack their experiments entirely
    assert all("inconclusive (runs missing)" in v for v in verdicts)
    assert (tmp_path / "out" / "learning_curves.png").exists()


def test_a_report_sets_the_earlier_runs_of_its_cells_beside_its_own(tmp_path, capsys):
    """``--before``: the verdicts then and now, each group both hold with its change, the
    groups only the earlier runs hold, and the summary's line naming them."""
    from betrans.cli import main

    before, now = tmp_path / "before", tmp_path / "now"
    for s in range(5):
        for method in ("oracle", "sac", "lili", "rnn-lili", "betrans"):  # SAC at the optimum
            make_run(before, "fixed", method, s, rise(3000, seed=s))
        make_run(before, "changing", "oracle", s, rise(3000, seed=s))
        make_run(now, "fixed", "oracle", s, rise(3000, top=0.9, seed=s))
        make_run(now, "fixed", "betrans", s, rise(3000, seed=s))
    out = tmp_path / "report"
    argv = ["report", str(now), "--out", str(out), "--no-figures", "--max-probes", "0"]
    assert main([*argv, "--before", str(before)]) == 0
    text = (out / "report.md").read_text()
    section = text[text.index("## Against the earlier runs") : text.index("## Provenance")]
    assert f"`{before}/` (30 complete runs, trained by betrans 0.2.0 (30 runs))" in section
    claim1 = "| 1. Fixed behaviour within episodes | does not hold | inconclusive (runs missing) |"
    assert claim1 in section
    (row,) = [
        line for line in section.splitlines() if line.startswith("| fixed |") and "oracle" in line
    ]
    assert "| 5, 0.2.0 | 1.000" in row and row.endswith("| -0.100 |")
    only = "- changing, changing, N=5, K=15 (K/N=3), passes=5, oracle: 5 seeds, betrans 0.2.0"
    assert only in section
    assert "- fixed, fixed, N=5, K=15 (K/N=3), passes=5, sac" in section  # measured before only
    said = (out / "summary.md").read_text()
    assert f"are kept in `{before}/`; their verdicts, claim by claim: 1 does not hold;" in said
    capsys.readouterr()
    assert main([*argv, "--before", str(tmp_path / "nowhere")]) == 2
    assert "--before: no such folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "oracle_top, betrans, limit",
    [
        (1.0, "flat", "betrans does not reach the optimum: the method (flat below"),
        (1.0, "rising", "betrans does not reach the optimum: the budget (still rising"),
        (0.8, "flat", "betrans does not reach the optimum: the budget (the Oracle is below"),
    ],
)
def test_a_claim_that_fails_says_what_limits_it(tmp_path, oracle_top, betrans, limit):
    """The budget (the Oracle short too, or a curve still rising), else the method."""
    for s in range(5):
        make_run(tmp_path, "changing", "oracle", s, rise(2000, top=oracle_top, seed=s))
        curve = rise(2000, top=0.8, seed=s) if betrans == "flat" else np.linspace(0, 0.8, 10)
        make_run(tmp_path, "changing", "betrans", s, curve)
    claims = evaluate_claims(Measures(load_runs(tmp_path), reps=200))
    (c3,) = [c for c in claims if c.number == 3]
    assert c3.verdict != "holds" and any(x.startswith(limit) for x in c3.limits), c3.limits
    text = build_report(tmp_path, tmp_path / "report", reps=200, figures=False).read_text()
    section = text[text.index("### Claim 3") : text.index("### Claim 4")]
    assert "What limits it" in section and f"- {limit}" in section
    assert "What limits it" not in text[text.index("### Claim 6") : text.index("### Claim 7")]


def test_a_note_sits_under_its_claims_verdict_and_a_bad_notes_file_is_named(tmp_path, capsys):
    """``--notes``: each '## Claim N' section set under claim N's verdict, the preface left
    out; a heading that is not a claim, or one given twice, names the file and the heading."""
    from betrans.analysis.report import read_notes
    from betrans.cli import main

    for s in range(5):
        make_run(tmp_path / "runs", "fixed", "oracle", s, rise(3000, seed=s))
    notes = tmp_path / "notes.md"
    notes.write_text(
        "# Notes\n\nA preface for the file's readers.\n\n## Claim 3\nThe latent now\n"
        "knows the target.\n\n## Claim 1\n\nUnchanged.\n"
    )
    assert read_notes(notes) == {3: "The latent now knows the target.", 1: "Unchanged."}
    out = tmp_path / "report"
    argv = ["report", str(tmp_path / "runs"), "--out", str(out), "--no-figures"]
    assert main([*argv, "--max-probes", "0", "--notes", str(notes)]) == 0
    text = (out / "report.md").read_text()
    claim3 = text[text.index("### Claim 3") : text.index("### Claim 4")]
    verdict = claim3.index("**Verdict (claim 3)")
    assert claim3.index("What changed, and why: The latent now knows the target.") > verdict
    assert "What changed, and why: Unchanged." in text[: text.index("### Claim 2")]
    assert "What changed" not in text[text.index("### Claim 4") :] and "preface" not in text
    for body, needle in [
        ("## Claim 8\nx\n", "'## Claim 8': not a claim"),
        ("## Claim 2\nx\n## Claim 2\ny\n", "'## Claim 2': given twice"),
        ("## Results\nx\n", "the heading '## Results' is not '## Claim N'"),
    ]:
        notes.write_text(body)
        capsys.readouterr()
        assert main([*argv, "--notes", str(notes)]) == 2
        err = capsys.readouterr().err
        assert needle in err and str(notes) in err, err
    assert main([*argv, "--notes", str(tmp_path / "none.md")]) == 2
    assert "--notes: no such file" in capsys.readouterr().err


def test_the_report_shows_each_transfer_table_with_what_scored_it(tmp_path, capsys):
    """``--transfer``: every transfer.json below the folder as a table (its cells recomputed
    from the scores), with the dates, commits, machines and commands of its scores."""
    from betrans.analysis import transfer
    from betrans.cli import main
    from betrans.testing import transfer_doc

    for s in range(5):
        make_run(tmp_path / "runs", "fixed", "oracle", s, rise(3000, seed=s))
    made = {
        "finished": "2026-03-0{}T10:00:00+00:00",
        "commit": "abcdef0123456789abcdef0123456789abcdef01",
        "command": "betrans benchmark runs/fixed",
        "machine": {"cpu": "AMD EPYC", "isa": ["AVX2"], "cores": 2, "load_1min": 1.5},
    }
    hits = [0.2, 0.9, 0.5, 0.6, 0.55]
    doc = transfer_doc(hits)
    for s, score in enumerate(doc["scores"].values()):
        score["made"] = made | {"finished": made["finished"].format(s + 1)}
    doc["scores"]["alt0"] = {"hit_rate": 0.1}
    doc["scores"]["stale"] = {"hit_rate": 0.0, "made": made | {"commit": "0" * 40}}
    (tmp_path / "transfer" / "fixed").mkdir(parents=True)
    (tmp_path / "transfer" / "fixed" / transfer.TABLE_JSON).write_text(json.dumps(doc))
    out = tmp_path / "report"
    argv = ["report", str(tmp_path / "runs"), "--out", str(out), "--no-figures"]
    assert main([*argv, "--max-probes", "0", "--transfer", str(tmp_path / "transfer")]) == 0
    text = (out / "report.md").read_text()
    section = text[text.index("## Zero-shot transfer") : text.index("## Figures")]
    assert f"### `{tmp_path / 'transfer' / 'fixed'}/`" in section
    line = (
        "5 robots x 2 partners; scored 2026-03-01 ... 2026-03-05 (5) UTC by commit `abcdef0` "
        "on AMD EPYC (AVX2), 2 cores (load 1.5-1.5); 1 of 6 scores without a record; "
        "`betrans benchmark runs/fixed`"
    )
    assert line in section  # the score of no robot of the table (stale) is not counted
    point = trim_mean(hits, 0.25)
    assert f"| fixed | fixed | SAC | 5 | {point:.3f} [" in section and "| 0.100 |" in section
    assert "Adapted" not in section
    doc["settings"] = {"adapt": 5000}  # a table of adapted robots says so
    (tmp_path / "transfer" / "fixed" / transfer.TABLE_JSON).write_text(json.dumps(doc))
    assert main([*argv, "--max-probes", "0", "--transfer", str(tmp_path / "transfer")]) == 0
    assert "trained on for 5000 env steps with each partner" in (out / "report.md").read_text()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([*argv, "--transfer", str(empty)]) == 0
    assert f"No transfer.json below `{empty}`" in (out / "report.md").read_text()
    (tmp_path / "transfer" / "fixed" / transfer.TABLE_JSON).write_text('{"robots": 1}')
    capsys.readouterr()
    assert main([*argv, "--transfer", str(tmp_path / "transfer")]) == 2
    assert "is not a transfer table" in capsys.readouterr().err
    assert main([*argv, "--transfer", str(tmp_path / "nowhere")]) == 2
    assert "--transfer: no such folder" in capsys.readouterr().err


def test_report_reports_claims_that_fail(tmp_path):
    """Verdicts follow the data: SAC at the optimum in fixed contradicts claim 1."""
    for s in range(5):
        for method in ("oracle", "sac", "lili", "rnn-lili", "betrans"):
            make_run(tmp_path, "fixed", method, s, rise(3000, seed=s))
    (c1,) = [c for c in evaluate_claims(Measures(load_runs(tmp_path), reps=200)) if c.number == 1]
    assert c1.verdict == "does not hold"
    assert any("sac" in line and "fails" in line for line in c1.measured)


def test_build_report_on_empty_root(tmp_path):
    path = build_report(tmp_path, tmp_path / "out", reps=50)
    text = path.read_text()
    assert "0 complete" in text
    assert len(_verdicts(text)) == 7
    assert (tmp_path / "out" / "sweep_targets.png").exists()


def test_sweep_claims_follow_the_data(tmp_path):
    """Claim 5 fails when N=10 converges as fast as N=5; claim 6 lacks the other methods."""
    fine = np.arange(1, 61) * 100.0
    for n in (5, 10):
        for s in range(5):
            curve = rise(2500 + 20 * s, 1.0, 0.0, s, fine)
            make_run(
                tmp_path, "sweep-travel-steps", "betrans", s, curve, travel_steps=n, steps=fine
            )
    claims = claims_at(tmp_path)
    assert claims[5].verdict == "does not hold", claims[5].measured
    assert "increase 0.00" in claims[5].measured[0]
    # N=10, K=15 is K/N = 1.5 < 2: BeTrans reaches the optimum, the other methods are missing
    assert claims[6].verdict == "inconclusive (runs missing)"
    assert any("oracle, sac, lili, rnn-lili" in line for line in claims[6].measured)


def test_late_gain_by_hand():
    steps = np.arange(1, 11) * 5000.0  # 5k .. 50k: the last 20% is 45k, 50k; before: 35k, 40k
    curves = np.array([np.linspace(0, 0.9, 10), np.linspace(0, 0.5, 10)])
    gain = stats.late_gain(steps)([curves])
    mean = curves.mean(axis=0)
    assert gain == pytest.approx(mean[8:].mean() - mean[6:8].mean())
    assert stats.late_gain(steps)([np.full((2, 10), 0.4)]) == pytest.approx(0.0)
    assert np.isnan(stats.late_gain(np.array([50_000.0]))([np.ones((2, 1))]))


def test_a_group_still_rising_at_its_budget_end_is_not_counted_as_never_converging(tmp_path):
    """BeTrans below the optimum at the end of both sweep points: climbing steeply there ->
    claim 5 inconclusive and "reaches" unclear; flat at the same final level -> claim 5
    does not hold and "reaches" no; N=5 climbing but N=10 stalled -> does not hold (a
    point that stopped below the band contradicts). The Oracle converges everywhere."""
    fine = np.arange(1, 101) * 100.0
    late = np.clip((fine - 6000) / 4000, 0, 1) * 0.7  # 0 until 6k, then up to 0.7 at 10k
    flat = np.minimum(fine / 2000, 1) * 0.7  # at 0.7 from 2k on
    verdicts = {}
    for name, curves in (("rising", (late, late)), ("flat", (flat, flat)), ("mixed", (late, flat))):
        root = tmp_path / name
        for n, curve in zip((5, 10), curves, strict=True):
            for s in range(5):
                noisy = np.clip(curve + 0.01 * np.random.default_rng(s).normal(size=100), 0, 1)
                kw = dict(travel_steps=n, n_targets=25, steps=fine)
                make_run(root, "sweep-travel-steps", "betrans", s, noisy, **kw)
                oracle = rise(2000, seed=s, steps=fine)
                make_run(root, "sweep-travel-steps", "oracle", s, oracle, **kw)
        m = Measures(load_runs(root), reps=200)
        (c5,) = [c for c in evaluate_claims(m) if c.number == 5]
        (g,) = [
            g
            for g in m.runs.select("sweep-travel-steps", "betrans")
            if g.params["travel_steps"] == 5
        ]
        verdicts[name] = (c5.verdict, m.reaches(g), m.still_rising(g), c5.measured)
    assert verdicts["rising"][:3] == ("inconclusive", "unclear", True), verdicts["rising"]
    assert "still rising" in verdicts["rising"][3][0]
    assert verdicts["flat"][:3] == ("does not hold", "no", False), verdicts["flat"]
    assert verdicts["mixed"][:3] == ("does not hold", "unclear", True), verdicts["mixed"]
    assert "does not converge at N=10 " in verdicts["mixed"][3][0], verdicts["mixed"]


def test_claim7_takes_the_continuous_arm_from_fixed_only_where_it_is_the_same_run(tmp_path):
    """The `latent` experiment's continuous arm is `fixed`'s BeTrans run but for the
    experiment's name, so its runs stand in where only the discrete arm has run; a run of
    another config does not."""
    fine = np.arange(1, 101) * 100.0
    for s in range(5):
        curve = rise(2000 + 50 * s, 1.0, 0.0, s, fine)
        make_run(tmp_path, "latent", "betrans", s, curve, latent="discrete", steps=fine)
        d = make_run(
            tmp_path, "fixed", "betrans", s, rise(4000 + 50 * s, 1.0, 0.0, s, fine), steps=fine
        )
    (c7,) = [c for c in evaluate_claims(Measures(load_runs(tmp_path), reps=200)) if c.number == 7]
    assert c7.verdict == "holds", c7.measured
    assert "(the `fixed` experiment's runs)" in c7.measured[0]
    # one stand-in run of another config (a wider transformer): no stand-in at all
    cfg = json.loads((d / "config.json").read_text())
    cfg["train"]["latent"] = {"n_embd": 192}
    (d / "config.json").write_text(json.dumps(cfg))
    (c7,) = [c for c in evaluate_claims(Measures(load_runs(tmp_path), reps=200)) if c.number == 7]
    assert c7.verdict == "inconclusive (runs missing)", c7.measured


# one grid per claim where it does not hold: the paper's grid with one result changed
BREAKS = {
    1: {"tops": {"fixed": {"sac": 1.0}}},  # SAC reaches the optimum in fixed
    2: {"tops": {"noisy": {"betrans": 0.7}}},  # BeTrans loses 30% under noise
    3: {"tops": {"changing": {"lili": 1.0}}},  # LILI reaches the optimum in changing
    4: {"tops": {"long-history": {"betrans": 0.6, "lili": 1.0}}},  # the gap closes, reverses
    5: {"travel": [(5, 3000), (10, 3000)]},  # N=10 as fast as N=5
    6: {"easy_sac": 0.6},  # SAC fails at K/N < 2
    7: {"latent": [("discrete", 4000), ("continuous", 2500)]},  # discrete slower
}


def claims_at(root):
    """Every claim measured on the runs below ``root``, by number."""
    return {c.number: c for c in evaluate_claims(Measures(load_runs(root), reps=200))}


@pytest.fixture(scope="module")
def claims_of(tmp_path_factory):
    """Verdicts of one claim on a synthetic grid (built once per grid)."""
    cache = {}

    def verdicts(key, **grid):
        if key not in cache:
            root = tmp_path_factory.mktemp(f"grid-{key}")
            paper_grid(root, **grid)
            cache[key] = claims_at(root)
        return cache[key]

    return verdicts


@pytest.mark.parametrize("number", sorted(BREAKS))
def test_every_claim_holds_fails_and_is_inconclusive_where_it_should(number, claims_of):
    holds = claims_of("holds")[number]
    assert holds.verdict == "holds", holds.measured
    broken = claims_of(f"breaks-{number}", **BREAKS[number])[number]
    assert broken.verdict == "does not hold", broken.measured
    # the grid where it holds, with 3 seeds a cell: nothing is decided
    few = claims_of("3 seeds", seeds=3)[number]
    assert few.verdict == "inconclusive (3 seeds)", few.measured


def test_a_target_figure_needs_its_point_in_the_band_and_the_interval_above_zero():
    from betrans.analysis.claims import FAILS, HOLDS, UNCLEAR, Claim, _in_band_part

    band = (0.24, 0.46)
    cases = [
        ((0.35, 0.10, 0.50), HOLDS),  # point inside, interval > 0
        ((0.15, 0.05, 0.30), UNCLEAR),  # interval overlaps the band, point outside
        ((0.30, -0.05, 0.60), UNCLEAR),  # point inside, interval includes 0
        ((0.10, 0.02, 0.20), FAILS),  # the interval misses the band
        ((0.60, 0.50, 0.70), FAILS),
    ]
    for (point, lo, hi), want in cases:
        c = Claim(7, "t", "q", "d")
        _in_band_part(c, point, lo, hi, 0.0, band, "x")
        assert c.parts == [want], (point, lo, hi)


class _Times:
    """Just what the ratio parts read of ``Measures``: each group's time to converge and its
    bootstrap distribution."""

    def __init__(self, points, dists):
        self.points, self.dists = points, dists

    def time(self, g):
        from betrans.analysis.measures import Interval

        return Interval(self.points[g], np.nan, np.nan)

    def time_distribution(self, g):
        return np.asarray(self.dists[g], dtype=float)


def test_a_ratio_keeps_the_resamples_where_one_time_is_not_reached():
    """Claim 5's increase T(N=10) / T(N=5) - 1 where N=10 does not converge in 40% of the
    resamples: those are an increase of +inf, not left out (left out, the other 60% alone,
    an increase of 0.10, would miss the 21-41% band and say "does not hold"). Resamples where
    neither converged have no ratio; more than 2.5% of them decide nothing. A time of 0 leaves
    the ratio undefined."""
    from betrans.analysis.claims import (
        ABOUT_31,
        FAILS,
        HOLDS,
        UNCLEAR,
        Claim,
        _fmt_ratio,
        _ratio_interval,
        _ratio_part,
    )

    increase = lambda a, b: a / b - 1  # noqa: E731
    cases = [
        ({"n10": [5500] * 60 + [np.inf] * 40, "n5": [5000] * 100}, (6500, 5000), HOLDS),
        ({"n10": [5500] * 100, "n5": [5000] * 100}, (5500, 5000), FAILS),
        ({"n10": [6500] * 90 + [np.inf] * 10, "n5": [5000] * 90 + [np.inf] * 10}, (6500, 5000),
         UNCLEAR),
        ({"n10": [6500] * 100, "n5": [5000] * 100}, (6500, 0), UNCLEAR),
    ]  # fmt: skip
    lines = []
    for dists, (t10, t5), want in cases:
        c = Claim(5, "t", "q", "d")
        times = _Times({"n10": t10, "n5": t5}, dists)
        ratio = _ratio_interval(times, "n10", "n5", increase)
        _ratio_part(times, c, "n10", "n5", ratio, ABOUT_31, f"increase {_fmt_ratio(*ratio[:3])}")
        assert c.parts == [want], c.measured
        lines.append(c.measured[0])
    assert lines[0].startswith("increase 0.30 [0.10, inf]"), lines[0]
    assert "10% of resamples had neither time reached" in lines[2], lines[2]
    assert "a time of 0" in lines[3], lines[3]


def test_claim5_a_stalled_point_fails_though_the_other_points_oracle_is_short(tmp_path):
    """BeTrans flat below the band at N=5, where the Oracle converges: does not hold, even
    though at N=10 the Oracle is below the band too (that point decides nothing)."""
    fine = np.arange(1, 101) * 100.0
    for n, oracle_top in ((5, 1.0), (10, 0.8)):
        for s in range(5):
            kw = dict(travel_steps=n, n_targets=25, steps=fine)
            flat = np.minimum(fine / 2000, 1) * (0.7 if n == 5 else 0.5)
            make_run(tmp_path, "sweep-travel-steps", "betrans", s, flat, **kw)
            oracle = rise(2000, top=oracle_top, seed=s, steps=fine)
            make_run(tmp_path, "sweep-travel-steps", "oracle", s, oracle, **kw)
    (c5,) = [c for c in evaluate_claims(Measures(load_runs(tmp_path), reps=200)) if c.number == 5]
    assert c5.verdict == "does not hold", c5.measured
    assert "does not converge at N=5" in c5.measured[0], c5.measured


def test_claim4_a_gap_that_narrows_from_behind_does_not_hold(claims_of):
    """BeTrans 0.1 behind the best baseline in `fixed` and 0.05 behind in `long-history`: the
    gap widens (+0.05) but BeTrans never leads, so the discrepancy does not favour it."""
    tops = {"fixed": {"betrans": 0.9}, "long-history": {"betrans": 0.5}}
    c4 = claims_of("behind", tops=tops)[4]
    assert c4.verdict == "does not hold", c4.measured
    assert c4.parts == ["holds", "fails"], c4.measured


@pytest.mark.parametrize(
    "tops, parts",
    [(None, ["missing", "missing"]), (BREAKS[4]["tops"], ["fails", "fails"])],
    ids=["ahead", "behind"],
)
def test_claim4_without_a_baseline_in_long_history_decides_only_what_it_cannot_change(
    tmp_path, tops, parts
):
    """RNN-LILI without `long-history` runs: the gap over LILI and SAC there is an upper bound
    on the gap over the best baseline, so BeTrans behind is decided and BeTrans ahead is not."""
    paper_grid(tmp_path, tops=tops)
    for d in tmp_path.glob("long-history/**/*rnn-lili*"):
        shutil.rmtree(d)
    c4 = claims_at(tmp_path)[4]
    assert c4.parts == parts, c4.measured
    assert c4.verdict == ("does not hold" if "fails" in parts else "inconclusive (runs missing)")
    lh = next(line for line in c4.measured if line.startswith("long-history:"))
    assert "rnn-lili" not in lh.split(";")[0] and "(without rnn-lili: an upper bound)" in lh


def test_claim6_a_method_missing_at_one_easy_point_leaves_it_open(tmp_path):
    """LILI swept at K=3 but not at K=9 (both K/N < 2): not every method was shown to reach
    the optimum at K/N < 2, though every method has some easy runs."""
    paper_grid(tmp_path)
    gone = [d for d in tmp_path.glob("sweep-targets/*9*/*lili*") if "rnn" not in d.name]
    assert gone
    for d in gone:
        shutil.rmtree(d)
    c6 = claims_at(tmp_path)[6]
    assert c6.verdict == "inconclusive (runs missing)", c6.measured
    line = next(x for x in c6.measured if "no complete runs of" in x)
    assert "K=9" in line and line.split("no complete runs of ")[1].startswith("lili ->")


# ------------------------------------------------------------------------------ bad runs
def _rewrite_returns(d, change):
    with np.load(d / "returns.npz") as z:
        env_step, returns = z["env_step"], z["returns"].copy()
    change(returns)
    np.savez(d / "returns.npz", env_step=env_step, returns=returns)


def _edit_done(d, **kw):
    (d / "DONE").write_text(json.dumps({**json.loads((d / "DONE").read_text()), **kw}))


def _edit_metrics(d, change):
    lines = (d / "metrics.csv").read_text().splitlines()
    (d / "metrics.csv").write_text("\n".join(change(lines)) + "\n")


CORRUPTIONS = {  # what is done to a finished run folder: (how, words of the reason)
    "hit-rate-1.4": (lambda d: _rewrite_returns(d, lambda r: r.fill(1.4 * 5)), "not in [0"),
    "negative-return": (lambda d: _rewrite_returns(d, lambda r: r.__setitem__((0, 0), -1)), "-1"),
    "nan-return": (lambda d: _rewrite_returns(d, lambda r: r.__setitem__((3, 1), np.nan)), "nan"),
    "done-other-return": (lambda d: _edit_done(d, eval_return=2.5), "eval_return 2.5"),
    "done-other-step": (lambda d: _edit_done(d, env_step=9000), "env_step 9000"),
    "done-empty": (lambda d: (d / "DONE").write_text("{}"), "no valid 'env_step'"),
    "done-string-return": (lambda d: _edit_done(d, eval_return="4.0"), "eval_return"),
    "metrics-torn-row": (lambda d: _edit_metrics(d, lambda x: [*x[:-1], "10000,1.0"]), "row 10"),
    "metrics-short": (lambda d: _edit_metrics(d, lambda x: x[:-1]), "has 9 rows"),
    "metrics-garbled-number": (
        lambda d: _edit_metrics(d, lambda x: [*x[:-1], x[-1].replace(",4.0,", ",4.x,")]),
        "row 10 is garbled",
    ),
    "metrics-other-return": (
        lambda d: _edit_metrics(d, lambda x: [*x[:-1], x[-1].replace(",4.0,", ",3.0,")]),
        "disagrees",
    ),
    "metrics-binary": (lambda d: (d / "metrics.csv").write_bytes(b"\xff\xfe\x00garbage"), "csv"),
    "metrics-no-column": (lambda d: _edit_metrics(d, lambda x: ["a,b"] + x[1:]), "env_step"),
}


def test_load_runs_leaves_out_inconsistent_runs_with_the_reason(tmp_path):
    root = tmp_path / "runs"
    good = make_run(root, "fixed", "oracle", 0, np.full(10, 0.8))
    bad = {}
    for seed, (name, (corrupt, _)) in enumerate(CORRUPTIONS.items(), start=1):
        bad[name] = make_run(root, "fixed", "oracle", seed, np.full(10, 0.8))
        corrupt(bad[name])
    runs = load_runs(root)
    assert [r.path for r in runs.runs] == [good]
    assert sorted(runs.incomplete) == sorted(bad.values())
    for name, (_, words) in CORRUPTIONS.items():
        why = runs.problems[bad[name]]
        assert words in why, (name, why)
        assert str(bad[name]) in why, (name, why)  # the file is named
    report = build_report(root, tmp_path / "report", reps=50, figures=False).read_text()
    assert f"{len(CORRUPTIONS)} incomplete" in report
    assert f"`{bad['hit-rate-1.4'].relative_to(root)}`: ValueError:" in report


def test_copies_of_a_run_are_one_seed(tmp_path):
    import shutil

    root = tmp_path / "runs"
    a = make_run(root, "fixed", "oracle", 0, np.full(10, 1.0))
    make_run(root, "fixed", "oracle", 1, np.full(10, 0.5))
    copy = a.parent / "fixed-oracle-s0 (copy)"  # a run folder copied to another name
    shutil.copytree(a, copy)
    other_root = root / "old-grid" / a.relative_to(root)  # the same run under a second root
    shutil.copytree(a, other_root)
    lone = make_run(root / "b", "fixed", "oracle", 0, np.full(10, 1.0), travel_steps=3)
    runs = load_runs(root)
    g = runs.group("fixed", "oracle")
    assert g.seeds == [0, 1] and g.finals == pytest.approx([1.0, 0.5])  # not [0, 0, 0, 1]
    assert [r.path for r in g.runs] == [a, a.parent / "fixed-oracle-s1"]
    assert sorted(runs.incomplete) == sorted([copy, other_root])
    for d in (copy, other_root):
        assert runs.problems[d] == f"duplicate of {a.relative_to(root)} (the same train config)"
    assert lone in [r.path for r in runs.runs]  # another config (N=3): its own run
    report = build_report(root, tmp_path / "report", reps=50, figures=False).read_text()
    assert "duplicate of" in report


def test_a_sweep_of_one_point_is_drawn_inside_its_axes(tmp_path, monkeypatch):
    """One point of sweep-targets (K = 5 alone): centred with a margin, not at the edge of an
    axis stretched by the K/N < 2 band."""
    from betrans.analysis import figures

    for s in range(3):
        make_run(tmp_path, "sweep-targets", "oracle", s, rise(2500, seed=s), n_targets=5)
    drawn = []
    monkeypatch.setattr(figures, "_save", lambda fig, out_dir, name: drawn.append(fig) or [])
    runs = load_runs(tmp_path)
    figures.sweep_targets(runs, Measures(runs, reps=50), tmp_path)
    for ax in drawn[0].axes[:2]:
        lo, hi = ax.get_xlim()
        assert lo <= 4 and hi >= 6 and hi - lo <= 3, (lo, hi)
