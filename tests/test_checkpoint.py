"""Checkpoints hold only tensors and plain values: loading one runs no code from the file, a
corrupt one is named (exit 2) and ``--restart`` starts the run over; resume stays exact."""

import csv
import io
import json
import os
import uuid

import numpy as np
import pytest
import torch

import betrans
from betrans import plain
from betrans.cli import main
from betrans.envs.config import CoPassConfig
from betrans.envs.copass import CoPassVectorEnv
from betrans.experiments import run_grid
from betrans.rundir import CheckpointError
from betrans.testing import METHOD_RUNS
from betrans.training import CHECKPOINT, DONE, RunPolicy, Trainer, train

torch.set_num_threads(1)


def rows(run_dir, drop=("wall_s",)):
    with open(run_dir / "metrics.csv") as f:
        return [{k: v for k, v in r.items() if k not in drop} for r in csv.DictReader(f)]


# ---------------------------------------------------------------------------- the codec
def test_plain_round_trip_keeps_dtypes_shapes_and_values():
    state = {
        "b": np.array([True, False]),
        "i": np.arange(6, dtype=np.int64).reshape(2, 3)[:, ::2],  # not contiguous
        "f32": np.float32([1.5, np.nan]),
        "f64": np.array(np.pi),  # 0-d
        "u64": np.array([2**64 - 1], dtype=np.uint64),
        "u32": np.array([7], dtype=np.uint32),
        "scalars": [np.float64(0.1), np.int64(3), np.bool_(True)],
        "tuple": (1, "a", None),
        "tensor": torch.arange(3),
        "nested": {"rng": np.random.default_rng(0).bit_generator.state},
    }
    blob = io.BytesIO()
    torch.save(plain.encode(state), blob)
    blob.seek(0)
    back = plain.decode(torch.load(blob, weights_only=True))
    for k in ("b", "i", "f32", "f64", "u64", "u32"):
        assert back[k].dtype == state[k].dtype and back[k].shape == state[k].shape, k
        np.testing.assert_array_equal(back[k], state[k])
    assert back["scalars"] == [0.1, 3, True]
    assert [type(v) for v in back["scalars"]] == [float, int, bool]
    assert back["tuple"] == (1, "a", None)
    assert torch.equal(back["tensor"], state["tensor"])
    assert back["nested"] == state["nested"]


def test_plain_refuses_objects_naming_where():
    with pytest.raises(TypeError, match=r"state\['env'\].*Generator"):
        plain.encode({"env": np.random.default_rng(0)})
    with pytest.raises(TypeError, match="Python objects"):
        plain.encode(np.array([object()]))


# ---------------------------------------------------------------------------- env state
def test_env_state_round_trip_continues_exactly():
    cfg = CoPassConfig(
        travel_steps=2, n_targets=9, passes=3, preset="changing", obs_noise=1.0, stochastic=True
    )
    a = CoPassVectorEnv(3, config=cfg)
    a.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(30):  # into the second episode
        a.step(rng.integers(0, 3, size=3))
    blob = io.BytesIO()
    torch.save(plain.encode(a.state_dict()), blob)
    blob.seek(0)
    b = CoPassVectorEnv(3, config=cfg)  # fresh, never reset
    b.load_state_dict(plain.decode(torch.load(blob, weights_only=True)))
    for _ in range(60):  # across episode ends (stochastic humans and noise draw throughout)
        act = rng.integers(0, 3, size=3)
        (oa, ra, _, ta, ia), (ob, rb, _, tb, ib) = a.step(act), b.step(act)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(ta, tb)
        assert ia.keys() == ib.keys()
        for k in ("target", "latent", "weights", "human_id", "hits", "episode", "t"):
            np.testing.assert_array_equal(ia[k], ib[k])
    with pytest.raises(ValueError, match="co-pass state is for 3 env"):
        CoPassVectorEnv(2, config=cfg).load_state_dict(a.state_dict())


class MyPartner:  # a user partner (reset, choose) with no state_dict: its attributes are saved
    def reset(self, rng):
        self.rng, self.last, self.seen = rng, 0, []

    def choose(self, history):
        self.seen.append(int(history.robot_row[0]))
        self.last = (self.last + int(self.rng.integers(1, 4))) % history.n_targets
        return self.last


class Unsaveable(MyPartner):
    def reset(self, rng):
        super().reset(rng)
        self.helper = object()


def test_a_user_partner_without_state_dict_is_checkpointed_by_its_attributes():
    cfg = CoPassConfig(travel_steps=2, n_targets=9, preset="changing", passes=3)
    a = CoPassVectorEnv(2, config=cfg, partner=MyPartner)
    a.reset(seed=0)
    for _ in range(10):
        a.step(np.ones(2, dtype=np.int64))
    b = CoPassVectorEnv(2, config=cfg, partner=MyPartner)
    b.load_state_dict(plain.decode(plain.encode(a.state_dict())))
    for _ in range(40):  # across episode ends: the partners' own streams and records go on
        ia, ib = a.step(np.ones(2, dtype=np.int64))[4], b.step(np.ones(2, dtype=np.int64))[4]
        np.testing.assert_array_equal(ia["target"], ib["target"])
    assert [p.seen for p in a.core.partner.partners] == [p.seen for p in b.core.partner.partners]
    env = CoPassVectorEnv(2, config=cfg, partner=Unsaveable)
    env.reset(seed=0)
    with pytest.raises(TypeError, match=r"Unsaveable.helper \(a object\) cannot be checkpointed"):
        env.state_dict()


