"""The window scheme: which steps the latent of a step is read from, and their tokens.

Within a session that began at global step o, steps are grouped into blocks of C = ``chunk``
steps aligned to o: block b covers steps b..b+C-1 and its window starts at
ws = max(o, b - C). The latent of step t in block b is read at the s_t token of the window
holding steps ws..t-1 in full and then s_t, i.e. C..2C-1 steps of look-back (fewer at a
session start). One causal forward over the full steps ws..b+C-1 therefore yields the latents
of all of b's steps; the robot's KV cache is rebuilt (re-prefilled with the C steps before b)
at each block start and otherwise grows by 5 tokens per step (1 with one token per step).
Pre-training, fine-tuning and refresh run on the same windows, so the transformer is trained
where it is read.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from betrans.buffers import SequenceBuffer, Window
from betrans.devices import to


def block_start(g: np.ndarray, origin: np.ndarray, chunk: int) -> np.ndarray:
    """First step of the block holding step g of the session that began at ``origin``."""
    return origin + (g - origin) // chunk * chunk


def window_start(g: np.ndarray, origin: np.ndarray, chunk: int) -> np.ndarray:
    """First step of the window in which step g's latent is read (g >= origin)."""
    return np.maximum(origin, block_start(g, origin, chunk) - chunk)


def steps(
    buffer: SequenceBuffer, start: np.ndarray, env: np.ndarray, length: int, origin: np.ndarray
) -> Window:
    """Steps start..start+length-1 of each (start, env), masked (and zero) where not stored or
    not in the session that began at ``origin``: a window never crosses a session start."""
    return buffer.window(np.asarray(start) + length - 1, env, length, origin)


def tokens(
    w: Window, T: int, n_actions: int, device: torch.device | str = "cpu"
) -> dict[str, Tensor]:
    """Token inputs of the first T full steps of windows ``w`` (see ``betrans.latents.gpt``),
    on ``device``."""
    return {
        "states": to(w.obs[:, :T], device),
        "actions": F.one_hot(to(w.action[:, :T], device), n_actions).float(),
        "rewards": to(w.reward[:, :T], device),
        "next_states": to(w.next_obs[:, :T], device),
        "dones": to(w.done[:, :T].astype(np.float32), device),
    }


def transition(tok: dict[str, Tensor]) -> dict[str, Tensor]:
    """The transition part (a, r, s', d) of token inputs."""
    return {k: v for k, v in tok.items() if k != "states"}


def as_step_tokens(tok: dict[str, Tensor]) -> dict[str, Tensor]:
    """The one-token-per-step inputs of full steps' token inputs ``tok``: each step's state
    and the transition into it (step k-1's; zeros, and ignored, for the window's first)."""
    into = {
        k: torch.cat([torch.zeros_like(v[:, :1]), v[:, :-1]], 1) for k, v in transition(tok).items()
    }
    return {"states": tok["states"], **into}


def step_tokens(
    w: Window, n: int, n_actions: int, device: torch.device | str = "cpu"
) -> dict[str, Tensor]:
    """Inputs of one token per step for steps 0..n-1 of windows ``w`` (``as_step_tokens``)."""
    return as_step_tokens(tokens(w, n, n_actions, device))


@dataclass
class TrainingWindows:
    """Training windows of the cache's shape: ``w`` holds steps ws..ws+2C+H-2 of each row
    (the window, its block and H-1 steps beyond for the DN's forecasts)."""

    w: Window
    first: np.ndarray
    """(n,) index, within the window, of the block's first step."""
    span: np.ndarray
    """(n,) steps of the window up to the block's end (the steps pre-training reads)."""


def sample_windows(
    buffer: SequenceBuffer, rng: np.random.Generator, n: int, chunk: int, horizon: int
) -> TrainingWindows:
    """``n`` training windows: the block of a uniformly drawn stored step, with its window
    start, plus ``horizon`` - 1 steps beyond the block for the forecasts."""
    g, env = buffer.sample(rng, n)
    origin = buffer.session_origin[buffer.slot(g), env]
    b = block_start(g, origin, chunk)
    ws = window_start(g, origin, chunk)
    w = steps(buffer, ws, env, 2 * chunk + horizon - 1, origin)
    return TrainingWindows(w, first=b - ws, span=(b + chunk - ws).astype(np.int64))
