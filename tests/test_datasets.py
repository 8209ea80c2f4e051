"""Play recorded as Minari datasets (betrans.datasets): record, load, replay (identical targets
and returns), evaluate a robot against a recording, pre-train BeTrans on one. Every dataset
lives in a temporary folder; nothing is downloaded."""

import json

import numpy as np
import pytest

from betrans import datasets
from betrans.cli import main
from betrans.envs.config import CoPassConfig
from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.latents.base import NoLatent
from betrans.robots import ReactiveRobot
from betrans.training import play_sessions

pytest.importorskip("minari")


@pytest.fixture(autouse=True)
def datasets_here(tmp_path, monkeypatch):
    """Minari's default folder is the home folder's: never in these tests."""
    monkeypatch.setenv(datasets.ENV_VAR, str(tmp_path / "minari"))
    return tmp_path / "minari"


def reactive(cfg):
    bot = ReactiveRobot(cfg, 0)
    return NoLatent(OBS_DIM, N_ACTIONS, cfg), lambda x, obs, info: bot.act(obs, info)


def played(cfg, humans, episodes, seed):
    """A Recorder of ``humans`` x ``episodes`` of the reactive robot against ``cfg``."""
    rec = datasets.Recorder(robot="reactive", seed=seed)
    source, act = reactive(cfg)
    returns = play_sessions(cfg, source, act, humans, episodes, seed, rec.on_step)
    return rec, returns


@pytest.mark.parametrize("preset", ["fixed", "changing"])  # a target per episode / per pass
def test_a_recorded_dataset_round_trips(preset, tmp_path):
    cfg = CoPassConfig(travel_steps=2, n_targets=9, preset=preset, passes=3, stochastic=True)
    cfg = cfg.replace(obs_noise=0.5)  # the noise stream is the game's: replayed too
    rec, returns = played(cfg, humans=3, episodes=4, seed=7)
    path = rec.write("test/copass", tmp_path / "ds")
    assert path == tmp_path / "ds" / "test" / "copass-v0"
    back = datasets.load("test/copass", tmp_path / "ds")
    assert len(back.episodes) == 12 and list(back.sessions) == [0, 1, 2]
    assert back.config == cfg.replace(partner="biased", partner_options={})  # the game
    first = back.episode_data(0)
    assert first.observations.shape == (cfg.episode_steps + 1, OBS_DIM)
    assert first.actions.shape == first.rewards.shape == (cfg.episode_steps,)
    meta = back.episodes[0]
    assert meta["partner"] == "biased" and json.loads(meta["partner_options"]) == {
        "stochastic": True
    }
    assert len(meta["choices"]) == (1 if preset == "fixed" else cfg.passes)
    # the recorded human played back against the same robot: the same game, step for step
    again, replayed = played(datasets.replay_config(back), humans=3, episodes=4, seed=7)
    np.testing.assert_array_equal(returns, replayed)
    for a, b in zip(rec.kept(), again.kept(), strict=True):
        np.testing.assert_array_equal(a["infos"]["target"], b["infos"]["target"])
        np.testing.assert_array_equal(a["rewards"], b["rewards"])
        np.testing.assert_array_equal(a["observations"], b["observations"])
        np.testing.assert_array_equal(a["metadata"]["choices"], b["metadata"]["choices"])
        assert a["metadata"]["human_id"] == b["metadata"]["human_id"]
    assert sum(e.rewards.sum() for e in map(back.episode_data, range(12))) == returns.sum()


def test_a_replay_fails_clearly_at_a_choice_the_recording_does_not_have(tmp_path):
    cfg = CoPassConfig(travel_steps=2, n_targets=9, preset="fixed", passes=3)
    rec, _ = played(cfg, humans=2, episodes=2, seed=0)
    rec.write("short", tmp_path)
    replay = datasets.replay_config(datasets.load("short", tmp_path))
    with pytest.raises(ValueError, match="has no choice for episode 2, choice 0 of its session"):
        played(replay, humans=2, episodes=3, seed=0)  # one episode more than recorded
    with pytest.raises(ValueError, match="has no choice for episode 0, choice 1"):
        played(replay.replace(target_changes="pass"), humans=2, episodes=1, seed=0)


