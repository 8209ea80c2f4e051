"""A trained robot adapted to another partner (``TrainConfig.init_from``, ``betrans benchmark
--adapt``): it starts as the robot it was, acts with its policy from the first step, keeps
its own window, trains on, and leaves the robot it came from untouched."""

import json

import numpy as np
import pytest
import torch

from betrans.analysis import transfer
from betrans.analysis.transfer import adapted_folder, benchmark, find_robots, parse_partner
from betrans.play.robot import pretrained_root
from betrans.rundir import CHECKPOINT, CONFIG, file_sha256, read_config
from betrans.testing import run_cli
from betrans.training import (
    RunPolicy,
    Trainer,
    adapt,
    adapted_config,
    read_checkpoint,
    robot_config,
    train,
)

LATENT = {"n_layer": 1, "n_embd": 16, "n_head": 2, "pretrain_steps": 200,
          "pretrain_updates": 1, "update_every": 100}  # fmt: skip


@pytest.fixture(scope="module")
def robots(tmp_path_factory):
    """A tiny LILI robot and a tiny BeTrans robot, trained with a 2-episode human."""
    from betrans.testing import tiny

    root = tmp_path_factory.mktemp("robots")
    lf = {"partner_options": {"lf_episodes": 2}}
    return {
        "lili": train(tiny(method="lili", **lf), root, progress=False),
        "betrans": train(tiny(method="betrans", latent=LATENT, **lf), root, progress=False),
    }


