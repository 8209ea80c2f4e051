"""Shared test settings and fixtures.

Hypothesis runs derandomized (same examples every run, no database). Each pytest-xdist worker
uses one torch thread, so the two workers on a 2-core machine do not oversubscribe it.

The tests under tests/learning/ train robots for minutes and check what they learn; they are
marked ``learning`` here, which the default run leaves out (``make test-learning`` runs
them). The tiny run's configuration (seconds to train) is ``betrans.testing.tiny``, shared
with the benchmarks; the fixtures below hand it to a test.
"""

import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

# The tests' folders (tmp_path) in memory where the machine has room there: the suite's runs
# write, fsync and rename a few thousand small files, ~7 ms each on a virtual disk that other
# work keeps busy and ~0.04 ms on tmpfs (on an idle disk the suite takes as long either way).
# pyproject's tmp_path_retention_policy removes a passed test's folder at once, so
# what stays in memory is what the tests in flight hold (and a failed test's, to inspect).
# Set PYTEST_DEBUG_TEMPROOT (or --basetemp) to put them elsewhere.
SHM, SHM_FREE = Path("/dev/shm"), 8 << 30


def _room_in(path: Path) -> bool:
    try:
        st = os.statvfs(path)
    except OSError:
        return False
    return os.access(path, os.W_OK) and st.f_bavail * st.f_frsize >= SHM_FREE


if "PYTEST_DEBUG_TEMPROOT" not in os.environ and _room_in(SHM):
    os.environ["PYTEST_DEBUG_TEMPROOT"] = str(SHM)

import pytest  # noqa: E402
import torch  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

from betrans import testing  # noqa: E402
from betrans.training import Trainer  # noqa: E402

torch.set_num_threads(1)

settings.register_profile(
    "betrans",
    derandomize=True,
    database=None,
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("betrans")

LEARNING = Path(__file__).parent / "learning"

# The modules that take longest, longest first: pytest-xdist hands a worker one module at a
# time in collection order, so these go out first and the short ones fill in at the end (a
# long module handed out last would keep one core busy while the other waits).
LONGEST_FIRST = (
    "test_probe.py",
    "test_populations.py",
    "test_grid.py",
    "test_analysis.py",
    "test_betrans.py",
    "test_checkpoint.py",
    "test_training.py",
    "test_rundir.py",
)


def pytest_collection_modifyitems(items):
    for item in items:
        if LEARNING in Path(item.path).parents:
            item.add_marker(pytest.mark.learning)
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(Path(item.path).name, len(rank)))  # stable


@pytest.fixture(scope="session")
def tiny():
    """``tiny(**changes)``: the tiny Oracle run's TrainConfig (``betrans.testing.tiny``)."""
    return testing.tiny


@pytest.fixture(scope="session")
def tiny_argv() -> tuple[str, ...]:
    """The tiny run on the command line: ``main([*tiny_argv, "--out", DIR])``."""
    return tuple(testing.TINY_ARGV)


@pytest.fixture
def crash_at_checkpoint(monkeypatch):
    """``crash_at_checkpoint(n, patch=monkeypatch)``: make the n-th checkpoint of the next
    train() the last thing it does (a KeyboardInterrupt right after it, as a kill would);
    returns the original ``Trainer.save_checkpoint``."""

    def crash(n: int, patch=monkeypatch):
        original = Trainer.save_checkpoint
        calls = {"n": 0}

        def save(self):
            original(self)
            calls["n"] += 1
            if calls["n"] == n:
                raise KeyboardInterrupt

        patch.setattr(Trainer, "save_checkpoint", save)
        return original

    return crash
