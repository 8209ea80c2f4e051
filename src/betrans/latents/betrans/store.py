"""The latent store: SAC's latents of the training buffer's steps, kept current round robin.

Running the transformer for every SAC batch would cost many SAC updates, so the source keeps,
per buffer cell (slot, env), the latent z of the step stored there and the latent z_next of
its next state, each tagged with the global step it belongs to (a tag that does not match
is a miss, encoded on demand). Entries are written at acting time and re-encoded after each
fine-tuning round, a share of the stored steps at a time, round robin.

The next-state rule (``next_is_successor``): z_next of step g is the latent at position g+1
of g's session with state token next_obs[g]. It is the latent of step g+1 unless g ends an
episode (next_obs[g] is then the final observation, not the reset one) or the session (step
g+1 is then read in another human's window; a session end is also an episode end). There,
and only there, z_next is encoded apart.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from betrans.buffers import SequenceBuffer


def next_is_successor(buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray) -> np.ndarray:
    """Where the latent of step g's next state is the latent of step g+1 (stored, or the live
    step when g is the newest): g ends no episode and g+1 is in g's session."""
    g, env = np.asarray(g), np.asarray(env)
    s = buffer.slot(g)
    stored = g + 1 < buffer.total
    o_next = np.where(
        stored,
        buffer.session_origin[buffer.slot(g + 1), env],
        np.asarray(buffer.current_session_origin)[env],
    )
    return ~buffer.done[s, env] & (buffer.session_origin[s, env] == o_next)


class LatentStore:
    """z and z_next of every (slot, env) of one buffer, tagged with their global step."""

    def __init__(self, capacity: int, num_envs: int, dim: int):
        shape = (capacity, num_envs)
        self.z = np.zeros((*shape, dim), dtype=np.float32)
        self.z_next = np.zeros((*shape, dim), dtype=np.float32)
        self.tag = np.full(shape, -1, dtype=np.int64)
        self.tag_next = np.full(shape, -1, dtype=np.int64)
        self.refresh_ptr = 0

    def fits(self, buffer: SequenceBuffer) -> bool:
        return self.tag.shape == (buffer.capacity, buffer.num_envs)

    def put(self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray, z: np.ndarray) -> None:
        """Latents z (n, dim) of steps (g, env)."""
        s = buffer.slot(g)
        self.z[s, env] = z
        self.tag[s, env] = g

    def put_next(
        self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray, z: np.ndarray
    ) -> None:
        """Latents (n, dim) of the next states of steps (g, env)."""
        s = buffer.slot(g)
        self.z_next[s, env] = z
        self.tag_next[s, env] = g

    def put_with_predecessor(
        self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray, z: np.ndarray
    ) -> np.ndarray:
        """Store the latents z of steps (g, env), also as z_next of step g-1 where the
        next-state rule says so; returns where z_next of g itself must be encoded apart."""
        self.put(buffer, g, env, z)
        prev = g - 1
        ok = prev >= buffer.oldest
        ok[ok] = next_is_successor(buffer, prev[ok], env[ok])
        self.put_next(buffer, prev[ok], env[ok], z[ok])
        return ~next_is_successor(buffer, g, env)

    def get(
        self, buffer: SequenceBuffer, g: np.ndarray, env: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """z, z_next (copies) of steps (g, env) and where each missed (tag mismatch)."""
        s = buffer.slot(g)
        return (
            self.z[s, env],
            self.z_next[s, env],
            self.tag[s, env] != g,
            self.tag_next[s, env] != g,
        )

    def refresh_steps(self, buffer: SequenceBuffer, fraction: float) -> np.ndarray:
        """The next ``fraction`` of the stored steps, round robin over the ring."""
        n_steps = max(1, int(round(fraction * buffer.size)))
        lo, hi = buffer.oldest, buffer.total
        p = self.refresh_ptr if lo <= self.refresh_ptr < hi else lo
        steps = (p + np.arange(n_steps) - lo) % (hi - lo) + lo
        self.refresh_ptr = int(steps[-1]) + 1
        return steps

    _STATE = ("z", "z_next", "tag", "tag_next", "refresh_ptr")  # everything it holds

    def state_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self._STATE}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> LatentStore:
        store = cls.__new__(cls)
        for k in cls._STATE:
            setattr(store, k, state[k])
        return store