def test_record_command_writes_a_dataset_of_simulated_play(tmp_path, capsys):
    out = tmp_path / "ds"
    argv = ["record", "--partner", "biased", "--partner-opt", "drift=false", "--episodes", "5"]
    argv += ["--session", "2", "--travel-steps", "2", "--n-targets", "9", "--env", "passes=3"]
    assert main([*argv, "--out", str(out)]) == 0
    path = out / "betrans" / "biased-fixed-s0-v0"
    assert str(path) in capsys.readouterr().out
    rec = datasets.load("betrans/biased-fixed-s0", out)
    assert len(rec.episodes) == 5 and [len(e) for e in rec.sessions.values()] == [2, 2, 1]
    assert json.loads(rec.episodes[0]["copass_config"])["partner_options"] == {"drift": False}
    assert main([*argv, "--out", str(out)]) == 2  # it exists: refused, not overwritten
    assert "already exists" in capsys.readouterr().err
    assert datasets.load(str(path), None).path == path  # a folder names it too


@pytest.fixture(scope="module")
def robot(tmp_path_factory, tiny_argv):
    out = tmp_path_factory.mktemp("runs")
    assert main([*tiny_argv, "--preset", "changing", "--partner-opt", "stochastic=true",
                 "--out", str(out)]) == 0  # fmt: skip
    return out / "changing-oracle-s0"


