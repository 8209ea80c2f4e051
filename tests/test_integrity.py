"""What a run folder's files are trusted with: DONE's digest of the config and results (an
edited folder is left out of the analysis, with the reason), one-line errors for a config
nested too deeply, and no run folder written for a dataset or a partner that cannot train."""

import json
import shutil

import numpy as np
import pytest

from betrans import datasets
from betrans.analysis import load_runs
from betrans.cli import main
from betrans.rundir import CONFIG, DIGEST, DONE, METRICS, RETURNS, SEALED
from betrans.testing import TINY_ARGV as ARGV
from betrans.testing import tiny
from betrans.training import train


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished tiny run (the Oracle, seconds)."""
    return train(tiny(), tmp_path_factory.mktemp("runs"), progress=False)


@pytest.fixture
def run(finished, tmp_path):
    """A copy of the finished run to edit: (its root, the run folder)."""
    root = tmp_path / "root"
    shutil.copytree(finished, root / finished.name)
    return root, root / finished.name


def _edit_json(path, change):
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc, indent=2))


# ---------------------------------------------------------------------------- the digest
def test_done_records_the_digest_of_the_config_and_results(finished):
    import hashlib

    done = json.loads((finished / DONE).read_text())
    assert set(SEALED) == {CONFIG, METRICS, RETURNS}
    assert done[DIGEST] == {
        name: hashlib.sha256((finished / name).read_bytes()).hexdigest() for name in SEALED
    }
    assert [r.path for r in load_runs(finished.parent).runs] == [finished]


@pytest.mark.parametrize(
    "edit",
    ["passes", "method", "metrics", "returns", "emptied"],
)
def test_an_edited_run_is_left_out_of_the_analysis_with_the_reason(run, edit):
    root, d = run
    if edit == "passes":  # the same returns read as another game's
        _edit_json(d / CONFIG, lambda doc: doc["train"]["env"].update(passes=6))
    elif edit == "method":  # the Oracle's returns under another method's label
        _edit_json(d / CONFIG, lambda doc: doc["train"].update(method="sac"))
    elif edit == "metrics":
        (d / METRICS).write_text((d / METRICS).read_text() + "\n")
    elif edit == "returns":
        with np.load(d / RETURNS) as z:
            env_step, returns = z["env_step"], z["returns"]
        np.savez(d / RETURNS, env_step=env_step, returns=returns[:, ::-1])  # same mean
    else:
        (d / METRICS).write_text("")
    runs = load_runs(root)
    assert runs.runs == [] and runs.incomplete == [d]
    file = {"passes": CONFIG, "method": CONFIG, "returns": RETURNS}.get(edit, METRICS)
    why = runs.problems[d]
    assert str(d / file) in why and "after the run finished" in why and "\n" not in why


def test_the_report_prints_and_lists_an_edited_run(run, capsys):
    root, d = run
    _edit_json(d / CONFIG, lambda doc: doc["train"].update(method="sac"))
    assert (
        main(
            [
                "report",
                str(root),
                "--out",
                str(root / "report"),
                "--max-probes",
                "0",
                "--no-figures",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert f"betrans report: left out {d}: RunFolderError: {d / CONFIG} differs" in err
    text = (root / "report" / "report.md").read_text()
    assert f"- `{d.name}`: RunFolderError: {d / CONFIG} differs" in text


def test_a_done_without_a_digest_is_read_and_sealed(run, capsys):
    root, d = run
    _edit_json(d / DONE, lambda doc: doc.pop(DIGEST))  # a run finished before the digest
    assert [r.path for r in load_runs(root).runs] == [d]
    assert main(["seal", str(root)]) == 0
    assert "1 runs sealed, 0 sealed already, 0 not sealed" in capsys.readouterr().out
    assert DIGEST in json.loads((d / DONE).read_text())
    assert main(["seal", str(root)]) == 0  # sealed: checked, not changed
    assert "0 runs sealed, 1 sealed already" in capsys.readouterr().out
    _edit_json(d / CONFIG, lambda doc: doc["train"].update(seed=7))
    assert load_runs(root).runs == []  # an edit after sealing is caught
    assert main(["seal", str(root)]) == 1  # and is not sealed over
    captured = capsys.readouterr()
    assert f"not sealed {d}: {d / CONFIG} differs" in captured.err
    assert "0 runs sealed, 0 sealed already, 1 not sealed" in captured.out


def test_a_run_that_fails_a_check_is_not_sealed(run, capsys):
    root, d = run
    _edit_json(d / DONE, lambda doc: (doc.pop(DIGEST), doc.update(eval_return=0.123)))
    assert main(["seal", str(root)]) == 1
    assert "eval_return 0.123 is not the last evaluation's" in capsys.readouterr().err
    assert DIGEST not in json.loads((d / DONE).read_text())


def test_a_config_that_is_no_run_config_is_left_out(run):
    """A DONE without a digest (as before it existed) vouches for nothing: a config.json
    that names no seed, preset or budget is no betrans run."""
    root, d = run
    _edit_json(d / DONE, lambda doc: doc.pop(DIGEST))
    (d / CONFIG).write_text(json.dumps({"train": {"method": "sac"}}))
    runs = load_runs(root)
    assert runs.runs == [] and "train.preset must be a str, got nothing" in runs.problems[d]


def test_exported_results_carry_the_digest(run, tmp_path, capsys):
    root, d = run
    dest = tmp_path / "kept"
    assert main(["export-results", str(root), "--out", str(dest)]) == 0
    kept = dest / d.name
    assert (kept / DONE).read_bytes() == (d / DONE).read_bytes()
    assert [r.path for r in load_runs(dest).runs] == [kept]
    _edit_json(kept / CONFIG, lambda doc: doc["train"]["env"].update(passes=6))
    assert load_runs(dest).runs == []
    assert main(["seal", str(dest)]) == 1  # the edit is not sealed over either


def test_a_run_finished_again_at_a_larger_budget_has_the_new_digest(run):
    root, d = run
    cfg = tiny(steps=600)
    train(cfg, root, progress=False)
    done = json.loads((d / DONE).read_text())
    assert done["env_step"] == 600
    assert [r.path for r in load_runs(root).runs] == [d]


# ---------------------------------------------------------------------------- deep JSON
def _deep(depth=100_000):
    return '{"train": ' + "[" * depth + "]" * depth + "}"


def test_a_deeply_nested_config_is_one_line_in_every_command(finished, run, capsys):
    from betrans.play.robot import resolve_robot

    root, d = run
    (d / CONFIG).write_text(_deep())
    said = f"{d / CONFIG} is nested too deeply"
    runs = load_runs(root)
    assert runs.runs == [] and said in runs.problems[d]
    for argv in (
        ["report", str(root), "--out", str(root / "report"), "--max-probes", "0", "--no-figures"],
        ["evaluate", "--robot", str(d)],
        [*ARGV, "--out", str(root)],
        ["export", str(d), "--out", str(root / "exported")],
        ["probe", str(d)],
    ):
        code = main(argv)
        err = capsys.readouterr().err
        if argv[0] == "report":  # the run is left out, the report is written
            assert code == 0 and f"left out {d}: RunFolderError: {said}" in err
        else:
            assert code == 2 and err.startswith("betrans: error: ") and err.count("\n") == 1
            assert err.endswith(f"{said} to be a betrans file\n")
    with pytest.raises(ValueError, match=f"--robot {d}: {said}"):
        resolve_robot(str(d))  # betrans play --robot's
    shutil.copy(finished / CONFIG, d / CONFIG)
    (d / DONE).write_text(_deep())
    assert f"{d / DONE} is nested too deeply" in load_runs(root).problems[d]
    assert main([*ARGV, "--out", str(root)]) == 2
    assert f"{d / DONE} is nested too deeply" in capsys.readouterr().err


# ---------------------------------------------------------------------------- datasets

BETRANS = dict(
    method="betrans",
    steps=200,
    latent=dict(n_layer=1, n_embd=16, n_head=2, pretrain_steps=200, pretrain_updates=5),
)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The episodes of a recorded co-pass of tiny()'s game."""
    pytest.importorskip("minari")
    from betrans.envs.core import N_ACTIONS, OBS_DIM
    from betrans.latents.base import NoLatent
    from betrans.robots import ReactiveRobot
    from betrans.training import play_sessions

    cfg = tiny().env_config()
    rec = datasets.Recorder(robot="reactive", seed=1)
    bot = ReactiveRobot(cfg, 0)
    act = lambda x, obs, info: bot.act(obs, info)  # noqa: E731
    play_sessions(cfg, NoLatent(OBS_DIM, N_ACTIONS, cfg), act, 2, 2, 1, rec.on_step)
    return rec.kept()


