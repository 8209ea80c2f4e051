"""The run folder: its layout, atomic writes, the DONE marker, the config check and the lock.

One run (``betrans.training.train``) writes one folder ``<out>/<preset>-<method>-s<seed>``:

    config.json     everything needed to rerun it (library version included)
    metrics.csv     one row per evaluation on held-out humans
    returns.npz     per-episode held-out returns of every evaluation (for statistics)
    tb/             TensorBoard events
    checkpoint.pt   the whole training state, written atomically at every evaluation; only
                    tensors and plain values (loaded with ``weights_only=True``: loading
                    it runs no code from the file)
    DONE            written last: the run is complete and is never recomputed; it holds the
                    final metrics row, where, when and by what command the run was made
                    (``made``: betrans.provenance) and the sha256 of config.json, metrics.csv and
                    returns.npz as they were when the run finished (``SEALED``): the
                    analysis leaves out a run whose files no longer match (``check_digest``)
    error.txt       the traceback of a grid run that failed (``betrans.experiments.grid``)
    probe.json      what the latent knows: a linear probe of the next target (written by
                    the report, ``betrans.analysis.probe``; recomputed when stale)
    .lock           held (``flock``) by the one process training the run; holds its pid

``export_results`` copies what the analysis reads (config, metrics, returns, probe, DONE) of
every complete run into another folder: the results to keep or commit, without checkpoints;
the files as they are, so DONE's digest holds in the copy.

Every file but ``tb/`` is written atomically (a temporary ``.<name>.tmp<pid>`` then a rename),
so a reader sees the old or the new file, never half of one. A write that fails removes its
temporary file and names the file it was writing; one a killed writer left behind is never
read, and is removed by the next writer of the folder (a resumed run, the next export). This
module imports no torch: the analysis and the grid's parent process read run folders
through it.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from betrans import partners
from betrans.envs.config import move_human_settings

CONFIG = "config.json"
METRICS = "metrics.csv"
RETURNS = "returns.npz"
TB = "tb"
CHECKPOINT = "checkpoint.pt"
DONE = "DONE"
ERROR = "error.txt"
LOCK = ".lock"
PROBE = "probe.json"  # the latent probe (betrans.analysis.probe), made at report time
#: a probe on another number of held-out humans than the default: probe-<humans>.json
PROBE_OTHER = re.compile(r"probe-[0-9]+\.json")


def probe_other(humans: int) -> str:
    """The file name of a probe on ``humans`` held-out humans beside probe.json (it matches
    ``PROBE_OTHER``)."""
    return f"probe-{int(humans)}.json"


#: the files whose sha256 DONE records (``DIGEST``): what the run's numbers are and what it
#: was; not probe.json, which ``betrans probe`` and the report write after the run finished
SEALED = (CONFIG, METRICS, RETURNS)
DIGEST = "sha256"  # DONE's key of the digests: {file name: hex sha256}
MADE = "made"  # DONE's key of where, when and by what the run was made (betrans.provenance)

_TEMP = re.compile(r"^\..+\.tmp\d+$")  # atomic_write_bytes's temporary files


class RunFolderError(ValueError):
    """A run folder that cannot be used as asked: a garbled file, another run's config."""


class RunLockedError(RunFolderError):
    """Another process is training in this run folder."""


class CheckpointError(RunFolderError):
    """A checkpoint.pt that cannot be loaded (truncated, garbage, unsafe, another run's)."""


def run_dir_for(cfg: Any, out: Path | str) -> Path:
    """The folder of ``cfg``'s run (a ``TrainConfig``) below ``out``."""
    return Path(out) / cfg.run_name()


def is_complete(run_dir: Path) -> bool:
    return (run_dir / DONE).exists()


# ---------------------------------------------------------------------------- atomic files
def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old or the new file, never half.
    On any failure (a full disk, a file-size limit, an interrupt) the temporary file is
    removed, and an ``OSError`` is raised again naming ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        if isinstance(err, OSError):
            raise _naming(err, path) from err
        raise


def _naming(err: OSError, path: Path) -> OSError:
    """``err`` about ``path`` (``filename`` set: the CLI's one line names the file)."""
    why = err.strerror or str(err) or type(err).__name__
    if err.errno is None:
        return OSError(f"cannot write {path}: {why}")
    return OSError(err.errno, why, str(path))


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_metrics_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


