"""The method registry and the generated CLI: a method declared in this file (nothing else
edited) trains through `betrans sweep` in spawned workers and shows up in `betrans report`;
options are typed and validated before anything is written."""

import json
import pickle
from importlib.metadata import entry_points

import numpy as np
import pytest
import torch

from betrans import methods
from betrans.cli import build_parser, main
from betrans.cli.train import _train_config
from betrans.latents.base import LatentSource
from betrans.methods import Method
from betrans.options import option_table
from betrans.testing import run_cli
from betrans.training import DONE, TrainConfig, build_robot


class ConstLatent(LatentSource):
    """A toy method: SAC conditioned on a constant."""

    name = "const"

    def __init__(self, obs_dim, n_actions, env_cfg, seed=0, *, value: float = 1.0):
        super().__init__(obs_dim, n_actions, env_cfg, seed=seed)
        self.value = value

    @property
    def dim(self) -> int:
        return 1

    def act(self, obs, info, buffer, ctx):
        return np.full((obs.shape[0], 1), self.value, dtype=np.float32)

    def sac_latents(self, buffer, g, env):
        z = torch.full((len(g), 1), float(self.value))
        return z, z


CONST = Method(
    "const",
    f"{__name__}:ConstLatent",
    display="Const",
    summary="a constant latent (test)",
    colour="tab:olive",
    label="value",
)


@pytest.fixture
def const():
    """Register the toy method at runtime only (no entry point), and remove it after."""
    methods.register(CONST)
    yield CONST
    methods.unregister("const")


# ---------------------------------------------------------------------------- the registry
def test_builtins_in_order_and_from_entry_points():
    assert methods.names()[:5] == ["oracle", "sac", "lili", "rnn-lili", "betrans"]
    declared = {ep.name for ep in entry_points(group=methods.GROUP)}
    assert {"oracle", "sac", "lili", "rnn-lili", "betrans"} <= declared
    assert methods.with_role("baseline") == ["sac", "lili", "rnn-lili"]
    assert methods.get("betrans").label_of({}) == "continuous"  # BeTransConfig's default
    assert methods.get("betrans").label_of({"kind": "discrete"}) == "discrete"
    assert methods.get("sac").label_of({}) is None
    with pytest.raises(ValueError, match="method must be one of"):
        methods.get("nope")


def test_register_conflict_and_options(const):
    methods.register(CONST)  # the same entry again: fine
    with pytest.raises(ValueError, match="already registered"):
        methods.register(Method("const", f"{__name__}:ConstLatent", colour="red"))
    assert "const" in methods.names()
    # options introspected from the constructor, typed: CLI strings converted for the
    # source, the config kept as given (its config.json is what was asked for)
    cfg = TrainConfig(method="const", latent={"value": "0.5"})
    assert cfg.latent == {"value": "0.5"} and build_robot(cfg)[0].value == 0.5
    with pytest.raises(ValueError, match=r"const\.value='abc' is invalid"):
        TrainConfig(method="const", latent={"value": "abc"})
    with pytest.raises(ValueError, match="valid: value"):
        TrainConfig(method="const", latent={"vlaue": 1})
    # LILI (no options dataclass) and BeTrans (BeTransConfig) alike
    with pytest.raises(ValueError, match=r"unknown latent options of 'lili' \['latnt_dim'\]"):
        TrainConfig(method="lili", latent={"latnt_dim": 4})
    with pytest.raises(ValueError, match="n_layer"):
        TrainConfig(method="betrans", latent={"n_layer": "two"})
    assert methods.get("betrans").check_options({"n_layer": "1"}) == {"n_layer": 1}


def test_pickled_config_carries_its_method(const):
    blob = pickle.dumps(TrainConfig(method="const", latent={"value": 3.0}))
    methods.unregister("const")  # as in a fresh worker process
    cfg = pickle.loads(blob)
    assert methods.get("const") == CONST and cfg.latent == {"value": 3.0}


# ---------------------------------------------------------------------------- end to end
def test_toy_method_sweep_in_spawned_workers_and_report(const, tmp_path, capsys):
    argv = ["sweep", "--method", "const", "--param", "latent.value=0.5,2", "--seeds", "1"]
    argv += ["--quick", "--steps", "200", "--workers", "1", "--no-progress"]
    argv += ["--out", str(tmp_path), "--name", "toy"]
    assert main(argv) == 0, capsys.readouterr().err
    done = sorted(str(p.parent.relative_to(tmp_path)) for p in tmp_path.rglob(DONE))
    assert done == ["toy/latent.value=0.5/fixed-const-s0", "toy/latent.value=2/fixed-const-s0"]
    cfg = json.loads((tmp_path / done[0] / "config.json").read_text())["train"]
    assert cfg["method"] == "const" and cfg["latent"] == {"value": 0.5}
    assert main(["report", str(tmp_path), "--no-figures", "--max-probes", "0"]) == 0
    report = (tmp_path / "report" / "report.md").read_text()
    assert "Left out (`betrans report --no-figures`)" in report
    assert not list((tmp_path / "report").glob("*.png"))
    assert "| toy | " in report and "const (0.5)" in report and "const (2)" in report
    assert "vs const" in report  # the probability-of-improvement table lists it too


