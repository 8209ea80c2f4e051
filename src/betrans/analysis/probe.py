"""What each latent knows: does the latent v add knowledge of the human's next target
beyond what the state s already shows?

For a run of a latent method (latent ``dim > 0``), ``probe_run`` plays the run's trained
greedy robot on held-out humans (``humans`` vector envs x ``episodes`` episodes, reset with
``SEED``, distinct from the training evaluation's seed) and records, per step, the
observation s the robot saw, the episode clock t (``info["t"]``), the latent its source gives
(v, trained) and the latent the same source *as initialised* (``build_robot`` with the run's
config: same seed, no training) gives on the identical observation/action history.

Every probe is fit on half of the sessions and scored on the other half (``split_sessions``),
one fit per scored phase (each phase is its own question; fewer than ``MIN_ROWS`` steps in
either half: None). Per phase:

- the MLP probe (``fit_mlp``: one hidden layer of ``HIDDEN`` ReLU units on whitened inputs,
  full-batch LBFGS, a seeded initialisation) on four inputs: ``state`` = [s],
  ``state_trained`` = [s, v], ``state_untrained`` = [s, v untrained] and ``state_previous``
  = [s, one-hot of the previous pass's target] (the trivial rule's information given to the
  same probe; all zeros at a session's first pass). The gains over the state:
  ``trained_gain``, ``untrained_gain``, ``previous_gain`` = accuracy of the input minus that
  of [s]. A latent that knows more of the human than s shows has a trained gain above 0 and
  above the untrained encoder's (a random encoder of the history carries some of it, and
  uninformative extra features can cost a little by overfitting); one that anticipates like
  the rule "the previous pass's target" reaches the previous gain; the Oracle's latent (the
  one-hot target) gives the maximal gain, 1 - accuracy of [s].
- the latent alone: ``trained_mlp`` (the MLP), ``trained`` and ``untrained`` (multinomial
  logistic regression, ``fit_probe``), ``trained_knn`` and ``untrained_knn`` (``fit_knn``).
- ``previous``: the rule itself; ``chance``: the scoring half's majority-class rate;
  ``ceiling``: the share of scored steps whose target occurs in the fit half; ``n``.

Why an MLP on [s, v]: a latent can hold the target in a code a linear probe cannot cut (the
target row as one number: 0.50 linearly for 15 rows, chance 0.08, in the tests; the MLP
reads it fully), and what the latent knows only counts where s does not already show it,
which needs a probe that reads s fully: in ``fixed`` return flights, where the ball's row is
the target, the raw observation probes at 0.22 linearly and 0.46 by kNN, and at 1.00 by an
MLP. The inputs are whitened (principal axes scaled to variance 1 on the fit rows) because a
learned latent can hold its history in directions of small variance: on a tiny BeTrans
run's ``start`` steps the MLP read 0.22 of the target from the latent on standardised
features and 0.62 on whitened ones (kNN 0.52).

``clock`` (``score_clock``): the MLP and the linear probe of t (a class) from v trained and
untrained, on every scored step, with its chance. A latent that is a clock decodes t fully
and, knowing nothing of the human, gains ~0 on the target (the tests pin both).

``all`` pools the four scored phases for the linear and kNN probes of v alone (one fit over
every fit-half step): kept for comparison, not evidence (it mixes phases where the state
shows the target with phases where only the history can).

The result is written to ``probe.json`` in the run folder (and reused while its config, the
probe's settings and the checkpoint probed are unchanged). Each probe is fit on at most
``MAX_FIT`` steps of its fit half and on one torch thread; the robot's networks run on the
run's ``threads``. ``betrans probe`` on a tiny run of the default co-pass (N = 5, K = 15, 5
passes; 128 humans x 5 episodes, 16,000 scored steps) takes 14-18 s on a shared 2-core
machine (LILI, BeTrans with a one-layer 16-wide transformer; the collection ~3.5 s of it),
6-10 s at the quick scale (N = 2, K = 9, 3 passes; Oracle).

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
and the state never shows it before the serve.
"""

from __future__ import annotations

import contextlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from betrans.analysis.measures import describe_variant
from betrans.analysis.stats import paired_cluster_ci, rank_correlation_ci
from betrans.buffers import SequenceBuffer
from betrans.envs.copass import CoPassVectorEnv
from betrans.envs.core import OBS_DIM, steps_to_arrival
from betrans.rundir import (
    CHECKPOINT,
    CONFIG,
    PROBE,
    RunFolderError,
    atomic_write_text,
    probe_other,
    read_config,
    read_json,
    short_digest,
)

