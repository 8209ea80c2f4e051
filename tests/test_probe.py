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


def _data(labels, previous, sessions, z=None, phase="start"):
    labels = np.asarray(labels)
    z = np.zeros((len(labels), 3), dtype=np.float32) if z is None else np.asarray(z)
    return ProbeData(
        z_trained=z,
        z_untrained=z,
        label=labels,
        phase=np.full(len(labels), phase),
        session=np.asarray(sessions),
        previous=np.asarray(previous),
    )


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
    assert s["all"]["chance"] == pytest.approx(0.5)
    assert abs(s["all"]["trained"] - s["all"]["chance"]) < 0.02
    assert abs(s["all"]["trained_knn"] - s["all"]["chance"]) < 0.02  # every point tied


def test_a_target_held_as_one_number_is_read_by_knn_and_only_partly_by_the_linear_probe():
    """A latent that is the target row itself (one feature, 15 ordered classes): the
    linear probe cannot cut a line into 15 intervals under its L2 penalty (0.50 here, chance
    0.08; on a LILI run's held-out sessions such a code of the previous target probed at 0.26
    against the rule's 0.78), the kNN probe reads it. A one-hot code both read."""
    rng = np.random.default_rng(4)
    labels = rng.integers(0, 15, size=1200)
    sessions = np.repeat(np.arange(40), 30)
    row = labels[:, None].astype(np.float32) + 0.1 * rng.standard_normal((1200, 1))
    s = probe.score(_data(labels, np.full(1200, -1), sessions, z=row), n_classes=15)["all"]
    assert s["trained"] < 0.7 and s["trained_knn"] > 0.95
    one_hot = np.eye(15, dtype=np.float32)[labels]
    s = probe.score(_data(labels, np.full(1200, -1), sessions, z=one_hot), n_classes=15)["all"]
    assert s["trained"] > 0.95 and s["trained_knn"] > 0.95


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


@pytest.fixture(scope="module")
def oracle_run(tmp_path_factory):
    from betrans.training import TrainConfig, train

    cfg = TrainConfig(
        method="oracle",
        preset="changing",
        travel_steps=2,
        n_targets=9,
        env={"passes": 3},
        steps=600,
        learning_starts=200,
        eval_every=300,
        eval_envs=2,
        eval_episodes=1,
    )
    return train(cfg, tmp_path_factory.mktemp("runs"), progress=False)


def test_oracle_latent_probes_perfectly_and_probe_json_is_reused(oracle_run, monkeypatch):
    result = probe.probe_run(oracle_run, humans=32, episodes=2)
    s = result["scores"]
    assert s["all"]["trained"] >= 0.95 and s["all"]["untrained"] >= 0.95  # the one-hot target
    assert s["all"]["sessions_fit"] == s["all"]["sessions_score"] == 16
    assert set(s) == {"all", *probe.PHASES}
    assert 0 < s["all"]["chance"] < 1 and result["dim"] == 9
    on_disk = json.loads((oracle_run / PROBE).read_text())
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
    (oracle_run / PROBE).write_text(json.dumps(stale))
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
    (oracle_run / PROBE).unlink(missing_ok=True)
    try:
        with pytest.raises(ValueError, match="checkpoint changed while it was probed"):
            probe.probe_run(oracle_run, humans=4, episodes=1, force=True)
        assert not (oracle_run / PROBE).exists()
    finally:
        os.utime(ckpt, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_report_shows_the_probe(oracle_run, tmp_path):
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
    text = build_report(root, tmp_path / "out2", reps=50, max_probes=0).read_text()
    assert "cap of 0 new probes" in text and "No probed runs" in text


def test_exported_results_keep_their_probe_and_make_the_same_report(oracle_run, tmp_path):
    import shutil

    from betrans.analysis import build_report
    from betrans.cli import main
    from betrans.rundir import CHECKPOINT, DONE

    root = tmp_path / "runs" / "changing" / "default"
    shutil.copytree(oracle_run, root / oracle_run.name)
    (root / "unfinished").mkdir()  # an incomplete run is not exported
    (root / "unfinished" / "config.json").write_text("{}")
    text = build_report(tmp_path / "runs", tmp_path / "r1", reps=50).read_text()
    assert main(["export-results", str(tmp_path / "runs"), "--out", str(tmp_path / "kept")]) == 0
    kept = tmp_path / "kept" / "changing" / "default" / oracle_run.name
    assert (kept / DONE).exists() and (kept / PROBE).exists()
    assert not (kept / CHECKPOINT).exists() and not (kept.parent / "unfinished").exists()
    size = sum(f.stat().st_size for f in kept.iterdir())
    assert size < 100_000  # the results, not the checkpoint
    again = build_report(tmp_path / "kept", tmp_path / "r2", reps=50).read_text()

    def tables(t: str) -> str:  # the report's measured part (its header names the folder)
        return t[t.index("## Claims") : t.index("## Figures")]

    assert tables(again) == tables(text)  # the probe read back, not dropped
    assert probe.read_probe(kept) is not None
    cfg = json.loads((kept / "config.json").read_text())  # another config: stale
    cfg["train"]["steps"] += 1
    (kept / "config.json").write_text(json.dumps(cfg))
    assert probe.read_probe(kept) is None
    inside = ["export-results", str(tmp_path / "runs"), "--out", str(tmp_path / "runs" / "x")]
    assert main(inside) == 2  # one line naming the folder, not a copy into itself


def test_cli_prints_the_table_and_refuses_a_run_without_latent(oracle_run, tmp_path, capsys):
    from betrans.cli import main
    from betrans.training import TrainConfig, train

    assert main(["probe", str(oracle_run), "--humans", "8", "--episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert f"| {oracle_run.name} | oracle | all |" in out and "| start |" in out
    cfg = TrainConfig(method="sac", travel_steps=2, n_targets=5, env={"passes": 2}, steps=40,
                      learning_starts=20, eval_every=40, eval_envs=1, eval_episodes=1)  # fmt: skip
    sac = train(cfg, tmp_path, progress=False)
    assert main(["probe", str(sac)]) == 2
    assert "has no latent to probe" in capsys.readouterr().err