def test_evaluate_a_robot_against_a_recorded_human(robot, tmp_path, capsys):
    ds = ["--datasets", str(tmp_path / "ds")]
    assert main(["evaluate", "--robot", str(robot), "--record", "me", *ds, "--json"]) == 0
    live = json.loads(capsys.readouterr().out)
    assert live["recorded"].endswith("me-v0")
    assert main(["evaluate", "--robot", str(robot), "--dataset", "me", *ds, "--json"]) == 0
    replay = json.loads(capsys.readouterr().out)
    assert replay["partner"] == "replay of dataset me"
    assert replay["returns"] == live["returns"] and replay["seed"] == live["seed"]
    assert (replay["humans"], replay["episodes"]) == (live["humans"], live["episodes"])
    for argv, message in [
        (["--dataset", "nothing"], "no dataset nothing-v0 in"),
        (["--dataset", "me", "--envs", "5"], "--envs 5: dataset me holds 2 sessions"),
        (["--dataset", "me", "--partner", "biased"], "without --partner"),
        (["--dataset", "bad name!"], "is not a Minari id"),
        (["--envs", "0"], "--envs must be an integer >= 1"),
    ]:
        assert main(["evaluate", "--robot", str(robot), *ds, *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("betrans: error: ") and message in err and err.count("\n") == 1
    other = tmp_path / "big"
    assert main(["record", "--episodes", "1", "--out", str(other), "--name", "big"]) == 0
    assert (
        main(["evaluate", "--robot", str(robot), "--dataset", "big", "--datasets", str(other)]) == 2
    )
    assert (
        "another co-pass than the robot's: travel_steps 5 (recording) vs 2"
        in capsys.readouterr().err
    )


def test_betrans_pretrains_on_a_dataset_deterministically(tmp_path, tiny):
    from betrans.training import train

    cfg = CoPassConfig(travel_steps=2, n_targets=9, preset="fixed", passes=3)
    rec, _ = played(cfg, humans=4, episodes=3, seed=1)
    path = rec.write("pre", tmp_path / "ds")
    buffer = datasets.pretrain_buffer(str(path), cfg, steps=10_000)
    assert buffer.num_envs == 4 and buffer.total == 3 * cfg.episode_steps
    np.testing.assert_array_equal(
        buffer.obs[: cfg.episode_steps, 0], rec.kept()[0]["observations"][:-1]
    )
    latent = dict(n_layer=1, n_embd=24, n_head=2, pretrain_steps=200, pretrain_updates=5)
    run = dict(method="betrans", latent=latent, pretrain_data=str(path), steps=200)
    a = train(tiny(**run), tmp_path / "a", progress=False)
    b = train(tiny(**run), tmp_path / "b", progress=False)
    c = train(tiny(**{**run, "pretrain_data": ""}), tmp_path / "c", progress=False)

    def metrics(run_dir):  # every column but the wall-clock one
        rows = [r.split(",") for r in (run_dir / "metrics.csv").read_text().splitlines()]
        keep = [i for i, col in enumerate(rows[0]) if col != "wall_s"]
        return [[r[i] for i in keep] for r in rows]

    assert metrics(a) == metrics(b)  # deterministic
    assert metrics(a) != metrics(c)  # and not the random-step pre-training
    for data, message in [
        (str(tmp_path / "nowhere"), "no dataset folder"),
        ("missing", "no dataset missing-v0 in"),
    ]:
        with pytest.raises(ValueError, match=message):
            train(tiny(**{**run, "pretrain_data": data}), tmp_path / "d", progress=False)
    with pytest.raises(ValueError, match="method 'oracle' does not pre-train"):
        train(tiny(pretrain_data=str(path)), tmp_path / "d", progress=False)
    assert not (tmp_path / "d").exists()  # refused before the run folder is made


# ---------------------------------------------------------------------------- relative folders
SMALL = ["--episodes", "2", "--session", "1", "--travel-steps", "2", "--n-targets", "9"]
SMALL += ["--env", "passes=3"]


def test_record_into_a_relative_folder(tmp_path, monkeypatch, capsys):
    """The README's `betrans record ... --out datasets/` failed on a doubled path."""
    monkeypatch.chdir(tmp_path)
    assert main(["record", "--partner", "biased", *SMALL, "--out", "datasets/"]) == 0
    path = tmp_path / "datasets" / "betrans" / "biased-fixed-s0-v0"
    assert f"in {path}" in capsys.readouterr().out
    assert len(datasets.load("betrans/biased-fixed-s0", "datasets").episodes) == 2
    assert datasets.load("datasets/betrans/biased-fixed-s0-v0").path == path
    assert not [p for p in (tmp_path / "datasets").iterdir() if p.name.startswith(".")]
    # a relative $MINARI_DATASETS_PATH, taken from the folder it is given in
    monkeypatch.setenv(datasets.ENV_VAR, "rel/ds")
    assert datasets.datasets_root() == tmp_path / "rel" / "ds"
    assert main(["record", *SMALL, "--name", "here"]) == 0
    assert (tmp_path / "rel" / "ds" / "here-v0" / "data").is_dir()
    monkeypatch.chdir(tmp_path / "rel")  # read back from elsewhere: it is found by its path
    assert datasets.load("here", tmp_path / "rel" / "ds").path == tmp_path / "rel/ds/here-v0"


def test_evaluate_records_into_a_relative_folder(robot, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = ["evaluate", "--robot", str(robot), "--record", "me", "--datasets", "ds", "--json"]
    assert main(argv) == 0
    assert json.loads(capsys.readouterr().out)["recorded"] == str(tmp_path / "ds" / "me-v0")
    replay = ["evaluate", "--robot", str(robot), "--dataset", "me", "--datasets", "ds"]
    assert main(replay) == 0
    capsys.readouterr()
    assert main(argv) == 2  # taken: refused before it plays
    assert "--record me: dataset" in capsys.readouterr().err


@pytest.mark.parametrize(
    "name", ["../evil", "a/../../evil", "./evil", "a.b", "x/y/z", "/abs/evil", "a:b", "n/evil"]
)
def test_a_bad_dataset_name_is_refused_before_anything_is_written(name, tmp_path, capsys):
    """--name ../evil was refused only after an empty evil-v0/data was made beside the
    datasets folder, which then blocked --name evil."""
    out = tmp_path / "ds"
    assert main(["record", *SMALL, "--out", str(out), "--name", name]) == 2
    err = capsys.readouterr().err
    assert err.startswith("betrans: error: dataset name ") and "is not a Minari id" in err
    assert err.count("\n") == 1
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == []
    assert main(["record", *SMALL, "--out", str(out), "--name", "evil"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["evil-v0"]


def test_the_default_name_of_a_module_partner_is_a_minari_id(tmp_path, capsys):
    """`module.sub:Class` kept its '.', which Minari refuses."""
    spec = "betrans.humans.scripted:MissSeeker"
    assert main(["record", "--partner", spec, *SMALL, "--out", str(tmp_path)]) == 0
    assert (tmp_path / "betrans" / "betrans_humans_scripted_MissSeeker-fixed-s0-v0").is_dir()
