"""Co-pass as a ``gymnasium.Env`` and as a native ``gymnasium.vector.VectorEnv``.

## Description
A robot (paddle at column 0) and a simulated human (paddle at column N) pass a ball across
``travel_steps`` = N columns. The human passes to one of ``n_targets`` = K rows on the robot's
side; the ball needs N steps to get there, and the robot, moving one row per step, must be on
that row when it arrives. Where the human passes depends on its hidden, history-dependent
behaviour (``betrans.humans``); a robot that predicts it scores more. This is the paper's
co-pass (sections "Simulation Platform" and "Human agent model"; docs/copass.md).

## Action space
``Discrete(3)``: 0 moves the robot down one row, 1 stays, 2 moves up one row (clipped).

## Observation space
``Box(-1, 1, (5,), float32)``: ball column, ball row, ball x- and y-velocity, robot row, each
scaled to [-1, 1]. With ``obs_noise`` the observed ball position is perturbed (and clipped to
the field); with ``ball_observed=False`` the four ball features are 0. Never the target.

## Rewards
+1 for each intercept, nothing else.

## Starting state
Robot and human on the centre row, the ball held by the human, who serves after N+1 steps.

## Episode end
After ``passes`` passes, ``2 N passes + 1`` steps: ``truncated`` (a time limit), never
``terminated``. The same human stays for ``session_episodes`` episodes (``reset()`` without a
seed continues the session; ``reset(seed=...)`` starts a fresh one).

## Arguments
Every field of ``betrans.envs.config.CoPassConfig`` (``travel_steps``, ``n_targets``,
``passes``, ``preset``, ``obs_noise``, ``ball_observed``, ``session_episodes``,
``humans``, ``partner_options``, ...; the simulated human's ``population``, ``stochastic``,
``drift``, ``lf_episodes`` go to the ``biased`` partner's options), plus ``partner`` (a
partner's name, ``"biased"`` or ``"module:Class"`` (``betrans.partners``), or a partner
object; see ``betrans.humans.partner``) and ``render_mode`` ("rgb_array" or "ansi").

## Info
``target``, ``latent`` (the mixture p(z)), ``weights``, ``human_id``, ``pass_index``,
``hits``, ``misses``, ``episode``: ground truth for oracles, tests and plots only.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from betrans.envs.config import HUMAN_KEYS, CoPassConfig
from betrans.envs.core import N_ACTIONS, OBS_DIM, CoPassCore, StepResult
from betrans.plain import generator_from_state, generator_state

RENDER_MODES = ("rgb_array", "ansi")


def _config(config: CoPassConfig | None, kwargs: dict[str, Any]) -> CoPassConfig:
    valid = {f.name for f in fields(CoPassConfig)} | set(HUMAN_KEYS)
    unknown = sorted(set(kwargs) - valid)
    if unknown:
        raise ValueError(f"unknown co-pass argument(s) {unknown}; valid: {sorted(valid)}")
    if config is not None:
        return config.replace(**kwargs) if kwargs else config
    return CoPassConfig(**kwargs)


def _partner_arg(partner: object | None, kwargs: dict[str, Any]) -> object | None:
    """A partner given by name (``partner="biased"``, ``"module:Class"``) is the config's
    ``partner`` field (moved into ``kwargs``); an object is the user's partner itself."""
    if isinstance(partner, str):
        kwargs["partner"] = partner
        return None
    return partner


def _check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")


def whole_action(value: Any, n: int) -> int | None:
    """``value`` as an action index 0..n-1 if it is one (1, np.int64(1), 1.0), else None (1.5,
    "1", 3, None): int() alone would take 1.5 for 1."""
    try:
        a = int(value)
    except (TypeError, ValueError):
        return None
    return a if a == value and 0 <= a < n else None


def robot_spaces() -> tuple[spaces.Box, spaces.Discrete]:
    return spaces.Box(-1.0, 1.0, (OBS_DIM,), np.float32), spaces.Discrete(N_ACTIONS)


class SingleGame:
    """What the gym env and the PettingZoo view share: one core, its info, trail and render."""

    def _setup(
        self,
        config: CoPassConfig | None,
        partner: object | None,
        render_mode: str | None,
        kwargs: dict[str, Any],
    ) -> None:
        partner = _partner_arg(partner, kwargs)
        self.config = _config(config, kwargs)
        _check_render_mode(render_mode)
        self.render_mode = render_mode
        self.core = CoPassCore(self.config, 1, partner)
        self._info: dict[str, Any] = {}
        self._trail: list[tuple[float, float]] = []

    def _begin(self, seed: int | None) -> np.ndarray:
        """Reset the core (a seed starts a fresh session); the robot's first observation."""
        if seed is not None:
            self.core.seed(seed)
        obs = self.core.reset()
        self._info = self._make_info()
        self._trail = []
        return obs[0]

    def _advance(self, action: Any, human_action: np.ndarray | None = None) -> StepResult:
        """One step of the core; the info is rebuilt only when it changed."""
        core = self.core
        pass_before, target_before = core.pass_index, core.target
        res = core.step(action, human_action)
        if core.pass_index != pass_before or core.target is not target_before:
            self._info = self._make_info()  # a choice moment or an arrival
        if self.render_mode is not None:
            self._trail = [
                *self._trail[-3 * core.N :],
                (float(core.ball_col[0]), float(core.ball_row[0])),
            ]
        return res

    def _fresh_info(self) -> dict[str, Any]:
        info = dict(self._info)
        info["t"] = self.core.t
        info["latent"] = info["latent"].copy()
        info["weights"] = info["weights"].copy()
        return info

    def _make_info(self) -> dict[str, Any]:
        info = self.core.info()
        return {k: (v.item(0) if v.ndim == 1 else v[0]) for k, v in info.items()}

    def render(self) -> np.ndarray | str | None:
        from betrans.envs.render import render_ansi, render_rgb

        if self.render_mode == "rgb_array":
            return render_rgb(self.core, 0, self._trail)
        if self.render_mode == "ansi":
            return render_ansi(self.core, 0)
        return None


