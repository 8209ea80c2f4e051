"""Run a grid of training runs in parallel, locally or on a Ray cluster.

``run_grid(runs, backend="local"|"ray", workers=None, address=None, progress=True)`` runs
each ``RunSpec`` (or ``(TrainConfig, out_folder)`` pair) as ``training.train(cfg, out,
progress=False)``:

* a run whose folder holds ``DONE`` is skipped (status ``skipped``), unless the folder holds
  another config or a garbled config.json or DONE (status ``failed``, the reason as error),
  or the same config at a smaller ``steps`` (it runs on from its checkpoint: ``rundir.runs_on``);
* a half-written run (no ``DONE``) is handed to ``train``, which resumes it from its
  checkpoint (or starts it again);
* a run that raises is caught: its traceback goes to ``<run>/error.txt``, its status is
  ``failed`` with the error's last line, and the other runs go on;
* a run whose folder another process is training (another grid of the same runs, a
  ``betrans train``) is left to it: status ``elsewhere``, the error naming that process's
  pid; ``skipped`` if that process has finished it when this grid ends;
* ``<root>/grid-summary.json`` (root: the runs' common folder, or ``summary``) is rewritten
  atomically whenever a run changes state, with the status of every run (entries of other
  grids in the same root are kept, and so is another grid's entry of a run this grid found
  ``elsewhere``; ``counts`` counts every entry, ``grid.counts`` this grid's own;
  ``started`` and ``wall_s`` are the last writer's).

Backends: ``local`` -- a ``ProcessPoolExecutor`` of ``workers`` processes (default
``os.cpu_count()``), each with one torch thread; nothing to start. Its workers are forked from
a server process that has imported torch and betrans once (``worker_context``: "forkserver",
where the platform has it; "spawn" elsewhere), with the grid's environment variables.
``ray`` -- the optional ``ray`` extra (``pip install 'betrans[ray]'``): ``address=None``
starts a private local Ray with ``workers`` CPUs, ``"auto"`` or ``"ray://host:10001"`` joins a
running cluster; each run is a task with ``num_cpus=1`` calling the same ``train``.

A worker imports the main module afresh (as under "spawn"): a script that calls ``run_grid``
must guard its top level with ``if __name__ == "__main__":``.
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import socket
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from betrans.experiments.presets import RunSpec
from betrans.rundir import (
    ERROR,
    RunFolderError,
    RunLockedError,
    atomic_write_text,
    cell_key,
    check_run,
    locked,
    read_done,
)

SUMMARY = "grid-summary.json"
#: the statuses a run of the grid ends a task with
ENDED = ("done", "failed", "elsewhere")
BACKENDS = ("local", "ray")


@dataclass
class RunResult:
    """What happened to one run of a grid."""

    key: str
    run_dir: Path
    status: str  # pending, running, done, skipped, failed, elsewhere, interrupted
    wall_s: float | None = None
    error: str | None = None
    spec: RunSpec | None = field(default=None, repr=False)

    def to_json(self, root: Path) -> dict[str, Any]:
        cfg = self.spec.config if self.spec else None
        try:
            rel = str(self.run_dir.resolve().relative_to(root.resolve()))
        except ValueError:
            rel = str(self.run_dir)
        return {
            "key": self.key,
            "experiment": self.spec.experiment if self.spec else None,
            "variant": self.spec.variant if self.spec else None,
            "method": cfg.method if cfg else None,
            "preset": cfg.preset if cfg else None,
            "seed": cfg.seed if cfg else None,
            "run_dir": rel,
            "status": self.status,
            "wall_s": None if self.wall_s is None else round(self.wall_s, 2),
            "error": self.error,
        }


@dataclass
class GridResult:
    """Every run's outcome, in grid order, and where the summary was written."""

    runs: list[RunResult]
    summary_path: Path
    wall_s: float

    def with_status(self, status: str) -> list[RunResult]:
        return [r for r in self.runs if r.status == status]

    @property
    def done(self) -> list[RunResult]:
        """Runs that trained (to the end) in this call."""
        return self.with_status("done")

    @property
    def skipped(self) -> list[RunResult]:
        """Runs that were already complete."""
        return self.with_status("skipped")

    @property
    def failed(self) -> list[RunResult]:
        return self.with_status("failed")

    @property
    def elsewhere(self) -> list[RunResult]:
        """Runs another process was training (their folder's lock held) and had not finished."""
        return self.with_status("elsewhere")

    @property
    def ok(self) -> bool:
        return all(r.status in ("done", "skipped") for r in self.runs)

    def counts(self) -> dict[str, int]:
        return _count(r.status for r in self.runs)


