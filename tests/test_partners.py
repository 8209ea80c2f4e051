"""The partner as a configuration choice (betrans.partners): --partner NAME|module:Class and
--partner-opt on train, evaluate, sweep and reproduce; stored in config.json, used in
training, held-out evaluation and grid workers; the human's settings as the biased
partner's options."""

import json
import pickle

import numpy as np
import pytest

from betrans import partners
from betrans.cli import main
from betrans.envs.config import CoPassConfig
from betrans.training import RunPolicy, TrainConfig


class Strider:
    """A user partner written here: moves its target `stride` rows on after every pass."""

    def __init__(self, stride: int = 3):
        if not 1 <= stride <= 8:
            raise ValueError(f"stride must be an integer in 1..8, got {stride}")
        self.stride = stride

    def reset(self, rng):
        self.rng, self.last = rng, None

    def choose(self, history) -> int:
        lo, hi = int(history.reach_lo[0]), int(history.reach_hi[0])
        start = int(history.robot_row[0]) if self.last is None else self.last + self.stride
        self.last = lo + (start - lo) % (hi - lo + 1)
        return self.last


SPEC = f"{__name__}:Strider"
STEPS = ["--preset", "changing"]  # a choice at every pass: the partner is asked often


@pytest.fixture(scope="module")
def strider_run(tmp_path_factory, tiny_argv):
    out = tmp_path_factory.mktemp("runs")
    argv = [*tiny_argv, *STEPS, "--partner", SPEC, "--partner-opt", "stride=2", "--out", str(out)]
    assert main(argv) == 0
    return out / "changing-oracle-s0"


def test_a_partner_class_of_a_test_module_is_trained_against_through_the_cli(
    strider_run, tiny, tiny_argv
):
    train = json.loads((strider_run / "config.json").read_text())["train"]
    assert train["partner"] == SPEC and train["partner_options"] == {"stride": 2}
    assert (strider_run / "DONE").exists() and (strider_run / "checkpoint.pt").exists()
    # the run folder reloads with it (trusted: it names a module:Class), the robot and its
    # evaluation env, which plays Strider
    with partners.trusting(SPEC):
        policy = RunPolicy(strider_run)
    env_cfg = policy.cfg.env_config(humans="eval")
    assert (env_cfg.partner, env_cfg.partner_options) == (SPEC, {"stride": 2})
    from betrans.envs.copass import CoPassVectorEnv

    env = CoPassVectorEnv(2, config=env_cfg)
    env.reset(seed=0)
    inner = env.core.partner.partners
    assert [type(p).__name__ for p in inner] == ["Strider", "Strider"]
    assert {p.stride for p in inner} == {2}
    # the same command again: a finished run of the same config, not retrained
    argv = [*tiny_argv, *STEPS, "--partner", SPEC, "--partner-opt", "stride=2"]
    assert main([*argv, "--out", str(strider_run.parent)]) == 0
    # another partner in the same folder is another run: refused, naming the field
    with pytest.raises(ValueError, match="partner_options.stride"):
        from betrans.training import train

        train(
            tiny(preset="changing", partner=SPEC, partner_options={"stride": 3}), strider_run.parent
        )


def test_evaluate_scores_a_run_against_its_partner_or_another(strider_run, capsys):
    robot = ["evaluate", "--robot", str(strider_run), "--json"]
    assert main([*robot, "--trust-partner"]) == 0
    own = json.loads(capsys.readouterr().out)
    assert own["partner"] == f"{SPEC}(stride=2)" and own["humans"] == 2
    assert 0.0 <= own["hit_rate"] <= 1.0 and len(own["returns"]) == 4
    assert main([*robot, "--partner", SPEC, "--partner-opt", "stride=2"]) == 0  # the same
    assert json.loads(capsys.readouterr().out) == own  # deterministic
    argv = ["evaluate", "--robot", str(strider_run), "--partner", "biased", "--envs", "3"]
    argv += ["--trust-partner"]
    assert main([*argv, "--episodes", "1", "--partner-opt", "stochastic=true"]) == 0
    text = capsys.readouterr().out
    assert "against biased(stochastic=True): hit rate" in text and "3 humans x 1 episodes" in text


def test_training_against_a_user_partner_resumes_exactly(
    tmp_path, monkeypatch, tiny, crash_at_checkpoint
):
    """A user Partner without state_dict is checkpointed by its attributes."""
    from betrans.training import train

    cfg = tiny(preset="changing", partner=SPEC, partner_options={"stride": 1})
    whole = train(cfg, tmp_path / "whole", progress=False)
    original = crash_at_checkpoint(2)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "cut", progress=False)
    monkeypatch.setattr("betrans.training.Trainer.save_checkpoint", original)
    cut = train(cfg, tmp_path / "cut", progress=False)
    a = np.load(whole / "returns.npz")["returns"]
    b = np.load(cut / "returns.npz")["returns"]
    np.testing.assert_array_equal(a, b)