class CoPassEnv(SingleGame, gym.Env):
    """One co-pass game (see the module docstring)."""

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 8}

    def __init__(
        self,
        config: CoPassConfig | None = None,
        partner: object | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        self._setup(config, partner, render_mode, kwargs)
        self.observation_space, self.action_space = robot_spaces()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        return self._begin(seed), self._fresh_info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = whole_action(action, N_ACTIONS)
        if a is None:
            raise ValueError(f"action must be 0, 1 or 2 (down, stay, up), got {action!r}")
        res = self._advance(a)  # an int indexes the move table faster than a 1-element array
        return res.obs[0], float(res.reward[0]), False, res.truncated, self._fresh_info()


class CoPassVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` co-pass games stepped together by one batched core.

    Autoreset is same-step: when an episode ends (all environments end together), the
    returned observation is the next episode's first, and ``info["final_obs"]`` and
    ``info["final_info"]`` hold the last ones.
    """

    metadata = {
        "render_modes": list(RENDER_MODES),
        "render_fps": 8,
        "autoreset_mode": AutoresetMode.SAME_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        config: CoPassConfig | None = None,
        partner: object | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        partner = _partner_arg(partner, kwargs)
        self.config = _config(config, kwargs)
        _check_render_mode(render_mode)
        self.render_mode = render_mode
        self.core = CoPassCore(self.config, num_envs, partner)
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = robot_spaces()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._info: dict[str, Any] = {}
        self._false = np.zeros(num_envs, dtype=bool)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.core.seed(seed)
        obs = self.core.reset()
        self._info = self.core.info()
        return obs, dict(self._info)

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
            a = self._check_actions(a)
        elif a.min() < 0 or a.max() >= N_ACTIONS:
            raise ValueError(f"actions must be 0, 1 or 2 (down, stay, up), got {a}")
        core = self.core
        before = (core.pass_index, core.target)
        res = core.step(a)
        if core.pass_index != before[0] or core.target is not before[1]:
            self._info = core.info()
        info = dict(self._info)
        info["t"] = np.full(self.num_envs, core.t)
        obs = res.obs
        truncated = np.full(self.num_envs, res.truncated)
        if res.truncated:
            info["final_obs"] = obs
            info["final_info"] = info.copy()
            info["_final_obs"] = info["_final_info"] = np.ones(self.num_envs, dtype=bool)
            obs = core.reset()
            self._info = core.info()
            info.update(self._info)
        return obs, res.reward, self._false.copy(), truncated, info

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything that changes as the envs play, as arrays and plain values (for
        ``torch.save`` through ``betrans.plain``); rebuild the env from its config and
        ``load_state_dict`` to continue exactly. Raises ``TypeError`` for a partner that
        cannot be saved (no ``state_dict``)."""
        return {
            "core": self.core.state_dict(),
            "info": self._info,
            "np_random": generator_state(self._np_random),
            "np_random_seed": self._np_random_seed,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.core.load_state_dict(state["core"])
        self._info = dict(state["info"])
        self._np_random = generator_from_state(state["np_random"])
        self._np_random_seed = state["np_random_seed"]

    def _check_actions(self, a: np.ndarray) -> np.ndarray:
        try:
            cast = a.astype(np.int64, casting="safe").reshape(self.num_envs)
        except (TypeError, ValueError):
            raise ValueError(
                f"actions must be {self.num_envs} integers in 0..2 (down, stay, up), got {a!r}"
            ) from None
        if cast.min() < 0 or cast.max() >= N_ACTIONS:
            raise ValueError(f"actions must be 0, 1 or 2 (down, stay, up), got {a}")
        return cast

    def render(self) -> tuple[Any, ...] | None:
        from betrans.envs.render import render_ansi, render_rgb

        if self.render_mode == "rgb_array":
            return tuple(render_rgb(self.core, i, []) for i in range(self.num_envs))
        if self.render_mode == "ansi":
            return tuple(render_ansi(self.core, i) for i in range(self.num_envs))
        return None
