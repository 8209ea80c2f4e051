"""The options of the BeTrans latent source, each with its default and where it comes from."""

from __future__ import annotations

from dataclasses import dataclass

from betrans.checks import check_int, is_real
from betrans.latents.gpt import LATENT_KINDS, LAYOUTS, TOKENS_PER_STEP

#: what the dynamics network reads besides s_t and v_t (``BeTransConfig.dn_inputs``)
DN_INPUTS = ("clock", "first", "actions")
#: which entries of the next states the dynamics network's J_sr scores (``dn_forecast``)
DN_FORECASTS = ("state", "ball", "arrival")

#: the chunk nearest the paper's 25-step window (block 125): a look-back of 12..23 steps;
#: used where the game gives no history
PAPER_CHUNK = 12


def lookback(lf_episodes: int, episode_steps: int) -> int:
    """Steps of history the simulated human's rule reads: its z_lf window of ``lf_episodes``
    episodes (``PAPER_CHUNK`` when the game's episode length is not known)."""
    return max(1, lf_episodes * episode_steps) if episode_steps > 0 else PAPER_CHUNK


@dataclass
class BeTransConfig:
    """Options of the BeTrans latent source (``--latent-opt name=value``)."""

    kind: str = "continuous"
    """'continuous' (diagonal Gaussian, KL to N(0, I)) or 'discrete' (Gumbel-softmax);
    paper: both investigated."""
    latent_dim: int | None = None
    """Width of v. None: 16 for continuous (a choice: the paper gives no size; the probe of
    docs/calibration.md used 16), max(16, n_targets) for discrete, which must be
    >= n_targets (paper: the discrete latent needs at least one category per target)."""
    n_layer: int = 2
    """Transformer blocks. Paper: GPT-2 small, 12; 2 by default for CPU cost (~139 ms per
    layer per 32 x 125 training step on this machine). ``n_layer=12`` is the paper's depth."""
    n_embd: int = 192
    """Token width H (paper: 192)."""
    n_head: int = 12
    """Attention heads (paper: 12)."""
    block_size: int | None = None
    """Positions of the transformer. None: tokens_per_step * 2 * chunk, what the window scheme
    uses. The paper's 125 tokens (25 timesteps) is ``block_size=125 chunk=12``, one flag
    away."""
    tokens_per_step: int = TOKENS_PER_STEP
    """Tokens a timestep takes in the transformer's window. 5: the paper's s, a, r, s', d, one
    token each. 1: one token per step, its state's embedding plus those of the transition
    into it (``betrans.latents.gpt``): the same information at each latent's read-out, in a
    fifth of the positions, 6-8x cheaper to train at the derived window
    (docs/betrans.md, "One token per step")."""
    chunk: int | None = None
    """C: steps per cache block; latents see C..2C-1 steps of look-back. None: the history
    the simulated human's rule reads, ``lf_episodes * episode_steps`` (the previous episode in
    experiments 1-3, the previous ten in experiment 4), so every latent sees all of it (the
    paper chose its block size for the look-back). 12 is the largest C with 2C full steps in
    the paper's 125 tokens (look-back 12..23 steps)."""
    pretrain_steps: int = 10_000
    """Random-action env steps (summed over ``pretrain_envs``) collected for pre-training
    (paper: 10,000 time steps)."""
    pretrain_envs: int = 4
    """Parallel co-pass environments for the pre-training data (choice; as the trainer's)."""
    pretrain_updates: int = 500
    """Gradient steps of pre-training (not in the paper). 500 x 32 windows of 24 steps sees
    each of the 10k steps about 38 times; ~2.5 min at n_layer=2 on one CPU thread."""
    batch_size: int = 32
    """Windows per transformer gradient step, pre-training and fine-tuning (paper: 32)."""
    bt_lr: float = 4e-4
    """Adam learning rate of the transformer (paper: 4e-4), also used for pre-training."""
    dn_lr: float = 1e-3
    """Adam learning rate of the dynamics network (paper: 1e-3)."""
    dn_hidden: int = 256
    """Width of the DN's two hidden layers (paper: 2 x 256)."""
    horizon: int | None = None
    """DN forecast horizon H (steps of s', r predicted from s_t, v_t, a_t..a_{t+H-1}).
    None: 2 * travel_steps, a choice of the paper's non-Markovian variant: the probe of
    docs/calibration.md found the one-step loss (H=1, the paper's Markovian variant, one
    flag away) left the latent at an untrained encoder's level, while H = 2N did better.
    2N is one pass of the ball."""
    dn_inputs: str = "clock"
    """What the DN reads besides s_t and v_t. "clock" (default): the action a_t and the
    episode clock (one-hot of s_t's step within its episode), so that the only knowledge of
    the human's target it can use is v's. "first": a_t only, no clock. "actions": the actions
    a_t..a_{t+H-1} and no clock (the paper's non-Markovian DN as first implemented here): a
    robot that moves towards where the served ball lands reveals the target through its
    future actions, so that DN reaches the same J_sr with or without the target, while the
    episode clock (which the observation lacks) halves J_sr, and v learns the clock
    (docs/betrans.md, "What the DN needs")."""
    dn_forecast: str = "arrival"
    """What the DN forecasts and J_DN scores. "arrival" (default): all five entries of
    s_{t+1..t+H}, and besides them the ball's row at its next arrival at the robot's side
    (the target the human chose, seen then; its time follows from the episode clock, since
    every pass takes 2N steps), forecast by one more head of the DN, whatever the horizon:
    a DN given the true target as v halves this J_DN, against 12-16% for "state". "state"
    (the paper's; the default before 0.8.0): all five entries of the next states alone.
    "ball": the ball's four (column, row, velocity), which the human's choice of target
    decides, and not the robot's own row, which after a_t depends on the robot's later
    actions that the DN does not read. Measured in docs/betrans.md ("What the DN is asked
    to forecast")."""
    pretrain_dn: bool = True
    """Also train v and the DN with J_DN during pre-training (on the random-action data),
    so that fine-tuning starts from a latent already shaped by the forecast. False: the
    paper's pre-training of the prediction losses alone, which never reach the latent
    heads."""
    log_std_init: float | None = -2.0
    """Initial bias of the continuous latent's log-std head (its weights start at 0 then), so
    that v starts as the mean plus little noise. None: PyTorch's default init (log-std ~ 0,
    v mostly noise until J_DN has shrunk it)."""
    kl_weight: float = 1e-3
    """Weight of KL(q(v|h) || N(0, I)) in J_DN, continuous only (paper: KL used, weight not
    given; 1e-3 as in the calibration prototype's probe (docs/calibration.md))."""
    logit_init_std: float | None = None
    """Initial spread of the discrete latent's logits: their head's weights start as
    N(0, (logit_init_std / sqrt(n_embd))^2), so that the logits of a (layer-normed) hidden
    state spread about this much over the categories. None: the GPT heads' init (weights
    std 0.02, logits ~0.02 sqrt(n_embd), 0.16 at n_embd 64), beside which the Gumbel noise
    (std 1.28) decides the sample, so the DN first sees v as noise."""
    gumbel_tau: float = 1.0
    """Gumbel-softmax temperature of the discrete latent (straight-through; paper: Gumbel-
    softmax, temperature not given; 1.0 is Jang et al.'s starting value)."""
    update_every: int = 1000
    """Env steps (summed over environments) between fine-tuning rounds (paper: every 1000
    timesteps)."""
    updates_per_round: int = 5
    """DN gradient steps per round (paper: five batches per 1000 timesteps)."""
    refresh_fraction: float = 0.1
    """Share of the stored steps whose SAC latents are re-encoded after each round, round
    robin (1.0: all, every round; 0: latents stay as computed at acting time)."""
    latent_tau: float = 1.0
    """Which transformer SAC's latents are read from. 1.0: the fine-tuned one itself (the
    paper's). Below 1: a Polyak-averaged copy (of the pre-trained transformer, where it
    pre-trains) that moves this share of the way to the fine-tuned transformer after each
    round (as SAC's target critics follow its critics), so that SAC's input changes slowly;
    0: the pre-trained one, frozen, while J_DN still trains the transformer
    (docs/betrans.md measures it)."""

    def validate(
        self, n_targets: int, travel_steps: int, lf_episodes: int = 1, episode_steps: int = 0
    ) -> None:
        """Raise ValueError naming the first option outside its valid range; resolve the
        None defaults of ``horizon``, ``latent_dim``, ``chunk`` and ``block_size``
        (``chunk``'s from ``lookback(lf_episodes, episode_steps)``)."""

        def bad(name: str, rng: str) -> None:
            raise ValueError(f"BeTransConfig.{name} must be {rng}, got {getattr(self, name)!r}")

        if self.tokens_per_step not in LAYOUTS or isinstance(self.tokens_per_step, bool):
            bad("tokens_per_step", " or ".join(str(k) for k in LAYOUTS))
        P = self.tokens_per_step
        if self.chunk is None:
            self.chunk = lookback(lf_episodes, episode_steps)
        if self.block_size is None and isinstance(self.chunk, int):
            self.block_size = 2 * P * self.chunk

        if self.kind not in LATENT_KINDS:
            bad("kind", " or ".join(map(repr, LATENT_KINDS)))
        ints = {
            "n_layer": 1,
            "n_embd": 1,
            "n_head": 1,
            "chunk": 1,  # before block_size, which defaults to 2 * tokens_per_step * chunk
            "block_size": 2 * P,  # a window of one chunk at the least
            "pretrain_steps": 0,
            "pretrain_envs": 1,
            "pretrain_updates": 0,
            "batch_size": 1,
            "dn_hidden": 1,
            "update_every": 1,
            "updates_per_round": 0,
        }
        for name, lo in ints.items():
            check_int(f"BeTransConfig.{name}", getattr(self, name), lo)
        if self.n_embd % self.n_head:
            bad("n_head", f"a divisor of n_embd={self.n_embd}")
        if self.block_size % P:
            bad("block_size", f"a multiple of {P}")
        if 2 * self.chunk * P > self.block_size:
            bad(
                "chunk",
                f"<= block_size / {2 * P} = {self.block_size // (2 * P)} (a window holds up to 2 "
                f"chunks of {P} tokens a step): raise block_size to {2 * P * self.chunk} or "
                "lower chunk",
            )
        for name in ("bt_lr", "dn_lr", "gumbel_tau"):
            v = getattr(self, name)
            if not is_real(v) or not v > 0:
                bad(name, "a finite number > 0")
        if self.dn_inputs not in DN_INPUTS:
            bad("dn_inputs", " or ".join(repr(k) for k in DN_INPUTS))
        if self.dn_forecast not in DN_FORECASTS:
            bad("dn_forecast", " or ".join(repr(k) for k in DN_FORECASTS))
        if not isinstance(self.pretrain_dn, bool):
            bad("pretrain_dn", "true or false")
        if self.log_std_init is not None and not (
            is_real(self.log_std_init) and -10 <= self.log_std_init <= 2
        ):
            bad("log_std_init", "a number in [-10, 2] or None")
        if self.logit_init_std is not None and not (
            is_real(self.logit_init_std) and 0 < self.logit_init_std <= 100
        ):
            bad("logit_init_std", "a number in (0, 100] or None")
        if not is_real(self.kl_weight) or not self.kl_weight >= 0:
            bad("kl_weight", "a finite number >= 0")
        if not isinstance(self.refresh_fraction, int | float) or not (
            0 <= self.refresh_fraction <= 1
        ):
            bad("refresh_fraction", "a number in [0, 1]")
        if not is_real(self.latent_tau) or not 0 <= self.latent_tau <= 1:
            bad("latent_tau", "a number in [0, 1]")
        if self.horizon is None:
            self.horizon = 2 * travel_steps
        if not isinstance(self.horizon, int) or isinstance(self.horizon, bool) or self.horizon < 1:
            bad("horizon", "an integer >= 1 (or None for 2 * travel_steps)")
        if self.latent_dim is None:
            self.latent_dim = 16 if self.kind == "continuous" else max(16, n_targets)
        if not isinstance(self.latent_dim, int) or isinstance(self.latent_dim, bool):
            bad("latent_dim", "an integer")
        if self.kind == "discrete" and self.latent_dim < n_targets:
            bad("latent_dim", f">= n_targets={n_targets} for a discrete latent")
        if self.latent_dim < 1:
            bad("latent_dim", "an integer >= 1")