#: what ``export_results`` keeps of a complete run: all the analysis reads, no checkpoint
#: (with every probe file, ``probe_files``)
RESULTS = (CONFIG, METRICS, RETURNS)


def probe_files(run_dir: Path) -> list[Path]:
    """The run's probe files: probe.json and each probe-<humans>.json (``PROBE_OTHER``)."""
    if not run_dir.is_dir():
        return []
    return sorted(p for p in run_dir.iterdir() if p.name == PROBE or PROBE_OTHER.fullmatch(p.name))


def export_results(src: Path | str, dest: Path | str) -> list[Path]:
    """Copy the results of every complete run below ``src`` into the same place below
    ``dest``: its config, metrics, returns and probe (a few KB a run, against the tens of MB
    of its checkpoint), DONE last. ``betrans report DEST`` reads them as it reads ``src``
    (without the figures that replay a robot), and a grid whose ``--out`` holds them skips
    those runs. Returns the run folders written; a run already there is rewritten."""
    src, dest = Path(src), Path(dest)
    if not src.is_dir():
        raise ValueError(f"no such folder: {src}")
    if dest.resolve() == src.resolve() or src.resolve() in dest.resolve().parents:
        raise ValueError(f"the export folder {dest} must lie outside {src}")
    written = []
    for done in sorted(src.rglob(DONE)):
        run = done.parent
        if not (run / CONFIG).is_file():
            continue
        out = dest / run.relative_to(src)
        out.mkdir(parents=True, exist_ok=True)
        remove_dead_temps(out)  # an export killed mid-way left them
        (out / DONE).unlink(missing_ok=True)  # complete again only once every file is in
        for path in [*(run / name for name in RESULTS), *probe_files(run)]:
            if path.is_file():
                atomic_write_bytes(out / path.name, path.read_bytes())
        atomic_write_bytes(out / DONE, done.read_bytes())
        written.append(out)
    return written


def remove_stale_temps(run_dir: Path) -> list[Path]:
    """Delete the temporary files that killed writers left behind (call with the lock held:
    then no other process is writing here). Returns what was removed."""
    stale = [p for p in run_dir.iterdir() if _TEMP.match(p.name) and p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def remove_dead_temps(folder: Path) -> list[Path]:
    """Delete the temporary files in ``folder`` whose writer is not running any more (a
    killed one's; this process's own too): those of another live process are left alone
    (readers never read them). Returns what was removed."""
    stale = []
    for p in folder.iterdir():
        if not (_TEMP.match(p.name) and p.is_file()):
            continue
        pid = int(p.name.rsplit(".tmp", 1)[1])
        if pid == os.getpid() or not _alive(pid):
            p.unlink(missing_ok=True)
            stale.append(p)
    return stale


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except PermissionError:  # another user's process
        return True
    except (ProcessLookupError, OverflowError):  # none by that pid; no pid at all
        return False
    return True


def set_aside_checkpoint(run_dir: Path) -> Path:
    """Start an unfinished run over (call with the lock held): move its checkpoint.pt aside
    to ``checkpoint.pt.corrupt-<UTC time>`` and delete the results written with it
    (metrics.csv, returns.npz, tb/), so that nothing of the old run mixes in. Returns the
    checkpoint's new path."""
    import shutil
    import time

    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    aside = run_dir / f"{CHECKPOINT}.corrupt-{stamp}"
    n = 1
    while aside.exists():
        n += 1
        aside = run_dir / f"{CHECKPOINT}.corrupt-{stamp}-{n}"
    os.replace(run_dir / CHECKPOINT, aside)
    for path in [run_dir / METRICS, run_dir / RETURNS, *probe_files(run_dir)]:
        path.unlink(missing_ok=True)
    shutil.rmtree(run_dir / TB, ignore_errors=True)
    return aside


def discard_unstarted(run_dir: Path, made: bool) -> None:
    """Undo a run that failed before its first checkpoint (call with the lock held, for a
    folder that held no config.json before): delete the config.json, results and tb/ it
    wrote, so that another config may train there, and, if this process ``made`` the folder,
    the folder too (its lock last)."""
    import shutil

    for path in probe_files(run_dir):
        path.unlink(missing_ok=True)
    for name in (DONE, METRICS, RETURNS, CONFIG):
        (run_dir / name).unlink(missing_ok=True)
    shutil.rmtree(run_dir / TB, ignore_errors=True)
    remove_stale_temps(run_dir)
    if made:
        (run_dir / LOCK).unlink(missing_ok=True)  # ``locked`` retries a lock file unlinked so
        try:
            run_dir.rmdir()
        except OSError:  # another process's lock, or files of someone else: left as they are
            pass


# ---------------------------------------------------------------------------- reading
def read_json(path: Path) -> dict[str, Any]:
    """The JSON object in ``path`` (a run folder's config.json, DONE, probe.json); a missing,
    garbled, too deeply nested or non-object file raises ``RunFolderError`` naming it."""
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFolderError(f"{path} is missing") from None
    except RecursionError:
        raise RunFolderError(f"{path} is nested too deeply to be a betrans file") from None
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise RunFolderError(f"{path} is unreadable or not JSON (truncated?): {err}") from None
    if not isinstance(doc, dict):
        raise RunFolderError(f"{path} holds {type(doc).__name__}, not a JSON object")
    return doc


def read_config(run_dir: Path, values_only: bool = False) -> dict[str, Any]:
    """``config.json`` of a run folder; a missing, garbled or malformed one raises
    ``RunFolderError`` naming the file. So does one whose partner is a ``module:Class`` that
    is not trusted (``betrans.partners.check_trusted``: its import would run the module's
    code), unless ``values_only``: the caller only reads or compares the config's values and
    builds nothing from it (no partner, no ``TrainConfig``)."""
    path = run_dir / CONFIG
    doc = read_json(path)
    if not isinstance(doc.get("train"), dict):
        raise RunFolderError(f"{path} has no 'train' object (not a betrans run config)")
    doc = upgrade_config(doc)
    if not values_only:
        try:
            partners.check_trusted(doc["train"].get("partner"), path)
        except ValueError as err:
            raise RunFolderError(str(err)) from None
    return doc


def _version(text: Any) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in str(text).split(".")[:3])
    except ValueError:
        return (0,)


