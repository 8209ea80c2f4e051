"""Shared test settings: hypothesis runs derandomized (same examples every run, no database)."""

from hypothesis import HealthCheck, settings

settings.register_profile(
    "betrans",
    derandomize=True,
    database=None,
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("betrans")
