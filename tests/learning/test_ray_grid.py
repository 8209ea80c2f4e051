"""The experiment grid on Ray: the tiny grid's four runs as Ray tasks on a private local Ray
(its start-up makes this the longest of the grid tests)."""

import json

import pytest

from betrans.experiments import run_grid
from betrans.experiments.grid import SUMMARY
from betrans.testing import tiny_grid
from betrans.training import DONE


def test_ray_grid(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = run_grid(tiny_grid(tmp_path), backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert res.ok and len(res.done) == 4
    assert all((r.run_dir / DONE).exists() for r in res.runs)
    runs = json.loads((tmp_path / SUMMARY).read_text())["runs"]
    assert {e["status"] for e in runs} == {"done"}