# ---------------------------------------------------------------------------- one task
#: a grid's seeds of one cell trained together by default (``--population``)
POPULATION = 10


def run_one(config: Any, out: str) -> tuple[str, float, str | None]:
    """Train one run in this process; never raises an ``Exception`` (status, wall, error)."""
    return run_task([config], out)[0]


def run_task(configs: list[Any], out: str) -> list[tuple[str, float, str | None]]:
    """Train one task in this process: one run, or a population (configs differing only in
    seed, ``betrans.populations``); never raises an ``Exception``. Returns (status, wall,
    error) per run; a population's wall is shared out equally among its members."""
    import torch

    from betrans.training import train

    torch.set_num_threads(max(1, int(getattr(configs[0], "threads", 1))))
    run_dirs = [Path(out) / c.run_name() for c in configs]
    t0 = time.perf_counter()
    try:
        if len(configs) == 1:
            train(configs[0], out, progress=False)
        else:
            from betrans.populations import train_population

            train_population(configs, out, progress=False)
    except Exception as err:
        wall = (time.perf_counter() - t0) / len(configs)
        return [_outcome(err, d, c, wall) for d, c in zip(run_dirs, configs, strict=True)]
    wall = (time.perf_counter() - t0) / len(configs)
    for d in run_dirs:
        (d / ERROR).unlink(missing_ok=True)
    return [("done", wall, None)] * len(configs)


def _outcome(err: Exception, run_dir: Path, cfg: Any, wall: float) -> tuple[str, float, str | None]:
    """A run's (status, wall, error) after its task raised ``err``: elsewhere if another
    process holds its folder, done if it is finished, else failed."""
    if isinstance(err, RunLockedError):  # a population's: which members were another's?
        held = held_elsewhere(run_dir)
        if held is not None:
            return ("elsewhere", wall, str(held))
    if finished(run_dir, cfg):
        return ("done", wall, None)
    return ("failed", wall, _failed(err, run_dir))


def held_elsewhere(run_dir: Path) -> RunLockedError | None:
    """The ``RunLockedError`` naming the process that holds ``run_dir``'s lock now, or None
    if none does."""
    if not run_dir.is_dir():
        return None
    try:
        with locked(run_dir):
            return None
    except RunLockedError as err:
        return err


def finished(run_dir: Path, cfg: Any) -> bool:
    """Whether ``run_dir`` holds the finished run of ``cfg`` after a task failed: its DONE
    alone is not enough (a run being continued to a larger budget still has the DONE of the
    shorter one until its trainer starts)."""
    try:
        return check_run(run_dir, cfg.to_dict())
    except RunFolderError:
        return False


def _failed(err: Exception, run_dir: Path) -> str:
    """The error's last line; its traceback written to ``run_dir/error.txt`` (not into a
    folder another process holds: that run is left to it)."""
    msg = f"{type(err).__name__}: {err}".strip().splitlines()
    short = msg[-1] if msg else type(err).__name__
    if isinstance(err, RunLockedError):  # another process owns the folder: leave it be
        return short
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / ERROR).write_text(traceback.format_exc())
    except OSError as write_err:  # an unwritable --out: report it, still never raise
        short += f" (and cannot write {run_dir / ERROR}: {write_err.strerror or write_err})"
    return short


def in_tasks(items: Sequence[Any], key: Any, size: int) -> list[list[Any]]:
    """``items`` grouped by ``key(item)`` (in order of first appearance, each group in grid
    order), each group cut into tasks of at most ``size``: how the seeds of a cell become
    populations (the grid's tasks and the estimate's)."""
    groups: dict[Any, list[Any]] = {}
    for item in items:
        groups.setdefault(key(item), []).append(item)
    return [g[i : i + size] for g in groups.values() for i in range(0, len(g), size)]


