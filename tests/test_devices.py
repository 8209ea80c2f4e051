"""--device: where a run computes (betrans.devices), its checks, and what a config records.

These run on the CPU (CI has no GPU). A GPU is checked by ``benchmarks/bench_device.py``,
which trains every method on the CPU and on the GPU from the same seed and compares.
"""

from __future__ import annotations

import json

import pytest
import torch

from betrans import devices
from betrans.cli import main
from betrans.rundir import check_run, upgrade_config
from betrans.training import TrainConfig, Trainer, build_robot, config_of


def _no_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


def _gpus(monkeypatch, n: int):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: n)


def test_auto_takes_a_gpu_only_where_there_is_one(monkeypatch):
    _no_gpu(monkeypatch)
    assert devices.resolve("auto") == "cpu"
    assert devices.resolve("cpu") == "cpu"
    _gpus(monkeypatch, 2)
    assert devices.resolve("auto") == "cuda"
    assert devices.resolve("cuda:1") == "cuda:1"


@pytest.mark.parametrize("bad", ["gpu", "CUDA", "cuda:", "cuda:-1", "cuda:x", "", 0, None])
def test_a_device_that_is_no_device_names_the_option_and_the_choices(bad):
    with pytest.raises(ValueError, match=r"--device must be cpu, cuda, cuda:N .* or auto"):
        devices.resolve(bad)
    with pytest.raises(ValueError, match=r"^device must be cpu, cuda or cuda:N"):
        TrainConfig(device=bad)


def test_a_gpu_this_machine_lacks_is_a_clear_error(monkeypatch):
    _no_gpu(monkeypatch)
    with pytest.raises(ValueError, match=r"--device cuda: torch sees no CUDA GPU .*--device cpu"):
        devices.resolve("cuda")
    _gpus(monkeypatch, 1)
    with pytest.raises(ValueError, match=r"--device cuda:1: this machine has 1 CUDA device"):
        devices.resolve("cuda:1")


def test_a_config_records_a_concrete_device_and_auto_is_resolved_first():
    assert TrainConfig().device == "cpu"
    assert TrainConfig(device="cuda:0").device == "cuda:0"  # a config of another machine reads
    with pytest.raises(ValueError, match="resolve auto"):
        TrainConfig(device="auto")


def test_training_on_a_gpu_this_machine_lacks_stops_before_writing(monkeypatch, tmp_path):
    _no_gpu(monkeypatch)
    cfg = TrainConfig(device="cuda", steps=40, learning_starts=20, eval_every=40)
    with pytest.raises(ValueError, match=r"device \(--device\) cuda: torch sees no CUDA GPU"):
        Trainer(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_the_command_line_says_which_option_is_wrong(monkeypatch, tmp_path, capsys):
    _no_gpu(monkeypatch)
    out = str(tmp_path)
    assert main(["train", "--device", "cuda", "--steps", "40", "--out", out]) == 2
    assert "--device cuda: torch sees no CUDA GPU" in capsys.readouterr().err
    argv = ["sweep", "--device", "gpu", "--param", "travel_steps=2", "--out", out, "--dry-run"]
    assert main(argv) == 2
    assert "--device must be cpu, cuda, cuda:N" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_auto_on_the_command_line_writes_the_device_that_ran(monkeypatch, tmp_path):
    _no_gpu(monkeypatch)
    argv = ["train", "--device", "auto", "--steps", "40", "--learning-starts", "20"]
    argv += ["--eval-every", "40", "--eval-envs", "2", "--out", str(tmp_path), "--no-progress"]
    assert main(argv) == 0
    (run,) = tmp_path.iterdir()
    assert json.loads((run / "config.json").read_text())["train"]["device"] == "cpu"


def test_a_run_folder_from_before_devices_reads_as_the_cpu_run_it_was(tmp_path):
    """Before 0.5.0 every run computed on the CPU: its config.json (no device) is the config
    of today's CPU run, so a grid skips it and resumes it, and no other device's run."""
    cfg = TrainConfig(steps=40, learning_starts=20, eval_every=40)
    old = config_of(cfg)
    del old["train"]["device"]
    old["betrans_version"] = "0.4.0"
    assert upgrade_config(old)["train"] == cfg.to_dict()
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(old, default=str))
    assert check_run(run, cfg.to_dict()) is False  # the same run, unfinished
    with pytest.raises(ValueError, match="different config"):
        check_run(
            run, TrainConfig(steps=40, learning_starts=20, eval_every=40, device="cuda").to_dict()
        )