SEED = 2_000_029  # held-out humans of the probe (not the eval seed 1_000_003)
# parallel held-out humans, one session each at the default session length: the halves are
# split by session, so more humans (rather than more episodes) cover more targets in each half
HUMANS = 128
EPISODES = 5  # episodes per human
ITERS = 200  # LBFGS iterations of the linear probe
KNN = 15  # neighbours of the kNN probe
L2 = 1e-3  # weight decay of the linear probe (on standardised features)
HIDDEN = 64  # ReLU units of the MLP probe's hidden layer
MLP_ITERS = 200  # LBFGS iterations of the MLP probe
MLP_L2 = 1e-4  # weight decay of the MLP probe (on standardised features)
MIN_ROWS = 20  # a phase with fewer steps in either half is not probed (None)
MAX_FIT = 2000  # each probe is fit on at most this many of its fit-half steps (a fixed draw)
VERSION = 3  # bump when the definition changes: older probe.json files are recomputed
PHASES = ("start", "return", "hit", "miss")  # the scored phases ("incoming" never is)
GAIN_REPS = 2000  # bootstrap resamples of a gain's interval (over the scored sessions)
# (gain, input, the input it is over): each gain is the MLP accuracy of the input minus that
# of the base, on the same scored steps; ``training_gain`` is what training adds to v
GAINS = (("trained_gain", "state_trained", "state"),
         ("untrained_gain", "state_untrained", "state"),
         ("previous_gain", "state_previous", "state"),
         ("training_gain", "state_trained", "state_untrained"))  # fmt: skip
_CODES = {"incoming": 0, "start": 1, "return": 2, "hit": 3, "miss": 4, "unset": 5}


@dataclass
class ProbeData:
    """Scored steps only: latents, labels, phases, sessions, the previous-pass target, the
    observation and the episode clock."""

    z_trained: np.ndarray  # (n, dim)
    z_untrained: np.ndarray  # (n, dim)
    label: np.ndarray  # (n,) next target
    phase: np.ndarray  # (n,) phase names
    session: np.ndarray  # (n,) session id
    previous: np.ndarray  # (n,) target of the latest arrival of the session, -1 if none
    obs: np.ndarray  # (n, OBS_DIM) the observation s the robot saw
    clock: np.ndarray  # (n,) the episode clock t (info["t"], the step within the episode)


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
    return steps_to_arrival(t, n) == 0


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

    from betrans.training import RunPolicy

    trained = RunPolicy(run_dir, trained=True)
    untrained = RunPolicy(run_dir, trained=False)

    def act(obs: np.ndarray, z: np.ndarray, info: dict) -> np.ndarray:
        x = torch.from_numpy(np.concatenate([obs, z], axis=1, dtype=np.float32))
        with torch.no_grad():
            return trained.agent.act(x, greedy=True).numpy()

    env_cfg = trained.cfg.env_config(humans="eval")
    return collect_play(env_cfg, [trained.source, untrained.source], act, humans, episodes, seed)


def collect_play(env_cfg: Any, sources: list[Any], act: Any, humans: int = HUMANS,
                 episodes: int = EPISODES, seed: int = SEED) -> ProbeData:  # fmt: skip
    """Play ``act(obs, z, info) -> actions`` (``z``: the first source's latents) with
    ``humans`` held-out humans of ``env_cfg`` for ``episodes`` episodes (reset with
    ``seed``); two latent sources (trained, untrained) see the identical history, each in a
    buffer of its own. Also the offline probe of ``benchmarks/bench_latent_budget.py``,
    where a scripted robot plays."""
    n, steps = env_cfg.travel_steps, env_cfg.episode_steps
    env = CoPassVectorEnv(humans, config=env_cfg)
    obs, info = env.reset(seed=seed)
    everyone = np.ones(humans, dtype=bool)
    encoders = []
    for source in sources:
        buffer = SequenceBuffer(episodes * steps + 1, humans, OBS_DIM)
        buffer.origins(everyone, everyone)
        encoders.append((source, buffer, source.new_context(buffer)))
    rows = episodes * steps
    zs = [np.zeros((rows, humans, sources[0].dim), dtype=np.float32) for _ in encoders]
    t = np.zeros((rows, humans), dtype=np.int64)
    seen = np.zeros((rows, humans, OBS_DIM), dtype=np.float32)
    target = np.zeros((rows, humans), dtype=np.int64)
    reward = np.zeros((rows, humans), dtype=np.float32)
    session = np.zeros((rows, humans), dtype=np.int64)
    sess = np.arange(humans, dtype=np.int64)
    n_sessions = humans
    for r in range(rows):
        for i, (source, buffer, ctx) in enumerate(encoders):
            zs[i][r] = source.act(obs, info, buffer, ctx)
        t[r], target[r], session[r], seen[r] = info["t"], info["target"], sess, obs
        action = np.asarray(act(obs, zs[0][r], info))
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
        obs=seen[keep],
        clock=t[keep],
    )


# ---------------------------------------------------------------------------- the probes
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


