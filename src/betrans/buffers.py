"""A sequence replay buffer: whole trajectories of each environment, across episode boundaries.

Transitions are stored by global time step ``g`` (one row per step of the vector env) in a
ring of ``capacity`` rows: slot = g % capacity. Next to each transition the buffer keeps the
global step at which its session (one human) and its episode began, so the window of the
last L steps before any stored transition is plain index arithmetic, batched, with no loop
per sample: steps ``end - L + 1 .. end``, masked where they fall before the session's start
or out of the ring.

Episode ends are time limits (truncation): ``done`` marks them for encoders, but the SAC
target still bootstraps through them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Window:
    """A batch of history windows, oldest step first: arrays (n, L, ...) and a mask (n, L)."""

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    done: np.ndarray
    target: np.ndarray  # ground truth at obs (oracle, sanity checks), -1 where masked
    mask: np.ndarray  # True where the step exists and belongs to the same session
    clock: np.ndarray  # steps since the episode of obs began (0 at a reset), 0 where masked


class SequenceBuffer:
    """Trajectories of ``num_envs`` lock-stepped environments, ``capacity`` steps each."""

    def __init__(self, capacity: int, num_envs: int, obs_dim: int):
        if capacity < 1:
            raise ValueError(f"buffer capacity must be >= 1 step, got {capacity}")
        c, b = capacity, num_envs
        self.capacity, self.num_envs, self.obs_dim = c, b, obs_dim
        self.obs = np.zeros((c, b, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((c, b, obs_dim), dtype=np.float32)
        self.action = np.zeros((c, b), dtype=np.int64)
        self.reward = np.zeros((c, b), dtype=np.float32)
        self.done = np.zeros((c, b), dtype=bool)  # the episode ended with this transition
        self.target = np.full((c, b), -1, dtype=np.int64)  # ground truth at obs (oracle only)
        self.next_target = np.full((c, b), -1, dtype=np.int64)  # ground truth at next_obs
        self.session_origin = np.zeros((c, b), dtype=np.int64)  # global step the session began
        self.episode_origin = np.zeros((c, b), dtype=np.int64)  # global step the episode began
        self.total = 0  # global steps added so far
        self._session = np.zeros(b, dtype=np.int64)
        self._episode = np.zeros(b, dtype=np.int64)

    # ------------------------------------------------------------------ writing
    def origins(self, new_episode: np.ndarray, new_session: np.ndarray) -> None:
        """Declare which environments start an episode / a session with the next step added."""
        self._episode = np.where(new_episode | new_session, self.total, self._episode)
        self._session = np.where(new_session, self.total, self._session)

    @property
    def current_session_origin(self) -> np.ndarray:
        """Session origin of the state the environments are in now (before it is added)."""
        return self._session

    @property
    def current_episode_origin(self) -> np.ndarray:
        """Episode origin of the state the environments are in now (before it is added)."""
        return self._episode

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        done: np.ndarray,
        target: np.ndarray,
        next_target: np.ndarray,
    ) -> int:
        """Store one step of every environment; returns its global index."""
        g, i = self.total, self.total % self.capacity
        self.obs[i] = obs
        self.action[i] = action
        self.reward[i] = reward
        self.next_obs[i] = next_obs
        self.done[i] = done
        self.target[i] = target
        self.next_target[i] = next_target
        self.session_origin[i] = self._session
        self.episode_origin[i] = self._episode
        self.total += 1
        return g

    # ------------------------------------------------------------------ reading
    @property
    def size(self) -> int:
        """Steps currently held per environment."""
        return min(self.total, self.capacity)

    @property
    def oldest(self) -> int:
        return self.total - self.size

    def sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` uniformly drawn (global step, env) pairs."""
        if self.total == 0:
            raise ValueError("cannot sample from an empty buffer")
        g = rng.integers(self.oldest, self.total, size=n)
        env = rng.integers(0, self.num_envs, size=n)
        return g, env

    def slot(self, g: np.ndarray) -> np.ndarray:
        return np.asarray(g) % self.capacity

    def window(self, end: np.ndarray, env: np.ndarray, length: int, origin: np.ndarray) -> Window:
        """Transitions ``end - length + 1 .. end`` of each (end, env), oldest first.

        ``origin`` is the global step where the window's session began: steps before it
        (another human), after the session's end (the next human, when ``end`` reaches past
        it) or no longer in the ring are masked out and zero-filled (target: -1).
        """
        end, env, origin = np.asarray(end), np.asarray(env), np.asarray(origin)
        g = end[:, None] + np.arange(1 - length, 1)[None, :]  # (n, L)
        mask = (g >= np.maximum(origin, self.oldest)[:, None]) & (g >= 0)
        mask &= g < self.total
        s = np.where(mask, g, 0) % self.capacity
        e = np.broadcast_to(env[:, None], s.shape)
        mask &= self.session_origin[s, e] == origin[:, None]
        m3 = mask[..., None]
        zero = np.float32(0.0)
        return Window(
            obs=np.where(m3, self.obs[s, e], zero),
            action=np.where(mask, self.action[s, e], 0),
            reward=np.where(mask, self.reward[s, e], zero),
            next_obs=np.where(m3, self.next_obs[s, e], zero),
            done=mask & self.done[s, e],
            target=np.where(mask, self.target[s, e], -1),
            mask=mask,
            clock=np.where(mask, g - self.episode_origin[s, e], 0),
        )

    def state_dict(self) -> dict[str, object]:
        keys = ["obs", "next_obs", "action", "reward", "done", "target", "next_target"]
        keys += ["session_origin", "episode_origin", "total", "_session", "_episode"]
        return {k: getattr(self, k) for k in keys}

    def load_state_dict(self, d: dict[str, object]) -> None:
        for k, v in d.items():
            setattr(self, k, v)
