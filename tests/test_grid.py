"""The grid runner on local processes: it runs, skips, resumes, survives a crash and a kill,
and trains the seeds of a cell as one population (on Ray: tests/learning/test_ray_grid.py)."""

import dataclasses
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from betrans import methods, testing
from betrans.cli import main
from betrans.experiments import run_grid
from betrans.experiments.grid import ERROR, SUMMARY, worker_context, worker_pool
from betrans.latents.base import LatentSource
from betrans.methods import Method
from betrans.testing import tiny_grid
from betrans.training import DONE, TrainConfig


def cell(method: str, seed: int, **kw) -> TrainConfig:
    """A run of the tiny grid: the tiny run (``betrans.testing.tiny``) of experiment "tiny"."""
    return testing.tiny(method=method, seed=seed, experiment="tiny", **kw)


def summary(root) -> dict:
    return {e["key"]: e for e in json.loads((root / SUMMARY).read_text())["runs"]}


class CrashingLatent(LatentSource):
    """A toy method whose update raises: a run that crashes in the middle of training."""

    name = "crash"
    update_every = 4

    def update(self, buffer, rng):
        raise RuntimeError("boom: the latent source's update crashed")


CRASH = Method("crash", f"{__name__}:CrashingLatent", summary="crashes (test)", colour="red")


class DyingLatent(LatentSource):
    """A toy method whose update ends its process: a worker killed in the middle of a run."""

    name = "dies"
    update_every = 4

    def update(self, buffer, rng):
        os._exit(3)


DIES = Method("dies", f"{__name__}:DyingLatent", summary="its worker dies (test)", colour="red")


@pytest.fixture
def crash_method():
    methods.register(CRASH)  # at runtime only; pickled configs carry it to the workers
    yield CRASH
    methods.unregister("crash")


def test_a_run_whose_worker_dies_twice_is_failed_and_the_others_finish(tmp_path):
    """A worker that dies (killed, out of memory) breaks the pool, which cannot tell whose
    task did it: every task in flight gets one more try in a fresh pool; a run that kills
    its worker again is failed with the reason, and the other runs finish."""
    methods.register(DIES)
    try:
        runs = [(cell("dies", 0), tmp_path / "tiny" / "bad"), *tiny_grid(tmp_path)[:1]]
        res = run_grid(runs, backend="local", workers=1, progress=False)
    finally:
        methods.unregister("dies")
    assert [r.status for r in res.runs] == ["failed", "done"]
    assert "worker process died" in res.runs[0].error
    assert "worker process died" in (res.runs[0].run_dir / ERROR).read_text()


def test_local_grid_skip_resume_and_crash(tmp_path, crash_method):
    runs = tiny_grid(tmp_path)
    # a run that raises inside the worker, after training began (checkpoints written)
    runs.append((cell("crash", 0), tmp_path / "tiny" / "bad"))
    res = run_grid(runs, backend="local", workers=2, progress=False)
    assert res.summary_path == tmp_path / SUMMARY
    assert len(res.done) == 4 and len(res.failed) == 1 and not res.ok
    bad = res.failed[0]
    assert "boom" in bad.error and "RuntimeError" in bad.error
    assert "Traceback" in (bad.run_dir / ERROR).read_text()
    assert (bad.run_dir / "checkpoint.pt").exists() and not (bad.run_dir / DONE).exists()
    good = [r.run_dir for r in res.done]
    assert all((d / DONE).exists() for d in good)
    s = summary(tmp_path)
    assert Counter(e["status"] for e in s.values()) == {"done": 4, "failed": 1}

    # interrupt: one run loses its DONE (resumed from its checkpoint), one is removed
    (good[0] / DONE).unlink()
    shutil.rmtree(good[1])
    untouched = {d: (d / DONE).stat().st_mtime_ns for d in good[2:]}
    res2 = run_grid(runs[:4], backend="local", workers=2, progress=False)
    assert {r.run_dir for r in res2.done} == {good[0], good[1]}
    assert {r.run_dir for r in res2.skipped} == set(good[2:])
    assert all((d / DONE).exists() for d in good)
    assert all((d / DONE).stat().st_mtime_ns == t for d, t in untouched.items())
    s = summary(tmp_path)  # the summary keeps the failed run of the first call
    assert Counter(e["status"] for e in s.values()) == {"done": 2, "skipped": 2, "failed": 1}

    # a finished run whose config no longer matches is reported, not silently reused
    changed = [(cell("oracle", 0, learning_starts=200), tmp_path / "tiny" / "default")]
    res3 = run_grid(changed, backend="local", workers=1, progress=False)
    assert [r.status for r in res3.runs] == ["failed"]
    assert "different config" in res3.runs[0].error
    # ... but a larger budget runs it on from its checkpoint
    longer = [(cell("oracle", 1, steps=600), tmp_path / "tiny" / "default")]
    res4 = run_grid(longer, backend="local", workers=1, progress=False)
    assert [r.status for r in res4.runs] == ["done"]
    assert json.loads((res4.runs[0].run_dir / DONE).read_text())["env_step"] == 600

    # the report reads the grid (its probes are tests/test_probe.py's)
    analysis = pytest.importorskip("betrans.analysis")
    report = analysis.build_report(tmp_path, tmp_path / "report", max_probes=0, figures=False)
    assert report.exists()


