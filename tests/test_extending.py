"""docs/extending.md stays true: its python blocks run, in order, as one module."""

import importlib
import re
import sys
from pathlib import Path

from betrans import methods
from betrans.experiments import presets

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def test_extending_examples_run(tmp_path, monkeypatch, capsys):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) == 4  # a partner (and training against it), a method, an experiment
    (tmp_path / "extending_example.py").write_text("\n\n".join(blocks))
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        importlib.import_module("extending_example")
        out = capsys.readouterr().out
        assert "against Strider: oracle 1.00" in out
        assert "against extending_example:Strider(stride=2): hit rate" in out
        assert (tmp_path / "runs" / "changing-oracle-s0" / "DONE").exists()
        assert (tmp_path / "runs" / "fixed-constant-s0" / "DONE").exists()
        assert "12 runs" in out
    finally:
        sys.modules.pop("extending_example", None)
        if methods.find("constant") is not None:
            methods.unregister("constant")
        presets.EXPERIMENTS.pop("noise-levels", None)


def test_register_experiment_rejects_bad_names_and_the_papers():
    import pytest

    def none(profile):
        return []

    for name in ("", "a/b", "all"):
        with pytest.raises(ValueError, match="experiment name"):
            presets.register_experiment(name, "x", none)
    with pytest.raises(ValueError, match="paper's experiments"):
        presets.register_experiment("fixed", "x", none, replace=True)
    with pytest.raises(ValueError, match="function of the profile"):
        presets.register_experiment("mine", "x", 3)
    presets.register_experiment("mine", "x", none)
    try:
        with pytest.raises(ValueError, match="exists"):
            presets.register_experiment("mine", "x", none)
        assert "mine" in presets.parse_experiments("mine")
    finally:
        presets.EXPERIMENTS.pop("mine")
