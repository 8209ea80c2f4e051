"""Ways for the robot to know its partner: the latent sources SAC is conditioned on.

``make_source(method, ...)`` builds one by name; see ``betrans.latents.base`` for the seam and
``betrans.methods`` for the registry of methods (where a new one is declared).
"""

from __future__ import annotations

from betrans.latents.base import LatentSource, NoLatent, OracleLatent
from betrans.methods import make_source
from betrans.methods import names as methods

__all__ = ["LatentSource", "NoLatent", "OracleLatent", "make_source", "methods"]