def tasks_of(results: Sequence[RunResult], population: int) -> list[list[RunResult]]:
    """The runs to do, grouped into tasks: the seeds of one cell (same output folder, same
    config but for the seed) together, at most ``population`` per task, in grid order."""

    def cell(r: RunResult) -> tuple[str, str]:
        assert r.spec is not None
        return str(r.spec.out), cell_key(r.spec.config.to_dict())

    return in_tasks(results, cell, population)


#: what a worker needs imported, once, in the server process workers are forked from;
#: torch._dynamo (and sympy with it) because torch imports it when the first optimizer of a
#: process is made, a second or more that every worker would pay
WORKER_PRELOAD = (
    "betrans.training",
    "betrans.populations",
    "betrans.analysis.transfer",
    "torch._dynamo",
)


def worker_context() -> Any:
    """The multiprocessing context grid and scoring workers start from: "forkserver" where
    the platform has it (POSIX), its server preloading ``WORKER_PRELOAD``, so that a worker
    starts in a tenth of a second rather than spending seconds importing torch; "spawn"
    elsewhere. A worker is a fresh process either way: nothing of the caller's state but
    what its task pickles (pass the caller's environment with ``worker_init``'s
    ``environ``: the server's is the caller's of when it started)."""
    import multiprocessing as mp

    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(WORKER_PRELOAD))
    return ctx


def worker_pool(max_workers: int, watch_parent: bool = False) -> Any:
    """A ``ProcessPoolExecutor`` of ``max_workers`` workers from ``worker_context()``, each
    with one torch thread and this process's environment as it is now; ``watch_parent``:
    each worker ends when this process dies (``_exit_with_parent``)."""
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(
        max_workers=max_workers,
        mp_context=worker_context(),
        initializer=_worker_init,
        initargs=(os.getpid() if watch_parent else None, dict(os.environ)),
    )


def _worker_init(parent_pid: int | None = None, environ: dict[str, str] | None = None) -> None:
    if environ is not None:  # the caller's environment now, not the server's at its start
        os.environ.clear()
        os.environ.update(environ)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if parent_pid is not None:
        _exit_with_parent(parent_pid)
    import torch

    torch.set_num_threads(1)


def _exit_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """End this worker when the grid process ``parent_pid`` dies (even by SIGKILL), so that
    no orphan goes on training (and writing its run folder) beside a rerun of the grid.

    A daemon thread waits on the parent's sentinel (a pipe the parent holds open on POSIX, a
    process handle on Windows: ready when the parent is gone), and checks every ``poll_s``
    seconds that this process still has its parent (``os.getppid()`` changes when the parent
    dies on POSIX), the fallback where there is no sentinel. A worker forked by a forkserver
    has the server as its parent process, which ends when the grid process does."""
    import multiprocessing as mp
    from multiprocessing.connection import wait

    parent = mp.parent_process()
    sentinel = parent.sentinel if parent is not None and parent.pid == parent_pid else None
    ppid = os.getppid()  # the grid process, or the forkserver it started

    def watch() -> None:
        while True:
            if sentinel is not None:
                if wait([sentinel], timeout=poll_s):
                    break
            else:
                time.sleep(poll_s)
            if os.name == "posix" and os.getppid() != ppid:
                break
        os._exit(1)  # no cleanup: the run resumes from its last (atomic) checkpoint

    threading.Thread(target=watch, name="betrans-exit-with-parent", daemon=True).start()


# ---------------------------------------------------------------------------- the grid
def as_specs(runs: Iterable[RunSpec | tuple[Any, str | Path]]) -> list[RunSpec]:
    """RunSpecs from RunSpecs or (TrainConfig, out folder) pairs; run folders must differ."""
    specs = []
    for r in runs:
        if isinstance(r, RunSpec):
            specs.append(r)
        else:
            cfg, out = r
            out = Path(out)
            specs.append(RunSpec(cfg, out, cfg.experiment or out.parent.name, out.name))
    seen: dict[Path, str] = {}
    for s in specs:
        d = s.run_dir.resolve()
        if d in seen:
            raise ValueError(f"two runs of the grid share the folder {s.run_dir}")
        seen[d] = s.key
    return specs


