"""The training run: resume equals uninterrupted, determinism, run folder, bad input."""

import csv
import json

import numpy as np
import pytest
import torch

from betrans.agents.sac import SACConfig
from betrans.cli import main
from betrans.testing import BETRANS_TINY
from betrans.training import DONE, TrainConfig, Trainer, train

torch.set_num_threads(1)


def rows(run_dir):
    with open(run_dir / "metrics.csv") as f:
        out = list(csv.DictReader(f))
    for r in out:
        r.pop("wall_s")
    return out


def test_run_folder_contents(tmp_path, tiny):
    run = train(tiny(), tmp_path, progress=False)
    assert run.name == "fixed-oracle-s0"
    for name in ["config.json", "metrics.csv", "returns.npz", "checkpoint.pt", DONE]:
        assert (run / name).exists(), name
    assert any((run / "tb").iterdir())
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["method"] == "oracle" and "betrans_version" in config
    assert TrainConfig.from_dict(config["train"]) == tiny()
    metrics = rows(run)
    assert [int(r["env_step"]) for r in metrics] == [0, 200, 400]
    returns = np.load(run / "returns.npz")["returns"]
    assert returns.shape == (3, 2 * 2)  # evaluations x (held-out humans x episodes)
    assert float(metrics[-1]["eval_return"]) == pytest.approx(returns[-1].mean())


def test_same_seed_same_metrics(tmp_path, tiny):
    a = rows(train(tiny(), tmp_path / "a", progress=False))
    b = rows(train(tiny(), tmp_path / "b", progress=False))
    assert a == b
    c = rows(train(tiny(seed=1), tmp_path / "c", progress=False))
    assert a != c


def test_resume_equals_uninterrupted(tmp_path, monkeypatch, tiny, crash_at_checkpoint):
    whole = rows(train(tiny(), tmp_path / "whole", progress=False))
    original = crash_at_checkpoint(2)  # the checkpoint at env step 200 is on disk: die there
    with pytest.raises(KeyboardInterrupt):
        train(tiny(), tmp_path / "cut", progress=False)
    run = tmp_path / "cut" / "fixed-oracle-s0"
    assert not (run / DONE).exists()
    assert len(rows(run)) == 2
    monkeypatch.setattr(Trainer, "save_checkpoint", original)
    train(tiny(), tmp_path / "cut", progress=False)
    assert rows(run) == whole


@pytest.mark.parametrize("method", ["oracle", "betrans"])
def test_a_run_stopped_at_until_goes_on_to_the_same_numbers(tmp_path, tiny, method):
    latent = {**BETRANS_TINY, "update_every": 60} if method == "betrans" else {}
    whole = Trainer(tiny(method=method, latent=latent), tmp_path / "whole")
    whole.run(progress=False)
    parts = Trainer(tiny(method=method, latent=latent), tmp_path / "parts")
    for until in (100, 200, 348):  # before, at and between evaluations
        parts.run(progress=False, until=until)
        assert parts.step == until
    parts.run(progress=False)
    clean = [{k: v for k, v in r.items() if k != "wall_s"} for r in whole.rows]
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in parts.rows] == clean


def test_finished_run_is_not_retrained(tmp_path, monkeypatch, tiny):
    train(tiny(steps=200), tmp_path, progress=False)
    monkeypatch.setattr(Trainer, "run", lambda *a, **k: pytest.fail("retrained"))
    train(tiny(steps=200), tmp_path, progress=False)


def test_changed_config_in_same_folder_is_refused(tmp_path, tiny):
    train(tiny(steps=200), tmp_path, progress=False)
    (tmp_path / "fixed-oracle-s0" / DONE).unlink()
    with pytest.raises(ValueError, match="different config"):
        train(tiny(steps=200, learning_starts=150), tmp_path, progress=False)


def test_a_finished_run_runs_on_to_a_larger_budget(tmp_path, monkeypatch, tiny):
    """steps=200 and then steps=400 in the same folder is the run of steps=400: it goes on
    from the checkpoint (not from the start) and ends with that run's every number."""
    whole = rows(train(tiny(steps=400), tmp_path / "whole", progress=False))
    run = train(tiny(steps=200), tmp_path / "on", progress=False)
    loads = []
    load = Trainer.load_checkpoint
    monkeypatch.setattr(Trainer, "load_checkpoint", lambda t, p: (load(t, p), loads.append(t.step)))
    assert train(tiny(steps=400), tmp_path / "on", progress=False) == run
    assert loads == [200] and rows(run) == whole  # it went on from its step 200
    assert json.loads((run / "config.json").read_text())["train"]["steps"] == 400
    assert json.loads((run / DONE).read_text())["env_step"] == 400
    # finished now: a third call trains nothing
    monkeypatch.setattr(Trainer, "run", lambda *a, **k: pytest.fail("retrained"))
    train(tiny(steps=400), tmp_path / "on", progress=False)