def _weights(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


@pytest.mark.parametrize("method", ["lili", "betrans"])
def test_an_adapted_run_starts_as_the_robot_and_trains_on(method, robots, tmp_path):
    robot = robots[method]
    before = file_sha256(robot / CHECKPOINT)
    cfg = adapted_config(robot, "alternator", {"per": "pass"}, 400)
    assert (cfg.partner, cfg.partner_options, cfg.steps) == ("alternator", {"per": "pass"}, 400)
    assert cfg.init_from == str(robot.resolve()) and cfg.eval_every == 80
    assert cfg.learning_starts == 80  # a fifth of the budget (the robot's was 100)
    assert cfg.buffer_size == 404  # what the run stores: 400 steps (4 envs at a time)
    trainer = Trainer(cfg, tmp_path / "t")
    state = read_checkpoint(robot / CHECKPOINT)
    fresh = RunPolicy(robot)  # the robot as its checkpoint holds it
    for a, b in zip(_weights(trainer.agent.actor), _weights(fresh.agent.actor), strict=True):
        assert torch.equal(a, b)
    for net, ref in zip(trainer.source.networks(), fresh.source.networks(), strict=True):
        for a, b in zip(_weights(net), _weights(ref), strict=True):
            assert torch.equal(a, b)
    assert trainer.pretrained and trainer.random_action() is None  # acts from the first step
    assert trainer.source.state_dict().get("store") is None  # nothing of the old buffer
    assert "model" in state["agent"]

    run = adapt(robot, "alternator", {"per": "pass"}, 400, tmp_path / "a")
    rows = [json.loads(json.dumps(r)) for r in _metrics(run)]
    assert [r["env_step"] for r in rows] == [0, 80, 160, 240, 320, 400]
    # its first evaluation is the robot's zero-shot score on that partner
    zero_shot = transfer.score(robot, parse_partner("alternator per=pass"))
    assert rows[0]["eval_hit_rate"] == pytest.approx(zero_shot["hit_rate"], abs=1e-12)
    assert rows[1]["updates"] <= 1 < rows[-1]["updates"]  # learning from learning_starts on
    trained = RunPolicy(run)
    moved = [
        not torch.equal(a, b)
        for a, b in zip(_weights(trained.agent.actor), _weights(fresh.agent.actor), strict=True)
    ]
    assert any(moved)  # it trained on
    assert file_sha256(robot / CHECKPOINT) == before  # the robot it came from is untouched
    assert read_config(run)["train"]["init_from"] == str(robot.resolve())
    # the same command again: the finished run, not trained again
    assert adapt(robot, "alternator", {"per": "pass"}, 400, tmp_path / "a") == run
    assert [r["eval_hit_rate"] for r in _metrics(run)] == [r["eval_hit_rate"] for r in rows]


def _metrics(run):
    import csv

    with open(run / "metrics.csv") as f:
        return [{k: float(v) if v else np.nan for k, v in r.items()} for r in csv.DictReader(f)]


def test_an_adapted_robot_keeps_the_window_its_run_learned(robots, tmp_path):
    robot = robots["betrans"]
    window = RunPolicy(robot).source.cfg.chunk
    run = adapt(robot, "biased", {"lf_episodes": 5}, 160, tmp_path)  # a longer-memory human
    assert RunPolicy(run).source.cfg.chunk == window
    assert RunPolicy(run, partner="alternator").source.cfg.chunk == window
    assert robot_config(read_config(run)["train"]).partner_options == {"lf_episodes": 2}


def test_a_fresh_run_s_config_has_no_init_from(tiny, tmp_path):
    # so that the config, and every key made from it, of a run trained from fresh networks
    # is the one it had before adaptation existed (probe and transfer caches stay valid)
    assert "init_from" not in tiny().to_dict()
    run = train(tiny(steps=200), tmp_path, progress=False)
    assert "init_from" not in json.loads((run / CONFIG).read_text())["train"]
    assert Trainer(tiny(steps=200), tmp_path / "x").random_action() is not None


def test_what_cannot_be_adapted_is_named(robots, tiny, tmp_path):
    with pytest.raises(ValueError, match="init_from .*nowhere.*not a run folder"):
        Trainer(tiny(init_from=str(tmp_path / "nowhere")), tmp_path / "a")
    with pytest.raises(ValueError, match="is a 'lili' robot; this run's method is 'sac'"):
        Trainer(tiny(method="sac", init_from=str(robots["lili"])), tmp_path / "b")
    shipped = pretrained_root() / "sac-changing"  # an exported robot: its actor alone
    with pytest.raises(ValueError, match="holds only its actor"):
        adapt(shipped, "alternator", {}, 100, tmp_path / "c")
    with pytest.raises(ValueError, match="init_from must be a run folder"):
        tiny(init_from=3)


def test_the_benchmark_adapts_each_robot_to_each_partner(robots, tmp_path, capsys):
    partners = [parse_partner("own"), parse_partner("alternator per=pass")]
    found = find_robots([str(robots["lili"])])
    doc = benchmark(found, partners, tmp_path, humans=2, episodes=2, adapt=160)
    assert doc["settings"]["adapt"] == 160
    keys = doc["robots"][str(found[0])]["keys"]
    zero = benchmark(found, partners, tmp_path / "zero", humans=2, episodes=2)
    zero_keys = zero["robots"][str(found[0])]["keys"]
    assert set(keys).isdisjoint(zero_keys)  # not the zero-shot scores, which are kept beside
    assert doc["robots"][str(found[0])]["zero_keys"] == zero_keys
    (row,) = doc["table"]
    for i, k in enumerate(keys):  # the gain: adapted minus zero-shot, paired over seeds
        gain = doc["scores"][k]["hit_rate"] - zero["scores"][zero_keys[i]]["hit_rate"]
        assert row["gains"][i][0] == pytest.approx(gain, abs=1e-12)
    assert "Gain of the 160 adaptation steps" in (tmp_path / transfer.TABLE_MD).read_text()
    assert "gains" not in zero["table"][0] and "Gain" not in transfer.format_table(zero)
    for spec, key in zip(partners, keys, strict=True):
        run = adapted_folder(tmp_path, found[0], spec, 160) / "fixed-lili-s0"
        assert doc["scores"][key]["adapted"] == str(run)
        expected = transfer.score(run, parse_partner("own"), humans=2, episodes=2)["hit_rate"]
        assert doc["scores"][key]["hit_rate"] == pytest.approx(expected, abs=1e-12)
    assert read_config(run)["train"]["partner"] == "alternator"
    own = adapted_folder(tmp_path, found[0], partners[0], 160) / "fixed-lili-s0"
    assert read_config(own)["train"]["partner"] == "biased"  # "own": more of its own partner
    # the same command again reuses every score
    capsys.readouterr()
    argv = ["benchmark", str(robots["lili"]), "--partner", "own", "--partner",
            "alternator per=pass", "--humans", "2", "--episodes", "2", "--adapt", "160",
            "--out", str(tmp_path), "--no-progress"]  # fmt: skip
    assert run_cli(argv) == 0
    out = capsys.readouterr().out
    assert "adapted to each partner in 160 env steps" in out and "(2 scores)" in out
    assert json.loads((tmp_path / transfer.TABLE_JSON).read_text())["scores"] == doc["scores"]


@pytest.mark.parametrize("value", ["-1", "20000000", "x"])
def test_a_bad_adaptation_budget_is_named(value, robots, tmp_path, capsys):
    argv = ["benchmark", str(robots["lili"]), "--adapt", value, "--out", str(tmp_path)]
    assert run_cli(argv) != 0
    assert "--adapt" in capsys.readouterr().err