def _common_root(specs: Sequence[RunSpec]) -> Path:
    """Where the summary goes: ``root`` of root/<experiment>/<variant>, else the common
    folder of the runs' output folders."""
    if not specs:
        return Path.cwd()
    if all(s.out.parent.name == s.experiment for s in specs):
        return Path(os.path.commonpath([str(s.out.resolve().parent.parent) for s in specs]))
    return Path(os.path.commonpath([str(s.out.resolve()) for s in specs]))


def _count(statuses: Iterable[Any]) -> dict[str, int]:
    """How many of each status, in order of first appearance."""
    return dict(Counter(str(s) for s in statuses))


def _owner_dead(owner: Any) -> bool:
    """Whether the grid process ``owner`` ("host:pid") of a summary entry is gone: only
    knowable for a process of this host on POSIX (else False: the entry is left as it is)."""
    host, _, pid = str(owner).rpartition(":")
    if os.name != "posix" or host != socket.gethostname() or not pid.isdigit():
        return False
    if int(pid) == os.getpid():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except OSError:  # (PermissionError: alive, another user's)
        return False
    return False


class _Tracker:
    """Statuses of the grid, the progress bar and the atomic summary file."""

    def __init__(
        self,
        specs: list[RunSpec],
        summary: Path,
        backend: str,
        workers: int,
        progress: bool,
    ):
        from tqdm import tqdm

        self.summary = summary
        self.root = summary.parent
        self.owner = f"{socket.gethostname()}:{os.getpid()}"
        self.meta = {"backend": backend, "workers": workers}
        self.started = datetime.now(UTC).isoformat(timespec="seconds")
        self.t0 = time.perf_counter()
        self.results = [RunResult(s.key, s.run_dir, "pending", spec=s) for s in specs]
        self.todo = []
        for r in self.results:
            assert r.spec is not None
            try:  # finished with this config; False: to start, resume or run on
                finished = check_run(r.run_dir, r.spec.config.to_dict())
            except RunFolderError as err:
                r.status, r.error = "failed", str(err)
                continue
            if not finished:
                self.todo.append(r)
                continue
            r.status = "skipped"
            wall = read_done(r.run_dir).get("wall_s")
            r.wall_s = float(wall) if isinstance(wall, int | float) else None
        self.bar = tqdm(
            total=len(self.todo),
            desc="grid",
            unit="run",
            disable=not progress or not self.todo,
            dynamic_ncols=True,
        )
        for r in self.results:
            if r.status == "failed":
                self.bar.write(f"grid: FAILED {r.key}: {r.error}")
        if progress and len(self.todo) < len(self.results):
            self.bar.write(
                f"grid: {len(self.results) - len(self.todo)} of {len(self.results)} runs "
                "already complete (DONE), skipped"
            )
        self.write()

    def set(self, r: RunResult, status: str, wall: float | None = None, error: str | None = None):
        finished = status in ENDED and r.status in ("running", "pending")
        r.status, r.wall_s, r.error = status, wall if wall is not None else r.wall_s, error
        if status == "failed":
            tb = r.run_dir / ERROR
            where = f" (traceback: {tb})" if tb.exists() else ""  # none in a locked folder
            self.bar.write(f"grid: FAILED {r.key}: {error}{where}")
        elif status == "elsewhere":
            self.bar.write(f"grid: left to another process: {r.key}: {error}")
        if finished:
            self.bar.update(1)
        self.postfix()
        self.write()

    def postfix(self) -> None:
        c = {k: 0 for k in ("done", "running", "failed", "elsewhere", "pending")}
        for r in self.results:
            if r.status in c:
                c[r.status] += 1
        self.bar.set_postfix(c, refresh=True)

    def write(self) -> None:
        """Rewrite the summary: this grid's entries over those already in the file (other
        grids of the same root), read and written under a lock so neither is lost."""
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / f".{SUMMARY}.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            self._write_locked()

    def _read_entries(self) -> dict[str, Any]:
        """The summary's entries by key; a garbled or foreign file counts as empty (it is
        only a status view: the run folders are the truth)."""
        try:
            doc = json.loads(self.summary.read_text())
        except (OSError, ValueError, RecursionError):  # missing, unreadable, not UTF-8, not JSON
            return {}
        runs = doc.get("runs") if isinstance(doc, dict) else None
        if not isinstance(runs, list):
            return {}
        return {e["key"]: e for e in runs if isinstance(e, dict) and isinstance(e.get("key"), str)}

    def _write_locked(self) -> None:
        entries = self._read_entries()
        for e in entries.values():  # another grid's runs: did that grid die?
            if e.get("status") in ("running", "pending") and _owner_dead(e.get("owner")):
                e["status"] = "interrupted"
        for r in self.results:
            theirs = entries.get(r.key, {})
            if r.status == "elsewhere" and theirs.get("owner") not in (None, self.owner):
                if theirs.get("status") in ("pending", "running", "done", "skipped"):
                    continue  # the grid that trains it tells
            entries[r.key] = {**r.to_json(self.root), "owner": self.owner}
        doc = {
            **self.meta,
            "started": self.started,
            "updated": datetime.now(UTC).isoformat(timespec="seconds"),
            "wall_s": round(time.perf_counter() - self.t0, 1),
            # every run the file lists (other grids' too), and this grid's own
            "counts": _count(e.get("status") for e in entries.values()),
            "grid": {"owner": self.owner, "counts": _count(r.status for r in self.results)},
            "runs": list(entries.values()),
        }
        atomic_write_text(self.summary, json.dumps(doc, indent=2))

    def settle(self) -> None:
        """At the grid's end: a run left to another process that it has finished since is
        complete (``skipped``)."""
        for r in self.results:
            if r.status == "elsewhere" and r.spec is not None:
                if finished(r.run_dir, r.spec.config):
                    wall = read_done(r.run_dir).get("wall_s")
                    r.status, r.error = "skipped", None
                    r.wall_s = float(wall) if isinstance(wall, int | float) else None

    def interrupt(self) -> None:
        for r in self.results:
            if r.status in ("running", "pending"):
                r.status = "interrupted"
        self.write()
        self.bar.close()