def test_a_task_that_fails_before_continuing_a_finished_run_is_failed_not_done(
    tmp_path, monkeypatch
):
    """A finished run asked to run on to a larger budget still has the shorter run's DONE
    until its trainer starts; a failure before that (a missing device, memory) must not be
    reported as done."""
    from betrans.experiments.grid import run_task
    from betrans.training import train

    cfg = cell("oracle", 0)
    train(cfg, tmp_path, progress=False)
    assert run_task([cfg], str(tmp_path)) == [("done", pytest.approx(0, abs=60), None)]

    def broken(*args, **kwargs):
        raise RuntimeError("no such device")

    monkeypatch.setattr("betrans.training.train", broken)
    ((status, _, error),) = run_task([dataclasses.replace(cfg, steps=600)], str(tmp_path))
    assert (status, error) == ("failed", "RuntimeError: no such device")
    # the finished run itself, asked again as it is, is done whatever the task raised
    ((status, _, _),) = run_task([cfg], str(tmp_path))
    assert status == "done"


def test_the_grid_trains_the_seeds_of_a_cell_as_one_population(tmp_path):
    from betrans.experiments.grid import RunResult, as_specs, longest_first, tasks_of

    runs = tiny_grid(tmp_path) + [(cell("oracle", 2), tmp_path / "tiny" / "default")]
    results = [RunResult(s.key, s.run_dir, "pending", spec=s) for s in as_specs(runs)]
    seeds = [[(r.spec.config.method, r.spec.config.seed) for r in t] for t in tasks_of(results, 2)]
    assert seeds == [[("oracle", 0), ("oracle", 1)], [("oracle", 2)], [("sac", 0), ("sac", 1)]]
    # with a cost per run, the longest task goes first (ties keep grid order)
    cost = {"oracle": 1.0, "sac": 3.0}
    ordered = longest_first(tasks_of(results, 2), lambda cfg: cost[cfg.method])
    firsts = [(t[0].spec.config.method, len(t)) for t in ordered]
    assert firsts == [("sac", 2), ("oracle", 2), ("oracle", 1)]
    together = run_grid(tiny_grid(tmp_path / "pop"), workers=2, progress=False)
    alone = run_grid(tiny_grid(tmp_path / "solo"), workers=2, progress=False, population=1)
    assert together.ok and alone.ok
    for a, b in zip(together.runs, alone.runs, strict=True):
        ra = (a.run_dir / "metrics.csv").read_text().splitlines()
        rb = (b.run_dir / "metrics.csv").read_text().splitlines()
        head = ra[0].split(",")
        for x, y in zip(ra[1:], rb[1:], strict=True):
            for k, u, v in zip(head, x.split(","), y.split(","), strict=True):
                if k != "wall_s" and u != v:
                    assert float(u) == pytest.approx(float(v), rel=1e-5, abs=1e-5), k
    with pytest.raises(ValueError, match="population must be an integer >= 1"):
        run_grid(tiny_grid(tmp_path), population=0)


def test_run_grid_bad_input(tmp_path, monkeypatch):
    runs = tiny_grid(tmp_path)
    with pytest.raises(ValueError, match="no runs"):
        run_grid([])
    with pytest.raises(ValueError, match="backend"):
        run_grid(runs, backend="slurm")
    with pytest.raises(ValueError, match="workers"):
        run_grid(runs, workers=0)
    with pytest.raises(ValueError, match="share the folder"):
        run_grid(runs + runs[:1], progress=False)
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(ValueError, match=r"pip install 'betrans\[ray\]'"):
        run_grid(runs, backend="ray")
    assert not (tmp_path / SUMMARY).exists()  # nothing started