#: TrainConfig fields added in 0.3.0 and what a config without them ran with
_ADDED_0_3 = {"partner": "biased", "partner_options": {}, "pretrain_data": ""}
#: SACConfig fields added in 0.4.0 and what a config without them ran with
_ADDED_SAC_0_4 = {"bf16": False, "latent_init": "default"}
#: TrainConfig fields added in 0.5.0 and what a config without them ran with
_ADDED_0_5 = {"device": "cpu"}
#: the latent options whose default changed, with what each method's runs of before that
#: version ran with (and their config.json leaves out when it was the default)
_ADDED_LATENT = (
    (
        (0, 6, 0),
        {
            "betrans": {"dn_inputs": "actions", "pretrain_dn": False, "log_std_init": None},
            "lili": {"decoder_clock": False},
            "rnn-lili": {"decoder_clock": False},
        },
    ),
    ((0, 8, 0), {"betrans": {"dn_forecast": "state"}}),
)


def upgrade_config(doc: dict[str, Any]) -> dict[str, Any]:
    """A config written by an older betrans in the current layout, with the settings it ran
    under made explicit: before 0.2.0 the simulated human did not drift (``env.drift``
    false); before 0.3.0 the human's settings (population, lf_episodes, stochastic, drift)
    were in ``env`` and the partner was always the simulated human: they move to
    ``partner_options`` of partner ``biased``; before 0.4.0 SAC's matmuls were float32 and
    its networks drawn over the whole input (``sac.bf16`` false, ``sac.latent_init``
    "default"); before 0.5.0 every run computed on the CPU (``device`` "cpu"); before 0.6.0
    BeTrans's dynamics network read the future actions and no clock, pre-training did not
    train the latent and its log-std head had PyTorch's init, and LILI's decoder read no
    clock; before 0.8.0 BeTrans's J_sr scored the next states alone (``dn_forecast``
    "state"): ``_ADDED_LATENT``."""
    train = doc["train"]
    written_by = _version(doc.get("betrans_version"))
    for version, by_method in _ADDED_LATENT:
        added_latent = by_method.get(train.get("method"), {})
        latent = train.get("latent", {})
        if added_latent and written_by < version:
            if isinstance(latent, dict) and any(k not in latent for k in added_latent):
                train = {**train, "latent": {**added_latent, **latent}}
                doc = {**doc, "train": train}
    if "device" not in train:
        train = {**train, **_ADDED_0_5}
        doc = {**doc, "train": train}
    sac = train.get("sac")
    if _version(doc.get("betrans_version")) < (0, 4, 0) and isinstance(sac, dict):
        added = {k: v for k, v in _ADDED_SAC_0_4.items() if k not in sac}
        if added:
            train = {**train, "sac": {**sac, **added}}
            doc = {**doc, "train": train}
    env = train.get("env")
    if _version(doc.get("betrans_version")) < (0, 2, 0) and isinstance(env, dict):
        if "drift" not in env:
            env = {**env, "drift": False}
            doc = {**doc, "train": {**train, "env": env}}
            train = doc["train"]
    if "partner" not in train:
        train = {**train, **{k: v for k, v in _ADDED_0_3.items() if k not in train}}
        if isinstance(env, dict) and isinstance(train["partner_options"], dict):
            train["env"], train["partner_options"] = move_human_settings(
                env, train["partner_options"]
            )
        doc = {**doc, "train": train}
    return doc