# ---------------------------------------------------------------------------- the CLI
def test_train_help_documents_every_field():
    sub = build_parser()._subparsers._group_actions[0].choices["train"]
    text = " ".join(sub.format_help().split())
    for name, opt in option_table(TrainConfig).items():
        flags = {"latent": "--latent-opt", "partner_options": "--partner-opt"}
        flag = flags.get(name, "--" + name.replace("_", "-"))
        if opt.nested:
            for sub_name, sub_opt in option_table(opt.type).items():
                assert f"--{name}.{sub_name.replace('_', '-')}" in text
                assert " ".join(sub_opt.doc.split()[:4]) in text, sub_name
        else:
            assert flag in text, name
            assert " ".join(opt.doc.split()[:4]) in text, name
    assert "const" not in text  # no toy method registered here


def test_methods_command_lists_registered_methods_and_options(const, capsys):
    assert main(["methods"]) == 0
    out = capsys.readouterr().out
    assert "betrans (BeTrans)" in out and "--latent-opt kind=<str>  (default 'continuous')" in out
    assert "const (Const): a constant latent (test); variant label: value" in out
    assert "--latent-opt value=<float>  (default 1.0)" in out


def test_nested_and_legacy_sac_options_agree():
    parse = build_parser().parse_args
    a = _train_config(parse(["train", "--sac.batch-size", "16", "--sac.grad-clip", "none"]))
    b = _train_config(parse(["train", "--sac", "batch_size=16", "--sac", "grad_clip=null"]))
    assert a == b and a.sac.batch_size == 16 and a.sac.grad_clip is None
    c = _train_config(parse(["train", "--method", "betrans", "--latent", "discrete"]))
    assert c.latent == {"kind": "discrete"}


@pytest.mark.parametrize(
    "argv, name",
    [
        (["--sac", "gamma=abc"], "gamma"),
        (["--env", 'population={"foo":1}'], "foo"),
        (["--method", "lili", "--latent-opt", "latnt_dim=4"], "latnt_dim"),
        (["--sac.gamma", "abc"], "--sac.gamma"),
        (["--travel-steps", "two"], "--travel-steps"),
        (["--method", "sac", "--latent", "discrete"], "--latent"),
    ],
)
def test_bad_train_options_fail_before_writing(argv, name, tmp_path, capsys):
    rc = run_cli(["train", *argv, "--out", str(tmp_path / "runs"), "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("betrans: error:") and err.count("\n") == 1, err
    assert name in err
    assert not (tmp_path / "runs").exists()  # nothing written


def test_sweep_param_tables(capsys, tmp_path):
    base = ["sweep", "--dry-run", "--out", str(tmp_path), "--seeds", "1"]
    assert main([*base, "--method", "sac", "--param", "latent.kind=continuous"]) == 2
    assert "unknown latent option" in capsys.readouterr().err
    # a label option swept over methods that do not all have it applies where it exists;
    # the method it does not apply to runs once (its two configs are the same)
    argv = [*base, "--method", "betrans,sac", "--param", "latent.kind=continuous,discrete"]
    assert main(argv) == 0
    assert capsys.readouterr().out.strip().endswith("3 runs")


def test_one_resolver_and_one_entry_point_loader_for_every_plug_in():
    from betrans import registry

    assert registry.resolve("betrans.methods:ORACLE") is methods.ORACLE
    with pytest.raises(AttributeError):
        registry.resolve("betrans.methods:NOPE")

    class EntryPoint:
        def __init__(self, name, obj):
            self.name, self.obj = name, obj

        def load(self):
            if isinstance(self.obj, Exception):
                raise self.obj
            return self.obj

    taken = []
    found = [EntryPoint("a", 1), EntryPoint("bad", ImportError("gone")), EntryPoint("b", 2)]
    with pytest.warns(UserWarning, match="thing entry point 'bad' failed: gone"):
        registry.load_entry_points("g", taken.append, "thing", lambda group: found)
    assert taken == [1, 2]  # the broken one hides no other