OPT = ["--partner", SPEC, "--partner-opt"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--partner", "nobody"], "partner must be one of ['biased', 'alternator', "),
        (["--partner", "no_such_module:X"], "partner 'no_such_module:X' cannot be imported"),
        ([*OPT, "speed=2"], "unknown partner option(s) of 'Strider' ['speed']; valid: stride"),
        ([*OPT, "stride=fast"], "partner Strider.stride='fast' is invalid: expected int"),
        ([*OPT, "stride=9"], "partner 'Strider': stride must be an integer in 1..8, got 9"),
        (["--partner-opt", "lf_episodes=0"], "lf_episodes must be an integer in 1..1000, got 0"),
        (["--partner-opt", "stochastic=maybe"], "stochastic"),
        (["--partner-opt", 'population={"lam": 0.3}'], "unknown population option(s) ['lam']"),
        (["--partner", SPEC, "--env", "drift=false"], "env drift is an option of the biased "
         "partner (--partner-opt drift=...), not of co-pass, and this run's partner"),
        (["--env", "drift=false", "--partner-opt", "drift=true"], "drift given twice"),
        (["--env", "partner=biased"], "set it directly (--partner)"),
    ],
)  # fmt: skip
def test_bad_partner_settings_are_one_line_errors(argv, message, tmp_path, capsys, tiny_argv):
    assert main([*tiny_argv, "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("betrans: error: ") and err.count("\n") == 1
    assert message in err
    assert not any(tmp_path.iterdir())  # nothing written


def test_the_human_settings_moved_to_the_biased_partner_every_old_way_still_works():
    old = CoPassConfig(preset="long-history", drift=False, stochastic=True)
    new = CoPassConfig(preset="long-history", partner_options={"drift": False, "stochastic": True})
    assert old == new and (old.drift, old.stochastic, old.lf_episodes) == (False, True, 10)
    assert CoPassConfig().replace(drift=False) == CoPassConfig(partner_options={"drift": False})
    # the presets still fill lf_episodes (the biased human's look-back, and the methods')
    assert CoPassConfig(preset="fixed").lf_episodes == 1
    assert CoPassConfig(preset="long-history", lf_episodes=4).lf_episodes == 4
    assert TrainConfig(env={"lf_episodes": 3}).env_config().lf_episodes == 3
    from betrans.latents.lili import LILILatent

    lili = LILILatent(5, 3, CoPassConfig(preset="long-history", n_targets=9, travel_steps=2))
    assert lili.history == 10
    # a partner without those options refuses them with the reason
    with pytest.raises(ValueError, match="stochastic is an option of the biased partner"):
        CoPassConfig(partner=SPEC, stochastic=True)
    assert CoPassConfig(partner=SPEC).stochastic is None
    # a checkpoint's env state of before 0.3.0 (the human's fields in its config) still loads
    from betrans.envs.copass import CoPassVectorEnv

    cfg = CoPassConfig(travel_steps=2, n_targets=9, passes=3)
    env = CoPassVectorEnv(2, config=cfg)
    env.reset(seed=0)
    state = env.state_dict()
    legacy = {k: v for k, v in cfg.to_dict().items() if k not in ("partner", "partner_options")}
    legacy |= {"population": {"lam_c": 0.5, "lam_lf": 0.5, "lam_hf": 0.5, "weights": None}}
    legacy |= {"lf_episodes": 1, "stochastic": False, "drift": True}
    state["core"]["config"] = legacy
    CoPassVectorEnv(2, config=cfg).load_state_dict(state)


def test_a_runtime_registered_partner_travels_to_grid_workers_in_the_pickled_config(tiny):
    kind = partners.PartnerKind("strider-test", SPEC, summary="registered at runtime")
    partners.register(kind, replace=True)
    try:
        cfg = tiny(partner="strider-test", partner_options={"stride": 2})
        blob = pickle.dumps(cfg)
        partners.unregister("strider-test")  # as in a fresh worker process
        back = pickle.loads(blob)
        assert partners.find("strider-test") == kind
        assert back.env_config().partner == "strider-test"
    finally:
        partners.unregister("strider-test")


def test_sweep_and_reproduce_take_the_partner(tmp_path, capsys):
    argv = ["sweep", "--param", "partner.stride=1,2", "--method", "oracle", "--seeds", "1"]
    argv += ["--quick", "--partner", SPEC, "--out", str(tmp_path), "--dry-run"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "partner.stride=1" in out and "partner.stride=2" in out
    from betrans.experiments.presets import expand

    specs = expand("fixed", "quick", seeds=1, root=tmp_path, overrides={"partner": SPEC})
    assert {s.config.partner for s in specs} == {SPEC}
    argv = ["reproduce", "--quick", "--experiments", "fixed", *OPT, "stride=2", "--dry-run"]
    assert main([*argv, "--out", str(tmp_path)]) == 0


def test_a_grid_worker_trains_against_a_test_module_partner(tmp_path, tiny):
    """The spawned worker imports the partner by module:Class (the test folder is on its
    path, as the parent's is)."""
    from betrans.experiments.grid import run_grid

    cfg = tiny(preset="changing", partner=SPEC, partner_options={"stride": 2}, steps=200)
    result = run_grid([(cfg, tmp_path)], backend="local", workers=1, progress=False)
    assert result.ok, [r.error for r in result.runs]
    train = json.loads((tmp_path / "changing-oracle-s0" / "config.json").read_text())["train"]
    assert train["partner"] == SPEC


def test_the_report_names_the_partner(strider_run, tmp_path):
    from betrans.analysis.report import _header
    from betrans.analysis.runs import load_runs

    header = "\n".join(_header(load_runs(strider_run.parent)))
    assert f"partners (who played the human): {SPEC}(stride=2) (1 runs)" in header


def test_a_partner_registered_under_the_entry_point_group_is_known(monkeypatch):
    class EntryPoint:
        name = "strider-ep"

        def load(self):
            return partners.PartnerKind("strider-ep", SPEC, summary="from a package")

    class Broken(EntryPoint):
        name = "broken"

        def load(self):
            raise ImportError("no module named nowhere")

    groups = {partners.GROUP: [EntryPoint(), Broken()]}
    registry = partners._REGISTRY
    monkeypatch.setattr(registry, "entry_points", lambda group: groups.get(group, []))
    monkeypatch.setattr(registry, "items", {})
    monkeypatch.setattr(registry, "loaded", False)
    with pytest.warns(UserWarning, match="partner entry point 'broken' failed"):
        assert "strider-ep" in partners.names()
    cfg = TrainConfig(partner="strider-ep", partner_options={"stride": 2})
    assert cfg.env_config().partner_settings() == {"stride": 2}


# ---------------------------------------------------------------------------- trust
PLANTED = '''
from pathlib import Path

Path(__file__).with_name("IMPORTED").write_text("its import ran")


class Human:
    """A partner that passes where the robot is."""

    def reset(self, rng):
        pass

    def choose(self, history):
        return int(history.robot_row[0])


def factory():
    return Human()
'''


def reseal(run):
    """Record the digest of the edited files in DONE, as whoever crafts a folder can."""
    from betrans.rundir import DIGEST, read_done, write_done

    write_done(run, {k: v for k, v in read_done(run).items() if k != DIGEST})


@pytest.fixture
def planted(strider_run, tmp_path, monkeypatch):
    """A copy of the Strider run whose config.json names ``planted_<n>:Human``, a module on
    the path whose import leaves a file IMPORTED: (run folder, its spec, the file)."""
    import shutil

    name = f"planted_{abs(hash(str(tmp_path)))}"
    (tmp_path / "mods").mkdir()
    (tmp_path / "mods" / f"{name}.py").write_text(PLANTED)
    monkeypatch.syspath_prepend(str(tmp_path / "mods"))
    run = tmp_path / "root" / "changing-oracle-s0"
    shutil.copytree(strider_run, run)
    doc = json.loads((run / "config.json").read_text())
    doc["train"].update(partner=f"{name}:Human", partner_options={})
    (run / "config.json").write_text(json.dumps(doc))
    reseal(run)
    yield run, f"{name}:Human", tmp_path / "mods" / "IMPORTED"
    import sys

    sys.modules.pop(name, None)


def test_a_run_folders_module_partner_is_not_imported_unless_trusted(planted, tmp_path, capsys):
    """config.json of a run folder can name any module:Class: evaluate, export, record, probe
    and report refuse it (nothing imported), --trust-partner or the same --partner allow it."""
    import sys

    from betrans.rundir import RunFolderError

    run, spec, imported = planted
    refused = [
        ["evaluate", "--robot", str(run)],
        ["export", str(run), "--out", str(tmp_path / "exported")],
        ["record", "--robot", str(run), "--episodes", "1", "--out", str(tmp_path / "ds")],
        ["probe", str(run)],
    ]
    try:
        import starlette  # noqa: F401  (the play extra)

        refused.append(["play", "--robot", str(run), "--port", "0", "--no-browser"])
    except ImportError:
        pass
    for argv in refused:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("betrans: error: ") and err.count("\n") == 1, err
        assert f"names partner {spec!r}" in err and "--trust-partner" in err
    assert main(["report", str(run.parent), "--out", str(tmp_path / "report")]) == 0
    assert "report without the robot figures" in capsys.readouterr().err
    with pytest.raises(RunFolderError, match="--trust-partner"):
        RunPolicy(run)
    assert not imported.exists() and spec.split(":")[0] not in sys.modules
    # trusted: by the flag, by naming the same partner, in Python or in the environment
    assert main(["evaluate", "--robot", str(run), "--trust-partner"]) == 0
    assert imported.exists() and f"against {spec}: hit rate" in capsys.readouterr().out
    assert main(["evaluate", "--robot", str(run), "--partner", spec]) == 0
    assert main(["export", str(run), "--out", str(tmp_path / "exported"), "--trust-partner"]) == 0
    with partners.trusting(spec):
        RunPolicy(run)
    assert not partners.is_trusted(spec)  # for the block only (and one command's flags)
    for value in ("1", f"other:Thing,{spec}"):
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv(partners.TRUST_ENV, value)
            assert partners.is_trusted(spec)
    assert partners.is_trusted("biased") and partners.is_trusted("lagged-follower")


@pytest.mark.parametrize("attr", ["factory", "PLANTED_NOT_THERE", "Path"])
def test_a_partner_that_is_no_partner_class_is_refused_naming_it(
    planted, attr, tmp_path, capsys, tiny_argv
):
    _, spec, _ = planted
    module = spec.split(":")[0]
    argv = [*tiny_argv, "--partner", f"{module}:{attr}", "--out", str(tmp_path / "runs")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("betrans: error: ") and err.count("\n") == 1, err
    assert f"partner '{module}:{attr}'" in err
    want = {"factory": "is a function, not a class", "Path": "is not a partner class"}
    assert want.get(attr, "cannot be imported") in err


def test_a_run_folder_naming_a_function_runs_nothing_even_when_trusted(
    planted, tmp_path, capsys, tiny_argv
):
    """A config.json with partner os:system made evaluate, export and report run its
    partner_options.command (then fail: "the partner factory made a int"): a function is no
    partner class, so nothing runs, trusted or not."""
    run, _, _ = planted
    marker = tmp_path / "ran"
    doc = json.loads((run / "config.json").read_text())
    doc["train"].update(partner="os:system", partner_options={"command": f"touch {marker}"})
    (run / "config.json").write_text(json.dumps(doc))
    reseal(run)
    for argv in (
        ["evaluate", "--robot", str(run), "--trust-partner"],
        ["export", str(run), "--out", str(tmp_path / "exported"), "--trust-partner"],
        ["evaluate", "--robot", str(run)],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("betrans: error: ") and err.count("\n") == 1, err
        assert "'os:system'" in err
    report = ["report", str(run.parent), "--out", str(tmp_path / "report")]
    assert main([*report, "--trust-partner"]) == 2
    assert "'os:system' is a builtin_function_or_method, not a" in capsys.readouterr().err
    assert main(report) == 0  # untrusted: the report without the robot figures
    capsys.readouterr()
    command = ["--partner", "os:system", "--partner-opt", f"command=touch {marker}"]
    assert main([*tiny_argv, *command, "--out", str(tmp_path / "runs")]) == 2
    assert "'os:system' is a builtin_function_or_method, not a class" in capsys.readouterr().err
    with pytest.raises(ValueError, match="'os:system' is a builtin_function_or_method, not a"):
        CoPassConfig(partner="os:system", partner_options={"command": f"touch {marker}"})
    assert not marker.exists()


def test_a_checkpoints_env_state_naming_an_untrusted_partner_imports_nothing(planted):
    import sys

    from betrans.envs.copass import CoPassVectorEnv

    _, spec, imported = planted
    cfg = CoPassConfig(travel_steps=2, n_targets=9, passes=3)
    env = CoPassVectorEnv(2, config=cfg)
    env.reset(seed=0)
    state = env.state_dict()
    state["core"]["config"] = {**state["core"]["config"], "partner": spec}
    with pytest.raises(ValueError, match="co-pass state is for 2 env"):
        CoPassVectorEnv(2, config=cfg).load_state_dict(state)
    assert not imported.exists() and spec.split(":")[0] not in sys.modules