def _whitening(x: np.ndarray) -> Any:
    """The map that rotates ``x`` (n, features) onto its principal axes and scales each to
    variance 1 on ``x`` (axes whose variance is below ``1e-10`` of the largest are dropped:
    constant directions; a constant ``x`` maps to one zero column)."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    mean = x.mean(axis=0)
    cov = np.atleast_2d(np.cov(x - mean, rowvar=False, bias=True))
    var, axes = np.linalg.eigh(cov)
    keep = var > 1e-10 * var.max()
    if var.max() <= 0 or not keep.any():
        return lambda z: np.zeros((len(z), 1))
    scale = axes[:, keep] / np.sqrt(var[keep])
    return lambda z: (np.asarray(z, dtype=np.float64).reshape(len(z), -1) - mean) @ scale


def fit_mlp(x: np.ndarray, y: np.ndarray, n_classes: int, hidden: int = HIDDEN,
            iters: int = MLP_ITERS, l2: float = MLP_L2, seed: int = 0):  # fmt: skip
    """A one-hidden-layer ReLU network (``hidden`` units, softmax output) on whitened ``x``
    (``_whitening``: its principal axes, each scaled to variance 1 on the fit rows, so a
    latent's fine structure in a direction of small variance is as visible as the rest), fit
    by full-batch LBFGS (``iters`` iterations, float32) with an L2 penalty ``l2`` on its
    weights. It is initialised from a torch generator seeded with ``seed`` (hidden biases
    spread over [-2, 2], so that the units' kinks cover the whitened range): a fit is
    deterministic. Returns ``predict(x) -> labels``. It reads codes a linear probe cannot,
    e.g. the target row as one number (15 rows: fully, in the tests)."""
    import torch

    whiten = _whitening(x)
    xw = whiten(x)
    g = torch.Generator().manual_seed(seed)
    d = xw.shape[1]
    xt = torch.from_numpy(xw.astype(np.float32))
    yt = torch.from_numpy(np.asarray(y, dtype=np.int64))
    w1 = (torch.randn(d, hidden, generator=g) * (2.0 / d) ** 0.5).requires_grad_()
    b1 = (torch.rand(hidden, generator=g) * 4.0 - 2.0).requires_grad_()
    w2 = (torch.randn(hidden, n_classes, generator=g) * hidden**-0.5).requires_grad_()
    b2 = torch.zeros(n_classes, requires_grad=True)
    params = [w1, b1, w2, b2]
    opt = torch.optim.LBFGS(params, max_iter=iters, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        logits = torch.relu(xt @ w1 + b1) @ w2 + b2
        loss = torch.nn.functional.cross_entropy(logits, yt)
        loss = loss + l2 * ((w1**2).sum() + (w2**2).sum())
        loss.backward()
        return loss

    opt.step(closure)
    w1_, b1_, w2_, b2_ = (p.detach().numpy() for p in params)

    def predict(z: np.ndarray) -> np.ndarray:
        h = np.maximum(whiten(z).astype(np.float32) @ w1_ + b1_, 0.0)
        return np.argmax(h @ w2_ + b2_, axis=1)

    return predict


def fit_knn(x: np.ndarray, y: np.ndarray, n_classes: int, k: int = KNN) -> Any:
    """The k-nearest-neighbour probe on standardised ``x`` (Euclidean; the k nearest fit
    points and every one tied with the k-th vote, so a constant latent predicts the fit
    half's majority); returns ``predict(x) -> labels``. Unlike the linear probe it also reads
    a code that is not linearly separable, e.g. the target row as one number."""
    ref, mean, std = _standardised(x)
    labels = np.asarray(y, dtype=np.int64)
    k = max(1, min(k, len(ref)))
    ref_sq = (ref**2).sum(1)
    one_hot = np.eye(n_classes, dtype=np.float32)[labels]  # votes = near @ one_hot

    def predict(z: np.ndarray) -> np.ndarray:
        z = (np.asarray(z, dtype=np.float64).reshape(len(z), -1) - mean) / std
        out = np.empty(len(z), dtype=np.int64)
        for i in range(0, len(z), 1024):  # (1024, n_fit) distances at a time
            q = z[i : i + 1024]
            d = np.maximum((q**2).sum(1)[:, None] + ref_sq[None] - 2.0 * (q @ ref.T), 0.0)
            kth = np.partition(d, k - 1, axis=1)[:, k - 1 : k]
            near = d <= kth + 1e-9
            out[i : i + 1024] = (near.astype(np.float32) @ one_hot).argmax(1)
        return out

    return predict


def majority(y: np.ndarray) -> int:
    return int(np.bincount(np.asarray(y, dtype=np.int64)).argmax()) if len(y) else 0


def one_hot_previous(previous: np.ndarray, n_classes: int) -> np.ndarray:
    """(n, ``n_classes``) one-hot of the previous-pass target; all zeros where it is -1 (a
    session's first pass)."""
    previous = np.asarray(previous, dtype=np.int64)
    return np.eye(n_classes + 1, dtype=np.float32)[previous + 1][:, 1:]


def _correct(fitter: Any, x: np.ndarray, y: np.ndarray, fit: np.ndarray, held: np.ndarray,
             n_classes: int) -> np.ndarray | None:  # fmt: skip
    """Whether ``fitter(x[fit], y[fit], n_classes)`` predicts each ``held`` row right (a bool
    per held row, in order), fit on at most ``MAX_FIT`` of the fit rows (drawn with a fixed
    seed); None when either half has fewer than ``MIN_ROWS`` steps."""
    rows = np.flatnonzero(fit)
    if len(rows) < MIN_ROWS or held.sum() < MIN_ROWS:
        return None
    if len(rows) > MAX_FIT:
        rows = np.sort(np.random.default_rng(0).choice(rows, MAX_FIT, replace=False))
    with torch_threads(1):
        predict = fitter(x[rows], y[rows], n_classes)
        return predict(x[held]) == y[held]


def _accuracy(fitter: Any, x: np.ndarray, y: np.ndarray, fit: np.ndarray, held: np.ndarray,
              n_classes: int) -> float | None:  # fmt: skip
    """Held-out accuracy of ``_correct``'s probe (None where it is)."""
    right = _correct(fitter, x, y, fit, held, n_classes)
    return None if right is None else float(np.mean(right))


@contextlib.contextmanager
def torch_threads(n: int):
    """Torch on ``n`` threads inside the block (restored after). The probes fit on one: they
    are small, and on a shared machine more threads make them slower, by far at times."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(max(1, int(n)))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _base_row(y: np.ndarray, y_fit: np.ndarray) -> dict[str, Any]:
    """``n``, ``chance`` (the scoring half's majority-class rate) and ``ceiling`` (the share
    of scored steps whose class occurs in the fit half: a class never seen cannot be
    predicted)."""
    if not len(y):
        return {"n": 0, "chance": None, "ceiling": None}
    return {
        "n": int(len(y)),
        "chance": float(np.bincount(y).max() / len(y)),
        "ceiling": float(np.isin(y, y_fit).mean()),
    }


def _previous_rule(data: ProbeData, fit: np.ndarray, held: np.ndarray) -> float | None:
    """Accuracy of the rule "the previous pass's target" (the fit half's majority at a
    session's first pass)."""
    if not held.any():
        return None
    prev = data.previous[held]
    guess = np.where(prev >= 0, prev, majority(data.label[fit]))
    return float(np.mean(guess == data.label[held]))


def _phase_row(data: ProbeData, m: np.ndarray, fit: np.ndarray, n_classes: int) -> dict:
    """Every probe of one phase (rows ``m``), fit on its steps in the fit half and scored on
    its steps in the other half (None when either half has fewer than ``MIN_ROWS``)."""
    f, h = m & fit, m & ~fit
    y = data.label
    row = _base_row(y[h], y[f])
    row["previous"] = _previous_rule(data, f, h)
    s, zt, zu = data.obs, data.z_trained, data.z_untrained
    for name, z in (("trained", zt), ("untrained", zu)):
        row[name] = _accuracy(fit_probe, z, y, f, h, n_classes)
        row[f"{name}_knn"] = _accuracy(fit_knn, z, y, f, h, n_classes)
    previous = one_hot_previous(data.previous, n_classes)
    right = {}
    for name, x in (("state", s), ("state_trained", np.concatenate([s, zt], axis=1)),
                    ("state_untrained", np.concatenate([s, zu], axis=1)),
                    ("state_previous", np.concatenate([s, previous], axis=1)),
                    ("trained_mlp", zt)):  # fmt: skip
        right[name] = _correct(fit_mlp, x, y, f, h, n_classes)
        row[name] = None if right[name] is None else float(np.mean(right[name]))
    for gain, name, base in GAINS:
        row[gain] = row[f"{gain}_ci"] = None
        if right[base] is not None:
            _, lo, hi = paired_cluster_ci(right[name], right[base], data.session[h],
                                          reps=GAIN_REPS)  # fmt: skip
            row[gain], row[f"{gain}_ci"] = row[name] - row[base], [lo, hi]
    return row


def score(data: ProbeData, n_classes: int, split_seed: int = 0) -> dict[str, dict[str, Any]]:
    """Accuracies on the scoring half, per phase (``PHASES``: every probe fit on that phase's
    fit-half steps alone) and over ``all`` scored phases (the linear and kNN probes of the
    latent alone, fit on every fit-half step: a pooled score, not the question; see the
    module docstring)."""
    fit = split_sessions(data.session, split_seed)
    held = ~fit
    y = data.label
    row = _base_row(y[held], y[fit])
    for name, z in (("trained", data.z_trained), ("untrained", data.z_untrained)):
        row[name] = _accuracy(fit_probe, z, y, fit, held, n_classes)
        row[f"{name}_knn"] = _accuracy(fit_knn, z, y, fit, held, n_classes)
    row["previous"] = _previous_rule(data, fit, held)
    row["sessions_fit"] = len(np.unique(data.session[fit]))
    row["sessions_score"] = len(np.unique(data.session[held]))
    out: dict[str, dict[str, Any]] = {"all": row}
    for name in PHASES:
        out[name] = _phase_row(data, data.phase == name, fit, n_classes)
    return out


def score_clock(data: ProbeData, split_seed: int = 0) -> dict[str, Any]:
    """How well the latent tells the episode clock t (a class, 0..max t): the MLP and the
    linear probe from the trained and the untrained latent alone, fit on the fit half's
    scored steps (every phase), scored on the other half's; ``n``, ``chance`` and
    ``ceiling`` as per phase, ``classes`` the clock's. A latent that is a clock decodes it
    fully."""
    fit = split_sessions(data.session, split_seed)
    held = ~fit
    t = np.asarray(data.clock, dtype=np.int64)
    classes = int(t.max()) + 1 if len(t) else 1
    row = _base_row(t[held], t[fit])
    row["classes"] = classes
    for name, z in (("trained", data.z_trained), ("untrained", data.z_untrained)):
        row[name] = _accuracy(fit_mlp, z, t, fit, held, classes)
        row[f"{name}_linear"] = _accuracy(fit_probe, z, t, fit, held, classes)
    return row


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
    return short_digest(
        {
            "train": train,
            "humans": humans,
            "episodes": episodes,
            "seed": seed,
            "checkpoint": ckpt,
            "v": VERSION,
        }
    )


def latent_dim(run_dir: Path | str) -> int:
    """The latent size of the run's method (0: nothing to probe)."""
    from betrans.training import TrainConfig, build_robot

    cfg = TrainConfig.from_dict(read_config(Path(run_dir))["train"])
    return build_robot(cfg)[0].dim


def probe_path(run_dir: Path | str, humans: int | None = None) -> Path:
    """Where the probe on ``humans`` held-out humans lives: probe.json at the module's
    ``HUMANS`` (as it is at the call), probe-<humans>.json at any other number, so that a
    probe on more humans sits beside the report's."""
    humans = HUMANS if humans is None else humans
    return Path(run_dir) / (PROBE if humans == HUMANS else probe_other(humans))


def read_probe(run_dir: Path | str, humans: int | None = None, episodes: int | None = None,
               seed: int = SEED) -> dict[str, Any] | None:  # fmt: skip
    """The run's probe file on ``humans`` humans (``probe_path``; default ``HUMANS``) if it
    is there, readable and up to date, else None. In a folder without its checkpoint
    (results exported by ``rundir.export_results``) it is up to date when it was made from
    the same config and probe settings, with the checkpoint it names."""
    run_dir = Path(run_dir)
    humans = HUMANS if humans is None else humans
    episodes = EPISODES if episodes is None else episodes
    try:
        result = read_json(probe_path(run_dir, humans))
        train = read_config(run_dir)["train"]
    except (OSError, ValueError, KeyError):
        return None
    if not isinstance(result, dict):
        return None
    ckpt = _checkpoint_stamp(run_dir) or result.get("checkpoint")
    if ckpt is None:
        return None
    keys = {_key(train, humans, episodes, seed, ckpt)}
    # a probe.json written by an older betrans was keyed on the config as it was written
    # (before ``rundir.upgrade_config`` filled in what that version ran with)
    raw = read_json(run_dir / CONFIG).get("train")
    keys.add(_key(raw, humans, episodes, seed, ckpt))
    if train.get("device") == "cpu":  # the key of a probe.json written before 0.5.0
        older = {k: v for k, v in train.items() if k != "device"}
        keys.add(_key(older, humans, episodes, seed, ckpt))
    return result if result.get("key") in keys else None


def probe_run(run_dir: Path | str, humans: int | None = None, episodes: int | None = None,
              seed: int = SEED, force: bool = False) -> dict[str, Any]:  # fmt: skip
    """Probe a complete run (see the module docstring) on ``humans`` held-out humans x
    ``episodes`` (default ``HUMANS`` x ``EPISODES``); write and return its probe file
    (``probe_path``: probe.json at the default number of humans). A fresh one (same config,
    same probe settings) is returned as it is unless ``force``. ``ValueError`` for a method
    without a latent."""
    run_dir = Path(run_dir)
    humans = HUMANS if humans is None else humans
    episodes = EPISODES if episodes is None else episodes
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
    with torch_threads(train.get("threads", 1)):  # the robot's networks, as in training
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
        "clock": score_clock(data),
    }
    result["seconds"] = round(time.perf_counter() - t0, 3)
    atomic_write_text(probe_path(run_dir, humans), json.dumps(result, indent=2))
    return result


def _f(v: Any, sign: bool = False) -> str:
    """A table cell: '-' for a missing or undefined value."""
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:+.3f}" if sign else f"{v:.3f}"


def _cell(row: dict[str, Any], key: str, signed: bool) -> str:
    """``row[key]`` as a table cell, with its interval ``row[key + "_ci"]`` where the row
    has one (a gain: ``+0.078 [+0.012, +0.141]``)."""
    ci = row.get(f"{key}_ci")
    text = _f(row.get(key), signed)
    if isinstance(ci, list) and len(ci) == 2 and text != "-":
        text += f" [{_f(ci[0], signed)}, {_f(ci[1], signed)}]"
    return text


# (key in a phase's scores, column heading, signed) of the ``betrans probe`` table
COLUMNS = (
    ("state", "[s]", False),
    ("state_trained", "[s, v]", False),
    ("state_untrained", "[s, v untrained]", False),
    ("state_previous", "[s, previous]", False),
    ("trained_gain", "trained gain", True),
    ("untrained_gain", "untrained gain", True),
    ("previous_gain", "previous gain", True),
    ("training_gain", "training gain", True),
    ("trained_mlp", "v (MLP)", False),
    ("trained", "v (linear)", False),
    ("trained_knn", "v (kNN)", False),
    ("previous", "previous target", False),
    ("chance", "chance", False),
    ("ceiling", "ceiling", False),
)
CLOCK_COLUMNS = (
    ("trained", "trained (MLP)"),
    ("untrained", "untrained (MLP)"),
    ("trained_linear", "trained (linear)"),
    ("untrained_linear", "untrained (linear)"),
    ("chance", "chance"),
)


def format_table(results: dict[str, dict[str, Any]]) -> str:
    """Markdown tables of probe results, one row per name (e.g. a run folder) and phase, then
    one row per name of the clock's decoding. Keys a probe.json lacks show as '-'."""
    lines = [
        "| run | method | phase | steps scored | " + " | ".join(h for _, h, _ in COLUMNS) + " |",
        "|---" * (4 + len(COLUMNS)) + "|",
    ]
    for name, r in results.items():
        for phase in PHASES:
            s = r["scores"].get(phase, {})
            cells = " | ".join(_cell(s, c, signed) for c, _, signed in COLUMNS)
            lines.append(f"| {name} | {r['method']} | {phase} | {s.get('n', '-')} | {cells} |")
    lines += [
        "",
        "| run | method | clock from v: steps scored | "
        + " | ".join(h for _, h in CLOCK_COLUMNS)
        + " |",
        "|---" * (3 + len(CLOCK_COLUMNS)) + "|",
    ]
    for name, r in results.items():
        c = r.get("clock", {})
        cells = " | ".join(_f(c.get(k)) for k, _ in CLOCK_COLUMNS)
        lines.append(f"| {name} | {r['method']} | {c.get('n', '-')} | {cells} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- the report
def probe_runs(
    runs: Any, max_new: int | None = None, humans: int | None = None
) -> tuple[dict[Path, dict], list[str]]:
    """Probe results of the complete runs of latent methods that have a checkpoint (a
    ``RunSet``): fresh probe files are reused; at most ``max_new`` runs are probed anew
    (None: all), each on ``humans`` held-out humans (default: the module's HUMANS as it is
    at the call) x EPISODES. Returns the results by run folder and notes on the runs left
    out."""
    humans = HUMANS if humans is None else humans
    results: dict[Path, dict] = {}
    notes: list[str] = []
    new = 0
    kept = 0  # runs with a probe.json of other settings or version and nothing to probe
    for run in runs.runs:
        cached = read_probe(run.path, humans, EPISODES)
        if cached is not None:
            results[run.path] = cached
            continue
        if not (run.path / CHECKPOINT).exists():
            kept += probe_path(run.path, humans).exists()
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
            results[run.path] = probe_run(run.path, humans, EPISODES, force=True)
            new += 1
        except Exception as err:  # an unreadable checkpoint: the rest of the report stands
            notes.append(f"`{run.path.name}`: probe failed ({type(err).__name__}: {err})")
    if kept:
        notes.append(
            f"{kept} run{'s' * (kept > 1)} without a checkpoint (results kept by `betrans "
            f"export-results`): their probe.json was made with other probe settings or an "
            f"older probe (version < {VERSION}), and there is nothing to probe again"
        )
    return results, notes


def _rows(runs: Any, results: dict[Path, dict]) -> list[tuple[Any, dict[str, float], int]]:
    """(group, mean over its probed seeds of every number ``phase:key`` of their scores and
    ``clock:key`` of their clock decoding, seeds); a key a probe.json lacks (an older
    probe) or leaves None is left out of the mean (NaN when no seed has it)."""
    out = []
    for g in runs.groups:
        probed = [results[r.path] for r in g.runs if r.path in results]
        if not probed:
            continue
        values: dict[str, list[float]] = {}
        for p in probed:
            tables = {**p.get("scores", {}), "clock": p.get("clock", {})}
            for phase, row in tables.items():
                for k, v in row.items():
                    if isinstance(v, (int, float)) and not isinstance(v, bool):
                        values.setdefault(f"{phase}:{k}", []).append(float(v))
        mean = {k: float(np.mean(v)) for k, v in values.items()}
        out.append((g, mean, len(probed)))
    return out


# (key of ``_rows``, column heading, signed) of the report's table
TABLE = (
    ("start:state", "start: [s]", False),
    ("start:trained_gain", "start: trained gain", True),
    ("start:untrained_gain", "start: untrained gain", True),
    ("start:previous_gain", "start: previous gain", True),
    ("miss:state", "miss: [s]", False),
    ("miss:trained_gain", "miss: trained gain", True),
    ("miss:untrained_gain", "miss: untrained gain", True),
    ("miss:previous_gain", "miss: previous gain", True),
    ("start:training_gain", "start: training gain", True),
    ("miss:training_gain", "miss: training gain", True),
    ("return:trained_gain", "return: trained gain", True),
    ("hit:trained_gain", "hit: trained gain", True),
    ("clock:trained", "clock: trained", False),
    ("clock:untrained", "clock: untrained", False),
    ("clock:chance", "clock: chance", False),
)


def probe_table(runs: Any, results: dict[Path, dict]) -> list[str]:
    """Markdown lines: one row per experiment x variant x method, means over seeds of the
    per-phase gains over the state and of the clock's decoding ('-' where the probe.json
    files lack them)."""
    rows = _rows(runs, results)
    if not rows:
        return ["No probed runs (no complete run of a latent method with a checkpoint)."]
    lines = [
        "| experiment | variant | method | seeds | " + " | ".join(h for _, h, _ in TABLE) + " |",
        "|---" * (4 + len(TABLE)) + "|",
    ]
    for g, m, n in rows:
        cells = [_f(m.get(k), signed) for k, _, signed in TABLE]
        lines.append(
            f"| {g.experiment} | {describe_variant(g.variant)} | {g.label} | {n} | "
            + " | ".join(cells)
            + " |"
        )
    return lines


#: phases whose trained gain the seeds' hit rates are ranked against (``lead_table``)
LEAD_PHASES = ("start", "miss")
MIN_SEEDS = 5  # seeds a rank correlation is shown for (its bootstrap is degenerate below)


def sac_beside(runs: Any, g: Any) -> tuple[Any, str]:
    """SAC's group to measure ``g``'s lead against, and "" or the experiment it comes from:
    SAC of ``g``'s own experiment and game; else, for a grid of its own that has no SAC (a
    control, claim 7's arms), the one SAC group elsewhere with the same game and budget
    (None when there is none, or more than one)."""
    sac = runs.group(g.experiment, "sac", g.variant)
    if sac is not None:
        return sac, ""
    budget = {r.steps for r in g.runs}
    same = [
        s
        for s in runs.groups
        if s.method == "sac" and s.variant == g.variant and {r.steps for r in s.runs} == budget
    ]
    return (same[0], same[0].experiment) if len(same) == 1 else (None, "")


def lead_table(runs: Any, results: dict[Path, dict]) -> list[str]:
    """Markdown lines: does a seed's hit rate go with what its latent knows? Per group of at
    least ``MIN_SEEDS`` probed seeds: the mean lead of the final held-out hit rate over SAC's
    (the mean of SAC's seeds of the same game, ``sac_beside``, the experiment named where it
    is another; '-' without them) and, per phase of ``LEAD_PHASES``, Spearman's rank
    correlation over the seeds of the final hit rate with the trained gain, with its 95%
    bootstrap interval (the seeds' pairs resampled; ``stats.rank_correlation_ci``). A lead is
    a hit rate less a constant, so the correlation is the lead's too. [] when no group has
    enough probed seeds."""
    lines = []
    for g in runs.groups:
        probed = [(r, results[r.path]) for r in g.runs if r.path in results]
        if len(probed) < MIN_SEEDS:
            continue
        final = np.array([r.final for r, _ in probed])
        sac, other = sac_beside(runs, g)
        lead = _f(float(final.mean() - np.mean([r.final for r in sac.runs])), True) if sac else "-"
        lead += f" (SAC of {other})" if other else ""
        cells = []
        for phase in LEAD_PHASES:
            gains = [p.get("scores", {}).get(phase, {}).get("trained_gain") for _, p in probed]
            keep = [
                i
                for i, v in enumerate(gains)
                if isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v)
            ]
            if len(keep) < MIN_SEEDS:
                cells.append("-")
                continue
            rho, lo, hi = rank_correlation_ci(final[keep], np.array([gains[i] for i in keep]))
            cells.append(f"{_f(rho, True)} [{_f(lo, True)}, {_f(hi, True)}]")
        lines.append(
            f"| {g.experiment} | {describe_variant(g.variant)} | {g.label} | {len(probed)} | "
            f"{lead} | " + " | ".join(cells) + " |"
        )
    if not lines:
        return []
    head = " | ".join(f"rank corr. of hit rate and {p} gain [95% CI]" for p in LEAD_PHASES)
    return [
        f"| experiment | variant | method | seeds | lead over SAC | {head} |",
        "|---" * (5 + len(LEAD_PHASES)) + "|",
        *lines,
    ]


# (gain key, legend) of the probe figure's bars
PROBE_BARS = (("trained_gain", "[s, v] over [s]: trained latent"),
              ("untrained_gain", "[s, v] over [s]: untrained latent"),
              ("previous_gain", "[s, previous target] over [s]"))  # fmt: skip
FIGURE_PHASES = ("start", "miss")


def probe_figure(runs: Any, results: dict[Path, dict], out_dir: Path) -> list[Path]:
    """probe.{png,svg}: one row of bars per experiment x variant x method; a panel per phase
    of ``FIGURE_PHASES`` with the gain in next-target accuracy of the MLP probe on [s, v]
    over [s] for the trained and the untrained latent and of [s, previous target] over [s];
    a last panel with the episode clock decoded from v (MLP, trained and untrained; chance a
    black tick). Means over seeds; a value the probe.json files lack is not drawn. [] when
    nothing was probed."""
    from matplotlib.figure import Figure

    rows = _rows(runs, results)
    if not rows:
        return []
    nan = float("nan")
    names = []
    for g, _, n in rows:
        variant = describe_variant(g.variant).removeprefix(f"{g.experiment}, ")
        method = getattr(g, "name", g.label)  # the figures' name of the method
        names.append(f"{g.experiment} | {variant} | {method} ({n} seed{'s' * (n > 1)})")
    y = np.arange(len(rows))
    fig = Figure(figsize=(13, 0.5 * len(rows) + 1.8), layout="constrained")
    axes = fig.subplots(1, len(FIGURE_PHASES) + 1, sharey=True, squeeze=False)[0]
    for ax in axes:  # every other row shaded: a row's bars read across the three panels
        for i in range(1, len(rows), 2):
            ax.axhspan(i - 0.5, i + 0.5, color="0.93", zorder=0, lw=0)
        ax.set_ylim(len(rows) - 0.5, -0.5)
    height = 0.8 / len(PROBE_BARS)
    gains = [
        m.get(f"{p}:{k}", nan) for _, m, _ in rows for p in FIGURE_PHASES for k, _ in PROBE_BARS
    ]
    lo, hi = np.nanmin([0.0, *gains]), np.nanmax([0.5, *gains])
    for ax, phase in zip(axes, FIGURE_PHASES, strict=False):
        for i, (k, label) in enumerate(PROBE_BARS):
            off = (i - (len(PROBE_BARS) - 1) / 2) * height
            vals = [m.get(f"{phase}:{k}", nan) for _, m, _ in rows]
            ax.barh(y + off, vals, height, label=label, color=f"C{i}")
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlim(lo - 0.05, hi + 0.05)  # the phases on one scale
        ax.set_title(f"{phase}: gain in next-target accuracy", fontsize=9)
        ax.set_xlabel("accuracy of [s, x] minus that of [s]", fontsize=8)
        ax.tick_params(labelsize=8)
    ax = axes[-1]
    for i, (k, label) in enumerate((("trained", "clock from v: trained"),
                                    ("untrained", "clock from v: untrained"))):  # fmt: skip
        vals = [m.get(f"clock:{k}", nan) for _, m, _ in rows]
        ax.barh(y + (i - 0.5) * 0.4, vals, 0.4, label=label, color=f"C{i + 3}")
    chance = [m.get("clock:chance", nan) for _, m, _ in rows]
    ax.vlines(chance, y - 0.45, y + 0.45, colors="k", label="chance (majority)")
    ax.set_xlim(0, 1.05)
    ax.set_title("episode clock decoded from v (MLP)", fontsize=9)
    ax.set_xlabel("accuracy", fontsize=8)
    ax.tick_params(labelsize=8)
    axes[0].set_yticks(y, names, fontsize=8)
    handles, labels = [], []
    for a in (axes[0], axes[-1]):  # the gain panels share their bars' legend
        h, lab = a.get_legend_handles_labels()
        handles += h
        labels += lab
    fig.legend(handles, labels, fontsize=8, loc="outside lower center", ncols=3)
    fig.suptitle(
        "What each latent knows beyond the state: MLP probes of the next target (held-out)",
        fontsize=10,
    )
    paths = [out_dir / "probe.png", out_dir / "probe.svg"]
    fig.savefig(paths[0], dpi=130, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    return paths
