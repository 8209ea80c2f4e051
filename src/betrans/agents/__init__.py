"""Robot learning agents."""

from betrans.agents.sac import DiscreteSAC, SACConfig, StackedMLP

__all__ = ["DiscreteSAC", "SACConfig", "StackedMLP"]