# ---------------------------------------------------------------------------- resume
RESUME = METHOD_RUNS


@pytest.mark.parametrize("kw", RESUME.values(), ids=RESUME.keys())
def test_resume_equals_uninterrupted(kw, tmp_path, monkeypatch, tiny, crash_at_checkpoint):
    whole = rows(train(tiny(**kw), tmp_path / "whole", progress=False))
    original = crash_at_checkpoint(2)  # the checkpoint at env step 200
    with pytest.raises(KeyboardInterrupt):
        train(tiny(**kw), tmp_path / "cut", progress=False)
    run = tmp_path / "cut" / tiny(**kw).run_name()
    assert len(rows(run)) == 2 and not (run / DONE).exists()
    torch.load(run / CHECKPOINT, weights_only=True)  # tensors and plain values only
    monkeypatch.setattr(Trainer, "save_checkpoint", original)
    train(tiny(**kw), tmp_path / "cut", progress=False)
    assert rows(run) == whole
    assert len(whole) == 3


# ---------------------------------------------------------------------------- unsafe files
class Exploit:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def make_crafted(tmp_path, cfg):
    """A run folder of ``cfg`` (its config.json, no DONE) whose checkpoint.pt runs a shell
    command when unpickled; returns (run folder, the file that command would create)."""
    run = tmp_path / cfg.run_name()
    run.mkdir(parents=True)
    (run / "config.json").write_text(
        json.dumps({"betrans_version": betrans.__version__, "train": cfg.to_dict()}, default=str)
    )
    marker = tmp_path / f"pwned-{uuid.uuid4().hex}"
    blob = io.BytesIO()
    torch.save({"loop": Exploit(marker), "agent": {}, "source": {}}, blob)
    (run / CHECKPOINT).write_bytes(blob.getvalue())
    return run, marker


def test_the_crafted_checkpoint_is_a_real_exploit(tmp_path, tiny):
    run, marker = make_crafted(tmp_path, tiny())
    torch.load(run / CHECKPOINT, weights_only=False)  # what betrans did before
    assert marker.exists()


