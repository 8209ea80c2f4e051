"""The run folder (betrans.rundir): one writer at a time, a finished run is never reused for
another config, resume repairs what a kill left behind, garbled files are named."""

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from betrans.analysis.runs import load_runs
from betrans.cli import main
from betrans.experiments import run_grid
from betrans.training import DONE, TrainConfig, Trainer, train

torch.set_num_threads(1)


def rows(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return list(csv.DictReader(f))


def write_config(run_dir, cfg):
    run_dir.mkdir(parents=True, exist_ok=True)
    doc = {"betrans_version": "0.2.0", "train": cfg.to_dict()}
    (run_dir / "config.json").write_text(json.dumps(doc, default=str))


# ---------------------------------------------------------------------------- one writer
GATED = """
import sys, time
from pathlib import Path
from betrans import training
from betrans.cli import main

gate, run = Path(sys.argv[1]), training.Trainer.run

def gated(self, *args, **kw):  # hold the run folder until the test opens the gate
    while not gate.exists():
        time.sleep(0.05)
    return run(self, *args, **kw)

training.Trainer.run = gated
sys.exit(main(sys.argv[2:]))
"""


def test_second_writer_of_a_run_folder_is_refused_with_the_holders_pid(tmp_path, tiny_argv, capsys):
    """Another process holds the folder; ``betrans train`` here (the CLI in this process)
    is refused in one line naming that process."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    argv = [*tiny_argv, "--out", str(tmp_path)]
    gate = tmp_path / "gate"
    first = subprocess.Popen(
        [sys.executable, "-c", GATED, str(gate), *argv],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    run = tmp_path / "fixed-oracle-s0"
    try:
        deadline = time.monotonic() + 120
        while not (run / "config.json").exists():  # written once the first holds the folder
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline, "the first run never started"
            time.sleep(0.1)
        capsys.readouterr()
        assert main(list(argv)) == 2
        second = capsys.readouterr().err
        err = second.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("betrans: error: "), second
        assert f"pid {first.pid}" in err[0] and "being trained" in err[0]
        assert not (run / DONE).exists()
    finally:
        gate.touch()
        out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert (run / DONE).exists()
    assert [int(r["env_step"]) for r in rows(run)] == [0, 200, 400]


# ---------------------------------------------------------------------------- another config
def test_finished_run_rerun_with_another_config_is_refused(tmp_path, capsys, tiny, tiny_argv):
    argv = [*tiny_argv, "--out", str(tmp_path)]
    assert main(argv) == 0
    capsys.readouterr()
    done = (tmp_path / "fixed-oracle-s0" / DONE).read_text()
    for extra, field in ((["--steps", "200"], "steps"), (["--sac", "q_lr=0.001"], "sac.q_lr")):
        assert main(argv + extra) == 2
        err = capsys.readouterr().err
        assert "different config" in err and field in err, err
    with pytest.raises(ValueError, match="different config"):
        train(tiny(seed=0, eval_every=100), tmp_path, progress=False)
    assert (tmp_path / "fixed-oracle-s0" / DONE).read_text() == done
    assert main(argv) == 0  # the same config still reports the finished run
    assert "held-out return" in capsys.readouterr().out


# ---------------------------------------------------------------------------- resume repairs
def test_resume_after_the_final_checkpoint_rewrites_truncated_results(
    tmp_path, monkeypatch, tiny, crash_at_checkpoint
):
    original = crash_at_checkpoint(3)  # evaluations at 0, 200, 400: the last one
    with pytest.raises(KeyboardInterrupt):
        train(tiny(), tmp_path, progress=False)
    run = tmp_path / "fixed-oracle-s0"
    assert not (run / DONE).exists()
    full, returns = rows(run), np.load(run / "returns.npz")["returns"]
    assert len(full) == 3
    lines = (run / "metrics.csv").read_text().splitlines()
    (run / "metrics.csv").write_text("\n".join(lines[:2]) + "\n")  # header and one row
    (run / "returns.npz").write_bytes(b"PK\x03\x04")  # a torn write
    monkeypatch.setattr(Trainer, "save_checkpoint", original)
    train(tiny(), tmp_path, progress=False)
    assert (run / DONE).exists()
    assert rows(run) == full
    np.testing.assert_array_equal(np.load(run / "returns.npz")["returns"], returns)


def test_stale_temporary_files_are_removed_on_resume(
    tmp_path, monkeypatch, tiny, crash_at_checkpoint
):
    original = crash_at_checkpoint(2)
    with pytest.raises(KeyboardInterrupt):
        train(tiny(), tmp_path, progress=False)
    run = tmp_path / "fixed-oracle-s0"
    stale = [".checkpoint.pt.tmp999999", ".metrics.csv.tmp12", ".config.json.tmp7"]
    for name in stale:
        (run / name).write_bytes(b"half a file")
    (run / "notes.tmp1").write_text("not ours")  # not a temporary name: kept
    monkeypatch.setattr(Trainer, "save_checkpoint", original)
    train(tiny(), tmp_path, progress=False)
    assert (run / DONE).exists()
    assert sorted(p.name for p in run.glob(".*.tmp*")) == []
    assert (run / "notes.tmp1").exists()


# ---------------------------------------------------------------------------- atomic writes
def fake_runs(root, n=2, metrics=b"env_step,eval_return\n200,1.0\n"):
    """``n`` complete run folders below ``root`` as export_results sees them (it only copies)."""
    for i in range(n):
        run = root / f"fixed-oracle-s{i}"
        run.mkdir(parents=True)
        for name, data in [("config.json", b'{"train": {}}'), ("metrics.csv", metrics)]:
            (run / name).write_bytes(data)
        (run / "returns.npz").write_bytes(b"npz")
        (run / "DONE").write_bytes(b"{}")
    return root


def temps(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob(".*.tmp*"))


@pytest.mark.parametrize("fails", ["write", "fsync", "replace"])
def test_a_failed_atomic_write_removes_its_temporary_file_and_names_the_file(
    fails, tmp_path, monkeypatch
):
    import errno

    from betrans import rundir

    target = tmp_path / "DONE"
    target.write_text("old")

    def too_large(*args):
        raise OSError(errno.EFBIG, "File too large")

    if fails == "write":  # open(...).write: the module's open, shadowed
        real_open = open

        class Full:
            def __init__(self, f):
                self.f = f

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                self.f.close()

            def write(self, data):
                too_large()

        monkeypatch.setattr(rundir, "open", lambda *a: Full(real_open(*a)), raising=False)
    else:
        monkeypatch.setattr(rundir.os, fails, too_large)
    with pytest.raises(OSError) as err:
        rundir.atomic_write_text(target, "new")
    monkeypatch.undo()
    assert (err.value.errno, err.value.strerror) == (errno.EFBIG, "File too large")
    assert err.value.filename == str(target)
    assert target.read_text() == "old" and temps(tmp_path) == []
    # an interrupt in the middle of a write: no temporary file either
    monkeypatch.setattr(rundir.os, "fsync", lambda fd: (_ for _ in ()).throw(KeyboardInterrupt))
    with pytest.raises(KeyboardInterrupt):
        rundir.atomic_write_text(target, "new")
    assert target.read_text() == "old" and temps(tmp_path) == []


def test_export_results_over_a_file_size_limit_names_the_file_and_leaves_no_temporary(tmp_path):
    """`betrans export-results` under a file-size limit said only "betrans: error: File too
    large" and left the half-written temporary file in the export."""
    src = fake_runs(tmp_path / "runs", metrics=b"x" * 5000)
    out = tmp_path / "export"
    code = (
        "import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (2000, 2000)); "
        "from betrans.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    argv = [sys.executable, "-c", code, "export-results", str(src), "--out", str(out)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done
    metrics = out / "fixed-oracle-s0" / "metrics.csv"
    assert done.stderr == f"betrans: error: cannot write {metrics}: File too large\n"
    assert temps(out) == [] and not (out / "fixed-oracle-s0" / "DONE").exists()


def test_export_results_removes_what_a_killed_export_left(tmp_path, monkeypatch):
    from betrans import rundir

    src = fake_runs(tmp_path / "runs")
    out = tmp_path / "export"
    # an export interrupted at its first DONE: no temporary file, the run not complete
    real = rundir.os.replace

    def interrupted(a, b):
        if Path(b).name == "DONE":
            raise KeyboardInterrupt
        real(a, b)

    monkeypatch.setattr(rundir.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        rundir.export_results(src, out)
    monkeypatch.undo()
    assert temps(out) == [] and not (out / "fixed-oracle-s0" / "DONE").exists()
    # what a killed export (SIGKILL: no clean-up) leaves, and a live writer's file
    dead = _dead_pid()
    run = out / "fixed-oracle-s0"
    for name in (f".DONE.tmp{dead}", f".metrics.csv.tmp{os.getpid()}"):
        (run / name).write_bytes(b"half")
    live = run / f".config.json.tmp{os.getppid()}"  # another process, still running
    live.write_bytes(b"being written")
    assert len(load_runs(out).runs) == 0  # read: never (the run is not complete either)
    written = rundir.export_results(src, out)
    assert [p.name for p in written] == ["fixed-oracle-s0", "fixed-oracle-s1"]
    assert temps(out) == [str(live.relative_to(out))]
    assert (run / "DONE").read_bytes() == b"{}"


def _dead_pid():
    """The pid of a process that has ended."""
    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


# ---------------------------------------------------------------------------- garbled files
GARBLED_CONFIGS = {
    "truncated": '{"betrans_version": "0.2.0", "train": {"meth',
    "not a dict": "[1, 2]",
    "no train": '{"train": 3}',
}


@pytest.mark.parametrize("text", GARBLED_CONFIGS.values(), ids=GARBLED_CONFIGS.keys())
def test_garbled_config_is_named(tmp_path, text, tiny):
    run = tmp_path / "fixed-oracle-s0"
    run.mkdir()
    (run / "config.json").write_text(text)
    with pytest.raises(ValueError, match=str(run / "config.json")):
        train(tiny(), tmp_path, progress=False)


def test_garbled_done_is_named(tmp_path, tiny):
    run = tmp_path / "fixed-oracle-s0"
    write_config(run, tiny())
    (run / DONE).write_text('{"eval_ret')
    with pytest.raises(ValueError, match=str(run / DONE)):
        train(tiny(), tmp_path, progress=False)


def test_grid_fails_locked_and_garbled_runs_with_the_reason(tmp_path, tiny):
    from betrans.rundir import locked

    out = tmp_path / "tiny" / "default"
    runs = [(tiny(seed=s, experiment="tiny"), out) for s in range(3)]
    held, bad_config, bad_done = (out / cfg.run_name() for cfg, _ in runs)
    held.mkdir(parents=True)
    write_config(bad_config, runs[1][0])
    (bad_config / "config.json").write_text('{"train": {"meth')
    (bad_config / DONE).write_text("{}")
    write_config(bad_done, runs[2][0])
    (bad_done / DONE).write_text("garbage")
    with locked(held):  # as if another `betrans train` were training it
        res = run_grid(runs, backend="local", workers=1, progress=False)
    assert [r.status for r in res.runs] == ["elsewhere", "failed", "failed"]
    assert f"pid {os.getpid()}" in res.runs[0].error
    assert str(bad_config / "config.json") in res.runs[1].error
    assert str(bad_done / DONE) in res.runs[2].error


def test_analysis_lists_garbled_runs_as_incomplete_with_the_reason(tmp_path):
    def run_folder(name):
        d = tmp_path / name
        d.mkdir()
        train = {"method": "oracle", "preset": "fixed", "seed": 0, "steps": 400}
        (d / "config.json").write_text(json.dumps({"train": {**train, "experiment": "x"}}))
        (d / "metrics.csv").write_text("env_step,eval_return\n0,1.0\n")
        np.savez(d / "returns.npz", env_step=[0], returns=np.ones((1, 4)))
        (d / DONE).write_text('{"env_step": 0, "eval_return": 1.0}')
        return d

    good = run_folder("good")
    garbled = {  # folder: (file, its garbled content)
        "truncated": ("config.json", '{"train": {"meth'),
        "not-a-dict": ("config.json", "[1]"),
        "done": (DONE, "{garbage"),
        "torn-npz": ("returns.npz", b"PK\x03\x04"),
    }
    for name, (file, content) in garbled.items():
        path = run_folder(name) / file
        path.write_bytes(content) if isinstance(content, bytes) else path.write_text(content)
    runs = load_runs(tmp_path)
    assert [r.path for r in runs.runs] == [good]
    assert sorted(runs.incomplete) == sorted(tmp_path / name for name in garbled)
    for name, (file, _) in garbled.items():
        assert str(tmp_path / name / file) in runs.problems[tmp_path / name]


def test_run_folder_reading_needs_no_torch():
    code = (
        "import sys, betrans.analysis.runs, betrans.experiments.grid, betrans.rundir; "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def _old_layout(cfg: TrainConfig, **env) -> dict:
    """``cfg`` as config.json held it before 0.3.0: no partner fields, the human's settings
    in env."""
    train = cfg.to_dict()
    for k in ("partner", "partner_options", "pretrain_data"):
        train.pop(k)
    train["env"] = {**train["env"], **env}
    train["sac"] = {k: v for k, v in train["sac"].items() if k not in ("bf16", "latent_init")}
    return train


def test_a_config_of_before_0_4_keeps_the_sac_it_ran():
    """Before 0.4.0 SAC had no bf16 and latent_init: such a config reads back with what it
    ran (float32, networks drawn over the whole input) and matches today's config of that."""
    from betrans.agents.sac import SACConfig
    from betrans.rundir import upgrade_config

    cfg = TrainConfig(steps=40, learning_starts=20, eval_every=40)
    old = cfg.to_dict()
    old["sac"] = {k: v for k, v in old["sac"].items() if k not in ("bf16", "latent_init")}
    train = upgrade_config({"betrans_version": "0.3.0", "train": old})["train"]
    assert train["sac"]["bf16"] is False and train["sac"]["latent_init"] == "default"
    ran = TrainConfig(
        steps=40, learning_starts=20, eval_every=40, sac=SACConfig(latent_init="default")
    )
    assert train == ran.to_dict()


def test_configs_of_older_versions_keep_the_human_they_ran(tmp_path):
    """Before 0.2.0 the simulated human did not drift: such a run folder is read back with
    its drift false, so reloading, probing or resuming it plays the human it was trained on.
    Before 0.3.0 the human's settings were in env: they are read back as the biased
    partner's options, meaning the same human."""
    from betrans.rundir import check_run, read_config

    cfg = TrainConfig(steps=40, learning_starts=20, eval_every=40)
    for version, want in [("0.1.0", False), ("0.2.0", None)]:
        run = tmp_path / version
        run.mkdir()
        doc = {"betrans_version": version, "train": _old_layout(cfg)}
        (run / "config.json").write_text(json.dumps(doc, default=str))
        train = read_config(run)["train"]
        assert train["partner"] == "biased" and "drift" not in train["env"]
        assert train["partner_options"].get("drift") is want
        assert TrainConfig.from_dict(train).env_config().drift is (want is not False)
    explicit = _old_layout(cfg, drift=True, stochastic=True, population={"lam_c": 0.3})
    (tmp_path / "0.1.0" / "config.json").write_text(
        json.dumps({"betrans_version": "0.1.0", "train": explicit}, default=str)
    )
    train = read_config(tmp_path / "0.1.0")["train"]
    assert train["env"] == {}
    assert train["partner_options"] == {
        "drift": True,
        "stochastic": True,
        "population": {"lam_c": 0.3},
    }
    # the same run as the config of today that sets them, given either way
    today = TrainConfig(
        steps=40, learning_starts=20, eval_every=40, env={"drift": True, "stochastic": True},
        partner_options={"population": {"lam_c": 0.3}}, sac={"latent_init": "default"},
    )  # fmt: skip
    assert today.env == {} and today.partner_options == train["partner_options"]
    assert check_run(tmp_path / "0.1.0", today.to_dict()) is False  # no DONE, but no conflict
    assert today.env_config() == TrainConfig.from_dict(train).env_config()


@pytest.mark.parametrize(
    "method, added, added_0_8",
    [
        (
            "betrans",
            {"dn_inputs": "actions", "pretrain_dn": False, "log_std_init": None},
            {"dn_forecast": "state"},
        ),
        ("lili", {"decoder_clock": False}, {}),
        ("rnn-lili", {"decoder_clock": False}, {}),
        ("sac", {}, {}),
    ],
)
def test_a_config_of_an_older_version_keeps_the_latent_it_ran(method, added, added_0_8):
    """Before 0.6.0 BeTrans's DN read the future actions and no clock, pre-training left the
    latent alone and the log-std head had PyTorch's init; LILI's decoder read no clock;
    before 0.8.0 BeTrans's J_sr scored the next states alone. Such a config reads back with
    the settings of its version (the options it set itself win); a config of 0.8.0 is read
    as it is."""
    from betrans.rundir import upgrade_config

    old = TrainConfig(method=method, latent={"n_embd": 24} if method == "betrans" else {})
    doc = {"betrans_version": "0.5.0", "train": old.to_dict()}
    latent = upgrade_config(doc)["train"]["latent"]
    assert latent == {**added, **added_0_8, **old.latent}
    if method == "betrans":
        doc["train"]["latent"] = {"dn_inputs": "first", "dn_forecast": "ball"}
        latent = upgrade_config(doc)["train"]["latent"]
        assert latent["dn_inputs"] == "first" and latent["dn_forecast"] == "ball"
    of_0_7 = {"betrans_version": "0.7.0", "train": old.to_dict()}
    assert upgrade_config(of_0_7)["train"]["latent"] == {**added_0_8, **old.latent}
    new = {"betrans_version": "0.8.0", "train": old.to_dict()}
    assert upgrade_config(new)["train"]["latent"] == old.latent