@pytest.mark.parametrize("method", ["sac", "lili", "rnn-lili", "betrans"])
def test_every_network_of_a_robot_moves_to_its_device(method):
    """The networks are drawn on the CPU from the run's seed, then moved (here to "meta", a
    device that holds shapes only): the agent and every network of the source go along."""
    latent = {"n_embd": 16, "n_head": 2, "n_layer": 1} if method == "betrans" else {}
    cfg = TrainConfig(method=method, latent=latent)
    cpu_src, cpu_agent = build_robot(cfg, "cpu")
    src, agent = build_robot(cfg, "meta")
    assert agent.device == torch.device("meta") and src.device == torch.device("meta")
    assert all(p.device.type == "meta" for p in agent.parameters())
    assert (
        len(src.networks())
        == len(cpu_src.networks())
        == (0 if method == "sac" else 1 + (method == "betrans"))
    )
    for net in src.networks():
        assert all(p.device.type == "meta" for p in net.parameters())
    a, b = cpu_agent.state_dict(), agent.state_dict()
    assert a.keys() == b.keys() and all(a[k].shape == b[k].shape for k in a)
    x = torch.zeros(3, cpu_agent.input_dim)
    assert cpu_agent.act(x, greedy=True).device.type == "cpu"


def test_reproduce_prints_what_the_grid_would_take_on_the_gpu_that_is_here(
    monkeypatch, tmp_path, capsys
):
    """On a machine with a GPU, a CPU grid's estimate is followed by the same grid's on the
    GPU, measured there (here the measuring is stood in for: CI has no GPU)."""
    import argparse

    from betrans.cli.grids import _print_estimate
    from betrans.experiments import estimate as est_mod
    from betrans.experiments.presets import RunSpec

    _gpus(monkeypatch, 1)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda i=0: "Test GPU")
    seen = []

    def fake(configs, population=1, progress=None, starts=None):
        devs = {c.device for c in configs}
        seen.append(devs)
        hours = 3.0 if devs == {"cpu"} else 0.5
        return est_mod.Estimate(len(configs), 1, hours * 3600, 2.0, [hours * 3600])

    monkeypatch.setattr(est_mod, "estimate", fake)
    cfg = TrainConfig(steps=200, learning_starts=100, eval_every=200, eval_envs=1)
    _print_estimate(
        [RunSpec(cfg, tmp_path, "fixed", "default")], argparse.Namespace(workers=1, population=None)
    )
    err = capsys.readouterr().err
    assert seen == [{"cpu"}, {"cuda"}]
    assert "runs compute on cpu (a GPU is present" in err
    assert "with --device cuda: estimated 0.50 h of one worker, 6.0x less than on the CPU" in err


def test_a_probe_written_before_devices_stays_fresh(tmp_path):
    """A probe.json of 0.4.0 was keyed on a config without ``device``: it reads back as
    fresh (exported results have no checkpoint to probe again), and a changed config not."""
    from betrans.analysis import probe

    cfg = TrainConfig(method="lili", steps=40, learning_starts=20, eval_every=40)
    old = config_of(cfg)
    del old["train"]["device"]
    old["betrans_version"] = "0.4.0"
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(old, default=str))
    args = (probe.HUMANS, probe.EPISODES, probe.SEED, "stamp")
    doc = {"key": probe._key(json.loads(json.dumps(old["train"])), *args), "checkpoint": "stamp"}
    (run / "probe.json").write_text(json.dumps(doc))
    assert probe.read_probe(run) == doc
    doc["key"] = probe._key({**old["train"], "steps": 41}, *args)
    (run / "probe.json").write_text(json.dumps(doc))
    assert probe.read_probe(run) is None
