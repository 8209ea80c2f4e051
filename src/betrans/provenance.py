"""Where, when and by what a run was made: the ``made`` record its DONE keeps.

A result carries its date, the commit of the code that trained it, the command and the
machine. ``made()`` gathers them when a run finishes (``rundir.write_done``):

    finished    UTC time, to the second
    betrans     the library's version
    commit      the git commit of betrans's source as this process imported it (read when
                this module is first imported, which training does before it starts: a
                later commit does not change what a running grid's workers run), with
                ``+dirty`` when the package's files differed from it; null outside a git
                checkout (an installed wheel: the version says it then)
    command     the betrans command line that made it (``BETRANS_COMMAND``, set by the CLI
                and inherited by grid workers); null when training was called from Python
    machine     the CPU's model name, its logical cores, the speed-setting instruction sets
                it has (AVX2, AVX-512, AMX: machines of one model name differ by them), and
                the 1-minute load average at the finish (what else shared the cores)
    torch, python  their versions

Nothing here imports torch at module level: the analysis reads run folders without it.
"""

from __future__ import annotations

import os
import platform
import shlex
import subprocess
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime
from functools import cache
from pathlib import Path
from typing import Any

#: the environment variable that carries the command line to the processes it starts
COMMAND_ENV = "BETRANS_COMMAND"

_SOURCE = Path(__file__).resolve().parent  # the betrans package's folder


@contextmanager
def command(argv: Sequence[str]) -> Iterator[None]:
    """Within it, runs record ``betrans ARGV...`` as the command that made them (restored
    after: a test that calls the CLI twice records each call)."""
    before = os.environ.get(COMMAND_ENV)
    os.environ[COMMAND_ENV] = shlex.join(["betrans", *argv])
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(COMMAND_ENV, None)
        else:
            os.environ[COMMAND_ENV] = before


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(_SOURCE), *args],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def source_commit() -> str | None:
    """The commit of the git checkout betrans runs from (``+dirty`` if its package files
    differ from it), or None outside one."""
    head = _git("rev-parse", "HEAD")
    if not head:
        return None
    changed = _git("status", "--porcelain", "--untracked-files=no", "--", ".")
    return head + ("+dirty" if changed else "")


#: the instruction sets that set torch's CPU speed, by their /proc/cpuinfo flag
ISA = {"avx2": "AVX2", "avx512f": "AVX-512", "amx_tile": "AMX"}


@cache
def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of ``/proc/cpuinfo`` (empty where there is none)."""
    fields: dict[str, str] = {}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return fields
    for line in text.splitlines():
        if not line.strip():
            break
        key, _, value = line.partition(":")
        fields[key.strip()] = value.strip()
    return fields


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else what ``platform`` says)."""
    name = _cpuinfo().get("model name")
    return name or platform.processor() or platform.machine() or "unknown"


def cpu_isa() -> list[str]:
    """Which of ``ISA`` the CPU has (empty where ``/proc/cpuinfo`` does not say)."""
    flags = set(_cpuinfo().get("flags", "").split())
    return [name for flag, name in ISA.items() if flag in flags]


#: the commit of the source this process imported (``source_commit`` at import)
IMPORTED_COMMIT = source_commit()


def made() -> dict[str, Any]:
    """The ``made`` record of a run finishing now (see the module's text)."""
    from betrans import __version__

    try:
        import torch

        torch_version = str(torch.__version__)
    except ImportError:  # pragma: no cover - betrans trains with torch
        torch_version = None
    try:
        load = round(os.getloadavg()[0], 2)
    except OSError:  # pragma: no cover - no load average on this OS
        load = None
    return {
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "betrans": __version__,
        "commit": IMPORTED_COMMIT,
        "command": os.environ.get(COMMAND_ENV),
        "machine": {
            "cpu": cpu_model(),
            "isa": cpu_isa(),
            "cores": os.cpu_count(),
            "load_1min": load,
        },
        "torch": torch_version,
        "python": platform.python_version(),
    }
