"""The transfer table (`betrans benchmark`): trained robots scored, without training, on
partners they were not trained with; each score as `betrans evaluate --partner` gives it."""

import json
import shutil

import numpy as np
import pytest

from betrans import __version__
from betrans.analysis import stats, transfer
from betrans.analysis.transfer import PartnerSpec, benchmark, find_robots, parse_partner
from betrans.cli import main
from betrans.play.robot import pretrained_root
from betrans.testing import transfer_doc
from betrans.training import RunPolicy

SAC, ORACLE = "pretrained:sac-changing", "pretrained:oracle-changing"


def test_a_partner_spec_is_its_name_and_typed_options():
    assert parse_partner("own") == PartnerSpec("own", None, {})
    assert parse_partner("alternator  per=pass") == PartnerSpec(
        "alternator per=pass", "alternator", {"per": "pass"}
    )
    spec = parse_partner('biased drift=false population={"weights":[1,0,0]}')
    assert spec.options == {"drift": False, "population": {"weights": [1, 0, 0]}}
    for text, needle in [
        ("nobody", "--partner 'nobody'"),
        ("biased drift", "KEY=VALUE"),
        ("biased colour=red", "colour"),
        ("own lag=2", "takes no options"),
        ("alternator per=pass per=episode", "given twice"),
        ("", "empty"),
    ]:
        with pytest.raises(ValueError, match=needle):
            parse_partner(text)
    for text in transfer.PARTNERS:  # the default table's partners are all valid
        parse_partner(text)


def test_each_score_is_the_evaluation_of_betrans_evaluate(tmp_path, capsys):
    partners = [parse_partner(t) for t in ("own", "miss-seeker", "alternator per=pass")]
    robots = find_robots([SAC, ORACLE])
    doc = benchmark(robots, partners, tmp_path, humans=4, episodes=2)
    for robot, run_dir in zip([SAC, ORACLE], robots, strict=True):
        keys = doc["robots"][str(run_dir)]["keys"]
        for spec, key in zip(partners, keys, strict=True):
            argv = ["evaluate", "--robot", robot, "--envs", "4", "--episodes", "2", "--json"]
            if spec.name is not None:
                argv += ["--partner", spec.name]
                argv += [a for k, v in spec.options.items() for a in ("--partner-opt", f"{k}={v}")]
            capsys.readouterr()
            assert main(argv) == 0
            expected = json.loads(capsys.readouterr().out)["hit_rate"]
            assert doc["scores"][key]["hit_rate"] == pytest.approx(expected, abs=1e-12)
            made = doc["scores"][key]["made"]  # when, by what and where it was scored
            assert made["betrans"] == __version__ and made["machine"]["cores"] >= 1
    rows = {row["name"]: row for row in doc["table"]}
    assert set(rows) == {"SAC", "Oracle"}
    assert all(r["cells"][0][3] == 1 for r in rows.values())
    on_disk = json.loads((tmp_path / transfer.TABLE_JSON).read_text())
    assert on_disk["table"] == json.loads(json.dumps(doc["table"]))
    md = (tmp_path / transfer.TABLE_MD).read_text()
    assert "| changing | changing | SAC | 1 |" in md and "alternator per=pass" in md


def test_an_interrupted_benchmark_goes_on_where_it_stopped(tmp_path, monkeypatch):
    partners = [parse_partner("own"), parse_partner("miss-seeker")]
    robots = find_robots([SAC, ORACLE])
    real, calls = transfer.score, []

    def flaky(run_dir, partner, *a):
        calls.append((str(run_dir), partner.label))
        if "oracle" in str(run_dir):
            raise KeyboardInterrupt
        return real(run_dir, partner, *a)

    monkeypatch.setattr(transfer, "score", flaky)
    with pytest.raises(KeyboardInterrupt):
        benchmark(robots, partners, tmp_path, humans=2, episodes=1)
    kept = json.loads((tmp_path / transfer.TABLE_JSON).read_text())["scores"]
    assert len(kept) == 2  # the first robot's scores were written before the second began
    calls.clear()
    monkeypatch.setattr(transfer, "score", lambda *a: calls.append(a) or real(*a))
    doc = benchmark(robots, partners, tmp_path, humans=2, episodes=1)
    assert [str(c[0]) for c in calls] == [str(robots[1])] * 2  # only what was missing
    assert len(doc["scores"]) == 4
    calls.clear()
    benchmark(robots, partners, tmp_path, humans=3, episodes=1)  # other settings: scored anew
    assert len(calls) == 4


