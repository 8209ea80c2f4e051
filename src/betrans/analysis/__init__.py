"""Analysis of run folders: statistics over seeds, figures and the claim-by-claim report.

``build_report(runs_root, out_dir)`` is the entry point (see docs/analysis.md).
"""

from betrans.analysis.report import build_report
from betrans.analysis.runs import Group, Run, RunSet, load_runs

__all__ = ["Group", "Run", "RunSet", "build_report", "load_runs"]
