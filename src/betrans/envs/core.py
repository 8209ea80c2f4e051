"""The co-pass game in numpy, batched over any number of environments.

Every environment of a batch runs the same clock (episodes have a fixed length and start
together), so the ball's column and the phase of the rally are shared scalars and a step is a
handful of array operations with no Python loop over environments.

Timeline of one episode (N = travel_steps, P = passes, T = 2NP + 1 steps):

    t = 0          reset: ball held by the human at column N; robot at the centre row
    t = 1          first choice moment: the partner picks the target of pass 0
    t = 1..N       the ball waits at the human (column N, velocity 0)
    t = A_j - N    the human hits pass j from its row towards its target  (A_j = 2N+1 + 2Nj):
                   the ball is at column N with velocity (-1, (target - row) / N)
    t = A_j        the ball reaches column 0 at the target row: hit (+1) if the robot is there;
                   the observed velocity is then (+1, 0) after a hit and (0, 0) after a miss
    A_j < t < A_j + N   after a hit the ball flies straight back to the human (column t - A_j);
                   after a miss the human holds a new ball (column N) and serves on time
    t = T = A_{P-1}      the last arrival ends the episode (truncation, a time limit)

In the "pass" mode (experiment 3) every arrival but the last is also a choice moment. At a
choice moment the robot has exactly 2N moves left before the ball arrives, and the human
only picks rows within 2N of the robot's row (it is collaborative), so a robot that knows
the target can always intercept.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from gymnasium.error import ResetNeeded as GymResetNeeded

from betrans import partners
from betrans.checks import check_int
from betrans.envs.config import NOISE_VARIANCE, CoPassConfig
from betrans.humans.partner import (
    PassHistory,
    PerEnvPartners,
    VectorPartner,
    as_vector_partner,
    partner_name,
)
from betrans.plain import generator_from_state, generator_state

OBS_DIM = 5  # ball column, ball row, ball vx, ball vy, robot row
BALL = slice(0, 4)  # the observation's ball entries (what the human's hit decides)
BALL_ROW = 1  # the ball's row: on the ball's arrival at the robot's side, the human's target
N_ACTIONS = 3  # 0: down one row, 1: stay, 2: up one row


def steps_to_arrival(t: Any, n: int) -> np.ndarray:
    """Steps from episode time ``t`` (any array of them) to the step that ends at the ball's
    next arrival at the robot's side, at A_j = 2N + 1 + 2Nj (the timeline above, N = ``n``):
    0 where the step from t to t + 1 ends at one."""
    a = np.asarray(t) + 1 - (2 * n + 1)  # steps past the first arrival
    return np.where(a < 0, -a, (-a) % (2 * n))


STREAMS = {"train": 0, "eval": 1}
#: CoPassCore attributes that change as it plays (its checkpoint state besides the streams)
_DYNAMIC = (
    "_S1", "t", "pass_index", "target", "latent", "episode", "episodes_total",
    "robot_row", "human_row", "hits", "misses", "last_hit",
    "rec_target", "rec_row", "rec_hit", "rec_episode", "n_rec", "arrivals",
)  # fmt: skip


def _as_lists(obj: Any) -> Any:
    """Tuples as lists (a config compared after a checkpoint round trip)."""
    if isinstance(obj, dict):
        return {k: _as_lists(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_as_lists(v) for v in obj]
    return obj


class ResetNeeded(GymResetNeeded, RuntimeError):
    """``step()`` before the first ``reset()`` or after the episode ended (gymnasium's
    ``ResetNeeded``, and a ``RuntimeError``)."""


class StepResult(NamedTuple):  # a NamedTuple: cheaper to make than a dataclass, every step
    obs: np.ndarray  # (B, 5) float32 robot observation
    reward: np.ndarray  # (B,) float32
    truncated: bool  # the episode ended (same for all environments)


def make_partner(cfg: CoPassConfig, partner: object | None) -> VectorPartner:
    """The partner ``cfg`` names (``cfg.partner`` with ``cfg.partner_options``; the paper's
    simulated human by default, ``betrans.partners``), or the user's partner object wrapped
    for a batch."""
    if partner is None:
        return partners.build(cfg)
    return as_vector_partner(partner)


def checked_targets(target: Any, n_targets: int, num_envs: int, partner: Any) -> np.ndarray:
    """The targets ``partner`` returned at a choice moment, as int64 ``(num_envs,)``: integers
    (of an integer dtype: no floats, bools or strings) in ``0..n_targets-1``, one per
    environment; else one ValueError naming the partner's class, the first bad value and the
    valid range. Every target of every partner passes here (``CoPassCore``) once per choice
    moment: a dtype test and a min and a max over the batch."""
    t = target if isinstance(target, np.ndarray) else _array(target)
    if t.dtype.kind in "iu" and t.shape == (num_envs,):
        if t.min() >= 0 and t.max() < n_targets:
            return t if t.dtype == np.int64 else t.astype(np.int64)
    valid = f"valid targets are integers in 0..{n_targets - 1}, one per environment"

    def who(i: int) -> str:
        if isinstance(partner, PerEnvPartners) and i < len(partner.partners):
            return f"{type(partner.partners[i]).__name__}.choose"
        return f"{type(partner).__name__}.choose_batch"

    if t.shape != (num_envs,):
        raise ValueError(
            f"partner {who(0)} returned targets of shape {t.shape} for {num_envs} "
            f"environment(s) ({_shown(target)}); {valid}"
        )
    if t.dtype.kind in "iu":
        i = int(np.flatnonzero((t < 0) | (t >= n_targets))[0])
        raise ValueError(f"partner {who(i)} returned target {t[i]} (environment {i}); {valid}")
    values = t.tolist()  # another dtype (float, bool, str, object): Python values
    for i, v in enumerate(values):
        if not _is_int(v):
            raise ValueError(
                f"partner {who(i)} returned target {v!r}, a {type(v).__name__} "
                f"(environment {i}); {valid}"
            )
        if not 0 <= v < n_targets:
            raise ValueError(f"partner {who(i)} returned target {v} (environment {i}); {valid}")
    return t.astype(np.int64)  # an object array of integers in range


def _is_int(v: Any) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool | np.bool_)


def _array(target: Any) -> np.ndarray:
    try:
        return np.asarray(target)
    except (TypeError, ValueError):  # ragged or odd: an object array the check refuses
        items = list(target) if isinstance(target, list | tuple) else [target]
        out = np.empty(len(items), dtype=object)
        for i, v in enumerate(items):
            out[i] = v
        return out


def _shown(target: Any) -> str:
    text = repr(target)
    return text if len(text) <= 80 else text[:77] + "..."


class CoPassCore:
    """The game state of ``num_envs`` co-pass environments and its transition."""

    def __init__(self, cfg: CoPassConfig, num_envs: int = 1, partner: object | None = None):
        self.cfg = cfg
        self.num_envs = num_envs = check_int("num_envs", num_envs, 1)
        self.partner = make_partner(cfg, partner)
        n, k, b = cfg.travel_steps, cfg.n_targets, num_envs
        self.N, self.K, self.T = n, k, cfg.episode_steps
        self.row_scale = 2.0 / (k - 1)
        self.vy_scale = n / (k - 1)
        self.noise_std = np.sqrt(np.asarray(NOISE_VARIANCE) * cfg.obs_noise)
        self.memory = cfg.history_memory * cfg.passes
        # one move table instead of a clip per step: _move[row, action] -> next row
        self._move = np.clip(np.arange(k)[:, None] + np.arange(-1, 2)[None, :], 0, k - 1)
        # the true state in field units, one row per env: ball col, row, vx, vy, robot row;
        # S is a view of [S | 1] so that the observation is one matrix product
        self._S1 = np.ones((b, OBS_DIM + 1))
        self.S = self._S1[:, :OBS_DIM]
        # observation = S * scale + offset (every feature in [-1, 1]) = [S | 1] @ affine
        self._scale = np.array([2.0 / n, self.row_scale, 1.0, self.vy_scale, self.row_scale])
        self._offset = np.array([-1.0, -1.0, 0.0, 0.0, -1.0])
        self._affine = np.vstack([np.diag(self._scale), self._offset])
        self._zeros = np.zeros(b, dtype=np.float32)
        self.seed(None)
        self.t = self.T  # no episode yet: step() asks for reset() first
        self.pass_index = 0
        self.target = np.full(b, -1, dtype=np.int64)
        self.episode = -1  # episode index within the session; -1: no session yet
        self.episodes_total = 0

    def __setstate__(self, state: dict) -> None:
        """Unpickling: S must again be a view of [S | 1]."""
        self.__dict__.update(state)
        self.S = self._S1[:, :OBS_DIM]

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """The game's changing state as arrays and plain values (``betrans.plain``): the
        state, clock and session record, the two random streams and the partner's state.
        Everything else follows from the config, which ``load_state_dict`` checks."""
        save = getattr(self.partner, "state_dict", None)
        if save is None:
            raise TypeError(
                f"the co-pass partner {partner_name(self.partner)} has no state_dict(), so "
                "this environment cannot be checkpointed; give it state_dict() and "
                "load_state_dict(state, rng) (see betrans.humans.partner)"
            )
        state = {k: getattr(self, k) for k in _DYNAMIC if hasattr(self, k)}
        return {
            "config": self.cfg.canonical(),
            "num_envs": self.num_envs,
            **state,
            "human_rng": generator_state(self.human_rng),
            "noise_rng": generator_state(self.noise_rng),
            "partner": save(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict()`` of a core of the same config and number of envs."""
        mine = {"config": self.cfg.canonical(), "num_envs": self.num_envs}
        theirs = {k: state[k] for k in mine}
        named = theirs["config"].get("partner") if isinstance(theirs["config"], dict) else None
        # a saved config naming another, untrusted module:Class is not built (it would import
        # it): it differs from this core's anyway
        if named == self.cfg.partner or partners.is_trusted(named):
            try:  # a state of before 0.3.0 (the human's settings among the game's) compares too
                theirs["config"] = CoPassConfig.from_dict(theirs["config"]).canonical()
            except (TypeError, ValueError):
                pass
        if _as_lists(theirs) != _as_lists(mine):
            raise ValueError(
                f"co-pass state is for {theirs['num_envs']} env(s) of {theirs['config']}, "
                f"not {self.num_envs} of {mine['config']}"
            )
        for k in _DYNAMIC:
            if k in state:
                v = state[k]
                setattr(self, k, v.copy() if isinstance(v, np.ndarray) else v)
        if "arrivals" not in state:  # a checkpoint from before 0.6: the record's count
            self.arrivals = self.n_rec
        self.S = self._S1[:, :OBS_DIM]
        self.human_rng = generator_from_state(state["human_rng"])
        self.noise_rng = generator_from_state(state["noise_rng"])
        # the partner draws from the human stream it was reset with: the core's
        self.partner.load_state_dict(state["partner"], self.human_rng)

    # ------------------------------------------------------------------ seeding and reset
    def seed(self, seed: int | None) -> None:
        """Seed the human and noise streams (train and eval humans never share a stream)."""
        ss = np.random.SeedSequence(entropy=seed, spawn_key=(STREAMS[self.cfg.humans],))
        human_ss, noise_ss = ss.spawn(2)
        self.human_rng = np.random.Generator(np.random.PCG64(human_ss))
        self.noise_rng = np.random.Generator(np.random.PCG64(noise_ss))
        self.episode = -1

    def reset(self) -> np.ndarray:
        """Start the next episode (and a new session of humans when one is over)."""
        b, k = self.num_envs, self.K
        self.episode += 1
        if self.episode == 0 or self.episode >= self.cfg.session_episodes:
            self.episode = 0
            self.partner.reset(self.human_rng, b)
            self.rec_target = np.zeros((b, self.memory), dtype=np.int64)
            self.rec_row = np.zeros((b, self.memory), dtype=np.int64)
            self.rec_hit = np.zeros((b, self.memory), dtype=bool)
            self.rec_episode = np.zeros(self.memory, dtype=np.int64)
            self.n_rec = 0
            self.arrivals = 0  # the session's, the ones the record has dropped included
        self.t = 0
        self.pass_index = 0
        c = self.cfg.centre
        self.robot_row = np.full(b, c, dtype=np.int64)
        self.human_row = np.full(b, c, dtype=np.int64)
        self.S[:] = (self.N, c, 0.0, 0.0, c)
        self.target = np.full(b, -1, dtype=np.int64)
        self.latent = np.zeros((b, k))
        self.hits = np.zeros(b, dtype=np.int64)
        self.misses = np.zeros(b, dtype=np.int64)
        self.last_hit = np.zeros(b, dtype=bool)
        return self.observe()

    # the ball's state lives in columns of S
    ball_col = property(lambda self: self.S[:, 0])
    ball_row = property(lambda self: self.S[:, 1])
    ball_vx = property(lambda self: self.S[:, 2])
    ball_vy = property(lambda self: self.S[:, 3])

    # ------------------------------------------------------------------ the transition
    def step(self, action: np.ndarray, human_action: np.ndarray | None = None) -> StepResult:
        """Advance every environment one step. ``human_action`` (PettingZoo view) overrides
        the partner's target at a choice moment where it is < n_targets."""
        n, S = self.N, self.S
        if self.t >= self.T:
            if self.episode < 0:
                raise ResetNeeded("no episode yet: call reset() before step()")
            raise ResetNeeded("episode is over: call reset() before step()")
        self.robot_row = self._move[self.robot_row, action]
        S[:, 4] = self.robot_row
        self.t = t = self.t + 1
        s = t - (n + 1)  # steps since the first serve moment
        q = (s - 1) % (2 * n)  # position in the 2N-step cycle of a pass (when s > 0)
        reward = self._zeros
        if s > 0 and q < n:  # the pass flies towards the robot
            S[:, 0] = n - (q + 1)
            S[:, 1] += S[:, 3]
            if q == n - 1:  # arrival at the robot's column
                hit = self.robot_row == self.target
                reward = hit.astype(np.float32)
                self._record(hit)
                self.pass_index += 1
                # a hit sends the ball straight back; a missed ball is dead
                S[:, 1] = self.target
                S[:, 2] = hit
                S[:, 3] = 0.0
                self.human_row = np.where(hit, self.target, self.human_row)
                if t < self.T and self.cfg.target_changes == "pass":
                    self._choose(human_action)
        elif s > 0:  # return flight; after a miss the human holds a new ball at its row
            S[:, 0] = np.where(self.last_hit, q + 1 - n, n)
            if q == n:
                S[:, 1] = self.human_row
        if s == 0 or (s > 0 and q == 2 * n - 1):
            # the human hits: a straight line from its row to the target, N steps long
            S[:, 2] = -1.0
            S[:, 3] = (self.target - self.human_row) / n
            S[:, 1] = self.human_row
        if t == 1:
            self._choose(human_action)
        return StepResult(self.observe(), reward.copy(), t >= self.T)

    def _record(self, hit: np.ndarray) -> None:
        self.hits += hit
        self.misses += ~hit
        self.last_hit = hit
        if self.n_rec == self.memory:  # keep the latest ``memory`` arrivals
            for arr in (self.rec_target, self.rec_row, self.rec_hit):
                arr[:, :-1] = arr[:, 1:]
            self.rec_episode[:-1] = self.rec_episode[1:]
            self.n_rec -= 1
        i = self.n_rec
        self.rec_target[:, i] = self.target
        self.rec_row[:, i] = self.robot_row
        self.rec_hit[:, i] = hit
        self.rec_episode[i] = self.episode
        self.n_rec += 1
        self.arrivals += 1

    def history(self) -> PassHistory:
        m = self.n_rec
        reach = 2 * self.N
        return PassHistory(
            n_targets=self.K,
            travel_steps=self.N,
            episode=self.episode,
            pass_index=self.pass_index,
            robot_row=self.robot_row,
            reach_lo=np.maximum(self.robot_row - reach, 0),
            reach_hi=np.minimum(self.robot_row + reach, self.K - 1),
            past_target=self.rec_target[:, :m],
            past_row=self.rec_row[:, :m],
            past_hit=self.rec_hit[:, :m],
            past_episode=self.rec_episode[:m],
            arrivals=self.arrivals,
        )

    def _choose(self, human_action: np.ndarray | None) -> None:
        """A choice moment: the partner (or the PettingZoo human agent) sets the target."""
        target, latent = self.partner.choose_batch(self.history())
        target = checked_targets(target, self.K, self.num_envs, self.partner)
        if human_action is not None:
            own = human_action < self.K
            target = np.where(own, human_action, target)
            latent = np.where(
                own[:, None], np.eye(self.K)[np.minimum(human_action, self.K - 1)], latent
            )
        self.target = np.asarray(target, dtype=np.int64)
        self.latent = latent

    # ------------------------------------------------------------------ observation
    def observe(self) -> np.ndarray:
        """The robot's observation (B, 5), each feature scaled to [-1, 1]."""
        cfg = self.cfg
        if cfg.ball_observed and cfg.obs_noise == 0.0:
            return self._S1.dot(self._affine).astype(np.float32)
        if not cfg.ball_observed:  # only the robot's own row
            obs = np.zeros((self.num_envs, OBS_DIM), dtype=np.float32)
            obs[:, 4] = self.S[:, 4] * self._scale[4] + self._offset[4]
            return obs
        seen = self.S.copy()
        noise = self.noise_rng.standard_normal((self.num_envs, 2)) * self.noise_std
        # (np.minimum/np.maximum: np.clip with scalar bounds costs ~10x more on small arrays)
        seen[:, 0] = np.minimum(np.maximum(seen[:, 0] + noise[:, 0], 0.0), self.N)
        seen[:, 1] = np.minimum(np.maximum(seen[:, 1] + noise[:, 1], 0.0), self.K - 1)
        return (seen * self._scale + self._offset).astype(np.float32)

    def info(self) -> dict[str, np.ndarray]:
        """Ground truth per environment (for oracles, tests and plots; never for the policy)."""
        described = self.partner.describe()
        b = self.num_envs
        return {
            "target": self.target.copy(),
            "latent": self.latent.copy(),
            "weights": np.asarray(described["weights"], dtype=float).copy(),
            "human_id": np.asarray(described["human_id"]).copy(),
            "pass_index": np.full(b, self.pass_index),
            "hits": self.hits.copy(),
            "misses": self.misses.copy(),
            "episode": np.full(b, self.episode),
            "t": np.full(b, self.t),
        }

    def state(self) -> dict[str, np.ndarray]:
        """The true (noise-free) positions, for rendering and property tests."""
        return {
            "ball_col": self.ball_col.copy(),
            "ball_row": self.ball_row.copy(),
            "robot_row": self.robot_row.copy(),
            "human_row": self.human_row.copy(),
        }