def test_a_cell_is_the_iqm_of_the_seeds_with_its_interval():
    hits = [0.2, 0.9, 0.5, 0.6, 0.55]
    doc = transfer_doc(hits)
    doc["scores"]["alt0"] = {"hit_rate": 0.1}
    (row,) = transfer.table(doc)
    assert row["seeds"] == [0, 1, 2, 3, 4]
    assert row["cells"][0] == pytest.approx([*stats.iqm_ci([np.asarray(hits)]), 5])
    assert row["cells"][0][0] == pytest.approx(np.mean([0.5, 0.6, 0.55]))
    assert row["cells"][1][3] == 1  # one seed scored on that partner
    doc["table"] = [row]
    line = transfer.format_table(doc).splitlines()[2]
    assert line.startswith("| fixed | fixed | SAC | 5 | 0.550 [") and line.endswith("| 0.100 |")


def test_robots_are_found_below_a_folder_and_a_folder_without_one_is_named(tmp_path):
    for name in ("sac-changing", "oracle-fixed"):
        shutil.copytree(pretrained_root() / name, tmp_path / "runs" / name)
    shutil.copytree(pretrained_root() / "sac-fixed", tmp_path / "runs" / "results-only")
    (tmp_path / "runs" / "results-only" / "checkpoint.pt").unlink()
    found = find_robots([str(tmp_path / "runs")])
    assert [p.name for p in found] == ["oracle-fixed", "sac-changing"]
    assert find_robots([str(tmp_path / "runs"), str(found[0])]) == found  # each robot once
    shutil.copytree(pretrained_root() / "sac-changing", tmp_path / "copy")
    with pytest.warns(UserWarning, match="the same run as"):  # a copy is not another seed
        assert find_robots([str(tmp_path / "runs"), str(tmp_path / "copy")]) == found
    with pytest.raises(ValueError, match="no checkpoint.pt"):  # a run folder without it
        find_robots([str(tmp_path / "runs" / "results-only")])
    (tmp_path / "runs" / "results-only" / "config.json").rename(tmp_path / "runs" / "x.json")
    with pytest.raises(ValueError, match="no finished run folder with a checkpoint.pt"):
        find_robots([str(tmp_path / "runs" / "results-only")])
    with pytest.raises(ValueError, match="no such folder"):
        find_robots([str(tmp_path / "missing")])


