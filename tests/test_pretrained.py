"""Exported robots (`betrans export`) and the robots shipped with the package
(`betrans play --robot pretrained:NAME`): small, loadable, and still as good as recorded."""

import json

import numpy as np
import pytest
import torch

from betrans.cli import main
from betrans.envs.copass import CoPassVectorEnv
from betrans.play.robot import Robot, pretrained_names, pretrained_root, resolve_robot
from betrans.rundir import CHECKPOINT, CONFIG, DONE, RunFolderError, read_done
from betrans.training import RunPolicy, evaluate_run, export_robot, train

torch.set_num_threads(1)

LATENT = {
    "lili": {"hidden": 16, "latent_dim": 2, "batch_size": 4, "update_every": 50},
    "betrans": {
        "n_layer": 1,
        "n_embd": 16,
        "n_head": 2,
        "pretrain_steps": 200,
        "pretrain_updates": 2,
        "update_every": 100,
    },
}


def actions(run_dir, steps: int = 60) -> np.ndarray:
    """The greedy robot's actions over a fixed rollout on held-out humans."""
    policy = RunPolicy(run_dir, num_envs=2)
    env = CoPassVectorEnv(2, config=policy.cfg.env_config(humans="eval"))
    obs, info = env.reset(seed=3)
    out = []
    for _ in range(steps):
        a = policy(obs, info)
        nxt, r, _, trunc, nxt_info = env.step(a)
        policy.on_step(obs, a, r, nxt, trunc[0], info, nxt_info)
        out.append(a)
        obs, info = nxt, nxt_info
    return np.array(out)


@pytest.mark.parametrize("method", ["sac", "lili", "betrans"])
def test_an_exported_robot_acts_and_scores_as_its_run(method, tmp_path, tiny):
    run = train(tiny(method=method, latent=LATENT.get(method, {})), tmp_path, progress=False)
    robot = export_robot(run, tmp_path / "robot")
    assert sorted(p.name for p in robot.iterdir()) == sorted(
        [CHECKPOINT, CONFIG, DONE, "metrics.csv", "returns.npz"]
    )
    # no replay buffer, optimizer moments or latent store: far smaller than the checkpoint
    assert (robot / CHECKPOINT).stat().st_size < (run / CHECKPOINT).stat().st_size / 3
    np.testing.assert_array_equal(actions(robot), actions(run))
    assert evaluate_run(robot) == evaluate_run(run)
    recorded = read_done(run)
    assert evaluate_run(robot)["eval_hit_rate"] == pytest.approx(recorded["eval_hit_rate"])


def test_export_command_and_its_errors(tmp_path, capsys, tiny):
    run = train(tiny(), tmp_path, progress=False)
    assert main(["export", str(run), "--out", str(tmp_path / "robot")]) == 0
    out = capsys.readouterr().out
    assert "MB" in out and "held-out hit rate" in out and "recorded" in out
    assert Robot(resolve_robot(str(tmp_path / "robot"))).method == "oracle"  # what play loads
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    (unfinished / CONFIG).write_text(json.dumps({"train": tiny().to_dict()}))
    with pytest.raises(RunFolderError, match="not a finished run"):
        export_robot(unfinished, tmp_path / "x")
    assert main(["export", str(unfinished), "--out", str(tmp_path / "x")]) == 2
    assert "not a finished run" in capsys.readouterr().err


SHIPPED = pretrained_names()


def test_robots_are_shipped_small():
    assert {"oracle-fixed", "sac-fixed", "betrans-fixed"} <= set(SHIPPED)
    assert {"oracle-changing", "sac-changing", "betrans-changing"} <= set(SHIPPED)
    total = sum(f.stat().st_size for f in pretrained_root().rglob("*") if f.is_file())
    assert total < 5e6, f"{total / 1e6:.1f} MB shipped"


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_robot_still_scores_what_it_recorded(name):
    """Played on its run's held-out humans, within 0.05 of the hit rate recorded in DONE."""
    run = pretrained_root() / name
    recorded = read_done(run)["eval_hit_rate"]
    assert evaluate_run(run)["eval_hit_rate"] == pytest.approx(recorded, abs=0.05)