def test_resuming_a_crafted_checkpoint_runs_no_code(tmp_path, capsys, tiny, tiny_argv):
    run, marker = make_crafted(tmp_path, tiny())
    with pytest.raises(CheckpointError, match=str(run / CHECKPOINT)):
        train(tiny(), tmp_path, progress=False)
    assert main([*tiny_argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert str(run / CHECKPOINT) in err and "--restart" in err and "it would import" in err
    assert len(err.strip().splitlines()) == 1 and "weights_only" not in err  # not torch's advice
    with pytest.raises(CheckpointError, match=str(run / CHECKPOINT)):
        RunPolicy(run)
    assert not marker.exists()


# ---------------------------------------------------------------------------- corrupt files
CORRUPT = {
    "empty": lambda good: b"",
    "truncated": lambda good: good[: len(good) // 2],
    "garbage": lambda good: np.random.default_rng(0).bytes(4096),
    "not a checkpoint": lambda good: _saved([1, 2, 3]),
}


def _saved(obj):
    blob = io.BytesIO()
    torch.save(obj, blob)
    return blob.getvalue()


@pytest.mark.parametrize("make", CORRUPT.values(), ids=CORRUPT.keys())
def test_corrupt_checkpoint_is_named_and_restart_trains_to_the_end(
    make, tmp_path, capsys, tiny, tiny_argv, crash_at_checkpoint
):
    whole = rows(train(tiny(), tmp_path / "whole", progress=False))
    out = tmp_path / "cut"
    with pytest.MonkeyPatch.context() as mp:
        crash_at_checkpoint(2, mp)
        with pytest.raises(KeyboardInterrupt):
            train(tiny(), out, progress=False)
    run = out / tiny().run_name()
    bad = make((run / CHECKPOINT).read_bytes())
    (run / CHECKPOINT).write_bytes(bad)
    capsys.readouterr()
    assert main([*tiny_argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(run / CHECKPOINT) in err and "--restart" in err
    assert len(err.strip().splitlines()) == 1 and "weights_only" not in err
    assert not (run / DONE).exists()
    assert main([*tiny_argv, "--out", str(out), "--restart"]) == 0
    assert (run / DONE).exists()
    aside = list(run.glob(f"{CHECKPOINT}.corrupt-*"))
    assert len(aside) == 1 and aside[0].read_bytes() == bad  # kept for inspection
    assert rows(run) == whole  # started over: nothing of the old run mixed in
    assert len(list((run / "tb").iterdir())) == 1  # the old events were removed


def test_restart_keeps_a_good_checkpoint(tmp_path, monkeypatch, tiny, crash_at_checkpoint):
    original = crash_at_checkpoint(2)
    with pytest.raises(KeyboardInterrupt):
        train(tiny(), tmp_path, progress=False)
    monkeypatch.setattr(Trainer, "save_checkpoint", original)
    loads = []
    load = Trainer.load
    monkeypatch.setattr(Trainer, "load", lambda self, s: (loads.append(1), load(self, s)))
    train(tiny(), tmp_path, progress=False, restart=True)
    run = tmp_path / tiny().run_name()
    assert loads == [1] and not list(run.glob(f"{CHECKPOINT}.corrupt-*"))


def test_a_run_continued_by_another_version_keeps_every_version_that_trained_it(
    tmp_path, monkeypatch, tiny, crash_at_checkpoint
):
    """config.json names the version that wrote it; a run interrupted under one version and
    continued under another says so (``trained_with``) rather than forget the first."""
    original = crash_at_checkpoint(2)
    with pytest.raises(KeyboardInterrupt):
        train(tiny(), tmp_path, progress=False)
    monkeypatch.setattr(Trainer, "save_checkpoint", original)
    config = tmp_path / tiny().run_name() / "config.json"
    assert "trained_with" not in json.loads(config.read_text())
    doc = {**json.loads(config.read_text()), "betrans_version": "0.4.9"}
    config.write_text(json.dumps(doc))
    train(tiny(), tmp_path, progress=False)
    doc = json.loads(config.read_text())
    assert doc["betrans_version"] == betrans.__version__
    assert doc["trained_with"] == ["0.4.9", betrans.__version__]


def test_grid_fails_a_run_with_a_corrupt_checkpoint_in_one_line(
    tmp_path, tiny, crash_at_checkpoint
):
    out = tmp_path / "tiny" / "default"
    cfg = tiny(experiment="tiny")
    with pytest.MonkeyPatch.context() as mp:
        crash_at_checkpoint(2, mp)
        with pytest.raises(KeyboardInterrupt):
            train(cfg, out, progress=False)
    ckpt = out / cfg.run_name() / CHECKPOINT
    ckpt.write_bytes(b"garbage")
    res = run_grid([(cfg, out)], backend="local", workers=1, progress=False)
    (r,) = res.runs
    assert r.status == "failed"
    assert str(ckpt) in r.error and "--restart" in r.error and "\n" not in r.error


def test_run_policy_names_a_missing_checkpoint(tmp_path, tiny):
    run, _ = make_crafted(tmp_path, tiny())
    (run / CHECKPOINT).unlink()
    with pytest.raises(CheckpointError, match=f"{run / CHECKPOINT} is missing"):
        RunPolicy(run)
    RunPolicy(run, trained=False)  # the untrained robot needs no checkpoint


def test_report_without_robot_figures_when_no_checkpoint_loads(tmp_path, capsys, tiny):
    from betrans.analysis import build_report

    run = train(tiny(method="oracle"), tmp_path / "runs" / "fixed" / "default", progress=False)
    (run / CHECKPOINT).write_bytes(b"not a checkpoint")  # e.g. an older betrans's pickle
    report = build_report(tmp_path / "runs", tmp_path / "report")
    text = report.read_text()
    assert "## Final scores" in text and "### traces" not in text
    assert "report without the robot figures" in capsys.readouterr().err


def test_the_robot_figures_show_betrans_in_a_main_experiment_before_another_method(tmp_path):
    """Without a fixed BeTrans run, BeTrans's best run of another main experiment is shown
    (not the Oracle's, whose final is higher), and a control experiment's BeTrans is not."""
    from types import SimpleNamespace

    import numpy as np

    from betrans.analysis.robot_figures import pick_run
    from betrans.analysis.runs import Run
    from betrans.rundir import CHECKPOINT

    def RunSet(runs):  # noqa: N802 (pick_run reads .runs alone)
        return SimpleNamespace(runs=runs)

    def run(name, experiment, method, final, seed=0):
        path = tmp_path / name
        path.mkdir()
        (path / CHECKPOINT).write_bytes(b"")
        returns = np.full((1, 2), 5.0 * final)
        return Run(path, experiment, method, None, seed, (), 5, 100, np.array([100]), returns)

    runs = [
        run("o", "changing", "oracle", 1.0),
        run("b0", "changing", "betrans", 0.8, seed=0),
        run("b1", "changing", "betrans", 0.9, seed=1),
        run("u", "changing-untrained", "betrans", 0.95),
    ]
    assert pick_run(RunSet(runs)).path.name == "b1"
    fixed = run("f", "fixed", "betrans", 0.5)
    assert pick_run(RunSet([*runs, fixed])).path.name == "f"
    assert pick_run(RunSet(runs[:1] + runs[3:])).path.name == "o"  # no main-experiment BeTrans