def _sigterm_as_interrupt() -> Any:
    """SIGTERM (a job scheduler's stop) ends the grid like Ctrl-C: statuses are saved and the
    interrupted runs resume from their checkpoints next time. Returns the old handler."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    return signal.signal(signal.SIGTERM, handler)


def longest_first(tasks: list[list[RunResult]], cost: Callable[[Any], float]) -> list:
    """``tasks`` ordered by their summed ``cost`` of each run's config, longest first (ties in
    grid order): the order in which ``Estimate.wall_seconds`` schedules them."""
    seconds = [sum(cost(r.spec.config) for r in task if r.spec is not None) for task in tasks]
    order = sorted(range(len(tasks)), key=lambda i: -seconds[i])
    return [tasks[i] for i in order]


def run_grid(
    runs: Iterable[RunSpec | tuple[Any, str | Path]],
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    summary: str | Path | None = None,
    population: int = POPULATION,
    cost: Callable[[Any], float] | None = None,
) -> GridResult:
    """Run every run of the grid (see the module docstring); returns each run's outcome.
    The seeds of a cell train together, ``population`` at most per task (1: each alone).
    ``cost(config)``, a run's expected seconds (e.g. ``Estimate.run_cost``), hands the tasks
    out longest first, so that a long one does not start last and set the span alone; without
    it they go in grid order."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if not isinstance(population, int) or isinstance(population, bool) or population < 1:
        raise ValueError(f"population must be an integer >= 1, got {population!r}")
    if address is not None and backend != "ray":
        raise ValueError("--address is for the ray backend only")
    if backend == "ray":
        _import_ray()  # a clear error before anything starts
    specs = as_specs(runs)
    if not specs:
        raise ValueError("the grid has no runs (check the experiments, methods and seeds)")
    workers = workers or os.cpu_count() or 1
    path = Path(summary) if summary else _common_root(specs) / SUMMARY
    tracker = _Tracker(specs, path, backend, workers, progress)
    previous = _sigterm_as_interrupt()
    try:
        if tracker.todo:
            tasks = tasks_of(tracker.todo, population)
            if cost is not None:
                tasks = longest_first(tasks, cost)
            if backend == "local":
                _run_local(tracker, tasks, workers)
            else:
                _run_ray(tracker, tasks, workers, address)
    except BaseException:
        tracker.interrupt()
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    tracker.bar.close()
    tracker.settle()
    tracker.write()
    return GridResult(tracker.results, path, time.perf_counter() - tracker.t0)


