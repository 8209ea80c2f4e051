"""Co-pass as a two-agent PettingZoo ``ParallelEnv``: the robot and the human both act.

## Description
The same game as ``betrans.envs.copass.CoPassEnv``, on the same ``CoPassCore`` (one
environment), so the same seed and robot actions give the same game when the human defers to
the simulated human. The human agent may instead choose where each pass goes.

## Agents
``["robot", "human"]``, both acting at every step.

## Action spaces
* robot: ``Discrete(3)``, as the gym env (0 down, 1 stay, 2 up one row).
* human: ``Discrete(K + 1)``: ``0..K-1`` passes to that row of the robot's side, ``K``
  (``env.defer_action``) lets the built-in simulated human (or the configured partner)
  choose. Only the action at a *choice moment* counts: the step from ``t = 0`` to ``t = 1``
  of each episode, and in the "changing" preset (``target_changes="pass"``) also every step
  on which a pass arrives at the robot (but the last). A missing human action defers.

## Observation spaces
* robot: ``Box(-1, 1, (5,))``, as the gym env (noise and ``ball_observed`` apply).
* human: ``Box(-1, 1, (6,))``: the true ball column, row, x- and y-velocity, robot row and
  human row, scaled to [-1, 1] like the robot's features.

## Rewards
The team reward for both: +1 for each intercept.

## Episode end
``2 N passes + 1`` steps; both agents are truncated (never terminated) and ``agents``
becomes empty until ``reset()``.

## Arguments
As ``CoPassEnv``: a ``CoPassConfig`` or its fields as keyword arguments, ``partner`` and
``render_mode`` ("rgb_array" or "ansi").

## Info
Each agent gets the gym env's info dict (``target``, ``latent``, ``weights``, ``human_id``,
``pass_index``, ``hits``, ``misses``, ``episode``, ``t``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from betrans.envs.config import CoPassConfig
from betrans.envs.copass import RENDER_MODES, SingleGame, robot_spaces, whole_action
from betrans.envs.core import N_ACTIONS, ResetNeeded

AGENTS = ("robot", "human")
HUMAN_OBS_DIM = 6  # ball column, ball row, ball vx, ball vy, robot row, human row


class CoPassParallelEnv(SingleGame, ParallelEnv):
    """Co-pass with a robot agent and a human agent (see the module docstring)."""

    metadata = {
        "name": "copass_v0",
        "render_modes": list(RENDER_MODES),
        "render_fps": 8,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        config: CoPassConfig | None = None,
        partner: object | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        self._setup(config, partner, render_mode, kwargs)
        core = self.core
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        k = self.config.n_targets
        robot_obs, robot_act = robot_spaces()
        human_obs = spaces.Box(-1.0, 1.0, (HUMAN_OBS_DIM,), np.float32)
        self.observation_spaces = {"robot": robot_obs, "human": human_obs}
        self.action_spaces = {"robot": robot_act, "human": spaces.Discrete(k + 1)}
        r = core.row_scale
        self._human_scale = np.array([2.0 / core.N, r, 1.0, core.vy_scale, r, r])
        self._human_offset = np.array([-1.0, -1.0, 0.0, 0.0, -1.0, -1.0])

    @property
    def defer_action(self) -> int:
        """The human action that lets the simulated human choose (``n_targets``)."""
        return self.config.n_targets

    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start the next episode; ``seed`` starts a fresh session of humans (as the gym env)."""
        robot_obs = self._begin(seed)
        self.agents = list(self.possible_agents)
        return {"robot": robot_obs, "human": self._human_obs()}, self._infos()

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            when = "no episode yet" if self.core.episode < 0 else "episode is over"
            raise ResetNeeded(f"{when}: call reset() before step()")
        if "robot" not in actions:
            raise ValueError("actions must hold the robot's action")
        a = whole_action(actions["robot"], N_ACTIONS)
        if a is None:
            raise ValueError(
                f"robot action must be 0, 1 or 2 (down, stay, up), got {actions['robot']!r}"
            )
        h = whole_action(actions.get("human", self.defer_action), self.defer_action + 1)
        if h is None:
            h = actions["human"]
            raise ValueError(
                f"human action must be a row 0..{self.defer_action - 1} or "
                f"{self.defer_action} (defer), got {h!r}"
            )
        res = self._advance(np.array([a]), human_action=np.array([h]))
        obs = {"robot": res.obs[0], "human": self._human_obs()}
        reward = float(res.reward[0])
        rewards = dict.fromkeys(AGENTS, reward)
        terminations = dict.fromkeys(AGENTS, False)
        truncations = dict.fromkeys(AGENTS, bool(res.truncated))
        infos = self._infos()
        if res.truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _human_obs(self) -> np.ndarray:
        core = self.core
        s = np.append(core.S[0], core.human_row[0])
        return (s * self._human_scale + self._human_offset).astype(np.float32)

    def _infos(self) -> dict[str, dict[str, Any]]:
        return {agent: self._fresh_info() for agent in AGENTS}

    def close(self) -> None:
        pass


def parallel_env(**kwargs: Any) -> CoPassParallelEnv:
    """PettingZoo-style factory: ``parallel_env(preset="changing", render_mode="ansi")``."""
    return CoPassParallelEnv(**kwargs)
