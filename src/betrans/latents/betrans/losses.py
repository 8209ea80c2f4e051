"""BeTrans's losses as pure functions of predictions, targets and masks (paper, "BeTrans").

Every mean runs over the valid steps only (a mask False where a window's step is not stored,
belongs to another session, or lies past the span the loss reads); a batch without a valid
step gives 0, not NaN.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch.nn.functional as F
from torch import Tensor

from betrans.latents.gaussian import gaussian_kl


def prediction_losses(
    out: Mapping[str, Tensor], tokens: Mapping[str, Tensor], mask: Tensor
) -> dict[str, Tensor]:
    """Pre-training losses (paper: "predicting the state, action, reward and done").

    ``out``: the transformer's read-outs (``BehaviourTransformer.readouts``) of T full steps;
    ``tokens``: those steps' inputs (one-hot actions), ``mask`` (B, T) bool. Per step t:
    squared error of s_{t+1} (mean over the state's entries) and of r_{t+1}, cross-entropy of
    a_t, binary cross-entropy of d_{t+1}; each averaged over valid steps; "total" their sum.
    """
    m = mask.float()
    denom = m.sum().clamp(min=1)
    se = ((out["next_state"] - tokens["next_states"]) ** 2).mean(-1)
    ce = F.cross_entropy(
        out["action_logits"].flatten(0, 1),
        tokens["actions"].argmax(-1).flatten(),
        reduction="none",
    ).view_as(m)
    bce = F.binary_cross_entropy_with_logits(out["done_logit"], tokens["dones"], reduction="none")
    losses = {
        "next_state": (se * m).sum() / denom,
        "reward": (((out["reward"] - tokens["rewards"]) ** 2) * m).sum() / denom,
        "action": (ce * m).sum() / denom,
        "done": (bce * m).sum() / denom,
    }
    losses["total"] = sum(losses.values())
    return losses


def forecast_losses(
    s_hat: Tensor,
    r_hat: Tensor,
    s_next: Tensor,
    r_next: Tensor,
    mask: Tensor,
    entries: slice = slice(None),
) -> dict[str, Tensor]:
    """J_sr = E[(s - s^)^2 + (r - r^)^2] of the dynamics network's forecasts.

    ``s_hat``, ``s_next`` (..., H, obs_dim) and ``r_hat``, ``r_next`` (..., H): forecasts and
    targets of the H steps after each latent; ``mask`` (..., H) bool. "s": squared error of
    s' (mean over the state's ``entries``, all by default), "r": of r, each averaged over
    valid forecast steps; "sr" = "s" + "r"."""
    fm = mask.float()
    denom = fm.sum().clamp(min=1)
    s_err = ((s_hat[..., entries] - s_next[..., entries]) ** 2).mean(-1)
    j_s = (s_err * fm).sum() / denom
    j_r = (((r_hat - r_next) ** 2) * fm).sum() / denom
    return {"sr": j_s + j_r, "s": j_s, "r": j_r}


def arrival_loss(pred: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Squared error of the forecast ball row at the next arrival, over the steps ``mask``
    (bool) where that arrival is known."""
    m = mask.float()
    return (((pred - target) ** 2) * m).sum() / m.sum().clamp(min=1)


def latent_kl(mean: Tensor, log_std: Tensor, valid: Tensor) -> Tensor:
    """J_KL: KL(q(v_t | h_t) || N(0, I)) of the continuous latent, summed over its dims and
    averaged over the valid latents (``valid`` bool, the shape of ``mean`` less its last)."""
    return (gaussian_kl(mean, log_std) * valid).sum() / valid.sum().clamp(min=1)


def dn_losses(
    forecast: dict[str, Tensor], kl: Tensor | None, kl_weight: float
) -> dict[str, Tensor]:
    """J_DN = J_sr + kl_weight * J_KL (continuous latent), J_DN = J_sr (discrete: no KL);
    with an "arrival" forecast loss among ``forecast`` (dn_forecast "arrival") it is added to
    J_sr. The forecast losses, "kl" when given, and J_DN as "total"."""
    losses = dict(forecast)
    losses["total"] = losses["sr"] + losses["arrival"] if "arrival" in losses else losses["sr"]
    if kl is not None:
        losses["kl"] = kl
        losses["total"] = losses["total"] + kl_weight * kl
    return losses