def test_a_budget_only_grows_and_needs_the_checkpoint(tmp_path, tiny):
    run = train(tiny(steps=400), tmp_path, progress=False)
    with pytest.raises(ValueError, match="different config.*steps: 400 -> 200"):
        train(tiny(steps=200), tmp_path, progress=False)
    with pytest.raises(ValueError, match="different config"):  # longer, and another change
        train(tiny(steps=600, learning_starts=150), tmp_path, progress=False)
    (run / "checkpoint.pt").unlink()
    with pytest.raises(ValueError, match="finished at steps=400 without its checkpoint.pt"):
        train(tiny(steps=600), tmp_path, progress=False)
    assert (run / DONE).exists()  # the refused run is left as it was


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"method": "magic"}, "method"),
        ({"preset": "easy"}, "preset"),
        ({"steps": 0}, "steps"),
        ({"num_envs": 0}, "num_envs"),
        ({"schedule": "often"}, "schedule"),
        ({"travel_steps": 50}, "travel_steps"),
        ({"env": {"obs_noise": -2}}, "obs_noise"),
        ({"env": {"travel_steps": 3}}, "travel_steps"),
        ({"env": {"speed": 3}}, "speed"),
        ({"sac": SACConfig(gamma=1.5)}, "gamma"),
        ({"latent": {"foo": 1}}, "latent options"),
    ],
)
def test_bad_input_names_the_parameter(kw, name, tmp_path, tiny):
    with pytest.raises(ValueError, match=name):
        cfg = tiny(**kw)
        Trainer(cfg, tmp_path)


def test_cli_reports_bad_values_cleanly(capsys, tmp_path):
    assert main(["train", "--method", "oracle", "--steps", "-5", "--out", str(tmp_path)]) == 2
    assert "steps" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--method", "nope"])


def test_cli_train_end_to_end(tmp_path, capsys, tiny_argv):
    assert main([*tiny_argv, "--method", "sac", "--out", str(tmp_path)]) == 0
    assert "held-out return" in capsys.readouterr().out
    assert (tmp_path / "fixed-sac-s0" / DONE).exists()


@pytest.mark.parametrize("preset", ["fixed", "long-history"])
def test_evaluation_plays_whole_held_out_sessions(preset, tiny):
    """By default each held-out human plays its whole session, so in long-history most of
    the scored episodes (10..29) have the human's full 10-episode window in force."""
    from betrans.training import build_robot, evaluate

    cfg = tiny(preset=preset, eval_episodes=None, env={})
    env = cfg.env_config(humans="eval")
    source, agent = build_robot(cfg)
    returns = evaluate(cfg, agent, source)
    assert returns.shape == (cfg.eval_envs * env.session_episodes,)
    scored = np.arange(env.session_episodes)
    assert np.mean(scored >= env.lf_episodes) >= (2 / 3 if preset == "long-history" else 0.9)
    if preset == "long-history":
        assert env.session_episodes == 30 and env.lf_episodes == 10
    assert evaluate(cfg, agent, source, episodes=3).shape == (cfg.eval_envs * 3,)


def test_evaluation_plays_the_robot_it_is_given(tiny):
    """``act`` replaces the agent's greedy policy, seeing the same [s, z] input: the greedy
    policy given as ``act`` is the default evaluation, and an oracle that reads the target
    from ``info`` (the Oracle's z is the target's one-hot) hits every pass."""
    from betrans.robots import OracleRobot
    from betrans.training import build_robot, evaluate, greedy

    cfg = tiny(method="oracle")
    source, agent = build_robot(cfg)
    np.testing.assert_array_equal(
        evaluate(cfg, agent, source, act=greedy(agent)), evaluate(cfg, agent, source)
    )
    oracle = OracleRobot(cfg.env_config(humans="eval"))
    returns = evaluate(cfg, agent, source, act=lambda x, obs, info: oracle.act(obs, info))
    assert returns.mean() == cfg.env_config().passes


def test_update_budget_is_one_flag_away(tmp_path, tiny):
    """--update-every / --updates-per-round override the schedule's SAC update budget."""
    base = dict(steps=1200, learning_starts=200, eval_every=1200)
    runs = {
        name: Trainer(tiny(**base, **kw), tmp_path / name).run(progress=False)["updates"]
        for name, kw in [
            ("step", {}),
            ("half", {"update_every": 8}),
            ("double", {"updates_per_round": 2}),
            ("paper", {"schedule": "paper"}),
        ]
    }
    assert runs["half"] == pytest.approx(runs["step"] / 2, abs=2)
    assert runs["double"] == pytest.approx(runs["step"] * 2, abs=2)
    assert runs["paper"] <= 5
    assert tiny(update_every=8).update_schedule() == (8, 1)
    assert tiny(schedule="paper", updates_per_round=3).update_schedule() == (1000, 3)
    with pytest.raises(ValueError, match="update_every must be an integer in 1..1000000"):
        tiny(update_every=0)


def test_zero_latent_init_starts_every_method_as_the_plain_sac_of_its_seed():
    from betrans.agents.sac import SACConfig
    from betrans.envs.core import OBS_DIM
    from betrans.training import build_robot

    sac = SACConfig(hidden=16, latent_init="zero")
    _, plain = build_robot(TrainConfig(method="sac", seed=3, sac=sac))
    for method in ("oracle", "lili", "betrans"):
        latent = {"n_layer": 1, "n_embd": 16, "n_head": 2} if method == "betrans" else {}
        source, agent = build_robot(TrainConfig(method=method, seed=3, sac=sac, latent=latent))
        assert agent.input_dim == OBS_DIM + source.dim > OBS_DIM
        torch.testing.assert_close(agent.actor[0].weight[:, :OBS_DIM], plain.actor[0].weight)
        assert torch.all(agent.actor[0].weight[:, OBS_DIM:] == 0)
        torch.testing.assert_close(agent.q.weights[1], plain.q.weights[1])