def _descendants(pid: int) -> list[int]:
    """The processes below ``pid``: its children, theirs, ... (from /proc). The grid's
    workers are forked by a forkserver, a child of the grid process."""
    parent_of = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            parent_of[int(d.name)] = int(fields[1])
    below, frontier = [], [pid]
    while frontier:
        kids = [p for p, parent in parent_of.items() if parent in frontier]
        below += kids
        frontier = kids
    return below


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie nobody reaps counts as gone)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_killed_grid_leaves_no_orphan_workers_and_resumes(tmp_path):
    """SIGKILL of a sweep's parent ends its workers within seconds; another grid in the same
    root marks the dead grid's runs interrupted; the rerun resumes them and ends done."""
    argv = [sys.executable, "-m", "betrans.cli", "sweep", "--param", "eval_every=500"]
    argv += ["--param", "eval_envs=2", "--param", "eval_episodes=1"]
    argv += ["--method", "sac", "--seeds", "2", "--quick", "--steps", "1000", "--workers", "2"]
    argv += ["--no-progress", "--out", str(tmp_path), "--name", "killed"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    variant = "eval_every=500,eval_envs=2,eval_episodes=1"
    runs = [tmp_path / "killed" / variant / f"fixed-sac-s{s}" for s in (0, 1)]
    parent = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 180
        # both runs training and checkpointed once (at 500 of 1000 steps)
        while not all((d / "checkpoint.pt").exists() for d in runs):
            assert parent.poll() is None, parent.stderr.read().decode()
            assert time.monotonic() < deadline, "the runs did not start"
            time.sleep(0.2)
        workers = _descendants(parent.pid)
        assert len(workers) >= 3  # two workers (and the forkserver, the resource tracker)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        t0 = time.monotonic()
        while any(_alive(p) for p in workers) and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        gone_s = time.monotonic() - t0
        left = [p for p in workers if _alive(p)]
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        for p in workers:  # never leave a runaway worker behind
            if _alive(p):
                os.kill(p, signal.SIGKILL)
    print(f"workers {workers} gone {gone_s:.2f} s after SIGKILL of the grid")
    assert not left, f"orphan workers {left} still alive {gone_s:.0f} s after the parent died"
    assert gone_s < 5
    assert not any((d / DONE).exists() for d in runs)
    killed = {k: e for k, e in summary(tmp_path).items() if k.startswith("killed/")}
    assert {e["status"] for e in killed.values()} == {"running"}  # what a dead grid leaves

    # another grid in the same root: the dead grid's runs are no longer shown running
    other = ["sweep", "--method", "oracle", "--seeds", "1", "--quick", "--steps", "200"]
    other += ["--param", "eval_envs=2", "--param", "eval_episodes=1"]
    assert main([*other, "--no-progress", "--out", str(tmp_path), "--name", "other"]) == 0
    s = summary(tmp_path)
    assert {s[k]["status"] for k in killed} == {"interrupted"}
    # the rerun resumes both runs from their checkpoints and finishes them
    rerun = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert all((d / DONE).exists() for d in runs)
    s = summary(tmp_path)
    assert "running" not in {e["status"] for e in s.values()}
    assert {s[k]["status"] for k in killed} == {"done"}
    # a grid worker's run records the command that started the grid
    made = json.loads((runs[0] / DONE).read_text())["made"]
    assert made["command"] == shlex.join(["betrans", *argv[3:]])


@pytest.mark.skipif(os.name != "posix", reason="forkserver is POSIX's")
def test_workers_fork_from_a_server_and_get_the_callers_environment_of_now(monkeypatch):
    """The workers come from a forkserver (started once, torch imported there), yet each pool
    hands its workers the caller's environment as it is when the pool starts, as "spawn"
    would: a variable set after the server started is seen."""
    assert worker_context().get_start_method() == "forkserver"
    with worker_pool(1) as p:
        server = p.submit(os.getppid).result()  # the server runs from here on
    monkeypatch.setenv("BETRANS_GRID_ENV_CHECK", "set after the server started")
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    with worker_pool(1) as p:
        assert (
            p.submit(os.getenv, "BETRANS_GRID_ENV_CHECK").result() == "set after the server started"
        )
        assert p.submit(os.getppid).result() == server != os.getpid()
        assert p.submit(os.getenv, "OMP_NUM_THREADS").result() == "1"
