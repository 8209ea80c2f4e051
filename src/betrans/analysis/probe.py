"""What each latent knows: a linear probe of the human's next target on held-out humans.

For a run of a latent method (latent ``dim > 0``), ``probe_run`` plays the run's trained
greedy robot on held-out humans (``humans`` vector envs x ``episodes`` episodes, reset with
``SEED``, distinct from the training evaluation's seed) and records, per step, the latent its
source gives and the latent the same source *as initialised* (``build_robot`` with the run's
config: same seed, no training) gives on the identical observation/action history. A
multinomial logistic regression on the latent alone is fit on half of the sessions and
scored on the other half, beside two baselines: the untrained encoder (same probe) and the
rule "the previous pass's target". A k-nearest-neighbour probe on the same split (trained and
untrained) reads what is there but not linearly separable: a latent that holds the target
row as one number is read only partly by the linear probe (its L2 penalty keeps it from
cutting the line into K intervals: 0.50 for 15 rows, chance 0.08, in the tests) and fully by
kNN.
The result is written to ``probe.json`` in the run folder
(and reused while its config, the probe's settings and the checkpoint probed are unchanged).

Label (``next target``) of the step whose observation is at time t of an episode: the
target of the first arrival at the robot's column after t (the pass whose arrival is still
ahead). It is the partner's target in effect at t (``info["target"]``), which changes only
at choice moments: t = 1 of every episode, and in the ``pass`` mode (changing preset) at
every arrival, where the new target is chosen in the same step. Steps at t = 0 are left
out: there the human has not chosen yet (the target does not exist, even in the ground
truth); the ``start`` steps t = 1..N ask the same question with the same information.

Phases (disjoint; from the clock and whether the episode's last arrival was a hit, both of
which the robot can tell from what it saw):

- ``incoming``: the ball flies towards the robot (observed vx < 0). Its row and velocity
  reveal the target: never scored.
- ``start``: t = 1..N, the human holds the episode's first ball: the state shows nothing of
  the target (the ball at the centre row), in every preset; only the history can tell.
- ``return``: after a hit, the ball flies back to the human (the arrival step included).
- ``miss``: after a miss, the human holds a new ball (the arrival step included).
- ``hit``: the last step before the human hits (after the first pass; the first one is in
  ``start``): the ball is at the human, the next observation shows the target's direction.

In the ``episode`` mode (fixed, noisy, long-history presets) the target of an episode does
not change after its first pass, and the ball's row shows it after a hit (``return`` and
``hit`` after a hit: the state alone decodes it there); only ``start`` (and partly ``miss``)
tests the history. In the ``pass`` mode (changing) the target is new after every arrival
and the state never shows it before the serve. ``all`` pools the four scored phases.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from betrans.rundir import CHECKPOINT, PROBE, RunFolderError, atomic_write_text, read_config

SEED = 2_000_029  # held-out humans of the probe (not the eval seed 1_000_003)
# parallel held-out humans, one session each at the default session length: the halves are
# split by session, so more humans (rather than more episodes) cover more targets in each half
HUMANS = 32
EPISODES = 5  # episodes per human
ITERS = 200  # LBFGS iterations of the probe
KNN = 15  # neighbours of the nonlinear probe
L2 = 1e-3  # weight decay of the probe (on standardised features)
VERSION = 2  # bump when the definition changes: older probe.json files are recomputed
PHASES = ("start", "return", "hit", "miss")  # the scored phases ("incoming" never is)
_CODES = {"incoming": 0, "start": 1, "return": 2, "hit": 3, "miss": 4, "unset": 5}


@dataclass
class ProbeData:
    """Scored steps only: latents, labels, phases, sessions and the previous-pass target."""

    z_trained: np.ndarray  # (n, dim)
    z_untrained: np.ndarray  # (n, dim)
    label: np.ndarray  # (n,) next target
    phase: np.ndarray  # (n,) phase names
    session: np.ndarray  # (n,) session id
    previous: np.ndarray  # (n,) target of the latest arrival of the session, -1 if none


# ---------------------------------------------------------------------------- labels
def phases(t: np.ndarray, last_hit: np.ndarray, n: int) -> np.ndarray:
    """Phase codes (``_CODES``) of observations at episode time ``t`` (N = ``n``), given
    whether the latest arrival of the episode was a hit (False before the first)."""
    t = np.asarray(t)
    s = t - (n + 1)
    q = np.mod(s - 1, 2 * n)
    out = np.where(last_hit, _CODES["return"], _CODES["miss"])
    out = np.where((s > 0) & (q == 2 * n - 2), _CODES["hit"], out)
    incoming = (s == 0) | ((s > 0) & ((q == 2 * n - 1) | (q < n - 1)))
    out = np.where(incoming, _CODES["incoming"], out)
    out = np.where(t <= n, _CODES["start"], out)
    return np.where(t == 0, _CODES["unset"], out)


def is_arrival(t: np.ndarray, n: int) -> np.ndarray:
    """Whether the step from time ``t`` to t + 1 ends at an arrival (t + 1 = 2N + 1 + 2Nj)."""
    a = np.asarray(t) + 1 - (2 * n + 1)
    return (a >= 0) & (a % (2 * n) == 0)


def next_targets(target: np.ndarray, arrival: np.ndarray) -> np.ndarray:
    """(steps, envs) in time order -> the target of the first arrival at or after each step
    (-1 where none follows: a cut-off episode)."""
    out = np.full(target.shape, -1, dtype=np.int64)
    cur = np.full(target.shape[1], -1, dtype=np.int64)
    for r in range(len(target) - 1, -1, -1):
        cur = np.where(arrival[r], target[r], cur)
        out[r] = cur
    return out


def previous_targets(target: np.ndarray, arrival: np.ndarray, session: np.ndarray) -> np.ndarray:
    """(steps, envs) -> the target of the latest arrival strictly before each step in the
    same session (-1 at a session's first pass)."""
    out = np.full(target.shape, -1, dtype=np.int64)
    cur = np.full(target.shape[1], -1, dtype=np.int64)
    for r in range(len(target)):
        if r > 0:
            cur = np.where(session[r] != session[r - 1], -1, cur)
        out[r] = cur
        cur = np.where(arrival[r], target[r], cur)
    return out


# ---------------------------------------------------------------------------- collection
def collect(run_dir: Path | str, humans: int = HUMANS, episodes: int = EPISODES,
            seed: int = SEED) -> ProbeData:  # fmt: skip
    """Play the run's trained greedy robot on held-out humans; the untrained source of the
    same run sees the identical history (observations, the trained robot's actions)."""
    import torch

    from betrans.buffers import SequenceBuffer
    from betrans.envs.copass import CoPassVectorEnv
    from betrans.envs.core import OBS_DIM
    from betrans.training import RunPolicy

    trained = RunPolicy(run_dir, trained=True)
    untrained = RunPolicy(run_dir, trained=False)
    env_cfg = trained.cfg.env_config(humans="eval")
    n, steps = env_cfg.travel_steps, env_cfg.episode_steps
    env = CoPassVectorEnv(humans, config=env_cfg)
    obs, info = env.reset(seed=seed)
    everyone = np.ones(humans, dtype=bool)
    encoders = []
    for policy in (trained, untrained):
        buffer = SequenceBuffer(episodes * steps + 1, humans, OBS_DIM)
        buffer.origins(everyone, everyone)
        encoders.append((policy.source, buffer, policy.source.new_context(buffer)))
    rows = episodes * steps
    zs = [np.zeros((rows, humans, trained.source.dim), dtype=np.float32) for _ in encoders]
    t = np.zeros((rows, humans), dtype=np.int64)
    target = np.zeros((rows, humans), dtype=np.int64)
    reward = np.zeros((rows, humans), dtype=np.float32)
    session = np.zeros((rows, humans), dtype=np.int64)
    sess = np.arange(humans, dtype=np.int64)
    n_sessions = humans
    for r in range(rows):
        for i, (source, buffer, ctx) in enumerate(encoders):
            zs[i][r] = source.act(obs, info, buffer, ctx)
        t[r], target[r], session[r] = info["t"], info["target"], sess
        x = torch.from_numpy(np.concatenate([obs, zs[0][r]], axis=1, dtype=np.float32))
        with torch.no_grad():
            action = trained.agent.act(x, greedy=True).numpy()
        next_obs, rew, _, truncated, next_info = env.step(action)
        reward[r] = rew
        done = bool(truncated[0])
        final_obs = next_info["final_obs"] if done else next_obs
        final_target = next_info["final_info"]["target"] if done else next_info["target"]
        new_session = np.asarray(next_info["episode"]) == 0
        for _, buffer, _ in encoders:  # exactly as training's Rollout records a step
            buffer.add(obs, action, rew, final_obs, truncated, info["target"], final_target)
            if done:
                buffer.origins(np.ones_like(new_session), new_session)
        if done and new_session.any():
            k = int(new_session.sum())
            sess = sess.copy()
            sess[new_session] = n_sessions + np.arange(k)
            n_sessions += k
        obs, info = next_obs, next_info
    arrival = is_arrival(t, n)
    # whether the latest arrival of the episode was a hit (False before the first)
    last_hit = np.zeros_like(t, dtype=bool)
    cur = np.zeros(humans, dtype=bool)
    for r in range(rows):
        cur = np.where(t[r] == 0, False, cur)
        last_hit[r] = cur
        cur = np.where(arrival[r], reward[r] > 0, cur)
    label = next_targets(target, arrival)
    previous = previous_targets(target, arrival, session)
    code = phases(t, last_hit, n)
    keep = (code != _CODES["incoming"]) & (code != _CODES["unset"]) & (label >= 0)
    names = np.array(list(_CODES))[code]
    return ProbeData(
        z_trained=zs[0][keep],
        z_untrained=zs[1][keep],
        label=label[keep],
        phase=names[keep],
        session=session[keep],
        previous=previous[keep],
    )


# ---------------------------------------------------------------------------- the probe
def split_sessions(session: np.ndarray, seed: int = 0) -> np.ndarray:
    """Boolean mask of the fit half: half of the distinct sessions (shuffled with ``seed``),
    so that no session has steps in both halves."""
    ids = np.unique(session)
    rng = np.random.default_rng(seed)
    fit_ids = rng.permutation(ids)[: max(1, len(ids) // 2)]
    return np.isin(session, fit_ids)


def _standardised(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x`` as (n, features) float64 scaled to mean 0, std 1 on itself, with that mean and
    std (a constant feature stays 0)."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    mean, std = x.mean(axis=0), x.std(axis=0)
    std = np.where(std > 1e-8, std, 1.0)
    return (x - mean) / std, mean, std


def fit_probe(x: np.ndarray, y: np.ndarray, n_classes: int, iters: int = ITERS,
              l2: float = L2):  # fmt: skip
    """Multinomial logistic regression (full-batch LBFGS, float64) on standardised ``x``;
    returns ``predict(x) -> labels``."""
    import torch

    x, mean, std = _standardised(x)
    xt = torch.from_numpy(x)
    yt = torch.from_numpy(np.asarray(y, dtype=np.int64))
    w = torch.zeros((x.shape[1], n_classes), dtype=torch.float64, requires_grad=True)
    b = torch.zeros(n_classes, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=iters, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(xt @ w + b, yt) + l2 * (w**2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    w_, b_ = w.detach().numpy(), b.detach().numpy()

    def predict(z: np.ndarray) -> np.ndarray:
        z = (np.asarray(z, dtype=np.float64).reshape(len(z), -1) - mean) / std
        return np.argmax(z @ w_ + b_, axis=1)

    return predict


def fit_knn(x: np.ndarray, y: np.ndarray, n_classes: int, k: int = KNN) -> Any:
    """The k-nearest-neighbour probe on standardised ``x`` (Euclidean; the k nearest fit
    points and every one tied with the k-th vote, so a constant latent predicts the fit
    half's majority); returns ``predict(x) -> labels``. Unlike the linear probe it also reads
    a code that is not linearly separable, e.g. the target row as one number."""
    ref, mean, std = _standardised(x)
    labels = np.asarray(y, dtype=np.int64)
    k = max(1, min(k, len(ref)))

    def predict(z: np.ndarray) -> np.ndarray:
        z = (np.asarray(z, dtype=np.float64).reshape(len(z), -1) - mean) / std
        out = np.empty(len(z), dtype=np.int64)
        for i in range(0, len(z), 512):  # (512, n_fit) distances at a time
            d = ((z[i : i + 512, None, :] - ref[None]) ** 2).sum(-1)
            kth = np.partition(d, k - 1, axis=1)[:, k - 1 : k]
            near = d <= kth + 1e-9
            votes = np.stack([(near & (labels == c)).sum(1) for c in range(n_classes)], 1)
            out[i : i + 512] = votes.argmax(1)
        return out

    return predict


def majority(y: np.ndarray) -> int:
    return int(np.bincount(np.asarray(y, dtype=np.int64)).argmax()) if len(y) else 0


def score(data: ProbeData, n_classes: int, split_seed: int = 0) -> dict[str, dict[str, Any]]:
    """Accuracies on the scoring half, per phase and over ``all`` scored phases."""
    fit = split_sessions(data.session, split_seed)
    held = ~fit
    y_fit, y = data.label[fit], data.label[held]
    preds = {}
    for name, z in (("trained", data.z_trained), ("untrained", data.z_untrained)):
        preds[name] = fit_probe(z[fit], y_fit, n_classes)(z[held])
        preds[f"{name}_knn"] = fit_knn(z[fit], y_fit, n_classes)(z[held])
    prev = data.previous[held]
    preds["previous"] = np.where(prev >= 0, prev, majority(y_fit))
    out: dict[str, dict[str, Any]] = {}
    phase = data.phase[held]
    for name in ("all", *PHASES):
        m = np.ones(len(y), dtype=bool) if name == "all" else phase == name
        row: dict[str, Any] = {"n": int(m.sum())}
        for k, p in preds.items():
            row[k] = float(np.mean(p[m] == y[m])) if m.any() else None
        row["chance"] = float(np.bincount(y[m]).max() / m.sum()) if m.any() else None
        # the best a probe can do: a target never seen in the fit half cannot be predicted
        row["ceiling"] = float(np.isin(y[m], y_fit).mean()) if m.any() else None
        out[name] = row
    out["all"]["sessions_fit"] = len(np.unique(data.session[fit]))
    out["all"]["sessions_score"] = len(np.unique(data.session[held]))
    return out


# ---------------------------------------------------------------------------- per run
def _checkpoint_stamp(run_dir: Path) -> list[int] | None:
    try:
        st = (run_dir / CHECKPOINT).stat()
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns]


def _key(train: dict[str, Any], humans: int, episodes: int, seed: int, ckpt: Any) -> str:
    """What a probe.json was computed from: the config, the probe's settings and the very
    checkpoint probed (``ckpt``, its ``_checkpoint_stamp``: a later or restarted checkpoint
    is probed anew)."""
    text = json.dumps(
        {
            "train": train,
            "humans": humans,
            "episodes": episodes,
            "seed": seed,
            "checkpoint": ckpt,
            "v": VERSION,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def latent_dim(run_dir: Path | str) -> int:
    """The latent size of the run's method (0: nothing to probe)."""
    from betrans.training import TrainConfig, build_robot

    cfg = TrainConfig.from_dict(read_config(Path(run_dir))["train"])
    return build_robot(cfg)[0].dim


def read_probe(run_dir: Path | str, humans: int = HUMANS, episodes: int = EPISODES,
               seed: int = SEED) -> dict[str, Any] | None:  # fmt: skip
    """The run's probe.json if it is there, readable and up to date, else None. In a folder
    without its checkpoint (results exported by ``rundir.export_results``) it is up to date
    when it was made from the same config and probe settings, with the checkpoint it names."""
    run_dir = Path(run_dir)
    try:
        result = json.loads((run_dir / PROBE).read_text())
        train = read_config(run_dir)["train"]
    except (OSError, ValueError, KeyError):
        return None
    if not isinstance(result, dict):
        return None
    ckpt = _checkpoint_stamp(run_dir) or result.get("checkpoint")
    if ckpt is None:
        return None
    keys = {_key(train, humans, episodes, seed, ckpt)}
    if train.get("device") == "cpu":  # the key of a probe.json written before 0.5.0
        older = {k: v for k, v in train.items() if k != "device"}
        keys.add(_key(older, humans, episodes, seed, ckpt))
    return result if result.get("key") in keys else None


def probe_run(run_dir: Path | str, humans: int = HUMANS, episodes: int = EPISODES,
              seed: int = SEED, force: bool = False) -> dict[str, Any]:  # fmt: skip
    """Probe a complete run (see the module docstring); write and return its probe.json.
    A fresh probe.json (same config, same probe settings) is returned as it is unless
    ``force``. ``ValueError`` for a method without a latent."""
    run_dir = Path(run_dir)
    if not force and (cached := read_probe(run_dir, humans, episodes, seed)) is not None:
        return cached
    train = read_config(run_dir)["train"]
    if latent_dim(run_dir) == 0:
        raise ValueError(f"{run_dir}: method {train['method']!r} has no latent to probe")
    for name, v in (("humans", humans), ("episodes", episodes)):
        if isinstance(v, bool) or not isinstance(v, int) or v < (2 if name == "humans" else 1):
            raise ValueError(f"probe {name} must be an int >= {2 if name == 'humans' else 1}")
    t0 = time.perf_counter()
    stamp = _checkpoint_stamp(run_dir)  # before the robot is loaded: what it is keyed to
    data = collect(run_dir, humans, episodes, seed)
    if _checkpoint_stamp(run_dir) != stamp:
        raise RunFolderError(
            f"{run_dir}: its checkpoint changed while it was probed (a grid is training it "
            "on): probe it again once the run is done"
        )
    result = {
        "key": _key(train, humans, episodes, seed, stamp),
        "checkpoint": stamp,
        "method": train["method"],
        "experiment": train.get("experiment", ""),
        "seed": train["seed"],
        "steps": train["steps"],
        "dim": int(data.z_trained.shape[1]),
        "humans": humans,
        "episodes": episodes,
        "probe_seed": seed,
        "scores": score(data, int(train["n_targets"])),
    }
    result["seconds"] = round(time.perf_counter() - t0, 3)
    atomic_write_text(run_dir / PROBE, json.dumps(result, indent=2))
    return result


COLUMNS = ("trained", "untrained", "trained_knn", "untrained_knn", "previous", "chance", "ceiling")


def format_table(results: dict[str, dict[str, Any]]) -> str:
    """A markdown table of probe results, one row per name (e.g. a run folder)."""

    def f(v: Any) -> str:
        return "-" if v is None else f"{v:.3f}"

    lines = [
        "| run | method | phase | steps scored | trained | untrained | trained (kNN) "
        "| untrained (kNN) | previous target | chance | ceiling |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        for phase in ("all", *PHASES):
            s = r["scores"][phase]
            cells = " | ".join(f(s[c]) for c in COLUMNS)
            lines.append(f"| {name} | {r['method']} | {phase} | {s['n']} | {cells} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- the report
def probe_runs(runs: Any, max_new: int | None = None) -> tuple[dict[Path, dict], list[str]]:
    """Probe results of the complete runs of latent methods that have a checkpoint (a
    ``RunSet``): fresh probe.json files are reused; at most ``max_new`` runs are probed anew
    (None: all). Returns the results by run folder and notes on the runs left out."""
    from betrans.rundir import CHECKPOINT

    results: dict[Path, dict] = {}
    notes: list[str] = []
    new = 0
    for run in runs.runs:
        cached = read_probe(run.path)
        if cached is not None:
            results[run.path] = cached
            continue
        if not (run.path / CHECKPOINT).exists():
            continue
        try:
            if latent_dim(run.path) == 0:
                continue
        except Exception as err:  # e.g. a method no longer registered
            notes.append(f"`{run.path.name}`: not probed ({type(err).__name__}: {err})")
            continue
        if max_new is not None and new >= max_new:
            notes.append(f"`{run.path.name}`: not probed (cap of {max_new} new probes reached)")
            continue
        try:
            results[run.path] = probe_run(run.path, force=True)
            new += 1
        except Exception as err:  # an unreadable checkpoint: the rest of the report stands
            notes.append(f"`{run.path.name}`: probe failed ({type(err).__name__}: {err})")
    return results, notes


def _rows(runs: Any, results: dict[Path, dict]) -> list[tuple[Any, dict[str, float], int]]:
    """(group, mean over its probed seeds of each column in ``all`` and ``start``, seeds)."""
    out = []
    for g in runs.groups:
        probed = [results[r.path]["scores"] for r in g.runs if r.path in results]
        if not probed:
            continue
        mean: dict[str, float] = {}
        for phase in ("all", "start"):
            for c in COLUMNS:
                vals = [p[phase][c] for p in probed if p[phase][c] is not None]
                mean[f"{phase}:{c}"] = float(np.mean(vals)) if vals else float("nan")
        out.append((g, mean, len(probed)))
    return out


def probe_table(runs: Any, results: dict[Path, dict]) -> list[str]:
    """Markdown lines: one row per experiment x variant x method, means over seeds."""
    from betrans.analysis.measures import describe_variant

    rows = _rows(runs, results)
    if not rows:
        return ["No probed runs (no complete run of a latent method with a checkpoint)."]
    lines = [
        "| experiment | variant | method | seeds | trained | untrained | trained (kNN) "
        "| untrained (kNN) | previous target | chance | ceiling | trained (start) "
        "| previous target (start) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for g, m, n in rows:
        cells = [f"{m[f'all:{c}']:.3f}" for c in COLUMNS]
        cells += [f"{m['start:trained']:.3f}", f"{m['start:previous']:.3f}"]
        lines.append(
            f"| {g.experiment} | {describe_variant(g.variant)} | {g.label} | {n} | "
            + " | ".join(cells)
            + " |"
        )
    return lines


PROBE_BARS = (("trained", "trained encoder, linear"), ("untrained", "untrained encoder, linear"),
              ("trained_knn", "trained encoder, kNN"),
              ("untrained_knn", "untrained encoder, kNN"),
              ("previous", "previous pass's target"))  # fmt: skip


def probe_figure(runs: Any, results: dict[Path, dict], out_dir: Path) -> list[Path]:
    """probe.{png,svg}: one panel per experiment and variant, grouped bars per method
    (trained, untrained, previous-target rule), chance as a black tick; [] when nothing was
    probed."""
    from matplotlib.figure import Figure

    from betrans.analysis.measures import describe_variant

    rows = _rows(runs, results)
    if not rows:
        return []
    panels: dict[tuple[str, str], list] = {}
    for row in rows:
        g = row[0]
        panels.setdefault((g.experiment, describe_variant(g.variant)), []).append(row)
    ncols = min(4, len(panels))
    nrows = -(-len(panels) // ncols)
    widest = max(len(p) for p in panels.values())
    fig = Figure(figsize=(ncols * (0.9 * widest + 1.2), 2.9 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, sharey=True, squeeze=False).ravel()
    width = 0.8 / len(PROBE_BARS)
    for ax, ((experiment, variant), prow) in zip(axes, panels.items(), strict=False):
        x = np.arange(len(prow))
        for i, (c, label) in enumerate(PROBE_BARS):
            off = (i - (len(PROBE_BARS) - 1) / 2) * width
            ax.bar(x + off, [m[f"all:{c}"] for _, m, _ in prow], width, label=label,
                   color=f"C{i}")  # fmt: skip
        chance = [m["all:chance"] for _, m, _ in prow]
        ax.hlines(chance, x - 0.45, x + 0.45, colors="k", label="chance (majority)")
        names = [f"{g.label}\n({n} seed{'s' * (n > 1)})" for g, _, n in prow]
        ax.set_xticks(x, names, fontsize=7)
        ax.set_xlim(-0.6, widest - 0.4)
        variant = variant.removeprefix(f"{experiment}, ")  # "fixed\nfixed, N=5" reads twice
        ax.set_title(f"{experiment}\n{variant}", fontsize=8)
        ax.set_ylim(0, 1.05)
    for ax in axes[len(panels) :]:
        ax.set_axis_off()
    for ax in axes[::ncols]:
        ax.set_ylabel("next-target accuracy\n(held-out)", fontsize=8)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="outside lower center", ncols=len(labels))
    fig.suptitle("What each latent knows: probes of the next target", fontsize=10)
    paths = [out_dir / "probe.png", out_dir / "probe.svg"]
    fig.savefig(paths[0], dpi=130, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    return paths