def _run_local(tracker: _Tracker, tasks: list[list[RunResult]], workers: int) -> None:
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    queue = list(tasks)
    retried: set[str] = set()
    while queue:
        pool = worker_pool(min(workers, len(queue)), watch_parent=True)
        broken = False
        inflight: dict[Any, list[RunResult]] = {}
        try:
            while queue or inflight:
                while queue and len(inflight) < workers:
                    task = queue.pop(0)
                    configs = [r.spec.config for r in task if r.spec is not None]
                    fut = pool.submit(run_task, configs, str(task[0].spec.out))  # type: ignore[union-attr]
                    inflight[fut] = task
                    for r in task:
                        tracker.set(r, "running")
                ready, _ = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in ready:
                    task = inflight.pop(fut)
                    try:
                        outcomes = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        inflight[fut] = task
                        continue
                    for r, (status, wall, error) in zip(task, outcomes, strict=True):
                        tracker.set(r, status, wall, error)
                if broken:
                    break
        except BaseException:
            # stop the workers now (their runs resume from the last checkpoint), else the
            # interpreter would wait at exit for the runs in flight to end
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=not broken, cancel_futures=True)
        if broken:
            # a worker died (killed, out of memory, segfault): the pool cannot tell which task
            # did it, so every task in flight gets one more try in a fresh pool
            for task in inflight.values():
                if task[0].key in retried:
                    msg = "worker process died (killed, out of memory or crashed)"
                    for r in task:
                        if r.spec is not None and finished(r.run_dir, r.spec.config):
                            tracker.set(r, "done")
                            continue
                        r.run_dir.mkdir(parents=True, exist_ok=True)
                        (r.run_dir / ERROR).write_text(msg + "\n")
                        tracker.set(r, "failed", None, msg)
                else:
                    retried.add(task[0].key)
                    for r in task:
                        tracker.set(r, "pending")
                    queue.insert(0, task)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as err:
        raise ValueError(
            "the ray backend needs Ray: pip install 'betrans[ray]' (or 'ray>=2.40'); "
            "or use --backend local"
        ) from err
    return ray


def _run_ray(
    tracker: _Tracker, tasks: list[list[RunResult]], workers: int, address: str | None
) -> None:
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        if address is None:
            ray.init(
                num_cpus=workers,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
                object_store_memory=100 * 1024**2,
            )
        else:
            ray.init(address=address, log_to_driver=False)
        started = True
    refs: dict[Any, list[RunResult]] = {}
    try:
        remote = ray.remote(num_cpus=1, max_retries=1)(run_task)
        for task in tasks:
            configs = [r.spec.config for r in task if r.spec is not None]
            # a population on a GPU asks Ray for one
            gpus = 1 if str(getattr(configs[0], "device", "cpu")).startswith("cuda") else 0
            ref = remote.options(num_gpus=gpus).remote(configs, str(task[0].spec.out))  # type: ignore[union-attr]
            refs[ref] = task
        cpus = int(ray.cluster_resources().get("CPU", workers))
        order = list(refs.values())
        for task in order[:cpus]:
            for r in task:
                tracker.set(r, "running")
        nxt = cpus
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                task = refs.pop(ref)
                try:
                    outcomes = ray.get(ref)
                except Exception as err:  # the task's worker died, or a Ray error
                    error = f"{type(err).__name__}: {err}".strip().splitlines()[0]
                    outcomes = [("failed", None, error)] * len(task)
                for r, (status, wall, error) in zip(task, outcomes, strict=True):
                    if r.status != "running":
                        tracker.set(r, "running")
                    tracker.set(r, status, wall, error)
                # Ray schedules freely: show the next submitted task as running
                while nxt < len(order) and order[nxt][0].status != "pending":
                    nxt += 1
                if nxt < len(order):
                    for r in order[nxt]:
                        tracker.set(r, "running")
                    nxt += 1
    except BaseException:
        for ref in list(refs):
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
