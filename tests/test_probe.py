"""The latent probe: labels, phases, the split, the probe, the baselines, probe.json."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from betrans.analysis import probe
from betrans.analysis.probe import ProbeData
from betrans.envs.copass import CoPassVectorEnv
from betrans.envs.core import N_ACTIONS
from betrans.rundir import PROBE


def _data(labels, previous, sessions, z=None, phase="start", obs=None, clock=None, zu=None):
    labels = np.asarray(labels)
    n = len(labels)
    z = np.zeros((n, 3), dtype=np.float32) if z is None else np.asarray(z)
    return ProbeData(
        z_trained=z,
        z_untrained=z if zu is None else np.asarray(zu),
        label=labels,
        phase=np.full(n, phase),
        session=np.asarray(sessions),
        previous=np.asarray(previous),
        obs=np.zeros((n, 5), dtype=np.float32) if obs is None else np.asarray(obs),
        clock=np.zeros(n, dtype=np.int64) if clock is None else np.asarray(clock),
    )


def _episodes(rng, episodes, steps, n_targets, per_session=2):
    """Hand-built ``start``-like steps: one target per episode, the episode clock 1..steps,
    an observation that shows nothing of the target (the robot's row at random), sessions of
    ``per_session`` episodes."""
    n = episodes * steps
    labels = np.repeat(rng.integers(0, n_targets, size=episodes), steps)
    clock = np.tile(np.arange(1, steps + 1), episodes)
    obs = np.zeros((n, 5), dtype=np.float32)
    obs[:, 4] = rng.integers(-2, 3, size=n) / 4
    sessions = np.repeat(np.arange(episodes // per_session), per_session * steps)
    return labels, clock, obs, sessions


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("preset", ["fixed", "changing"])
def test_phases_follow_the_observed_ball(n, preset):
    """incoming <=> the observed ball flies towards the robot; hit: the step before it
    does; return: it flies back; start and miss: it is held (velocity 0)."""
    env = CoPassVectorEnv(3, travel_steps=n, n_targets=7, preset=preset, passes=4)
    obs, info = env.reset(seed=5)
    rng = np.random.default_rng(0)
    last_hit = np.zeros(3, dtype=bool)
    for _ in range(3 * env.config.episode_steps):
        t = info["t"]
        code = probe.phases(t, last_hit, n)
        names = np.array(list(probe._CODES))[code]
        vx = obs[:, 2]
        assert np.array_equal(names == "incoming", vx < 0)
        assert np.all((names == "unset") == (t == 0))
        assert np.all(vx[names == "return"] > 0) and np.all(vx[names == "miss"] == 0)
        assert np.all((names == "start") == ((t >= 1) & (t <= n))) and np.all(vx[t <= n] == 0)
        obs2, reward, _, truncated, info2 = env.step(rng.integers(0, N_ACTIONS, size=3))
        if not truncated[0]:
            # the step before the human's hit: the next observation shows the ball incoming
            before_hit = (obs2[:, 2] < 0) & (vx >= 0)
            assert np.array_equal((names == "hit") | (t == n), before_hit)
        arrival = probe.is_arrival(t, n)
        assert np.all(reward[~arrival] == 0)  # a hit is scored at an arrival only
        assert arrival.all() if truncated[0] else True  # every episode ends at an arrival
        last_hit = np.where(arrival, reward > 0, last_hit)
        last_hit = np.where(info2["t"] == 0, False, last_hit)
        obs, info = obs2, info2


def test_next_and_previous_targets_by_hand():
    # one env, two sessions; arrivals at rows 2, 5 (session 0) and 8 (session 1)
    target = np.array([-1, 4, 4, 6, 6, 6, 2, 2, 2])[:, None]
    arrival = np.array([0, 0, 1, 0, 0, 1, 0, 0, 1], dtype=bool)[:, None]
    session = np.array([0, 0, 0, 0, 0, 0, 1, 1, 1])[:, None]
    assert probe.next_targets(target, arrival)[:, 0].tolist() == [4, 4, 4, 6, 6, 6, 2, 2, 2]
    prev = probe.previous_targets(target, arrival, session)[:, 0].tolist()
    assert prev == [-1, -1, -1, 4, 4, 4, -1, -1, -1]


def test_previous_target_rule_exact_accuracy():
    """Each session: labels 3 3 5 5 5 (previous -1 3 3 5 5). The fit half's majority is 5,
    so the rule is right at steps 2, 4, 5 and wrong at 1 (majority 5) and 3: 3/5."""
    per = ([3, 3, 5, 5, 5], [-1, 3, 3, 5, 5])
    labels = per[0] * 6
    previous = per[1] * 6
    sessions = np.repeat(np.arange(6), 5)
    s = probe.score(_data(labels, previous, sessions), n_classes=7)
    assert s["all"]["previous"] == pytest.approx(0.6)
    assert s["all"]["chance"] == pytest.approx(0.6)
    assert s["all"]["n"] == 15 and s["all"]["sessions_fit"] == s["all"]["sessions_score"] == 3


def test_constant_latent_scores_at_chance():
    rng = np.random.default_rng(1)
    base = np.array([0] * 5 + [1] * 3 + [2] * 2)
    labels = np.concatenate([rng.permutation(base) for _ in range(8)])
    sessions = np.repeat(np.arange(8), len(base))
    z = np.ones((len(labels), 4), dtype=np.float32)
    s = probe.score(_data(labels, np.full(len(labels), -1), sessions, z=z), n_classes=3)
    for phase in ("all", "start"):
        assert s[phase]["chance"] == pytest.approx(0.5)
        assert abs(s[phase]["trained"] - s[phase]["chance"]) < 0.02
        assert abs(s[phase]["trained_knn"] - s[phase]["chance"]) < 0.02  # every point tied
    # a constant state and latent: the MLP predicts the majority, and [s, v] gains nothing
    assert s["start"]["state"] == s["start"]["trained_mlp"] == pytest.approx(0.5)
    assert s["start"]["trained_gain"] == 0.0 and s["start"]["untrained_gain"] == 0.0
    assert s["return"]["trained_gain"] is None and s["return"]["n"] == 0  # no steps there


def test_a_phase_with_too_few_steps_is_not_probed():
    sessions = np.repeat(np.arange(6), 5)  # 15 steps in each half: below MIN_ROWS
    s = probe.score(_data(np.arange(30) % 3, np.full(30, -1), sessions), n_classes=3)["start"]
    assert s["n"] == 15 and s["chance"] is not None and s["previous"] is not None
    for k in ("trained", "trained_knn", "trained_mlp", "state", "state_trained", "trained_gain",
              "untrained_gain", "previous_gain"):  # fmt: skip
        assert s[k] is None, k


def test_previous_target_one_hot_is_zero_at_a_sessions_first_pass():
    out = probe.one_hot_previous(np.array([-1, 0, 2]), 3)
    assert out.tolist() == [[0, 0, 0], [1, 0, 0], [0, 0, 1]]


def test_a_target_held_as_one_number_is_read_by_the_mlp_and_knn_and_only_partly_linearly():
    """A latent that is the target row itself (one feature, 15 ordered classes): the
    linear probe cannot cut a line into 15 intervals under its L2 penalty (0.50 here, chance
    0.08; on a LILI run's held-out sessions such a code of the previous target probed at 0.26
    against the rule's 0.78), the MLP and the kNN probe read it. A one-hot code all read."""
    rng = np.random.default_rng(4)
    labels = rng.integers(0, 15, size=1200)
    sessions = np.repeat(np.arange(40), 30)
    row = labels[:, None].astype(np.float32) / 15 + 0.1 / 15 * rng.standard_normal((1200, 1))
    fit = probe.split_sessions(sessions)
    mlp = probe.fit_mlp(row[fit], labels[fit], 15)(row[~fit])
    linear = probe.fit_probe(row[fit], labels[fit], 15)(row[~fit])
    assert np.mean(mlp == labels[~fit]) > 0.95 and np.mean(linear == labels[~fit]) < 0.7
    s = probe.score(_data(labels, np.full(1200, -1), sessions, z=row), n_classes=15)
    for phase in ("all", "start"):
        assert s[phase]["trained"] < 0.7 and s[phase]["trained_knn"] > 0.95
    start = s["start"]
    assert start["trained_mlp"] > 0.95 and start["state_trained"] > 0.95
    assert start["state"] < 0.15 and start["trained_gain"] > 0.8  # the state shows nothing
    one_hot = np.eye(15, dtype=np.float32)[labels]
    s = probe.score(_data(labels, np.full(1200, -1), sessions, z=one_hot), n_classes=15)["all"]
    assert s["trained"] > 0.95 and s["trained_knn"] > 0.95


def test_mlp_probe_is_deterministic():
    rng = np.random.default_rng(5)
    x, y = rng.standard_normal((300, 4)), rng.integers(0, 5, size=300)
    a = probe.fit_mlp(x, y, 5)(x)
    assert np.array_equal(a, probe.fit_mlp(x, y, 5)(x))
    assert np.array_equal(probe.fit_mlp(np.ones((50, 3)), y[:50], 5)(x[:7, :3]),
                          np.full(7, probe.majority(y[:50])))  # fmt: skip


def test_a_clock_latent_adds_nothing_of_the_target_and_decodes_the_clock():
    """A latent that is the episode clock t: the clock decodes fully from it, and [s, v]
    predicts the target no better than [s] (both near chance: the target is per episode)."""
    rng = np.random.default_rng(0)
    labels, clock, obs, sessions = _episodes(rng, episodes=200, steps=8, n_targets=9)
    z = clock[:, None].astype(np.float32)
    rand = rng.standard_normal((len(labels), 1)).astype(np.float32)
    data = _data(labels, np.full(len(labels), -1), sessions, z=z, obs=obs, clock=clock, zu=rand)
    s = probe.score(data, n_classes=9)["start"]
    assert abs(s["trained_gain"]) < 0.05 and s["state"] < s["chance"] + 0.05
    c = probe.score_clock(data)
    assert c["trained"] > 0.9 and c["trained_linear"] > 0.9 and c["classes"] == 9
    assert c["untrained"] < c["chance"] + 0.1  # a random latent: the clock at chance
    assert c["chance"] == pytest.approx(1 / 8) and c["n"] == len(labels) // 2


def test_an_oracle_latent_gives_the_maximal_gain_where_the_state_shows_nothing():
    rng = np.random.default_rng(1)
    labels, clock, obs, sessions = _episodes(rng, episodes=160, steps=5, n_targets=9)
    previous = np.where(np.arange(len(labels)) % 10 < 5, -1, np.roll(labels, 5))
    one_hot = np.eye(9, dtype=np.float32)[labels]
    data = _data(labels, previous, sessions, z=one_hot, obs=obs, clock=clock)
    s = probe.score(data, n_classes=9)["start"]
    assert s["state_trained"] > 0.98 and s["ceiling"] == 1.0
    assert s["trained_gain"] == pytest.approx(1 - s["state"], abs=0.02)
    assert s["state"] < s["chance"] + 0.05  # the state alone shows nothing
    # the previous episode's target says nothing of an independent new one
    assert abs(s["previous_gain"]) < 0.1 and s["previous"] < s["chance"] + 0.1


def test_each_gain_has_its_interval_and_training_gain_is_trained_over_untrained():
    """An Oracle latent beside a random untrained one: the trained gain and the training
    gain are both near the maximum, with intervals over the scored sessions that exclude 0;
    a trained latent equal to its untrained twin has a training gain of exactly 0."""
    rng = np.random.default_rng(1)
    labels, clock, obs, sessions = _episodes(rng, episodes=160, steps=5, n_targets=9)
    one_hot = np.eye(9, dtype=np.float32)[labels]
    rand = rng.standard_normal((len(labels), 9)).astype(np.float32)
    data = _data(labels, np.full(len(labels), -1), sessions, z=one_hot, obs=obs, zu=rand)
    s = probe.score(data, n_classes=9)["start"]
    for gain in ("trained_gain", "untrained_gain", "previous_gain", "training_gain"):
        lo, hi = s[f"{gain}_ci"]
        assert lo <= s[gain] <= hi, gain
    assert s["training_gain"] == pytest.approx(s["state_trained"] - s["state_untrained"])
    assert s["training_gain"] > 0.8 and s["training_gain_ci"][0] > 0.7
    lo, hi = s["untrained_gain_ci"]
    assert lo < 0.05 and hi - lo < 0.2  # a random latent: a gain near 0
    same = probe.score(_data(labels, np.full(len(labels), -1), sessions, z=rand, obs=obs),
                       n_classes=9)["start"]  # fmt: skip
    assert same["training_gain"] == 0.0 and same["training_gain_ci"] == [0.0, 0.0]
    few = probe.score(_data(np.arange(30) % 3, np.full(30, -1), np.repeat(np.arange(6), 5)),
                      n_classes=3)["start"]  # fmt: skip
    assert few["training_gain"] is None and few["training_gain_ci"] is None


def test_probe_decodes_a_one_hot_latent():
    rng = np.random.default_rng(2)
    labels = rng.integers(0, 6, size=400)
    z = np.eye(6, dtype=np.float32)[labels] + 0.05 * rng.standard_normal((400, 6))
    sessions = np.repeat(np.arange(20), 20)
    s = probe.score(_data(labels, np.full(400, -1), sessions, z=z), n_classes=6)
    assert s["all"]["trained"] == 1.0 and s["all"]["ceiling"] == 1.0


def test_split_is_by_session():
    sessions = np.repeat(np.arange(9), 7)[np.random.default_rng(3).permutation(63)]
    fit = probe.split_sessions(sessions, seed=0)
    assert not set(sessions[fit]) & set(sessions[~fit])
    assert len(set(sessions[fit])) == 4 and len(set(sessions[~fit])) == 5


def test_tables_and_figure_tolerate_a_probe_json_without_the_gains(tmp_path):
    """A probe.json of an older probe (the latent alone, no state, no clock) shows as '-'
    where the gains and the clock would be, beside a current one."""
    from types import SimpleNamespace

    old_scores = {p: {"n": 10, "trained": 0.2, "untrained": 0.2, "previous": 0.5,
                      "chance": 0.2, "ceiling": 1.0} for p in ("all", *probe.PHASES)}  # fmt: skip
    rows = {"n": 10, "state": 0.1, "trained_gain": 0.3, "untrained_gain": 0.1,
            "previous_gain": 0.2, "chance": 0.2}  # fmt: skip
    results = {
        tmp_path / "old": {"method": "lili", "scores": old_scores},
        tmp_path / "new": {"method": "betrans", "scores": {p: rows for p in probe.PHASES},
                           "clock": {"trained": 0.9, "untrained": 0.1, "chance": 0.05}},
    }  # fmt: skip
    variant = (("preset", "changing"), ("travel_steps", 5), ("n_targets", 15))
    groups = [SimpleNamespace(experiment="changing", variant=variant, label=m,
                              runs=[SimpleNamespace(path=tmp_path / name)])
              for m, name in (("lili", "old"), ("betrans", "new"))]  # fmt: skip
    runs = SimpleNamespace(groups=groups)
    table = probe.probe_table(runs, results)
    assert table[2].endswith("| lili | 1 | " + " | ".join(["-"] * len(probe.TABLE)) + " |")
    assert "| +0.300 |" in table[3] and "| 0.900 |" in table[3]
    assert [p.name for p in probe.probe_figure(runs, results, tmp_path)] == [
        "probe.png",
        "probe.svg",
    ]
    text = probe.format_table({"old": results[tmp_path / "old"]})
    assert "| old | lili | start | 10 | - |" in text and "| old | lili | - | - |" in text
    rows = {**rows, "trained_gain_ci": [0.25, 0.35], "training_gain": 0.2}
    text = probe.format_table({"new": {"method": "betrans", "scores": {"start": rows}}})
    assert "| +0.300 [+0.250, +0.350] | +0.100 | +0.200 | +0.200 |" in text


@pytest.fixture(scope="module")
def oracle_run(tmp_path_factory, tiny):
    from betrans.training import train

    cfg = tiny(preset="changing", eval_episodes=1)
    return train(cfg, tmp_path_factory.mktemp("runs"), progress=False)


def test_oracle_latent_probes_perfectly_and_probe_json_is_reused(oracle_run, monkeypatch):
    result = probe.probe_run(oracle_run, humans=32, episodes=2)
    s = result["scores"]
    assert s["all"]["trained"] >= 0.95 and s["all"]["untrained"] >= 0.95  # the one-hot target
    assert s["all"]["sessions_fit"] == s["all"]["sessions_score"] == 16
    assert set(s) == {"all", *probe.PHASES}
    assert 0 < s["all"]["chance"] < 1 and result["dim"] == 9 and result["humans"] == 32
    # the maximal gain over the state: where it shows nothing (start), all that is missing
    start = s["start"]
    assert start["state_trained"] >= 0.95 and start["state"] < 0.5
    assert start["trained_gain"] == pytest.approx(1 - start["state"], abs=0.05)
    for phase in probe.PHASES:
        assert {"trained_gain", "untrained_gain", "previous_gain", "state"} <= set(s[phase])
    clock = result["clock"]  # the one-hot target is no clock
    assert clock["trained"] < 0.5 and set(clock) >= {"untrained", "trained_linear", "chance"}
    # 32 humans, not the default 128: the probe sits beside where the report's would
    assert probe.probe_path(oracle_run, 32).name == "probe-32.json"
    assert not (oracle_run / PROBE).exists()
    on_disk = json.loads(probe.probe_path(oracle_run, 32).read_text())
    assert on_disk == result

    def fail(*a, **k):
        raise AssertionError("recomputed a fresh probe.json")

    monkeypatch.setattr(probe, "collect", fail)
    assert probe.probe_run(oracle_run, humans=32, episodes=2) == result  # reused
    with pytest.raises(AssertionError):  # other settings: stale
        probe.probe_run(oracle_run, humans=32, episodes=3)
    ckpt = oracle_run / "checkpoint.pt"  # another checkpoint (a later one, a restart): stale
    st = ckpt.stat()
    os.utime(ckpt, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert probe.read_probe(oracle_run, humans=32, episodes=2) is None
    os.utime(ckpt, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert probe.read_probe(oracle_run, humans=32, episodes=2) == result
    stale = {**result, "key": "another config"}
    probe.probe_path(oracle_run, 32).write_text(json.dumps(stale))
    assert probe.read_probe(oracle_run, humans=32, episodes=2) is None


def test_a_checkpoint_replaced_while_probing_writes_no_probe_json(oracle_run, monkeypatch):
    """A grid that trains the run on replaces its checkpoint; a probe that loaded the old one
    must not be saved under the new one's stamp (it would be reused as fresh)."""
    ckpt = oracle_run / "checkpoint.pt"
    st = ckpt.stat()
    real = probe.collect

    def collect_while_a_grid_writes(*a, **k):
        data = real(*a, **k)
        os.utime(ckpt, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000))
        return data

    monkeypatch.setattr(probe, "collect", collect_while_a_grid_writes)
    probe.probe_path(oracle_run, 4).unlink(missing_ok=True)
    try:
        with pytest.raises(ValueError, match="checkpoint changed while it was probed"):
            probe.probe_run(oracle_run, humans=4, episodes=1, force=True)
        assert not probe.probe_path(oracle_run, 4).exists()
    finally:
        os.utime(ckpt, ns=(st.st_atime_ns, st.st_mtime_ns))


@pytest.fixture
def few_probe_humans(monkeypatch):
    """The report's probes on 32 held-out humans x 2 episodes (of 128 x 5): seconds sooner."""
    monkeypatch.setattr(probe, "HUMANS", 32)
    monkeypatch.setattr(probe, "EPISODES", 2)


def test_report_shows_the_probe(oracle_run, tmp_path, few_probe_humans):
    import shutil

    from betrans.analysis import build_report

    root = tmp_path / "runs"
    shutil.copytree(oracle_run, root / oracle_run.name)
    (root / oracle_run.name / PROBE).unlink(missing_ok=True)
    text = build_report(root, tmp_path / "out", reps=50).read_text()
    assert "## What each latent knows" in text and "| changing |" in text
    assert "![probe](probe.png)" in text and (tmp_path / "out" / "probe.svg").exists()
    assert (root / oracle_run.name / PROBE).exists()
    # a cap of 0 new probes leaves an unprobed run out, with a note
    (root / oracle_run.name / PROBE).unlink()
    text = build_report(root, tmp_path / "out2", reps=50, max_probes=0, figures=False).read_text()
    assert "cap of 0 new probes" in text and "No probed runs" in text


def test_exported_results_keep_their_probe_and_make_the_same_report(
    oracle_run, tmp_path, few_probe_humans
):
    import shutil

    from betrans.analysis import build_report
    from betrans.cli import main
    from betrans.rundir import CHECKPOINT, DIGEST, DONE, write_done

    root = tmp_path / "runs" / "changing" / "default"
    shutil.copytree(oracle_run, root / oracle_run.name)
    (root / "unfinished").mkdir()  # an incomplete run is not exported
    (root / "unfinished" / "config.json").write_text("{}")
    text = build_report(tmp_path / "runs", tmp_path / "r1", reps=50, figures=False).read_text()
    # a probe on other humans than the report's sits beside its probe.json
    assert main(["probe", str(root / oracle_run.name), "--humans", "8", "--episodes", "2"]) == 0
    assert (root / oracle_run.name / "probe-8.json").exists()
    assert main(["export-results", str(tmp_path / "runs"), "--out", str(tmp_path / "kept")]) == 0
    kept = tmp_path / "kept" / "changing" / "default" / oracle_run.name
    assert (kept / DONE).exists() and (kept / PROBE).exists() and (kept / "probe-8.json").exists()
    by8 = build_report(tmp_path / "kept", tmp_path / "r8", reps=50, figures=False, probe_humans=8)
    assert "On held-out humans (8 humans x\n2 episodes" in by8.read_text()
    assert probe.read_probe(kept, 8, 2)["humans"] == 8
    assert "No probed runs" not in by8.read_text()
    assert not (kept / CHECKPOINT).exists() and not (kept.parent / "unfinished").exists()
    size = sum(f.stat().st_size for f in kept.iterdir())
    assert size < 100_000  # the results, not the checkpoint
    again = build_report(tmp_path / "kept", tmp_path / "r2", reps=50, figures=False).read_text()

    def tables(t: str) -> str:  # the report's measured part (its header names the folder)
        return t[t.index("## Claims") : t.index("## Figures")]

    assert tables(again) == tables(text)  # the probe read back, not dropped
    assert probe.read_probe(kept, probe.HUMANS, probe.EPISODES) is not None
    cfg = json.loads((kept / "config.json").read_text())  # another config: stale
    cfg["train"]["steps"] += 1
    (kept / "config.json").write_text(json.dumps(cfg))
    assert probe.read_probe(kept, probe.HUMANS, probe.EPISODES) is None
    done = {k: v for k, v in json.loads((kept / DONE).read_text()).items() if k != DIGEST}
    write_done(kept, done)  # an edit DONE vouches for: the run is read, its probe stale
    stale = build_report(tmp_path / "kept", tmp_path / "r3", reps=50, figures=False).read_text()
    assert "1 run without a checkpoint" in stale and "No probed runs" in stale
    inside = ["export-results", str(tmp_path / "runs"), "--out", str(tmp_path / "runs" / "x")]
    assert main(inside) == 2  # one line naming the folder, not a copy into itself


def test_cli_prints_the_table_and_refuses_a_run_without_latent(oracle_run, tmp_path, capsys, tiny):
    from betrans.cli import main
    from betrans.training import train

    assert main(["probe", str(oracle_run), "--humans", "8", "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert f"| {oracle_run.name} | oracle | start |" in out and "| miss |" in out
    assert "trained gain" in out and "clock from v" in out and "| all |" not in out
    cfg = tiny(method="sac", steps=40, learning_starts=20, eval_every=40, eval_envs=1)
    sac = train(cfg, tmp_path, progress=False)
    assert main(["probe", str(sac)]) == 2
    assert "has no latent to probe" in capsys.readouterr().err


def test_the_lead_table_ranks_the_seeds_hit_rates_against_their_gains():
    from types import SimpleNamespace as NS

    def group(method, finals):
        runs = [NS(path=f"{method}{i}", final=f, steps=50) for i, f in enumerate(finals)]
        variant = (("n_targets", 15), ("preset", "changing"), ("travel_steps", 5))
        return NS(experiment="changing", variant=variant, method=method,
                  label=method, runs=runs)  # fmt: skip

    bt, sac = group("betrans", [0.9, 0.8, 0.95, 0.7, 0.85, 0.6]), group("sac", [0.5, 0.7])
    short = group("lili", [0.9, 0.8, 0.7])  # too few seeds for a rank correlation

    def gains(start, miss):
        return {"scores": {"start": {"trained_gain": start}, "miss": {"trained_gain": miss}}}

    results = {r.path: gains(r.final - 0.5, 1 - r.final) for r in bt.runs}
    results |= {r.path: gains(0.1, 0.1) for r in short.runs}
    runs = NS(groups=[bt, sac, short], group=lambda e, m, v: sac if m == "sac" else None)
    head, _, row = probe.lead_table(runs, results)
    assert "rank corr. of hit rate and start gain" in head
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2:5] == ["betrans", "6", "+0.200"]  # 0.8 mean against SAC's 0.6
    assert cells[5].startswith("+1.000 [+1.000") and cells[6].startswith("-1.000")
    results[bt.runs[0].path]["scores"]["miss"]["trained_gain"] = None  # a phase not scored
    assert probe.lead_table(runs, results)[2].split("|")[-2].strip().startswith("-1.000")
    assert probe.lead_table(NS(groups=[short], group=runs.group), results) == []

    # a control's grid has no SAC: SAC of the same game and budget elsewhere stands in, named
    def like(x, **kw):
        return NS(**{**vars(x), **kw})

    ctl = like(bt, experiment="changing-untrained")
    beside = NS(groups=[ctl, sac], group=lambda e, m, v: sac if e == sac.experiment else None)
    cells = [c.strip() for c in probe.lead_table(beside, results)[2].strip("|").split("|")]
    assert cells[0] == "changing-untrained" and cells[4] == "+0.200 (SAC of changing)"
    longer = like(sac, runs=[like(r, steps=100) for r in sac.runs])
    for others in ([like(sac, variant=())], [longer], [sac, like(sac, experiment="fixed")]):
        alone = NS(groups=[ctl, *others], group=lambda e, m, v: None)  # another game or budget,
        row = probe.lead_table(alone, results)[2]  # or two SACs to choose from: none
        assert row.split("|")[5].strip() == "-"