def read_done(run_dir: Path) -> dict[str, Any]:
    """The final metrics row that ``DONE`` records (with its ``DIGEST``, if any); a garbled
    one raises ``RunFolderError``."""
    return read_json(run_dir / DONE)


def file_sha256(path: Path) -> str:
    """The sha256 of a file's bytes, in hex."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def digest_of(run_dir: Path) -> dict[str, str]:
    """The sha256 of each ``SEALED`` file of ``run_dir`` (an ``OSError`` naming a missing
    one)."""
    return {name: file_sha256(run_dir / name) for name in SEALED}


def write_done(run_dir: Path, final: dict[str, Any], made: dict[str, Any] | None = None) -> None:
    """Mark a run finished (its last file): ``DONE`` holds its last evaluation ``final``,
    the ``made`` record (``betrans.provenance.made``: date, commit, command, machine) if
    given, and the digest of its config and results as they are now."""
    record = {**final, **({MADE: made} if made is not None else {}), DIGEST: digest_of(run_dir)}
    atomic_write_text(run_dir / DONE, json.dumps(record, indent=2))


def check_digest(run_dir: Path, done: dict[str, Any]) -> bool:
    """Raise ``RunFolderError`` unless the ``SEALED`` files of ``run_dir`` are the ones its
    DONE (``done``, read) recorded: a file edited, replaced or removed since the run
    finished. Returns False for a DONE without a digest (written before betrans recorded
    one: nothing to check; ``seal`` adds it), True for a digest that matches."""
    recorded = done.get(DIGEST)
    if recorded is None:
        return False
    path = run_dir / DONE
    if not isinstance(recorded, dict) or set(recorded) != set(SEALED):
        raise RunFolderError(f"{path}: its {DIGEST!r} does not name {', '.join(SEALED)}")
    for name in SEALED:
        try:
            now = file_sha256(run_dir / name)
        except OSError:
            now = None
        if now != recorded[name]:
            what = "is missing" if now is None else "differs from the file the run finished with"
            raise RunFolderError(
                f"{run_dir / name} {what} (sha256 recorded in {DONE}): edited or replaced "
                "after the run finished; rerun it into another folder"
            )
    return True


def seal(run_dir: Path) -> bool:
    """Record the digest of its files in the DONE of a finished run that has none (one
    finished before betrans recorded digests), so that a later edit of its config or
    results is caught. Check the run first (``betrans.analysis.runs.load_run``): a digest
    vouches for the files as they are. Returns False if DONE has a digest already (it is
    checked, not replaced: ``RunFolderError`` if it does not match)."""
    done = read_done(run_dir)
    if check_digest(run_dir, done):
        return False
    write_done(run_dir, done)
    return True


def as_json(train: dict[str, Any]) -> dict[str, Any]:
    """A config dict as ``config.json`` stores and reads it back (tuples as lists, ...)."""
    return json.loads(json.dumps(train, default=str))


def config_key(train: dict[str, Any]) -> str:
    """A canonical string of a config dict: two runs with the same key are the same run."""
    return json.dumps(train, sort_keys=True, default=str)


def short_digest(doc: Any) -> str:
    """16 hex digits of the sha256 of ``config_key(doc)``: what a cached result (a probe, a
    transfer score) was computed from, to tell when it is stale."""
    return hashlib.sha256(config_key(doc).encode()).hexdigest()[:16]


def cell_key(train: dict[str, Any]) -> str:
    """``config_key`` of a config dict without its seed: the seeds of one cell share it."""
    return config_key({k: v for k, v in train.items() if k != "seed"})


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{k}.{d}" for d in _differences(a, b)]
        elif a != b:
            out.append(f"{k}: {a!r} -> {b!r}" if k in old and k in new else k)
    return out


def steps_done(run_dir: Path) -> int:
    """The env step a run folder resumes (or runs on) from: its last evaluation, where its
    checkpoint was written; 0 without a checkpoint or a readable metrics.csv."""
    if not (run_dir / CHECKPOINT).exists():
        return 0
    try:
        with open(run_dir / METRICS, newline="") as f:
            last = list(csv.DictReader(f))[-1]
        return max(0, int(float(last["env_step"])))
    except (OSError, IndexError, KeyError, ValueError, csv.Error):
        return 0


def runs_on(old: dict[str, Any], new: dict[str, Any]) -> bool:
    """Whether the config ``new`` is the run ``old`` trained for longer: the same config but
    a larger ``steps``. Nothing in a run depends on its budget but where it stops, so such a
    run continues from its checkpoint and its first ``old["steps"]`` steps stay as they were
    (the same numbers as a run started at the larger budget)."""
    a, b = dict(old), as_json(new)
    more = isinstance(a.get("steps"), int) and isinstance(b.get("steps"), int)
    if not more or b["steps"] <= a["steps"]:
        return False
    a.pop("steps"), b.pop("steps")
    return not _differences(a, b)


def check_run(run_dir: Path, train: dict[str, Any]) -> bool:
    """Whether ``run_dir`` holds a finished run of the config ``train`` (a
    ``TrainConfig.to_dict()``): False when there is no run yet, it is unfinished, or it is to
    run on to a larger ``steps`` (``runs_on``; ``training.open_run`` then continues it).
    Raises ``RunFolderError`` if it holds another config, or a garbled config.json or DONE,
    or a finished run to run on without the checkpoint to continue from."""
    if not (run_dir / CONFIG).exists() and not is_complete(run_dir):
        return False
    old = read_config(run_dir, values_only=True)["train"]
    if runs_on(old, train):
        if is_complete(run_dir) and not (run_dir / CHECKPOINT).exists():
            raise RunFolderError(
                f"{run_dir} holds a run finished at steps={old['steps']} without its "
                f"{CHECKPOINT}, so it cannot run on to steps={train['steps']}; choose another "
                "--out (or keep its steps)"
            )
        return False
    diff = _differences(old, as_json(train))
    if diff:
        shown = "; ".join(f.split(": ")[0] if len(f) > 80 else f for f in diff[:4])
        more = f" and {len(diff) - 4} more" if len(diff) > 4 else ""
        state = "a finished" if is_complete(run_dir) else "an unfinished"
        raise RunFolderError(
            f"{run_dir} holds {state} run with a different config ({shown}{more}); choose "
            "another --out or delete the folder"
        )
    if not is_complete(run_dir):
        return False
    read_done(run_dir)
    return True


# ---------------------------------------------------------------------------- the lock
@contextmanager
def locked(run_dir: Path) -> Iterator[None]:
    """Hold the run folder's exclusive lock (``<run>/.lock``, with this process's pid) for the
    ``with`` block; raise ``RunLockedError`` naming the holder's pid if another process has it.
    The kernel releases the lock when its holder exits, however it exits."""
    import fcntl

    path = run_dir / LOCK
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunLockedError(
                f"{run_dir} is being trained by another process (pid {holder}); wait for it "
                f"to end or stop it (its lock: {path})"
            ) from None
        except BaseException:
            os.close(fd)
            raise
        try:  # the lock file still the one at ``path`` (``discard_unstarted`` removes it)
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        pid = f"{os.getpid()}\n".encode()
        os.pwrite(fd, pid, 0)
        os.ftruncate(fd, len(pid))
        try:
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
