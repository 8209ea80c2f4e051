"""The diagonal-Gaussian latent shared by LILI and BeTrans: its log-std range and its KL."""

from __future__ import annotations

from torch import Tensor

LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0
"""Clamp on a Gaussian latent's log-std (keeps exp() and the KL finite)."""


def gaussian_kl(mean: Tensor, log_std: Tensor) -> Tensor:
    """KL(N(mean, diag(exp(log_std))^2) || N(0, I)), summed over the last dim:
    0.5 * sum_i (mean_i^2 + sigma_i^2 - 1 - 2 log sigma_i). The regulariser of the continuous
    latent in both papers (LILI's VAE, BeTrans's J_DN)."""
    return 0.5 * (mean**2 + (2 * log_std).exp() - 1 - 2 * log_std).sum(-1)