def _set(field, index, value):
    def change(e):
        arr = e["infos"]["target"] if field == "target" else e[field]
        arr[index] = value

    return change


def _short(e):
    e["observations"] = e["observations"][:-3]


GARBLED = {
    "nan-observation": (_set("observations", (3, 1), np.nan), "observation nan at step 3"),
    "huge-observation": (_set("observations", (3, 1), 1e30), r"observation 1e\+30 at step 3"),
    "nan-reward": (_set("rewards", 2, np.nan), "reward nan at step 2 is not a finite number"),
    "action-99": (_set("actions", 2, 99), "action 99 at step 2 is not one of 0..2"),
    "action-minus-7": (_set("actions", 4, -7), "action -7 at step 4 is not one of 0..2"),
    "few-observations": (_short, r"observations has shape \(11, 5\), not \(14, 5\)"),
    "target-99": (_set("target", 5, 99), "target 99 at step 5 is not one of -1..8"),
}


@pytest.mark.parametrize("name", GARBLED)
def test_a_garbled_dataset_is_refused_before_the_run_folder_is_written(
    name, recorded, tmp_path, monkeypatch
):
    import copy

    monkeypatch.setenv(datasets.ENV_VAR, str(tmp_path / "minari"))
    change, message = GARBLED[name]
    episodes = copy.deepcopy(recorded)
    change(episodes[1])
    path = datasets.write_dataset(episodes, name, tmp_path / "ds")
    with pytest.raises(ValueError, match=f"dataset {path}: episode 1: {message}"):
        train(tiny(**BETRANS, pretrain_data=str(path)), tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_a_garbled_dataset_is_one_line_and_the_corrected_command_trains(
    recorded, tmp_path, monkeypatch, capsys
):
    import copy

    monkeypatch.setenv(datasets.ENV_VAR, str(tmp_path / "minari"))
    episodes = copy.deepcopy(recorded)
    episodes[0]["actions"][0] = 99
    bad = datasets.write_dataset(episodes, "bad", tmp_path / "ds")
    good = datasets.write_dataset(recorded, "good", tmp_path / "ds")
    argv = [*ARGV, "--method", "betrans", "--steps", "200", "--out", str(tmp_path / "out")]
    for k, v in BETRANS["latent"].items():
        argv += ["--latent-opt", f"{k}={v}"]
    assert main([*argv, "--pretrain-data", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"betrans: error: dataset {bad}: episode 0: action 99") and (
        err.count("\n") == 1
    )
    assert not (tmp_path / "out").exists()
    assert main([*argv, "--pretrain-data", str(good)]) == 0
    assert (tmp_path / "out" / "fixed-betrans-s0" / DONE).exists()


# ---------------------------------------------------------------------------- partners
class Refusing:
    """A partner that raises on its first choice."""

    def reset(self, rng):
        pass

    def choose(self, history) -> int:
        raise ValueError("Refusing: no target to give")


REFUSING = f"{__name__}:Refusing"


@pytest.mark.parametrize("seeds", [None, "0,1"])
def test_a_partner_that_raises_leaves_no_folder_behind(seeds, tmp_path, capsys):
    out = tmp_path / "out"
    argv = [*ARGV, "--out", str(out)] + (["--seeds", seeds] if seeds else [])
    assert main([*argv, "--partner", REFUSING]) == 2
    assert capsys.readouterr().err == "betrans: error: Refusing: no target to give\n"
    assert not out.exists() or list(out.iterdir()) == []
    assert main(argv) == 0  # the corrected command is not refused: nothing was left
    assert (out / "fixed-oracle-s0" / DONE).exists()


def test_another_config_is_refused_in_the_folder_of_an_unfinished_run(run, capsys):
    root, d = run
    (d / DONE).unlink()
    assert main([*ARGV, "--out", str(root), "--partner", REFUSING]) == 2
    assert "holds an unfinished run with a different config (partner" in capsys.readouterr().err
    assert (d / CONFIG).exists()


def test_a_failure_removes_only_what_it_wrote(tmp_path):
    """A folder that held the run's config before (an earlier command's) keeps it."""
    from betrans import partners
    from betrans.training import config_of

    with partners.trusting(REFUSING):
        cfg = tiny(partner=REFUSING)
        d = tmp_path / cfg.run_name()
        d.mkdir()
        (d / CONFIG).write_text(json.dumps(config_of(cfg)))
        with pytest.raises(ValueError, match="no target to give"):
            train(cfg, tmp_path, progress=False)
    assert (d / CONFIG).exists()
