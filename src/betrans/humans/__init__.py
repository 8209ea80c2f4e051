"""Simulated humans and the partner protocol users plug their own humans into."""

from betrans.humans.biased import BiasedHuman
from betrans.humans.partner import Partner, PassHistory, PerEnvPartners, VectorPartner
from betrans.humans.population import HumanPopulation
from betrans.humans.replay import RecordedHuman

__all__ = [
    "BiasedHuman",
    "HumanPopulation",
    "PassHistory",
    "Partner",
    "PerEnvPartners",
    "RecordedHuman",
    "VectorPartner",
]
