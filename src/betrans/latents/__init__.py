"""Latent sources: what the SAC agent is conditioned on (oracle, LILI, RNN-LILI, BeTrans)."""
