"""BeTrans: the behaviour transformer as a latent source for SAC (the paper's contribution).

Mapped to the paper (sections "BeTrans", "RL method", Algorithm 1); docs/betrans.md has the
full account with every default and its source. One module per idea:

- ``betrans.latents.gpt`` (**transformer**): GPT-2 trunk over the token stream s_t, a_t,
  r_{t+1}, s_{t+1}, d_{t+1} of the robot's own experience, across episode boundaries within
  a session (one human), and its read-out heads.
- ``windows`` (**window scheme**): which steps each latent is read from (blocks of ``chunk``
  steps, windows that never cross a session start) and the training windows of that shape.
- ``losses`` (**losses**, pure functions): pre-training prediction of (s, a, r, s', d) on
  ``pretrain_steps`` random-action steps the trainer collects; fine-tuning J_DN = J_sr
  (+ ``kl_weight`` * KL(q(v) || N(0, I)) for the continuous latent).
- ``dynamics`` (**dynamics network**, MLP 2 x 256): s_t, v_t and a_t..a_{t+H-1} ->
  s_{t+1..t+H}, r_{t+1..t+H} (H = ``horizon``; H = 1 is the one-step DN), fed a
  reparameterised Gaussian or a straight-through Gumbel-softmax sample of v_t. J_DN updates
  the transformer (lr 4e-4) and the DN (lr 1e-3) together.
- ``store`` (**latent store**): SAC's latents of the stored steps, refreshed round robin, and
  the one rule for the latent of a next state at episode and session ends.
- ``reading`` (``LatentReader``): the latents SAC sees, detached (continuous: the Gaussian
  mean; discrete: the one-hot of the argmax): the full-window forward, the live latents
  through a KV cache, the store's latents of replayed steps.
- ``source`` (``BeTransLatent``): the seam; pre-training and fine-tuning.
- ``config`` (``BeTransConfig``): every option, its default and its source.
"""

from betrans.latents.betrans.config import BeTransConfig
from betrans.latents.betrans.dynamics import DynamicsNetwork
from betrans.latents.betrans.reading import BeTransContext, LatentReader
from betrans.latents.betrans.source import BeTransLatent

__all__ = ["BeTransConfig", "BeTransContext", "BeTransLatent", "DynamicsNetwork", "LatentReader"]