def test_the_command_prints_the_table_and_names_a_bad_flag(tmp_path, capsys):
    out = tmp_path / "table"
    argv = ["benchmark", SAC, "--partner", "own", "--partner", "miss-seeker", "--humans", "2"]
    assert main([*argv, "--episodes", "1", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| experiment | preset | robot | seeds | own | miss-seeker |" in printed
    assert "1 robots x 2 partners (2 scores)" in printed
    for bad, needle in [
        (["--partner", "nobody"], "--partner 'nobody'"),
        (["--humans", "0"], "--humans must be an integer >= 1"),
        (["--partner", "alternator per=week"], "per must be 'episode' or 'pass'"),
    ]:
        assert main(["benchmark", SAC, "--out", str(out), "--no-progress", *bad]) == 2
        assert needle in capsys.readouterr().err


def test_defaults_stands_for_the_default_columns_beside_the_partners_given(tmp_path, monkeypatch):
    from betrans.cli import play as cli

    seen = {}

    def record(robots, partners, *args, **kw):
        seen["labels"] = [p.label for p in partners]
        raise SystemExit(0)  # the columns are what is asked here, not the scores

    monkeypatch.setattr(cli, "benchmark", record)
    argv = ["benchmark", SAC, "--partner", "defaults", "--partner", "alternator per=pass"]
    with pytest.raises(SystemExit):
        main([*argv, "--partner", "own", "--out", str(tmp_path), "--no-progress"])
    assert seen["labels"] == list(transfer.PARTNERS)  # 'alternator per=pass', 'own' once each
    with pytest.raises(SystemExit):
        main(["benchmark", SAC, "--partner", "miss-seeker", "--partner", "defaults"])
    assert seen["labels"] == ["miss-seeker", *(p for p in transfer.PARTNERS if p != "miss-seeker")]


def test_robots_scored_in_worker_processes_score_the_same(tmp_path):
    partners = [parse_partner("lagged-follower")]
    robots = find_robots([SAC, ORACLE])
    one = benchmark(robots, partners, tmp_path / "one", humans=2, episodes=1)
    two = benchmark(robots, partners, tmp_path / "two", humans=2, episodes=1, workers=2)
    hits = [{k: v["hit_rate"] for k, v in d["scores"].items()} for d in (one, two)]
    assert hits[0] == hits[1] and len(hits[0]) == 2


def test_a_robot_meets_a_partner_with_a_longer_history_as_it_was_trained():
    # the partner's lf_episodes sizes BeTrans's window: the robot keeps the one it learned
    run = find_robots(["pretrained:betrans-fixed"])[0]
    spec = parse_partner("biased lf_episodes=10")
    policy = RunPolicy(run, partner=spec.name, partner_options=spec.options)
    assert policy.cfg.env_config().lf_episodes == 10
    assert policy.source.cfg.chunk == RunPolicy(run).source.cfg.chunk
    assert 0 <= transfer.score(run, spec, humans=2, episodes=1)["hit_rate"] <= 1


def test_a_copied_robot_reuses_its_scores_and_a_changed_config_does_not(tmp_path, monkeypatch):
    shutil.copytree(pretrained_root() / "sac-changing", tmp_path / "a")
    partners = [parse_partner("miss-seeker")]
    benchmark(find_robots([str(tmp_path / "a")]), partners, tmp_path / "out", humans=2, episodes=1)
    (tmp_path / "a").rename(tmp_path / "b")  # moved: the same robot
    calls = []
    real = transfer.score
    monkeypatch.setattr(transfer, "score", lambda *a: calls.append(a) or real(*a))
    benchmark(find_robots([str(tmp_path / "b")]), partners, tmp_path / "out", humans=2, episodes=1)
    assert calls == []
    cfg = json.loads((tmp_path / "b" / "config.json").read_text())
    cfg["train"]["eval_seed"] += 1  # another evaluation: scored anew
    (tmp_path / "b" / "config.json").write_text(json.dumps(cfg))
    benchmark(find_robots([str(tmp_path / "b")]), partners, tmp_path / "out", humans=2, episodes=1)
    assert len(calls) == 1


@pytest.mark.parametrize(
    ("own", "other"),
    [({"partner_options": {"lf_episodes": 2}}, ("alternator", {})),
     ({"partner": "alternator"}, ("biased", {"lf_episodes": 3}))],
)  # fmt: skip
def test_a_robot_keeps_its_own_window_whatever_the_partner(own, other, tmp_path, tiny):
    from betrans.training import train

    latent = {"n_layer": 1, "n_embd": 16, "n_head": 2, "pretrain_steps": 200,
              "pretrain_updates": 1, "update_every": 100}  # fmt: skip
    run = train(tiny(method="betrans", latent=latent, **own), tmp_path, progress=False)
    mine = RunPolicy(run).source.cfg.chunk
    meets = RunPolicy(run, partner=other[0], partner_options=other[1])
    assert meets.source.cfg.chunk == mine
    assert meets.cfg.partner == other[0]
